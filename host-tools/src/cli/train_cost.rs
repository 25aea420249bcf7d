//! `s3f train-cost`: a learned cost-to-go T̂ for a model's policy, trained on
//! the policy's own rollouts (`host_tools::cost`) and written into the
//! model blob beside the policy, whose bytes stay as they were.

use anyhow::{Context, Result};
use clap::Args;
use host_tools::cost::data::{generate, DataSettings};
use host_tools::cost::fit::{attach, fit, FitSettings};
use host_tools::robot::RobotKind;
use std::path::PathBuf;
use std::time::Instant;

#[derive(Args)]
pub struct TrainCostArgs {
    /// Robot of the model.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// Model blob whose policy labels the pairs (format 3 or 4).
    #[arg(long)]
    model: PathBuf,
    /// Blob to write: the model with its T̂ (may be the same file).
    #[arg(long)]
    out: PathBuf,
    /// Rollouts of the policy (each labels its pair and its sub-pieces).
    #[arg(long, default_value_t = DataSettings::default().rollouts, value_parser = host_tools::args::count)]
    rollouts: usize,
    /// Sub-pieces sampled per rollout.
    #[arg(long, default_value_t = DataSettings::default().pieces)]
    pieces: usize,
    /// Share of rollouts toward a goal within the planner's near radius.
    #[arg(long, default_value_t = DataSettings::default().near_share)]
    near_share: f32,
    /// Seed of the training pairs (the evaluation uses 9001).
    #[arg(long, default_value_t = DataSettings::default().seed)]
    seed: u64,
    /// Hidden layer widths, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "64,64")]
    hidden: Vec<usize>,
    /// Passes over the training pairs.
    #[arg(long, default_value_t = FitSettings::default().epochs, value_parser = host_tools::args::count)]
    epochs: usize,
    /// Weight the rare unreachable pairs' loss up by sqrt(reached /
    /// unreachable), at most 10.
    #[arg(long)]
    balance_unreachable: bool,
    /// Worker threads for the rollouts.
    #[arg(long, default_value = "1", value_parser = host_tools::args::threads)]
    threads: Option<usize>,
}

pub fn run(a: TrainCostArgs) -> Result<()> {
    anyhow::ensure!(
        a.seed != 9001,
        "seed 9001 is the evaluation's (models/eval/references): train on another"
    );
    let blob = std::fs::read(&a.model)
        .with_context(|| format!("cannot read model {}", a.model.display()))?;
    let ds = DataSettings {
        rollouts: a.rollouts,
        pieces: a.pieces,
        near_share: a.near_share,
        seed: a.seed,
        threads: a.threads,
        ..DataSettings::default()
    };
    let t0 = Instant::now();
    let data = generate(a.robot, &blob, &ds)?;
    let unreachable = data.t.iter().filter(|t| !t.is_finite()).count();
    println!(
        "{}: {} pairs from {} rollouts ({} reached within r_error = {}), {} unreachable, in {:.1} s",
        a.robot,
        data.len(),
        ds.rollouts,
        data.reached,
        ds.r_error,
        unreachable,
        t0.elapsed().as_secs_f64()
    );
    let fs = FitSettings {
        hidden: a.hidden.clone(),
        epochs: a.epochs,
        seed: ds.seed,
        balance_unreachable: a.balance_unreachable,
        ..FitSettings::default()
    };
    let t1 = Instant::now();
    let fitted = fit(&data, &fs, |l| println!("{l}"))?;
    println!("fitted in {:.1} s", t1.elapsed().as_secs_f64());
    let out = attach(&blob, &fitted)?;
    host_tools::steering::check_blob(a.robot, &out)?;
    host_tools::io::atomic_write(&a.out, &out)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    println!(
        "wrote {} ({} bytes; T̂ {:?}, held out: median relative error {:.3}, reach accuracy {:.3})",
        a.out.display(),
        out.len(),
        fitted.net.widths,
        fitted.validation.median_rel_error,
        fitted.validation.reach_accuracy
    );
    Ok(())
}
