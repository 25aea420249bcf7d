//! Map files.
//!
//! The text format, exactly: one grid row per line, `.` free, `#` an
//! obstacle of full height, `1`..`9` an obstacle column `digit x 0.5 m`
//! tall. The first line is the top row (y near +5), the first column is x
//! near -5; the grid is square and covers `[-5, 5]^2`. A final newline is
//! optional, `\r\n` line ends are accepted; anything else is an error with
//! its line and column.
//!
//! BARN grids (Perille et al. 2020) are read too: `grid_<i>.txt` (rows of
//! space-separated 0/1) and `grid_<i>.npy` (a 2-D `uint8` array), 1 being an
//! obstacle of full height.

use crate::{HostMap, MAX_CELLS};
use s3f_core::map::FULL;
use std::fmt;
use std::path::Path;

/// What is wrong with a map file.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum MapError {
    /// A character that is not part of the format.
    #[error("line {line}, column {col}: unexpected character {ch:?} (expected '.', '#' or 1-9)")]
    BadChar {
        /// 1-based line.
        line: usize,
        /// 1-based column.
        col: usize,
        /// The character found.
        ch: char,
    },
    /// A row whose length differs from the first row's.
    #[error("line {line}, column {col}: row has {found} cells, the first row has {expected}")]
    Ragged {
        /// 1-based line.
        line: usize,
        /// 1-based column where the difference shows.
        col: usize,
        /// Cells in the first row.
        expected: usize,
        /// Cells in this row.
        found: usize,
    },
    /// Rows and columns differ: the grid must be square.
    #[error("line {line}, column 1: the map has {rows} rows of {cols} cells; it must be square")]
    NotSquare {
        /// 1-based line after the last row.
        line: usize,
        /// Row count.
        rows: usize,
        /// Column count.
        cols: usize,
    },
    /// No rows at all.
    #[error("line 1, column 1: the map is empty")]
    Empty,
    /// More cells than a host map holds.
    #[error("line 1, column 1: a {rows}x{rows} map exceeds the {max}-cell limit")]
    TooLarge {
        /// Row count.
        rows: usize,
        /// Cell limit.
        max: usize,
    },
    /// A BARN `.npy` file that is not a square 2-D uint8 array of 0/1.
    #[error("BARN npy: {0}")]
    Npy(String),
    /// The file could not be read.
    #[error("{0}")]
    Io(String),
}

fn grid(rows: &[Vec<u8>], last_line: usize) -> Result<HostMap, MapError> {
    let n = rows.len();
    if n == 0 {
        return Err(MapError::Empty);
    }
    if rows[0].len() != n {
        return Err(MapError::NotSquare {
            line: last_line,
            rows: n,
            cols: rows[0].len(),
        });
    }
    if n * n > MAX_CELLS {
        return Err(MapError::TooLarge {
            rows: n,
            max: MAX_CELLS,
        });
    }
    let flat: Vec<u8> = rows.concat();
    HostMap::from_cells(n, &flat).map_err(|e| MapError::Io(e.to_string()))
}

/// Parse the text map format.
pub fn parse_text_map(text: &str) -> Result<HostMap, MapError> {
    let text = text.strip_suffix('\n').unwrap_or(text);
    let mut rows: Vec<Vec<u8>> = Vec::new();
    let mut line_no = 0;
    for (i, line) in text.split('\n').enumerate() {
        line_no = i + 1;
        let line = line.strip_suffix('\r').unwrap_or(line);
        let mut row = Vec::with_capacity(line.len());
        for (j, ch) in line.chars().enumerate() {
            row.push(match ch {
                '.' => 0,
                '#' => FULL,
                '1'..='9' => ch as u8 - b'0',
                _ => {
                    return Err(MapError::BadChar {
                        line: line_no,
                        col: j + 1,
                        ch,
                    })
                }
            });
        }
        if let Some(first) = rows.first() {
            if row.len() != first.len() {
                return Err(MapError::Ragged {
                    line: line_no,
                    col: row.len().min(first.len()) + 1,
                    expected: first.len(),
                    found: row.len(),
                });
            }
        } else if row.is_empty() {
            return Err(MapError::Empty);
        }
        if row.len() * (rows.len() + 1) > MAX_CELLS {
            return Err(MapError::TooLarge {
                rows: row.len(),
                max: MAX_CELLS,
            });
        }
        rows.push(row);
    }
    grid(&rows, line_no + 1)
}

