//! `s3f eval-steer`: models scored against NLP optima (`host_tools::eval`)
//! on the reference cache (`host_tools::references`).

use crate::opts::RolloutArgs;
use anyhow::{Context, Result};
use clap::Args;
use host_tools::eval::{evaluate, label, write_plots, SUMMARY_HEADER};
use host_tools::pairs::Region;
use host_tools::references::{cache_path, references};
use host_tools::robot::RobotKind;
use std::path::PathBuf;

#[derive(Args)]
pub struct EvalArgs {
    /// Robot of each model (repeat with --model; the same robot may repeat).
    #[arg(long, value_enum, required = true)]
    robot: Vec<RobotKind>,
    /// Model blobs, one per --robot, in order.
    #[arg(long, required_unless_present = "references_only")]
    model: Vec<PathBuf>,
    /// Queries per robot (converged NLP references); one value for all, or
    /// one per --robot, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1500",
          value_parser = host_tools::args::count)]
    queries: Vec<usize>,
    /// Seed of the random pairs (use one the training data did not).
    #[arg(long, default_value_t = 9001)]
    seed: u64,
    /// Where the random pairs are drawn (`pairs::Region`): `any-yaw`
    /// gives the quadrotor any heading at both ends; its references have
    /// a cache file of their own (ROBOT-any-yaw-nlp-seedS.csv).
    #[arg(long, value_enum, default_value_t = Region::Default)]
    region: Region,
    /// Output folder (CSV per model, plots, the NLP reference cache).
    #[arg(long)]
    out: PathBuf,
    /// Worker threads for the NLP references (default: all cores).
    #[arg(long, value_parser = host_tools::args::threads)]
    threads: Option<usize>,
    /// Only solve (and cache) the NLP references, e.g. ahead of training.
    #[arg(long)]
    references_only: bool,
    /// Folder of the NLP reference cache, ROBOT-nlp-seedS.csv (default:
    /// --out): e.g. models/eval/references, the shipped cache of seed 9001,
    /// which spares hours of NLP solves; missing references are solved and
    /// appended.
    #[arg(long)]
    references: Option<PathBuf>,
    #[command(flatten)]
    rollout: RolloutArgs,
}

pub fn run(a: EvalArgs) -> Result<()> {
    anyhow::ensure!(
        a.references_only || a.robot.len() == a.model.len(),
        "give one --model per --robot ({} robots, {} models)",
        a.robot.len(),
        a.model.len()
    );
    anyhow::ensure!(
        a.queries.iter().all(|&q| q > 0)
            && (a.queries.len() == 1 || a.queries.len() == a.robot.len()),
        "--queries: positive counts, one for all robots or one per --robot"
    );
    let queries = |k: usize| a.queries[k.min(a.queries.len() - 1)];
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("cannot create {}", a.out.display()))?;
    let cache = a.references.as_ref().unwrap_or(&a.out);
    std::fs::create_dir_all(cache).with_context(|| format!("cannot create {}", cache.display()))?;
    if a.references_only {
        for (k, &robot) in a.robot.iter().enumerate() {
            let path = cache_path(cache, robot, a.region, a.seed);
            let refs = references(robot, a.region, a.seed, queries(k), &path, a.threads)?;
            let n = refs.iter().filter(|r| r.status == "converged").count();
            println!(
                "{robot}: {n} converged NLP references in {}",
                path.display()
            );
        }
        return Ok(());
    }
    let mut dist_curves = Vec::new();
    let mut cost_curves = Vec::new();
    let mut summary = csv::Writer::from_path(a.out.join("summary.csv"))?;
    summary.write_record(SUMMARY_HEADER)?;
    for (k, (&robot, model)) in a.robot.iter().zip(&a.model).enumerate() {
        let blob = std::fs::read(model)
            .with_context(|| format!("cannot read model {}", model.display()))?;
        let refs = references(
            robot,
            a.region,
            a.seed,
            queries(k),
            &cache_path(cache, robot, a.region, a.seed),
            a.threads,
        )?;
        let ensemble = a.rollout.ensemble_for(robot, &a.robot)?;
        let e = evaluate(
            label(&a.model, k, robot),
            robot,
            &blob,
            &ensemble,
            (a.region, a.seed),
            a.rollout.options(false)?,
            &refs,
            queries(k),
        )?;
        e.write_queries(&a.out.join(format!("{}.csv", e.label)))?;
        println!("{}", e.describe());
        summary.write_record(e.summary_record())?;
        for part in e.split_by_yaw() {
            println!("{}", part.describe());
            summary.write_record(part.summary_record())?;
        }
        let (d, c) = e.curves(k);
        dist_curves.extend(d);
        cost_curves.extend(c);
    }
    summary.flush()?;
    write_plots(&a.out, &dist_curves, &cost_curves)?;
    println!(
        "wrote {}/{{summary.csv, dist_cdf.svg, cost_cdf.svg}} (and .png) and one CSV per model",
        a.out.display()
    );
    Ok(())
}
