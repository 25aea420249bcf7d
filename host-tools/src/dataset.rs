//! Datasets of optimal trajectories: an append-only binary log per shard,
//! written incrementally, resumable after any crash, and mergeable.
//!
//! # Format (little-endian)
//! A file `shard-<i>-of-<n>.s3fd` starts with a header:
//! ```text
//! magic    8 bytes  "S3FDATA1"
//! length   u32      bytes of the header body that follows
//! body     robot name (u8 length + UTF-8), nx u32, nu u32, nodes u32,
//!          seed u64, count u64, shard u32, shards u32, then optionally
//!          velocity margin f64 (absent: 0, the files written before it)
//! crc      u32      CRC32 of the body
//! ```
//! then records, each `length u32 | payload | crc32(payload) u32`, where the
//! payload's first byte is its kind:
//! - `0` optimum: pair index u64, tf f64, start nx f64, goal nx f64, node
//!   states nodes x nx f64, node controls nodes x nu f64;
//! - `1` failure: pair index u64, status u8 (1 infeasible, 2 max
//!   iterations, 3 numerical error, 4 invalid input). Failures are kept only
//!   as these markers, so a resumed run knows the pair was tried; they are
//!   counted, never read as data.
//!
//! A record is written with one `write_all` and flushed; a crash can only
//! leave a partial last record, which the reader detects (short length or
//! checksum) and `--resume` truncates before continuing.

use crate::pairs::random_pair;
use crate::robot::RobotKind;
use anyhow::{bail, ensure, Context, Result};
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 8] = b"S3FDATA1";

/// What a dataset file holds.
#[derive(Clone, Debug, PartialEq)]
pub struct Header {
    /// Robot name.
    pub robot: String,
    /// State dimension.
    pub nx: u32,
    /// Control dimension.
    pub nu: u32,
    /// Collocation nodes per trajectory.
    pub nodes: u32,
    /// Seed of the random pairs.
    pub seed: u64,
    /// Pairs in the whole dataset (all shards).
    pub count: u64,
    /// This file's shard.
    pub shard: u32,
    /// Number of shards.
    pub shards: u32,
    /// The NLP's `velocity_margin` (0: the robot's own bounds). Written only
    /// when non-zero, so files without it keep their bytes.
    pub velocity_margin: f64,
}

/// One optimal trajectory.
#[derive(Clone, Debug, PartialEq)]
pub struct Record {
    /// Index of the pair in the seed's random stream.
    pub index: u64,
    /// Optimal time, seconds.
    pub tf: f64,
    /// Start state.
    pub start: Vec<f64>,
    /// Goal state.
    pub goal: Vec<f64>,
    /// States at the nodes (uniform in time over [0, tf]).
    pub x: Vec<Vec<f64>>,
    /// Controls at the nodes.
    pub u: Vec<Vec<f64>>,
}

/// An entry of the log.
#[derive(Clone, Debug, PartialEq)]
pub enum Entry {
    /// A solved pair.
    Optimum(Record),
    /// A pair that did not converge, with its status.
    Failure {
        /// Pair index.
        index: u64,
        /// Status name.
        status: &'static str,
    },
}

impl Entry {
    /// The pair index.
    pub fn index(&self) -> u64 {
        match self {
            Entry::Optimum(r) => r.index,
            Entry::Failure { index, .. } => *index,
        }
    }
}

const STATUSES: [&str; 5] = [
    "converged",
    "infeasible",
    "max_iterations",
    "numerical_error",
    "invalid_input",
];

fn status_code(s: &str) -> u8 {
    STATUSES.iter().position(|&x| x == s).unwrap_or(3) as u8
}

fn put_u32(b: &mut Vec<u8>, v: u32) {
    b.extend_from_slice(&v.to_le_bytes());
}
fn put_u64(b: &mut Vec<u8>, v: u64) {
    b.extend_from_slice(&v.to_le_bytes());
}
fn put_f64(b: &mut Vec<u8>, v: f64) {
    b.extend_from_slice(&v.to_le_bytes());
}

/// A cursor over bytes that fails instead of panicking.
struct Cur<'a>(&'a [u8]);

