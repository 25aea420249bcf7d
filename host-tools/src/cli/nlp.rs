//! `s3f nlp`: minimum-time solves of given or random pairs (`host_tools::nlp`).

use crate::opts::{read_pairs, NlpOpts};
use anyhow::{bail, Result};
use clap::Args;
use host_tools::nlp::{describe, solve_pairs, write_csv};
use host_tools::pairs::random_pair;
use host_tools::robot::RobotKind;
use std::path::PathBuf;

#[derive(Args)]
pub struct NlpArgs {
    /// Robot.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// Pairs file (start values then goal values per line).
    #[arg(long, conflicts_with = "random")]
    pairs: Option<PathBuf>,
    /// Solve this many random pairs instead (see `pairs::random_state`).
    #[arg(long, value_parser = host_tools::args::count)]
    random: Option<usize>,
    /// Seed of the random pairs.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Results CSV.
    #[arg(long, default_value = "nlp.csv")]
    out: PathBuf,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = host_tools::args::threads)]
    threads: Option<usize>,
    #[command(flatten)]
    nlp: NlpOpts,
}

pub fn run(a: NlpArgs) -> Result<()> {
    let pairs = match (&a.pairs, a.random) {
        (Some(p), None) => read_pairs(p, a.robot)?,
        (None, Some(k)) => (0..k as u64)
            .map(|i| random_pair(a.robot, a.seed, i))
            .collect(),
        _ => bail!("give --pairs FILE or --random K"),
    };
    let results = solve_pairs(a.robot, &pairs, &a.nlp.settings(), a.threads)?;
    write_csv(&a.out, a.robot, &results)?;
    for (i, r) in results
        .iter()
        .enumerate()
        .filter(|(_, r)| r.status != "converged")
        .take(5)
    {
        eprintln!("pair {i}: {}", r.message);
    }
    println!("{}", describe(a.robot, &results));
    println!("wrote {}", a.out.display());
    Ok(())
}
