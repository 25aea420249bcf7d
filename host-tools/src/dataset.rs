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
//! A record is written with one `write_all`, and the file is flushed to disk
//! (`fsync`) at most a second after a record (see [`Writer::append`]); a
//! crash can only leave a partial last record, which the reader detects
//! (short length or checksum) and `--resume` truncates before continuing.
//! A record damaged anywhere else (a flipped bit on the disk) is skipped:
//! the reader resynchronises on the next position where a length of this
//! header's records and its checksum check out, keeps every good record
//! after it and reports the bytes it skipped ([`Log::skipped`]); `--resume`
//! leaves them in place and appends after the last good record, and
//! `dataset merge` writes the good records alone. The header is written
//! whole or not at all (a temporary file renamed into place).

use crate::pairs::random_pair;
use crate::robot::RobotKind;
use anyhow::{bail, ensure, Context, Result};
use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

const MAGIC: &[u8; 8] = b"S3FDATA1";
/// Largest state or control dimension a header may declare.
const MAX_DIM: u32 = 64;
/// Payload bytes of a failure record: kind, index, status.
const FAILURE_LEN: usize = 1 + 8 + 1;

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
        // Sizes a record's decoding loops over: with nx >= 1 every node costs
        // payload bytes, so a hostile header cannot make the reader spin.
        ensure!(
            !h.robot.is_empty()
                && (1..=MAX_DIM).contains(&h.nx)
                && (1..=MAX_DIM).contains(&h.nu)
                && h.nodes >= 1
                && h.shards >= 1
                && h.shard < h.shards,
            "corrupt header: robot {:?}, nx {}, nu {}, nodes {}, shard {} of {}",
            h.robot,
            h.nx,
            h.nu,
            h.nodes,
            h.shard,
            h.shards
        );
        Ok((h, 8 + 4 + len + 4))
    }

    /// Payload bytes of an optimum record under this header (`None` if it
    /// does not fit a `usize`).
    fn optimum_len(&self) -> Option<usize> {
        let (nx, nu, n) = (self.nx as usize, self.nu as usize, self.nodes as usize);
        let per_node = nx.checked_add(nu)?;
        let values = n.checked_mul(per_node)?.checked_add(2 * nx)?;
        values.checked_mul(8)?.checked_add(1 + 8 + 8)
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

/// A stretch of a dataset file between good records that holds no valid
/// record (damaged bytes): skipped by the reader.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Skipped {
    /// Byte offset of the stretch in the file.
    pub offset: u64,
    /// Its length in bytes.
    pub bytes: u64,
}

/// A dataset file read back: header, good entries, what was skipped, and
/// where the good part ends (a crash leaves a torn tail after it).
#[derive(Clone, Debug)]
pub struct Log {
    /// The header.
    pub header: Header,
    /// Valid entries in file order.
    pub entries: Vec<Entry>,
    /// Byte offset just past the last valid record: where appends go.
    pub valid_len: u64,
    /// Bytes after the last valid record (a torn tail: an interrupted
    /// write, or a damaged last record).
    pub tail_bytes: u64,
    /// Damaged stretches between valid records, in file order.
    pub skipped: Vec<Skipped>,
}

impl Log {
    /// Bytes of all skipped stretches.
    pub fn skipped_bytes(&self) -> u64 {
        self.skipped.iter().map(|s| s.bytes).sum()
    }

    /// Records the skipped stretches held, estimated from their lengths
    /// (one at least per stretch: a damaged record is one stretch).
    pub fn skipped_records(&self) -> u64 {
        let full = self.header.optimum_len().map_or(u64::MAX, |n| n as u64 + 8);
        self.skipped
            .iter()
            .map(|s| s.bytes.div_ceil(full).max(1))
            .sum()
    }

    /// What to tell the user about skipped damage in `path`, if any.
    pub fn warning(&self, path: &Path) -> Option<String> {
        (!self.skipped.is_empty()).then(|| {
            format!(
                "{}: skipped {} damaged byte(s) in {} stretch(es) (about {} record(s), first at byte {}); the {} good records around them are kept (`s3f dataset merge` writes them alone)",
                path.display(),
                self.skipped_bytes(),
                self.skipped.len(),
                self.skipped_records(),
                self.skipped[0].offset,
                self.entries.len()
            )
        })
    }
}