impl Cur<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8]> {
        ensure!(self.0.len() >= n, "truncated");
        let (a, b) = self.0.split_at(n);
        self.0 = b;
        Ok(a)
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into()?))
    }
    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into()?))
    }
    fn f64(&mut self) -> Result<f64> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into()?))
    }
    fn vec(&mut self, n: usize) -> Result<Vec<f64>> {
        (0..n).map(|_| self.f64()).collect()
    }
}

impl Header {
    fn encode(&self) -> Vec<u8> {
        let mut body = Vec::new();
        body.push(self.robot.len() as u8);
        body.extend_from_slice(self.robot.as_bytes());
        put_u32(&mut body, self.nx);
        put_u32(&mut body, self.nu);
        put_u32(&mut body, self.nodes);
        put_u64(&mut body, self.seed);
        put_u64(&mut body, self.count);
        put_u32(&mut body, self.shard);
        put_u32(&mut body, self.shards);
        if self.velocity_margin != 0.0 {
            put_f64(&mut body, self.velocity_margin);
        }
        let mut out = MAGIC.to_vec();
        put_u32(&mut out, body.len() as u32);
        let crc = crc32fast::hash(&body);
        out.extend_from_slice(&body);
        put_u32(&mut out, crc);
        out
    }

    fn decode(bytes: &[u8]) -> Result<(Header, usize)> {
        let mut c = Cur(bytes);
        ensure!(
            c.take(8).ok() == Some(&MAGIC[..]),
            "not an s3f dataset (bad magic)"
        );
        let len = c.u32()? as usize;
        ensure!(len < 4096, "corrupt header length");
        let body = c.take(len).context("truncated header")?.to_vec();
        let crc = c.u32().context("truncated header")?;
        ensure!(crc32fast::hash(&body) == crc, "header checksum mismatch");
        let mut b = Cur(&body);
        let n = b.u8()? as usize;
        let robot = String::from_utf8(b.take(n)?.to_vec()).context("robot name")?;
        let h = Header {
            robot,
            nx: b.u32()?,
            nu: b.u32()?,
            nodes: b.u32()?,
            seed: b.u64()?,
            count: b.u64()?,
            shard: b.u32()?,
            shards: b.u32()?,
            velocity_margin: if b.0.is_empty() { 0.0 } else { b.f64()? },
        };
        ensure!(
            b.0.is_empty() && (0.0..0.5).contains(&h.velocity_margin),
            "corrupt header body"
        );
        Ok((h, 8 + 4 + len + 4))
    }

    /// Whether two shards belong to one dataset.
    pub fn compatible(&self, o: &Header) -> bool {
        (
            &self.robot,
            self.nx,
            self.nu,
            self.nodes,
            self.seed,
            self.count,
            self.velocity_margin,
        ) == (
            &o.robot,
            o.nx,
            o.nu,
            o.nodes,
            o.seed,
            o.count,
            o.velocity_margin,
        )
    }
}

fn encode_entry(e: &Entry) -> Vec<u8> {
    let mut p = Vec::new();
    match e {
        Entry::Optimum(r) => {
            p.push(0);
            put_u64(&mut p, r.index);
            put_f64(&mut p, r.tf);
            r.start
                .iter()
                .chain(&r.goal)
                .for_each(|&v| put_f64(&mut p, v));
            r.x.iter()
                .flatten()
                .chain(r.u.iter().flatten())
                .for_each(|&v| put_f64(&mut p, v));
        }
        Entry::Failure { index, status } => {
            p.push(1);
            put_u64(&mut p, *index);
            p.push(status_code(status));
        }
    }
    let mut out = Vec::with_capacity(p.len() + 8);
    put_u32(&mut out, p.len() as u32);
    let crc = crc32fast::hash(&p);
    out.extend_from_slice(&p);
    put_u32(&mut out, crc);
    out
}

