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

/// Read a BARN `grid_<i>.npy`.
pub fn read_barn_npy(bytes: &[u8]) -> Result<HostMap, MapError> {
    let npy = npyz::NpyFile::new(bytes).map_err(|e| MapError::Npy(e.to_string()))?;
    let shape = npy.shape().to_vec();
    if shape.len() != 2 || shape[0] != shape[1] {
        return Err(MapError::Npy(format!(
            "expected a square 2-D array, found shape {shape:?}"
        )));
    }
    let n = shape[0] as usize;
    let data: Vec<u8> = npy
        .into_vec()
        .map_err(|e| MapError::Npy(format!("expected uint8 cells: {e}")))?;
    let rows: Vec<Vec<u8>> = data
        .chunks(n)
        .map(|r| r.iter().map(|&v| if v != 0 { FULL } else { 0 }).collect())
        .collect();
    if data.iter().any(|&v| v > 1) {
        return Err(MapError::Npy("cells must be 0 or 1".into()));
    }
    grid(&rows, n + 1)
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