/// The record starting at `pos`, if its length is one this header's
/// records have, its checksum matches and it decodes; and where it ends.
fn record_at(h: &Header, bytes: &[u8], pos: usize) -> Option<(Entry, usize)> {
    let body = pos.checked_add(4)?;
    let len = u32::from_le_bytes(bytes.get(pos..body)?.try_into().ok()?) as usize;
    if len != FAILURE_LEN && Some(len) != h.optimum_len() {
        return None;
    }
    let crc_at = body.checked_add(len)?;
    let end = crc_at.checked_add(4)?;
    let p = bytes.get(body..crc_at)?;
    let crc = u32::from_le_bytes(bytes.get(crc_at..end)?.try_into().ok()?);
    if crc32fast::hash(p) != crc {
        return None;
    }
    Some((decode_entry(h, p).ok()?, end))
}

/// Read a dataset file's bytes: the header (an error if it is damaged),
/// then every valid record, skipping damaged stretches between them.
pub fn parse_log(bytes: &[u8]) -> Result<Log> {
    let (header, start) = Header::decode(bytes)?;
    let mut entries = Vec::new();
    let mut skipped = Vec::new();
    let (mut pos, mut good_end) = (start, start);
    while pos < bytes.len() {
        if let Some((e, end)) = record_at(&header, bytes, pos) {
            entries.push(e);
            pos = end;
            good_end = end;
            continue;
        }
        // Resynchronise: the next position where a record checks out. Only
        // the two record lengths of this header are candidates, so damaged
        // bytes cost a comparison each, a checksum only where a length fits.
        let next =
            (pos + 1..bytes.len()).find_map(|q| record_at(&header, bytes, q).map(|r| (q, r)));
        let Some((q, (e, end))) = next else { break };
        skipped.push(Skipped {
            offset: pos as u64,
            bytes: (q - pos) as u64,
        });
        entries.push(e);
        pos = end;
        good_end = end;
    }
    Ok(Log {
        header,
        entries,
        valid_len: good_end as u64,
        tail_bytes: (bytes.len() - good_end) as u64,
        skipped,
    })
}

/// Read a dataset file: see [`parse_log`].
pub fn read_log(path: &Path) -> Result<Log> {
    let mut bytes = Vec::new();
    File::open(path)
        .with_context(|| format!("cannot open {}", path.display()))?
        .read_to_end(&mut bytes)?;
    parse_log(&bytes).with_context(|| format!("{}", path.display()))
}

/// The file of shard `i` of `n` in `dir`.
pub fn shard_path(dir: &Path, i: u32, n: u32) -> PathBuf {
    dir.join(format!("shard-{i}-of-{n}.s3fd"))
}

/// An open shard being written.
pub struct Writer {
    file: File,
    header: Header,
    /// What the resumed file held that was not kept or not read.
    resumed: Option<Resumed>,
    /// Longest time an appended record waits for `fsync`.
    sync_every: Option<Duration>,
    last_sync: Instant,
}

/// What `--resume` found in the file it continues.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Resumed {
    /// Torn tail bytes cut off (an interrupted write).
    pub cut_bytes: u64,
    /// Damaged stretches between good records, left in place and skipped.
    pub skipped: Vec<Skipped>,
    /// The reader's warning about them, if any.
    pub warning: Option<String>,
}

/// How often appended records are forced to disk by default.
pub const SYNC_EVERY: Duration = Duration::from_secs(1);