fn decode_entry(h: &Header, p: &[u8]) -> Result<Entry> {
    let mut c = Cur(p);
    let (nx, nu, n) = (h.nx as usize, h.nu as usize, h.nodes as usize);
    match c.u8()? {
        0 => {
            let index = c.u64()?;
            let tf = c.f64()?;
            let start = c.vec(nx)?;
            let goal = c.vec(nx)?;
            let x = (0..n).map(|_| c.vec(nx)).collect::<Result<_>>()?;
            let u = (0..n).map(|_| c.vec(nu)).collect::<Result<_>>()?;
            ensure!(c.0.is_empty(), "record longer than its header says");
            Ok(Entry::Optimum(Record {
                index,
                tf,
                start,
                goal,
                x,
                u,
            }))
        }
        1 => {
            let index = c.u64()?;
            let code = c.u8()? as usize;
            ensure!(
                (1..STATUSES.len()).contains(&code),
                "bad status code {code}"
            );
            Ok(Entry::Failure {
                index,
                status: STATUSES[code],
            })
        }
        k => bail!("unknown record kind {k}"),
    }
}

/// A dataset file read back: header, good entries, and where the good
/// part ends (a crash leaves a torn tail after it).
pub struct Log {
    /// The header.
    pub header: Header,
    /// Valid entries in file order.
    pub entries: Vec<Entry>,
    /// Byte length of the valid prefix.
    pub valid_len: u64,
    /// Bytes after the valid prefix (a torn or corrupt tail).
    pub tail_bytes: u64,
}

/// Read a dataset file, stopping at the first torn or corrupt record.
pub fn read_log(path: &Path) -> Result<Log> {
    let mut bytes = Vec::new();
    File::open(path)
        .with_context(|| format!("cannot open {}", path.display()))?
        .read_to_end(&mut bytes)?;
    let (header, mut pos) =
        Header::decode(&bytes).with_context(|| format!("{}", path.display()))?;
    let mut entries = Vec::new();
    while pos + 4 <= bytes.len() {
        let len = u32::from_le_bytes(bytes[pos..pos + 4].try_into()?) as usize;
        let end = pos + 4 + len + 4;
        if end > bytes.len() {
            break;
        }
        let p = &bytes[pos + 4..pos + 4 + len];
        let crc = u32::from_le_bytes(bytes[pos + 4 + len..end].try_into()?);
        if crc32fast::hash(p) != crc {
            break;
        }
        match decode_entry(&header, p) {
            Ok(e) => entries.push(e),
            Err(_) => break,
        }
        pos = end;
    }
    Ok(Log {
        header,
        entries,
        valid_len: pos as u64,
        tail_bytes: (bytes.len() - pos) as u64,
    })
}

/// The file of shard `i` of `n` in `dir`.
pub fn shard_path(dir: &Path, i: u32, n: u32) -> PathBuf {
    dir.join(format!("shard-{i}-of-{n}.s3fd"))
}

/// An open shard being written.
pub struct Writer {
    file: File,
    header: Header,
}

impl Writer {
    /// Create a new shard file (refusing to overwrite), or with `resume`
    /// reopen an existing one: its torn tail is cut off and the indices it
    /// already holds are returned so they are not solved again.
    pub fn open(path: &Path, header: Header, resume: bool) -> Result<(Writer, Vec<u64>)> {
        if path.exists() {
            ensure!(
                resume,
                "{} exists: pass --resume to continue it",
                path.display()
            );
            let log = read_log(path)?;
            ensure!(
                log.header == header,
                "{} was written with other settings ({:?}); refusing to mix them",
                path.display(),
                log.header
            );
            let file = OpenOptions::new().write(true).open(path)?;
            file.set_len(log.valid_len)?;
            let mut w = Writer { file, header };
            w.file.seek(SeekFrom::End(0))?;
            let done = log.entries.iter().map(Entry::index).collect();
            return Ok((w, done));
        }
        if let Some(d) = path.parent() {
            std::fs::create_dir_all(d)?;
        }
        let mut file = OpenOptions::new().write(true).create_new(true).open(path)?;
        file.write_all(&header.encode())?;
        file.sync_all()?;
        Ok((Writer { file, header }, Vec::new()))
    }

    /// Append one entry (one write, then flushed to the OS).
    pub fn append(&mut self, e: &Entry) -> Result<()> {
        if let Entry::Optimum(r) = e {
            ensure!(
                r.start.len() == self.header.nx as usize
                    && r.x.len() == self.header.nodes as usize
                    && r.u
                        .first()
                        .is_none_or(|u| u.len() == self.header.nu as usize),
                "record shape does not match the header"
            );
        }
        self.file.write_all(&encode_entry(e))?;
        self.file.flush()?;
        Ok(())
    }

