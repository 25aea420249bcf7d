//! `s3f nlp`: minimum-time solves of given or random pairs (`host_tools::nlp`).

use crate::opts::{read_pairs, NlpOpts};
use anyhow::{bail, Context, Result};
use clap::Args;
use host_tools::nlp::{
    describe, plot_solutions, solve_pair, solve_pairs, write_csv, Drawn, NlpResult,
};
use host_tools::pairs::{format_pairs, random_pair, Pair};
use host_tools::robot::RobotKind;
use std::path::{Path, PathBuf};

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
    /// Also write the pairs solved as a pairs file (e.g. the random ones,
    /// for another solver).
    #[arg(long)]
    save_pairs: Option<PathBuf>,
    /// Draw each converged pair's solution into this folder (pair-I.svg,
    /// the first 20 pairs); with --starts, the default multi-start's
    /// solution beside the wide search's (the one before the trailer's
    /// extra guess families with --no-hitch-families).
    #[arg(long)]
    plot: Option<PathBuf>,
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
    if let Some(p) = &a.save_pairs {
        std::fs::write(p, format_pairs(&pairs))
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    let results = solve_pairs(a.robot, &pairs, &a.nlp.settings(), a.threads)?;
    write_csv(&a.out, a.robot, &results)?;
    if let Some(dir) = &a.plot {
        plot(dir, &a, &pairs, &results)?;
    }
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

fn plot(dir: &Path, a: &NlpArgs, pairs: &[Pair], results: &[NlpResult]) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let wide = a.nlp.starts();
    let label = |name: &str, r: &NlpResult| match r.tf {
        Some(tf) => format!("{name}: {tf:.2} s ({})", r.family),
        None => format!("{name}: {}", r.status),
    };
    for (i, (pair, r)) in pairs.iter().zip(results).enumerate().take(20) {
        if r.status != "converged" {
            continue;
        }
        let name = wide.map_or("default".to_string(), |k| format!("{k} starts"));
        let mut drawn = vec![Drawn {
            label: label(&name, r),
            result: r,
        }];
        let default;
        if wide.is_some() {
            default = solve_pair(a.robot, pair, &a.nlp.default_settings());
            drawn.push(Drawn {
                label: label("default", &default),
                result: &default,
            });
        }
        let title = format!("{} pair {i}", a.robot);
        plot_solutions(
            &dir.join(format!("pair-{i}.svg")),
            a.robot,
            pair,
            &title,
            &drawn,
        )?;
    }
    println!("wrote pictures into {}", dir.display());
    Ok(())
}