/// Parse a BARN `grid_<i>.txt`: rows of space-separated 0/1.
pub fn parse_barn_text(text: &str) -> Result<HostMap, MapError> {
    let mut rows = Vec::new();
    let mut line_no = 0;
    for (i, line) in text.lines().enumerate() {
        line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let mut row = Vec::new();
        let mut col = 1;
        for tok in line.split(' ') {
            match tok {
                "0" => row.push(0),
                "1" => row.push(FULL),
                "" => {}
                _ => {
                    return Err(MapError::BadChar {
                        line: line_no,
                        col,
                        ch: tok.chars().next().unwrap_or(' '),
                    })
                }
            }
            col += tok.len() + 1;
        }
        if let Some(first) = rows.first().map(|r: &Vec<u8>| r.len()) {
            if row.len() != first {
                return Err(MapError::Ragged {
                    line: line_no,
                    col: 1,
                    expected: first,
                    found: row.len(),
                });
            }
        }
        rows.push(row);
    }
    grid(&rows, line_no + 1)
}

/// Read a BARN `grid_<i>.npy`: a square 2-D array of `uint8` (or `bool`)
/// 0/1 cells, in C or Fortran order.
///
/// A strict reader of this one layout (numpy's `.npy` format, versions 1 to
/// 3) rather than a general one: npyz's header parser multiplies the shape
/// unchecked (a hostile `(2**40, 2**40)` panics with overflow checks) and
/// parses the header's Python literal recursively; here the header is
/// bounded, the shape is checked against the map limit before anything is
/// allocated, and the data must be exactly `n x n` bytes.
pub fn read_barn_npy(bytes: &[u8]) -> Result<HostMap, MapError> {
    let npy = |m: &str| MapError::Npy(m.to_string());
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(npy("not an .npy file (bad magic)"));
    }
    let (len, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 if bytes.len() >= 12 => (
            u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
            12,
        ),
        2 | 3 => return Err(npy("truncated header")),
        v => return Err(MapError::Npy(format!("unknown format version {v}"))),
    };
    if len > NPY_MAX_HEADER {
        return Err(MapError::Npy(format!(
            "header of {len} bytes (at most {NPY_MAX_HEADER})"
        )));
    }
    let header = bytes
        .get(start..start + len)
        .ok_or_else(|| npy("truncated header"))?;
    let header = std::str::from_utf8(header).map_err(|_| npy("header is not text"))?;
    let h = NpyHeader::parse(header)?;
    if !matches!(
        h.descr.as_str(),
        "|u1" | "<u1" | ">u1" | "=u1" | "u1" | "|b1"
    ) {
        return Err(MapError::Npy(format!(
            "expected uint8 cells, found dtype {:?}",
            h.descr
        )));
    }
    let (n, m) = match h.shape[..] {
        [n, m] => (n, m),
        _ => {
            return Err(MapError::Npy(format!(
                "expected a square 2-D array, found shape {:?}",
                h.shape
            )))
        }
    };
    if n != m {
        return Err(MapError::Npy(format!(
            "expected a square 2-D array, found shape {:?}",
            h.shape
        )));
    }
    if n == 0 {
        return Err(MapError::Empty);
    }
    if n.saturating_mul(n) > MAX_CELLS as u64 {
        return Err(MapError::TooLarge {
            rows: n as usize,
            max: MAX_CELLS,
        });
    }
    let n = n as usize;
    let data = &bytes[start + len..];
    if data.len() != n * n {
        return Err(MapError::Npy(format!(
            "a {n}x{n} array needs {} data bytes, found {}",
            n * n,
            data.len()
        )));
    }
    if data.iter().any(|&v| v > 1) {
        return Err(npy("cells must be 0 or 1"));
    }
    let cell = |r: usize, c: usize| {
        let v = if h.fortran {
            data[c * n + r]
        } else {
            data[r * n + c]
        };
        if v != 0 {
            FULL
        } else {
            0
        }
    };
    let rows: Vec<Vec<u8>> = (0..n)
        .map(|r| (0..n).map(|c| cell(r, c)).collect())
        .collect();
    grid(&rows, n + 1)
}