    /// Force the data to disk.
    pub fn sync(&mut self) -> Result<()> {
        Ok(self.file.sync_data()?)
    }
}

/// The indices of shard `i` of `n` among `count` pairs.
pub fn shard_indices(count: u64, i: u32, n: u32) -> impl Iterator<Item = u64> {
    (i as u64..count).step_by(n as usize)
}

/// Parse `i/n`.
pub fn parse_shard(s: &str) -> Result<(u32, u32)> {
    let (a, b) = s.split_once('/').context("--shard takes i/n, e.g. 0/4")?;
    let (i, n): (u32, u32) = (a.trim().parse()?, b.trim().parse()?);
    ensure!(n >= 1 && i < n, "--shard i/n needs 0 <= i < n");
    Ok((i, n))
}

/// Counts and a summary of one or more dataset files.
#[derive(Debug, Default)]
pub struct Stats {
    /// Entries per status.
    pub by_status: BTreeMap<&'static str, usize>,
    /// Final times of the optima.
    pub tfs: Vec<f64>,
    /// Files read.
    pub files: usize,
    /// Bytes of torn tails seen.
    pub tail_bytes: u64,
    /// Pairs the headers promise, summed over the seeds present.
    pub count: u64,
    /// Distinct (seed, index) pairs present.
    pub distinct: usize,
    /// Seeds present (a folder may hold several runs side by side).
    pub seeds: usize,
}

/// The dataset files of a folder, sorted.
pub fn files_in(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "s3fd"))
        .collect();
    v.sort();
    Ok(v)
}

/// Summarise the dataset files in `dir`.
pub fn stats(dir: &Path) -> Result<Stats> {
    let mut s = Stats::default();
    // Keyed by seed and index, as training reads them: two runs side by side
    // are two sets of pairs, shards of one run one set.
    let mut seen = std::collections::BTreeSet::new();
    let mut promised = BTreeMap::new();
    for f in files_in(dir)? {
        let log = read_log(&f)?;
        s.files += 1;
        s.tail_bytes += log.tail_bytes;
        promised.insert(log.header.seed, log.header.count);
        for e in &log.entries {
            seen.insert((log.header.seed, e.index()));
            match e {
                Entry::Optimum(r) => {
                    *s.by_status.entry("converged").or_default() += 1;
                    s.tfs.push(r.tf);
                }
                Entry::Failure { status, .. } => *s.by_status.entry(status).or_default() += 1,
            }
        }
    }
    s.distinct = seen.len();
    s.seeds = promised.len();
    s.count = promised.values().sum();
    Ok(s)
}

/// Join shard files into `out/shard-0-of-1.s3fd`: headers must agree, every
/// index may appear once (a duplicate with different content is an error),
/// entries are written in index order.
pub fn merge(inputs: &[PathBuf], out: &Path) -> Result<(usize, Header)> {
    let mut files = Vec::new();
    for p in inputs {
        if p.is_dir() {
            files.extend(files_in(p)?);
        } else {
            files.push(p.clone());
        }
    }
    ensure!(!files.is_empty(), "no dataset files to merge");
    let mut header: Option<Header> = None;
    let mut all: BTreeMap<u64, Entry> = BTreeMap::new();
    for f in &files {
        let log = read_log(f)?;
        match &header {
            None => header = Some(log.header.clone()),
            Some(h) => ensure!(
                h.compatible(&log.header),
                "{} belongs to another dataset",
                f.display()
            ),
        }
        for e in log.entries {
            if let Some(prev) = all.get(&e.index()) {
                ensure!(
                    *prev == e,
                    "index {} appears twice with different content",
                    e.index()
                );
            }
            all.insert(e.index(), e);
        }
    }
    let mut h = header.context("no header")?;
    h.shard = 0;
    h.shards = 1;
    let path = shard_path(out, 0, 1);
    ensure!(!path.exists(), "{} exists", path.display());
    let (mut w, _) = Writer::open(&path, h.clone(), false)?;
    for e in all.values() {
        w.append(e)?;
    }
    w.sync()?;
    Ok((all.len(), h))
}

