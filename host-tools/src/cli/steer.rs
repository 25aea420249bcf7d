//! `s3f steer` and `s3f dagger`: a model's rollouts between given pairs,
//! and the states they visit as new pairs (`host_tools::steering`,
//! `host_tools::dagger`).

use crate::opts::{read_pairs, RolloutArgs};
use anyhow::{Context, Result};
use clap::Args;
use host_tools::robot::RobotKind;
use host_tools::with_robot;
use std::path::PathBuf;

#[derive(Args)]
pub struct SteerArgs {
    /// Robot.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// Model blob.
    #[arg(long)]
    model: PathBuf,
    /// Pairs file (same format as `s3f nlp --pairs`).
    #[arg(long)]
    pairs: PathBuf,
    /// Results CSV: `index,tf,` then the end state.
    #[arg(long, default_value = "steer.csv")]
    out: PathBuf,
    /// Use the fixed-point network.
    #[arg(long)]
    fixed_point: bool,
    #[command(flatten)]
    rollout: RolloutArgs,
}

pub fn steer(a: SteerArgs) -> Result<()> {
    let blob = std::fs::read(&a.model)
        .with_context(|| format!("cannot read model {}", a.model.display()))?;
    host_tools::steering::check_blob(a.robot, &blob)
        .with_context(|| format!("model {}", a.model.display()))?;
    let pairs = read_pairs(&a.pairs, a.robot)?;
    let mut w = csv::Writer::from_path(&a.out)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    let mut header = vec!["index".to_string(), "tf".to_string()];
    header.extend(a.robot.state_names().iter().map(|s| s.to_string()));
    w.write_record(&header)?;
    let ensemble = a.rollout.ensemble_for(a.robot, &[a.robot])?;
    let rows = with_robot!(a.robot, |r| host_tools::steering::steer_pairs(
        r,
        &blob,
        &ensemble,
        &pairs,
        &a.rollout.options(a.fixed_point)?
    ))
    .with_context(|| format!("model {}", a.model.display()))?;
    for (i, o) in rows.into_iter().enumerate() {
        let mut row = vec![i.to_string(), format!("{:.4}", o.duration)];
        row.extend(o.end.iter().map(|v| format!("{v:.6}")));
        w.write_record(&row)?;
    }
    w.flush()?;
    println!("steered {} pairs; wrote {}", pairs.len(), a.out.display());
    Ok(())
}

#[derive(Args)]
pub struct DaggerArgs {
    /// Robot.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// Model blob whose rollouts visit the states.
    #[arg(long)]
    model: PathBuf,
    /// Random pairs rolled out (the dataset sampler's, for `--seed`).
    #[arg(long, default_value_t = host_tools::dagger::DaggerSettings::default().count,
          value_parser = host_tools::args::count_u64)]
    count: u64,
    /// Seed of those pairs (keep it apart from the training and evaluation seeds).
    #[arg(long, default_value_t = host_tools::dagger::DaggerSettings::default().seed)]
    seed: u64,
    /// States drawn per rollout.
    #[arg(long, default_value_t = host_tools::dagger::DaggerSettings::default().per_rollout,
          value_parser = host_tools::args::count)]
    per_rollout: usize,
    /// Pairs file to write (for `s3f dataset --pairs`).
    #[arg(long)]
    out: PathBuf,
    /// Use the fixed-point network.
    #[arg(long)]
    fixed_point: bool,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = host_tools::args::threads)]
    threads: Option<usize>,
    #[command(flatten)]
    rollout: RolloutArgs,
}

/// `s3f dagger`: states the policy's own rollouts visit, paired with their
/// goals, as a pairs file for the NLP to label.
pub fn dagger(a: DaggerArgs) -> Result<()> {
    let blob = std::fs::read(&a.model)
        .with_context(|| format!("cannot read model {}", a.model.display()))?;
    host_tools::steering::check_blob(a.robot, &blob)
        .with_context(|| format!("model {}", a.model.display()))?;
    let s = host_tools::dagger::DaggerSettings {
        count: a.count,
        seed: a.seed,
        per_rollout: a.per_rollout,
        ..Default::default()
    };
    let o = a.rollout.options(a.fixed_point)?;
    let ensemble = a.rollout.ensemble_for(a.robot, &[a.robot])?;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()?;
    let kind = a.robot;
    let pairs = pool.install(|| {
        with_robot!(kind, |r| host_tools::dagger::visited_pairs(
            r, kind, &blob, &ensemble, &o, &s
        ))
    })?;
    let text = host_tools::dagger::pairs_text(
        &pairs,
        &format!(
            "{} states visited by {} ({} rollouts of seed {}, {} per rollout, {o:?})",
            pairs.len(),
            a.model.display(),
            a.count,
            a.seed,
            a.per_rollout
        ),
    );
    std::fs::write(&a.out, text).with_context(|| format!("cannot write {}", a.out.display()))?;
    println!(
        "{} visited states from {} rollouts; wrote {}",
        pairs.len(),
        a.count,
        a.out.display()
    );
    Ok(())
}
