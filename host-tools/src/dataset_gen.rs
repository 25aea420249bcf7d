//! Making a dataset shard (`s3f dataset`): the NLP optimum of every pair
//! of the shard's part of the index space, appended to the shard file as
//! each solve finishes, so that `--resume` continues a killed job.

use crate::collocation::Settings;
use crate::dataset::{self, Entry, Header, Record, Source, Writer};
use crate::pairs::{Pair, Region};
use crate::robot::RobotKind;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// Where a shard's pairs come from.
#[derive(Clone, Debug)]
pub enum Pairs {
    /// Seeded random pairs (`pairs::random_pair`), this many in all shards.
    Random {
        /// Pairs in the whole dataset.
        count: u64,
        /// Their seed.
        seed: u64,
        /// Where they are drawn.
        region: Region,
    },
    /// The pairs of a file, its checksum standing in for the seed.
    File {
        /// The pairs.
        pairs: Vec<Pair>,
        /// Checksum of the file's text ([`dataset::file_seed`]).
        seed: u64,
    },
}

impl Pairs {
    /// The pairs of the pairs file `path` (the `nlp` pairs format).
    pub fn read(path: &Path, robot: RobotKind) -> Result<Pairs> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read {}", path.display()))?;
        let pairs = crate::pairs::parse_pairs(&text, robot, &path.display().to_string())?;
        anyhow::ensure!(!pairs.is_empty(), "{}: no pairs", path.display());
        Ok(Pairs::File {
            pairs,
            seed: dataset::file_seed(&text),
        })
    }
}

/// A shard opened for solving: its file, and the pairs still to solve.
pub struct Shard {
    /// The shard file.
    pub path: PathBuf,
    /// Entries already in it (a resumed run's).
    pub done: usize,
    /// Pairs to solve, with their indices.
    pub todo: Vec<(u64, Pair)>,
    robot: RobotKind,
    settings: Settings,
    writer: Writer,
}

/// How a shard's solving went.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ShardReport {
    /// Pairs solved now.
    pub solved: usize,
    /// Of those, the ones that converged.
    pub converged: usize,
    /// Wall time of the solves, seconds.
    pub secs: f64,
}

/// Open (or with `resume`, reopen) shard `shard` of `shards` of a dataset
/// of `robot` in folder `out`.
pub fn open(
    robot: RobotKind,
    pairs: &Pairs,
    (shard, shards): (u32, u32),
    settings: &Settings,
    out: &Path,
    resume: bool,
) -> Result<Shard> {
    let (count, seed, region) = match pairs {
        Pairs::Random {
            count,
            seed,
            region,
        } => (*count, *seed, *region),
        Pairs::File { pairs, seed } => (pairs.len() as u64, *seed, Region::Default),
    };
    let header = Header {
        robot: robot.name().to_string(),
        nx: robot.nx() as u32,
        nu: robot.control_names().len() as u32,
        nodes: settings.nodes as u32,
        seed,
        count,
        shard,
        shards,
        velocity_margin: settings.velocity_margin,
        region,
    };
    let path = dataset::shard_path(out, shard, shards);
    let (writer, done) = Writer::open(&path, header.clone(), resume)?;
    let source = match pairs {
        Pairs::File { pairs, .. } => Source::File(pairs),
        Pairs::Random { .. } => Source::Random(robot),
    };
    let todo = dataset::todo(source, &header, &done);
    Ok(Shard {
        path,
        done: done.len(),
        todo,
        robot,
        settings: settings.clone(),
        writer,
    })
}

impl Shard {
    /// With a resumed file: what its reader cut or skipped (the warning to
    /// print about damaged records).
    pub fn resumed(&self) -> Option<&dataset::Resumed> {
        self.writer.resumed()
    }

    /// Solve the pairs to do on `threads` workers (`None`: all cores),
    /// appending each entry as it comes; `label` names the progress bar.
    pub fn solve(mut self, threads: Option<usize>, label: &str) -> Result<ShardReport> {
        let (robot, settings, writer) = (self.robot, &self.settings, &mut self.writer);
        let t = crate::par::solve_all(
            &self.todo,
            threads,
            label,
            |(_, pair)| crate::nlp::solve_pair(robot, pair, settings),
            |_, (i, pair), r| {
                let (e, ok) = match r.tf {
                    Some(tf) if r.status == "converged" => (
                        Entry::Optimum(Record {
                            index: *i,
                            tf,
                            start: pair.0.clone(),
                            goal: pair.1.clone(),
                            x: r.x,
                            u: r.u,
                        }),
                        true,
                    ),
                    _ => (
                        Entry::Failure {
                            index: *i,
                            status: r.status,
                        },
                        false,
                    ),
                };
                writer.append(&e)?;
                Ok(ok)
            },
        )?;
        self.writer.sync()?;
        Ok(ShardReport {
            solved: t.done,
            converged: t.converged,
            secs: t.elapsed.as_secs_f64(),
        })
    }
}