/// Longest `.npy` header read (numpy writes about 128 bytes for a 2-D array).
const NPY_MAX_HEADER: usize = 4096;

/// The three entries of an `.npy` header this reader needs.
struct NpyHeader {
    descr: String,
    fortran: bool,
    shape: Vec<u64>,
}

impl NpyHeader {
    /// Parse the header's dict literal, e.g.
    /// `{'descr': '|u1', 'fortran_order': False, 'shape': (30, 30), }`:
    /// string keys; values a string, `True`/`False` or a tuple of integers.
    fn parse(text: &str) -> Result<Self, MapError> {
        let bad = |m: &str| MapError::Npy(format!("header: {m}"));
        let mut t = NpyTokens(text.trim_end_matches(['\n', ' ', '\0']).trim_start());
        t.expect('{')?;
        let (mut descr, mut fortran, mut shape) = (None, None, None);
        loop {
            if t.eat('}') {
                break;
            }
            let key = t.string()?;
            t.expect(':')?;
            match key {
                "descr" => descr = Some(t.string()?.to_string()),
                "fortran_order" => {
                    fortran = Some(match t.word()? {
                        "True" => true,
                        "False" => false,
                        w => return Err(MapError::Npy(format!("header: fortran_order {w:?}"))),
                    })
                }
                "shape" => shape = Some(t.tuple()?),
                k => return Err(MapError::Npy(format!("header: unexpected key {k:?}"))),
            }
            if !t.eat(',') {
                t.expect('}')?;
                break;
            }
        }
        if !t.0.trim().is_empty() {
            return Err(bad("text after the dict"));
        }
        Ok(Self {
            descr: descr.ok_or_else(|| bad("no 'descr'"))?,
            fortran: fortran.ok_or_else(|| bad("no 'fortran_order'"))?,
            shape: shape.ok_or_else(|| bad("no 'shape'"))?,
        })
    }
}

/// A cursor over an `.npy` header's text.
struct NpyTokens<'a>(&'a str);

impl<'a> NpyTokens<'a> {
    fn skip_space(&mut self) {
        self.0 = self.0.trim_start();
    }
    fn eat(&mut self, c: char) -> bool {
        self.skip_space();
        match self.0.strip_prefix(c) {
            Some(rest) => {
                self.0 = rest;
                true
            }
            None => false,
        }
    }
    fn expect(&mut self, c: char) -> Result<(), MapError> {
        if self.eat(c) {
            Ok(())
        } else {
            Err(MapError::Npy(format!("header: expected {c:?}")))
        }
    }
    fn string(&mut self) -> Result<&'a str, MapError> {
        self.skip_space();
        let q = self
            .0
            .chars()
            .next()
            .filter(|&c| c == '\'' || c == '"')
            .ok_or_else(|| MapError::Npy("header: expected a string".into()))?;
        let rest = &self.0[1..];
        let end = rest
            .find(q)
            .ok_or_else(|| MapError::Npy("header: unterminated string".into()))?;
        self.0 = &rest[end + 1..];
        Ok(&rest[..end])
    }
    fn word(&mut self) -> Result<&'a str, MapError> {
        self.skip_space();
        let end = self
            .0
            .find(|c: char| !c.is_ascii_alphanumeric() && c != '_')
            .unwrap_or(self.0.len());
        if end == 0 {
            return Err(MapError::Npy("header: expected a word".into()));
        }
        let (w, rest) = self.0.split_at(end);
        self.0 = rest;
        Ok(w)
    }
    /// `(a, b, ...)` of integers, a trailing comma allowed.
    fn tuple(&mut self) -> Result<Vec<u64>, MapError> {
        self.expect('(')?;
        let mut v = Vec::new();
        while !self.eat(')') {
            let w = self.word()?;
            let d: u64 = w
                .parse()
                .map_err(|_| MapError::Npy(format!("header: dimension {w:?}")))?;
            if v.len() == 8 {
                return Err(MapError::Npy("header: more than 8 dimensions".into()));
            }
            v.push(d);
            if !self.eat(',') {
                self.expect(')')?;
                break;
            }
        }
        Ok(v)
    }
}