/// Where a dataset's pairs come from.
#[derive(Clone, Copy, Debug)]
pub enum Source<'a> {
    /// The random sampler's stream for the header's seed.
    Random(RobotKind),
    /// A pairs file's pairs, in order (index = line of pair, from 0).
    File(&'a [crate::pairs::Pair]),
}

/// The seed recorded for a dataset drawn from a pairs file: a CRC32 of the
/// file's text with the top bit set, so a resume against another file is
/// refused as incompatible and no random seed (all below 2^63 in practice)
/// is mistaken for it.
pub fn file_seed(text: &str) -> u64 {
    (1 << 63) | crc32fast::hash(text.as_bytes()) as u64
}

/// The pairs a shard still has to solve.
pub fn todo(source: Source<'_>, h: &Header, done: &[u64]) -> Vec<(u64, crate::pairs::Pair)> {
    let done: std::collections::HashSet<u64> = done.iter().copied().collect();
    shard_indices(h.count, h.shard, h.shards)
        .filter(|i| !done.contains(i))
        .map(|i| match source {
            Source::Random(robot) => (i, random_pair(robot, h.seed, i)),
            Source::File(p) => (i, p[i as usize].clone()),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn header() -> Header {
        Header {
            robot: "dubins".into(),
            nx: 4,
            nu: 2,
            nodes: 3,
            seed: 1,
            count: 10,
            shard: 0,
            shards: 2,
            velocity_margin: 0.0,
        }
    }

    fn rec(i: u64) -> Entry {
        Entry::Optimum(Record {
            index: i,
            tf: 1.5 + i as f64,
            start: vec![0.0, 1.0, 2.0, 3.0],
            goal: vec![4.0, 5.0, 6.0, 7.0],
            x: vec![vec![0.5; 4]; 3],
            u: vec![vec![-0.5; 2]; 3],
        })
    }

    #[test]
    fn round_trip_torn_tail_and_resume() {
        let dir = tempfile::tempdir().unwrap();
        let p = shard_path(dir.path(), 0, 2);
        let (mut w, done) = Writer::open(&p, header(), false).unwrap();
        assert!(done.is_empty());
        w.append(&rec(0)).unwrap();
        w.append(&Entry::Failure {
            index: 2,
            status: "infeasible",
        })
        .unwrap();
        w.append(&rec(4)).unwrap();
        drop(w);
        // Tear the last record as a kill -9 mid-write would.
        let len = std::fs::metadata(&p).unwrap().len();
        OpenOptions::new()
            .write(true)
            .open(&p)
            .unwrap()
            .set_len(len - 5)
            .unwrap();
        let log = read_log(&p).unwrap();
        assert_eq!(
            log.entries,
            vec![
                rec(0),
                Entry::Failure {
                    index: 2,
                    status: "infeasible"
                }
            ]
        );
        assert!(log.tail_bytes > 0);
        assert!(
            Writer::open(&p, header(), false).is_err(),
            "no silent overwrite"
        );
        let other = Header {
            nodes: 9,
            ..header()
        };
        assert!(Writer::open(&p, other, true).is_err(), "no mixing settings");
        let margin = Header {
            velocity_margin: 0.1,
            ..header()
        };
        assert!(
            Writer::open(&p, margin.clone(), true).is_err(),
            "no mixing velocity margins"
        );
        assert!(!header().compatible(&margin));
        let (mut w, done) = Writer::open(&p, header(), true).unwrap();
        assert_eq!(done, vec![0, 2]);
        assert_eq!(
            todo(Source::Random(RobotKind::Dubins), &header(), &done)
                .iter()
                .map(|t| t.0)
                .collect::<Vec<_>>(),
            vec![4, 6, 8]
        );
        w.append(&rec(4)).unwrap();
        drop(w);
        let log = read_log(&p).unwrap();
        assert_eq!(log.entries.len(), 3);
        assert_eq!(log.tail_bytes, 0);
    }

    #[test]
    fn velocity_margin_is_an_optional_trailing_field() {
        let plain = header().encode();
        let (h, n) = Header::decode(&plain).unwrap();
        assert_eq!((h, n), (header(), plain.len()));
        let m = Header {
            velocity_margin: 0.1,
            ..header()
        };
        let bytes = m.encode();
        assert_eq!(bytes.len(), plain.len() + 8, "written only when non-zero");
        assert_eq!(Header::decode(&bytes).unwrap().0, m);
        let bad = Header {
            velocity_margin: 0.7,
            ..header()
        };
        assert!(
            Header::decode(&bad.encode()).is_err(),
            "margin out of range"
        );
    }

    #[test]
    fn corruption_is_detected() {
        let dir = tempfile::tempdir().unwrap();
        let p = shard_path(dir.path(), 0, 2);
        let (mut w, _) = Writer::open(&p, header(), false).unwrap();
        w.append(&rec(0)).unwrap();
        w.append(&rec(2)).unwrap();
        drop(w);
        let mut b = std::fs::read(&p).unwrap();
        let n = b.len();
        b[n - 20] ^= 0xff; // inside the second record's payload
        std::fs::write(&p, &b).unwrap();
        assert_eq!(read_log(&p).unwrap().entries, vec![rec(0)]);
        b[3] = b'X';
        std::fs::write(&p, &b).unwrap();
        assert!(read_log(&p).is_err(), "bad magic");
    }

    #[test]
    fn stats_keys_pairs_by_seed_and_index() {
        // Two runs side by side (seeds 1 and 2, same indices) and the second
        // shard of run 1: 3 + 2 distinct pairs of 10 + 10 promised.
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let (mut a, _) = Writer::open(&shard_path(d, 0, 2), header(), false).unwrap();
        a.append(&rec(0)).unwrap();
        a.append(&rec(2)).unwrap();
        let one = Header {
            shard: 1,
            ..header()
        };
        let (mut b, _) = Writer::open(&shard_path(d, 1, 2), one, false).unwrap();
        b.append(&rec(1)).unwrap();
        let two = Header {
            seed: 2,
            shards: 1,
            ..header()
        };
        let (mut c, _) = Writer::open(&d.join("seed2.s3fd"), two, false).unwrap();
        c.append(&rec(0)).unwrap();
        c.append(&rec(2)).unwrap();
        drop((a, b, c));
        let s = stats(d).unwrap();
        assert_eq!((s.files, s.distinct, s.count, s.seeds), (3, 5, 20, 2));
        assert_eq!(s.by_status["converged"], 5);
    }

    #[test]
    fn merge_joins_shards_and_refuses_conflicts() {
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let (mut a, _) = Writer::open(&shard_path(&d.join("a"), 0, 2), header(), false).unwrap();
        a.append(&rec(0)).unwrap();
        a.append(&rec(2)).unwrap();
        let (mut b, _) = Writer::open(
            &shard_path(&d.join("b"), 1, 2),
            Header {
                shard: 1,
                ..header()
            },
            false,
        )
        .unwrap();
        b.append(&rec(1)).unwrap();
        b.append(&Entry::Failure {
            index: 3,
            status: "max_iterations",
        })
        .unwrap();
        drop((a, b));
        let (n, h) = merge(&[d.join("a"), d.join("b")], &d.join("m")).unwrap();
        assert_eq!((n, h.shards), (4, 1));
        let s = stats(&d.join("m")).unwrap();
        assert_eq!(s.by_status["converged"], 3);
        assert_eq!(s.by_status["max_iterations"], 1);
        let log = read_log(&shard_path(&d.join("m"), 0, 1)).unwrap();
        assert_eq!(
            log.entries.iter().map(Entry::index).collect::<Vec<_>>(),
            vec![0, 1, 2, 3]
        );
        let (mut c, _) = Writer::open(&shard_path(&d.join("c"), 0, 2), header(), false).unwrap();
        let mut bad = rec(0);
        if let Entry::Optimum(r) = &mut bad {
            r.tf = 99.0;
        }
        c.append(&bad).unwrap();
        drop(c);
        assert!(merge(&[d.join("a"), d.join("c")], &d.join("m2")).is_err());
    }
}
