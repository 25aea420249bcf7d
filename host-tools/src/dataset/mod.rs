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
//!          velocity margin f64 (absent: 0, the files written before it),
//!          then optionally the pairs' region u8 (`pairs::Region::code`;
//!          absent: the default region)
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

use crate::pairs::{random_pair_in, Region};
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
    /// Where the random pairs were drawn (`pairs::Region`). Written only
    /// when not the default, so files without it keep their bytes.
    pub region: Region,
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
        if self.velocity_margin != 0.0 || self.region != Region::Default {
            put_f64(&mut body, self.velocity_margin);
        }
        if self.region != Region::Default {
            body.push(self.region.code());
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
            region: if b.0.is_empty() {
                Region::Default
            } else {
                Region::from_code(b.u8()?).context("corrupt header: unknown region")?
            },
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
            self.region,
        ) == (
            &o.robot,
            o.nx,
            o.nu,
            o.nodes,
            o.seed,
            o.count,
            o.velocity_margin,
            o.region,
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
            Source::Random(robot) => (i, random_pair_in(robot, h.region, h.seed, i)),
            Source::File(p) => (i, p[i as usize].clone()),
        })
        .collect()
}

#[cfg(test)]
mod tests;

#[cfg(test)]
mod fuzz;