/// Load a map file: `.npy` as a BARN array, a text file of space-separated
/// 0/1 rows as a BARN grid, anything else as the text map format.
pub fn load_map(path: &Path) -> Result<HostMap, MapError> {
    let bytes =
        std::fs::read(path).map_err(|e| MapError::Io(format!("{}: {e}", path.display())))?;
    if path.extension().is_some_and(|e| e == "npy") {
        return read_barn_npy(&bytes);
    }
    let text = String::from_utf8(bytes)
        .map_err(|_| MapError::Io(format!("{}: not UTF-8 text", path.display())))?;
    let first = text.lines().next().unwrap_or("");
    if first.contains(' ') && first.chars().all(|c| matches!(c, '0' | '1' | ' ')) {
        parse_barn_text(&text)
    } else {
        parse_text_map(&text)
    }
}

/// Writes a map in the text format.
pub struct TextMap<'a>(pub &'a HostMap);

impl fmt::Display for TextMap<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let w = self.0.width();
        for row in self.0.cells().chunks(w) {
            for &c in row {
                let ch = match c {
                    0 => '.',
                    FULL => '#',
                    d @ 1..=9 => (b'0' + d) as char,
                    _ => '#',
                };
                write!(f, "{ch}")?;
            }
            writeln!(f)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_round_trips() {
        let m = parse_text_map("..#\n.5.\n#..\n").unwrap();
        assert_eq!(m.width(), 3);
        assert_eq!(m.cells(), &[0, 0, FULL, 0, 5, 0, FULL, 0, 0]);
        assert_eq!(TextMap(&m).to_string(), "..#\n.5.\n#..\n");
        let crlf = parse_text_map("..\r\n#.").unwrap();
        assert_eq!(crlf.cells(), &[0, 0, FULL, 0]);
    }

    #[test]
    fn every_error_says_where() {
        use MapError::*;
        assert_eq!(
            parse_text_map("..\n.x\n").err(),
            Some(BadChar {
                line: 2,
                col: 2,
                ch: 'x'
            })
        );
        assert_eq!(
            parse_text_map("...\n..\n...\n").err(),
            Some(Ragged {
                line: 2,
                col: 3,
                expected: 3,
                found: 2
            })
        );
        assert_eq!(
            parse_text_map("..\n..\n..\n").err(),
            Some(NotSquare {
                line: 4,
                rows: 3,
                cols: 2
            })
        );
        assert_eq!(parse_text_map("").err(), Some(Empty));
        assert_eq!(parse_text_map("\n").err(), Some(Empty));
        assert_eq!(
            parse_text_map("..\n\n").err(),
            Some(Ragged {
                line: 2,
                col: 1,
                expected: 2,
                found: 0
            })
        );
        assert_eq!(
            parse_text_map(".0\n..\n").err(),
            Some(BadChar {
                line: 1,
                col: 2,
                ch: '0'
            })
        );
        assert_eq!(
            parse_text_map("..\t\n").err(),
            Some(BadChar {
                line: 1,
                col: 3,
                ch: '\t'
            })
        );
        let big = format!("{}\n", ".".repeat(300)).repeat(300);
        assert!(matches!(parse_text_map(&big), Err(TooLarge { .. })));
        for e in [
            BadChar {
                line: 2,
                col: 5,
                ch: 'x',
            },
            Ragged {
                line: 3,
                col: 1,
                expected: 2,
                found: 1,
            },
        ] {
            let s = e.to_string();
            assert!(s.contains("line") && s.contains("column"), "{s}");
        }
    }

    #[test]
    fn barn_formats() {
        use npyz::WriterBuilder;
        let m = parse_barn_text("1 1 1\n0 0 1\n1 1 1\n").unwrap();
        assert_eq!(m.cells(), &[FULL, FULL, FULL, 0, 0, FULL, FULL, FULL, FULL]);
        assert!(matches!(
            parse_barn_text("1 2\n0 0\n"),
            Err(MapError::BadChar {
                line: 1,
                col: 3,
                ..
            })
        ));
        let mut buf = Vec::new();
        {
            let mut w = npyz::WriteOptions::new()
                .default_dtype()
                .shape(&[2, 2])
                .writer(&mut buf)
                .begin_nd()
                .unwrap();
            w.extend([1u8, 0, 0, 1]).unwrap();
            w.finish().unwrap();
        }
        let m = read_barn_npy(&buf).unwrap();
        assert_eq!(m.cells(), &[FULL, 0, 0, FULL]);
        assert!(read_barn_npy(b"not an npy").is_err());
    }
}