impl Writer {
    /// Create a new shard file (refusing to overwrite; its header is written
    /// whole or not at all), or with `resume` reopen an existing one: its
    /// torn tail (and only that: never a good record) is cut off and the
    /// indices it already holds are returned so they are not solved again.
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
            if log.tail_bytes > 0 {
                file.set_len(log.valid_len)?;
                file.sync_all()?;
            }
            let resumed = Resumed {
                cut_bytes: log.tail_bytes,
                skipped: log.skipped.clone(),
                warning: log.warning(path),
            };
            let mut w = Writer::over(file, header, Some(resumed));
            w.file.seek(SeekFrom::End(0))?;
            let done = log.entries.iter().map(Entry::index).collect();
            return Ok((w, done));
        }
        if let Some(d) = path.parent() {
            if !d.as_os_str().is_empty() {
                std::fs::create_dir_all(d)?;
            }
        }
        crate::io::atomic_write_new(path, &header.encode())
            .with_context(|| format!("cannot create {}", path.display()))?;
        let mut file = OpenOptions::new().append(true).open(path)?;
        file.seek(SeekFrom::End(0))?;
        Ok((Writer::over(file, header, None), Vec::new()))
    }

    fn over(file: File, header: Header, resumed: Option<Resumed>) -> Writer {
        Writer {
            file,
            header,
            resumed,
            sync_every: Some(SYNC_EVERY),
            last_sync: Instant::now(),
        }
    }

    /// With a resumed file: what was cut or skipped in it.
    pub fn resumed(&self) -> Option<&Resumed> {
        self.resumed.as_ref()
    }

    /// Force records to disk at most `every` after they are appended
    /// (`None`: only at [`Writer::sync`]; zero: after every record).
    pub fn sync_every(&mut self, every: Option<Duration>) {
        self.sync_every = every;
    }

    /// Append one entry: one write, handed to the OS at once (it survives a
    /// kill of the process), and forced to disk (it survives a power loss)
    /// when the last `fsync` is older than the sync interval (one second by
    /// default, see [`Writer::sync_every`]).
    pub fn append(&mut self, e: &Entry) -> Result<()> {
        if let Entry::Optimum(r) = e {
            ensure!(
                r.start.len() == self.header.nx as usize
                    && r.goal.len() == self.header.nx as usize
                    && r.x.len() == self.header.nodes as usize
                    && r.u.len() == self.header.nodes as usize
                    && r.x.iter().all(|x| x.len() == self.header.nx as usize)
                    && r.u.iter().all(|u| u.len() == self.header.nu as usize),
                "record shape does not match the header"
            );
        }
        self.file.write_all(&encode_entry(e))?;
        self.file.flush()?;
        if self
            .sync_every
            .is_some_and(|every| self.last_sync.elapsed() >= every)
        {
            self.sync()?;
        }
        Ok(())
    }

    /// Force the data to disk.
    pub fn sync(&mut self) -> Result<()> {
        self.file.sync_data()?;
        self.last_sync = Instant::now();
        Ok(())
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
    /// Damaged bytes skipped between good records.
    pub skipped_bytes: u64,
    /// The reader's warnings about them, one per damaged file.
    pub warnings: Vec<String>,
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
        s.skipped_bytes += log.skipped_bytes();
        s.warnings.extend(log.warning(&f));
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

/// A merge's result.
#[derive(Clone, Debug)]
pub struct Merged {
    /// Entries written.
    pub entries: usize,
    /// The merged file's header.
    pub header: Header,
    /// The reader's warnings about damaged inputs (their damaged stretches
    /// are left out of the output).
    pub warnings: Vec<String>,
}

/// Join shard files into `out/shard-0-of-1.s3fd`: headers must agree, every
/// index may appear once (a duplicate with different content is an error),
/// entries are written in index order. Returns the entry count and header;
/// [`merge_all`] also returns the warnings about damaged inputs.
pub fn merge(inputs: &[PathBuf], out: &Path) -> Result<(usize, Header)> {
    merge_all(inputs, out).map(|m| (m.entries, m.header))
}

/// [`merge`], with the warnings. The output is written whole or not at all
/// (a temporary file, synced, renamed into place): a crash leaves no partial
/// file to refuse on the next run.
pub fn merge_all(inputs: &[PathBuf], out: &Path) -> Result<Merged> {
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
    let mut warnings = Vec::new();
    for f in &files {
        let log = read_log(f)?;
        warnings.extend(log.warning(f));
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
    let mut bytes = h.encode();
    for e in all.values() {
        bytes.extend(encode_entry(e));
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    crate::io::atomic_write_new(&path, &bytes)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(Merged {
        entries: all.len(),
        header: h,
        warnings,
    })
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

    /// `n` entries, optima and failures mixed, written by a `Writer`; the
    /// file's bytes and each record's byte range.
    fn written(dir: &Path, n: u64) -> (PathBuf, Vec<u8>, Vec<std::ops::Range<usize>>) {
        let p = shard_path(dir, 0, 2);
        let (mut w, _) = Writer::open(&p, header(), false).unwrap();
        for i in 0..n {
            w.append(&entry(i)).unwrap();
        }
        drop(w);
        let b = std::fs::read(&p).unwrap();
        let mut at = header().encode().len();
        let ranges = (0..n)
            .map(|i| {
                let len = encode_entry(&entry(i)).len();
                at += len;
                at - len..at
            })
            .collect();
        (p, b, ranges)
    }

    fn entry(i: u64) -> Entry {
        if i % 3 == 2 {
            Entry::Failure {
                index: i,
                status: "infeasible",
            }
        } else {
            rec(i)
        }
    }

    #[test]
    fn a_flipped_bit_mid_file_loses_one_record_and_resume_keeps_the_rest() {
        let dir = tempfile::tempdir().unwrap();
        let (p, clean, ranges) = written(dir.path(), 7);
        // A bit in the payload, in the length field, in the checksum: each
        // time the other six records are read, and the damage is reported.
        for (k, at) in [
            (3, ranges[3].start + 30),
            (1, ranges[1].start),
            (2, ranges[2].end - 1),
        ] {
            let mut b = clean.clone();
            b[at] ^= 0x10;
            std::fs::write(&p, &b).unwrap();
            let log = read_log(&p).unwrap();
            let want: Vec<Entry> = (0..7).filter(|&i| i != k).map(entry).collect();
            assert_eq!(log.entries, want, "flip in record {k}");
            assert_eq!(
                log.skipped,
                vec![Skipped {
                    offset: ranges[k as usize].start as u64,
                    bytes: ranges[k as usize].len() as u64,
                }]
            );
            assert_eq!((log.tail_bytes, log.skipped_records()), (0, 1));
            let warn = log.warning(&p).unwrap();
            assert!(
                warn.contains("skipped") && warn.contains("6 good records"),
                "{warn}"
            );
            // --resume keeps every good record, and says what it skipped.
            let (mut w, done) = Writer::open(&p, header(), true).unwrap();
            assert_eq!(done, (0..7).filter(|&i| i != k).collect::<Vec<_>>());
            assert!(w.resumed().unwrap().warning.is_some());
            assert_eq!(w.resumed().unwrap().cut_bytes, 0);
            w.append(&entry(k)).unwrap();
            drop(w);
            let log = read_log(&p).unwrap();
            let mut got: Vec<u64> = log.entries.iter().map(Entry::index).collect();
            got.sort();
            assert_eq!(got, (0..7).collect::<Vec<_>>());
            assert_eq!(
                std::fs::metadata(&p).unwrap().len() as usize,
                clean.len() + ranges[k as usize].len()
            );
        }
    }

    #[test]
    fn a_torn_tail_is_cut_and_resumed() {
        let dir = tempfile::tempdir().unwrap();
        let (p, clean, ranges) = written(dir.path(), 4);
        // A record cut short, as a kill mid-write leaves it.
        let cut = ranges[3].start + 7;
        std::fs::write(&p, &clean[..cut]).unwrap();
        let log = read_log(&p).unwrap();
        assert_eq!(log.entries.len(), 3);
        assert!(log.skipped.is_empty() && log.warning(&p).is_none());
        assert_eq!((log.valid_len, log.tail_bytes), (ranges[3].start as u64, 7));
        let (mut w, done) = Writer::open(&p, header(), true).unwrap();
        assert_eq!(done, vec![0, 1, 2]);
        assert_eq!(w.resumed().unwrap().cut_bytes, 7);
        w.append(&entry(3)).unwrap();
        drop(w);
        assert_eq!(
            std::fs::read(&p).unwrap(),
            clean,
            "the same bytes as an uninterrupted run"
        );
    }

    #[test]
    fn merge_leaves_damage_out_and_reports_it() {
        let dir = tempfile::tempdir().unwrap();
        let (p, mut b, ranges) = written(&dir.path().join("a"), 5);
        b[ranges[2].start + 12] ^= 1;
        std::fs::write(&p, &b).unwrap();
        let m = merge_all(&[dir.path().join("a")], &dir.path().join("m")).unwrap();
        assert_eq!(m.entries, 4);
        assert_eq!(m.warnings.len(), 1);
        let log = read_log(&shard_path(&dir.path().join("m"), 0, 1)).unwrap();
        assert!(log.skipped.is_empty() && log.tail_bytes == 0);
        assert_eq!(
            log.entries.iter().map(Entry::index).collect::<Vec<_>>(),
            vec![0, 1, 3, 4]
        );
        // A second merge into the same place is refused, the first intact.
        assert!(merge_all(&[dir.path().join("a")], &dir.path().join("m")).is_err());
        assert_eq!(
            read_log(&shard_path(&dir.path().join("m"), 0, 1))
                .unwrap()
                .entries
                .len(),
            4
        );
        let s = stats(&dir.path().join("a")).unwrap();
        assert_eq!(
            (s.skipped_bytes, s.warnings.len()),
            (ranges[2].len() as u64, 1)
        );
    }

    #[test]
    fn records_are_synced_at_the_interval() {
        let dir = tempfile::tempdir().unwrap();
        let p = shard_path(dir.path(), 0, 2);
        let (mut w, _) = Writer::open(&p, header(), false).unwrap();
        w.sync_every(Some(Duration::ZERO));
        let before = w.last_sync;
        w.append(&rec(0)).unwrap();
        assert!(w.last_sync > before, "synced after the record");
        w.sync_every(None);
        let at = w.last_sync;
        w.append(&rec(2)).unwrap();
        assert_eq!(w.last_sync, at, "no sync without an interval");
    }

    #[test]
    fn a_header_with_impossible_sizes_is_refused() {
        for bad in [
            Header { nx: 0, ..header() },
            Header { nu: 0, ..header() },
            Header {
                nodes: 0,
                ..header()
            },
            Header {
                shards: 0,
                shard: 0,
                ..header()
            },
            Header {
                shard: 2,
                ..header()
            },
            Header { nx: 65, ..header() },
        ] {
            let e = Header::decode(&bad.encode()).unwrap_err().to_string();
            assert!(e.contains("corrupt header"), "{e}");
        }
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

/// Hostile dataset files: arbitrary bytes, arbitrary records under a valid
/// header, headers with arbitrary fields (checksum recomputed), and
/// mutations of valid logs. Property: a typed error, or entries that are
/// records the file was written with, in order; one damaged record costs
/// that record alone.
#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;

    fn header() -> Header {
        Header {
            robot: "dubins".into(),
            nx: 4,
            nu: 2,
            nodes: 3,
            seed: 1,
            count: 50,
            shard: 0,
            shards: 1,
            velocity_margin: 0.0,
        }
    }

    fn entry(i: u64, v: f64) -> Entry {
        if i % 4 == 3 {
            Entry::Failure {
                index: i,
                status: STATUSES[1 + (i as usize / 4) % 4],
            }
        } else {
            Entry::Optimum(Record {
                index: i,
                tf: v,
                start: vec![v; 4],
                goal: vec![-v; 4],
                x: vec![vec![v * 0.5; 4]; 3],
                u: vec![vec![v * 0.25; 2]; 3],
            })
        }
    }

    /// A log of `n` entries, and each record's byte range.
    fn log_bytes(n: u64, v: f64) -> (Vec<u8>, Vec<std::ops::Range<usize>>) {
        let mut b = header().encode();
        let mut ranges = Vec::new();
        for i in 0..n {
            let r = encode_entry(&entry(i, v));
            ranges.push(b.len()..b.len() + r.len());
            b.extend(r);
        }
        (b, ranges)
    }

    /// Whether `got` is a subsequence of `all`.
    fn subsequence(got: &[Entry], all: &[Entry]) -> bool {
        let mut it = all.iter();
        got.iter().all(|g| it.any(|a| a == g))
    }

    proptest! {
        #![proptest_config(crate::fuzz::config(512))]

        #[test]
        fn arbitrary_bytes(b in prop::collection::vec(any::<u8>(), 0..600)) {
            let mut with_magic = MAGIC.to_vec();
            with_magic.extend(&b);
            for bytes in [b, with_magic] {
                let _ = parse_log(&bytes);
            }
        }

        #[test]
        fn arbitrary_records_under_a_valid_header(
            recs in prop::collection::vec(
                (prop_oneof![Just(FAILURE_LEN as u32), Just(header().optimum_len().unwrap() as u32), any::<u32>()],
                 prop::collection::vec(any::<u8>(), 0..260),
                 any::<bool>()),
                0..6),
        ) {
            let mut b = header().encode();
            for (len, payload, good_crc) in recs {
                b.extend(len.to_le_bytes());
                let crc = if good_crc { crc32fast::hash(&payload) } else { 0 };
                b.extend(&payload);
                b.extend(crc.to_le_bytes());
            }
            if let Ok(log) = parse_log(&b) {
                prop_assert!(log.valid_len as usize <= b.len());
                prop_assert_eq!(log.valid_len + log.tail_bytes, b.len() as u64);
            }
        }

        #[test]
        fn headers_with_arbitrary_fields(
            robot in "[a-z]{0,12}",
            (nx, nu, nodes) in (any::<u32>(), any::<u32>(), any::<u32>()),
            (shard, shards) in (any::<u32>(), any::<u32>()),
            margin in any::<f64>(),
            small in any::<bool>(),
            tail in prop::collection::vec(any::<u8>(), 0..300),
        ) {
            // Small sizes half of the time, so that records get decoded.
            let (nx, nu, nodes) = if small { (nx % 6, nu % 4, nodes % 5) } else { (nx, nu, nodes) };
            let h = Header { robot, nx, nu, nodes, seed: 0, count: 9, shard, shards, velocity_margin: margin };
            let mut b = h.encode();
            b.extend(encode_entry(&Entry::Failure { index: 0, status: "infeasible" }));
            b.extend(tail);
            if let Ok(log) = parse_log(&b) {
                prop_assert!(log.header.nx >= 1 && log.header.shard < log.header.shards);
                prop_assert!(!log.entries.is_empty());
            }
        }

        #[test]
        fn mutated_logs(
            n in 1u64..12,
            v in -100.0f64..100.0,
            edits in prop::collection::vec((any::<usize>(), any::<u8>(), 0u8..3), 1..5),
        ) {
            let (clean, _) = log_bytes(n, v);
            let all: Vec<Entry> = (0..n).map(|i| entry(i, v)).collect();
            let mut b = clean.clone();
            for &(p, x, op) in &edits {
                let i = p % b.len();
                match op {
                    0 => b[i] ^= x | 1,
                    1 => { b.insert(i, x); }
                    _ => { b.remove(i); }
                }
            }
            if let Ok(log) = parse_log(&b) {
                prop_assert!(subsequence(&log.entries, &all), "entries that were never written");
            }
        }

        #[test]
        fn one_damaged_record_costs_that_record_alone(
            n in 2u64..12,
            v in -100.0f64..100.0,
            k in any::<usize>(),
            at in any::<usize>(),
            bit in 0u8..8,
        ) {
            let (mut b, ranges) = log_bytes(n, v);
            let k = k % n as usize;
            let r = &ranges[k];
            b[r.start + at % r.len()] ^= 1 << bit;
            let log = parse_log(&b).unwrap();
            let want: Vec<Entry> = (0..n).filter(|&i| i != k as u64).map(|i| entry(i, v)).collect();
            prop_assert_eq!(&log.entries, &want);
            if k + 1 < n as usize {
                prop_assert_eq!(log.skipped.clone(), vec![Skipped { offset: r.start as u64, bytes: r.len() as u64 }]);
                prop_assert_eq!(log.valid_len as usize, b.len());
            } else {
                // The last record damaged is a tail: --resume cuts it alone.
                prop_assert!(log.skipped.is_empty());
                prop_assert_eq!(log.valid_len as usize, r.start);
            }
        }
    }
}
