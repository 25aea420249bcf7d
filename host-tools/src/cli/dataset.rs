//! `s3f dataset`: make a shard of optimal trajectories
//! (`host_tools::dataset_gen`), or merge and summarise dataset files.

use crate::opts::NlpOpts;
use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use host_tools::dataset;
use host_tools::dataset_gen::{self, Pairs};
use host_tools::nlp::median_p95;
use host_tools::pairs::Region;
use host_tools::robot::RobotKind;
use std::path::PathBuf;

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct DatasetArgs {
    #[command(subcommand)]
    action: Option<DatasetAction>,
    #[command(flatten)]
    gen: DatasetGen,
}

#[derive(Subcommand)]
enum DatasetAction {
    /// Join shard files (or folders of them) into OUT/shard-0-of-1.s3fd.
    Merge {
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Shard files or folders.
        inputs: Vec<PathBuf>,
    },
    /// Summarise the dataset files of a folder.
    Stats {
        /// Dataset folder.
        dir: PathBuf,
    },
}

#[derive(Args)]
struct DatasetGen {
    /// Robot.
    #[arg(long, value_enum)]
    robot: Option<RobotKind>,
    /// Pairs in the whole dataset (all shards).
    #[arg(long, value_parser = host_tools::args::count_u64)]
    count: Option<u64>,
    /// Seed of the random pairs.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Where the random pairs are drawn: `any-yaw` gives the quadrotor
    /// any heading at both ends (`pairs::Region`); recorded in the header,
    /// so `--resume` continues in the same region.
    #[arg(long, value_enum, default_value_t = Region::Default, conflicts_with = "pairs")]
    region: Region,
    /// Output folder.
    #[arg(long)]
    out: Option<PathBuf>,
    /// This job's part of the index space, i/n (a job array's task).
    #[arg(long, default_value = "0/1")]
    shard: String,
    /// Solve the pairs of this file (the `nlp` pairs format, e.g. from
    /// `s3f dagger`) instead of random ones; `--count` and `--seed` then
    /// come from the file (its pair count and a checksum).
    #[arg(long, conflicts_with_all = ["count", "seed"])]
    pairs: Option<PathBuf>,
    /// Continue an interrupted run: keep its records, solve the rest.
    #[arg(long)]
    resume: bool,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = host_tools::args::threads)]
    threads: Option<usize>,
    #[command(flatten)]
    nlp: NlpOpts,
}

pub fn run(a: DatasetArgs) -> Result<()> {
    match a.action {
        Some(DatasetAction::Merge { out, inputs }) => {
            let m = dataset::merge_all(&inputs, &out)?;
            for w in &m.warnings {
                eprintln!("warning: {w}");
            }
            println!(
                "merged {} entries of a {} dataset into {}",
                m.entries,
                m.header.robot,
                dataset::shard_path(&out, 0, 1).display()
            );
            Ok(())
        }
        Some(DatasetAction::Stats { dir }) => {
            let s = dataset::stats(&dir)?;
            for w in &s.warnings {
                eprintln!("warning: {w}");
            }
            let total: usize = s.by_status.values().sum();
            println!(
                "{} file(s), {} entries ({} distinct pairs of {} promised, {} seed(s))",
                s.files, total, s.distinct, s.count, s.seeds
            );
            for (k, v) in &s.by_status {
                println!(
                    "  {k:16} {v:7} ({:.1}%)",
                    100.0 * *v as f64 / total.max(1) as f64
                );
            }
            if let Some((m, p)) = median_p95(&s.tfs) {
                let max = s.tfs.iter().cloned().fold(0.0, f64::max);
                let min = s.tfs.iter().cloned().fold(f64::INFINITY, f64::min);
                println!("  tf: min {min:.3} s, median {m:.3} s, p95 {p:.3} s, max {max:.3} s");
            }
            if s.tail_bytes > 0 {
                println!(
                    "  {} bytes of torn tail (an interrupted run; --resume cuts them)",
                    s.tail_bytes
                );
            }
            Ok(())
        }
        None => generate(a.gen),
    }
}

fn generate(g: DatasetGen) -> Result<()> {
    let robot = g.robot.context("dataset needs --robot")?;
    let out = g.out.context("dataset needs --out")?;
    let pairs = match &g.pairs {
        Some(p) => Pairs::read(p, robot)?,
        None => Pairs::Random {
            count: g.count.context("dataset needs --count (or --pairs)")?,
            seed: g.seed,
            region: g.region,
        },
    };
    let (shard, shards) = dataset::parse_shard(&g.shard)?;
    let job = dataset_gen::open(
        robot,
        &pairs,
        (shard, shards),
        &g.nlp.settings(),
        &out,
        g.resume,
    )?;
    let path = job.path.clone();
    if let Some(w) = job.resumed().and_then(|r| r.warning.as_ref()) {
        eprintln!("warning: {w}");
    }
    if job.done > 0 {
        println!(
            "resuming {}: {} pairs done, {} to go",
            path.display(),
            job.done,
            job.todo.len()
        );
    }
    let r = job.solve(g.threads, &format!("dataset {robot} {shard}/{shards}"))?;
    println!(
        "{}: {} pairs solved in {:.1} s ({:.2} pairs/s), {} converged ({:.1}%); wrote {}",
        robot,
        r.solved,
        r.secs,
        r.solved as f64 / r.secs.max(1e-9),
        r.converged,
        100.0 * r.converged as f64 / r.solved.max(1) as f64,
        path.display()
    );
    Ok(())
}