/// Hostile map files: arbitrary text and bytes, text over the format's own
/// alphabet (so that most inputs get deep into the parser), and mutations
/// of valid `.npy` files. Property: a typed error, or a square map that the
/// text format writes and reads back unchanged.
#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;

    fn sane(m: &HostMap) {
        let w = m.width();
        assert!(w > 0 && m.cells().len() == w * w);
        let back = parse_text_map(&TextMap(m).to_string()).unwrap();
        assert_eq!(back.cells(), m.cells());
    }

    fn npy(n: usize, cells: &[u8], fortran: bool) -> Vec<u8> {
        use npyz::WriterBuilder;
        let mut buf = Vec::new();
        let order = if fortran {
            npyz::Order::Fortran
        } else {
            npyz::Order::C
        };
        let mut w = npyz::WriteOptions::new()
            .default_dtype()
            .shape(&[n as u64, n as u64])
            .order(order)
            .writer(&mut buf)
            .begin_nd()
            .unwrap();
        w.extend(cells.iter().copied()).unwrap();
        w.finish().unwrap();
        buf
    }

    proptest! {
        #![proptest_config(crate::fuzz::config(512))]

        #[test]
        fn arbitrary_text(s in any::<String>()) {
            for m in [parse_text_map(&s), parse_barn_text(&s)].into_iter().flatten() {
                sane(&m)
            }
        }

        #[test]
        fn text_over_the_alphabet(s in "[.#0-9 \r\nx]{0,300}") {
            for m in [parse_text_map(&s), parse_barn_text(&s)].into_iter().flatten() {
                sane(&m)
            }
        }

        #[test]
        fn arbitrary_npy_bytes(b in prop::collection::vec(any::<u8>(), 0..300)) {
            let mut with_magic = b"\x93NUMPY".to_vec();
            with_magic.extend(&b);
            for bytes in [b, with_magic] {
                if let Ok(m) = read_barn_npy(&bytes) { sane(&m) }
            }
        }

        #[test]
        fn mutated_npy_files(
            n in 0usize..12,
            fortran in any::<bool>(),
            seed in prop::collection::vec(0u8..2, 144),
            edits in prop::collection::vec((any::<usize>(), any::<u8>()), 1..4),
            header_text in "[ -~]{0,40}",
            cut in any::<usize>(),
        ) {
            let cells = &seed[..n * n];
            let good = npy(n, cells, fortran);
            if n > 0 {
                let m = read_barn_npy(&good).unwrap();
                for r in 0..n {
                    for c in 0..n {
                        let v = m.view().get(c as isize, r as isize);
                        // Storage order: row-major, or column-major.
                        let k = if fortran { c * n + r } else { r * n + c };
                        prop_assert_eq!(v != 0, cells[k] != 0);
                    }
                }
            } else {
                prop_assert_eq!(read_barn_npy(&good).err(), Some(MapError::Empty));
            }
            let mut bad = good.clone();
            for &(p, v) in &edits {
                let i = p % bad.len();
                bad[i] = v;
            }
            if let Ok(m) = read_barn_npy(&bad) { sane(&m) }
            // A header of arbitrary printable text in place of the dict.
            let mut h = good[..10].to_vec();
            h[8..10].copy_from_slice(&(header_text.len() as u16).to_le_bytes());
            h.extend(header_text.as_bytes());
            h.extend(&good[10..]);
            if let Ok(m) = read_barn_npy(&h) { sane(&m) }
            let t = &good[..cut % (good.len() + 1)];
            if let Ok(m) = read_barn_npy(t) { sane(&m) }
        }

        /// Shapes numpy could write, some far beyond the map limit: refused
        /// before anything is allocated, whatever their product.
        #[test]
        fn absurd_shapes(a in any::<u64>(), b in any::<u64>(), dims in 0usize..4) {
            let shape = match dims {
                0 => format!("({a},)"),
                1 => format!("({a}, {b})"),
                2 => format!("({a}, {a})"),
                _ => format!("({a}, {b}, {a})"),
            };
            let text = format!("{{'descr': '|u1', 'fortran_order': False, 'shape': {shape}, }}\n");
            let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
            bytes.extend((text.len() as u16).to_le_bytes());
            bytes.extend(text.as_bytes());
            bytes.extend([0u8; 16]);
            if let Ok(m) = read_barn_npy(&bytes) { sane(&m) }
        }
    }

    #[test]
    fn found_by_fuzzing() {
        // A 0x0 array (it panicked in `chunks(0)`), a shape whose product
        // overflows u64 (it panicked inside the general npy reader), a
        // header with an unterminated string, a short data section.
        let empty = npy(0, &[], false);
        assert_eq!(read_barn_npy(&empty).err(), Some(MapError::Empty));
        let text =
            "{'descr': '|u1', 'fortran_order': False, 'shape': (4294967296, 4294967296), }\n";
        let mut big = b"\x93NUMPY\x01\x00".to_vec();
        big.extend((text.len() as u16).to_le_bytes());
        big.extend(text.as_bytes());
        assert!(matches!(
            read_barn_npy(&big),
            Err(MapError::TooLarge { .. })
        ));
        let mut bad = b"\x93NUMPY\x01\x00\x0c\x00{'descr: 1}\n".to_vec();
        bad.extend([0; 4]);
        assert!(matches!(read_barn_npy(&bad), Err(MapError::Npy(_))));
        let short = npy(3, &[0; 9], false);
        assert!(matches!(
            read_barn_npy(&short[..short.len() - 1]),
            Err(MapError::Npy(_))
        ));
        // Fortran order is read as the array, not as its transpose.
        let f = npy(2, &[1, 0, 0, 0], true);
        let c = npy(2, &[1, 0, 0, 0], false);
        assert_eq!(
            read_barn_npy(&f).unwrap().cells(),
            read_barn_npy(&c).unwrap().cells()
        );
        let f = npy(2, &[0, 1, 0, 0], true);
        assert_eq!(read_barn_npy(&f).unwrap().cells(), &[0, 0, FULL, 0]);
    }
}
