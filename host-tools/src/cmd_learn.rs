//! `s3f train`, `s3f eval-steer`, `s3f steer`: the learning side of the CLI.

use anyhow::{Context, Result};
use clap::Args;
use host_tools::robot::RobotKind;
use host_tools::train::loss::Supervise;
use host_tools::train::{train, TrainSettings};
use host_tools::with_robot;
use s3f_core::robot::Dynamics;
use std::path::PathBuf;

#[derive(Args)]
pub struct TrainArgs {
    /// Robot.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// Dataset folder (shards of `s3f dataset`).
    #[arg(long)]
    data: PathBuf,
    /// Model blob to write (also OUT.ckpt, the checkpoint, and OUT.train.csv).
    #[arg(long)]
    out: PathBuf,
    /// Continue from OUT.ckpt.
    #[arg(long)]
    resume: bool,
    /// Hidden layer widths, comma-separated (default: 256,256; quadrotor 256,256,256).
    #[arg(long, value_delimiter = ',')]
    hidden: Option<Vec<usize>>,
    /// Epochs.
    #[arg(long)]
    epochs: Option<usize>,
    /// Mini-batch size.
    #[arg(long)]
    batch: Option<usize>,
    /// Initial learning rate (cosine decay).
    #[arg(long)]
    lr: Option<f32>,
    /// Sample times per trajectory.
    #[arg(long)]
    samples_per_traj: Option<usize>,
    /// Fraction of trajectories held out for validation.
    #[arg(long)]
    val_fraction: Option<f64>,
    /// What supervises the policy.
    #[arg(long, value_enum, default_value = "state")]
    supervise: Supervise,
    /// Input encoding: 1 frame-invariant (default), 0 raw.
    #[arg(long)]
    encoding: Option<u8>,
    /// Rollout steps n stored with the model.
    #[arg(long)]
    steps: Option<u16>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

pub fn cmd_train(a: TrainArgs) -> Result<()> {
    let mut s = TrainSettings::for_robot(a.robot.nx());
    if let Some(h) = a.hidden {
        s.hidden = h;
    }
    macro_rules! set {
        ($($f:ident),*) => { $(if let Some(v) = a.$f { s.$f = v; })* };
    }
    set!(epochs, batch, lr, samples_per_traj, val_fraction, encoding, steps);
    s.seed = a.seed;
    s.supervise = a.supervise;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()?;
    let t = pool.install(|| {
        with_robot!(a.robot, |r| train(r, &a.data, &a.out, &s, a.resume))
    })?;
    println!(
        "{}: kept epoch {} of {}; validation steering (f32, {} held-out trajectories): d_f/d_s <= 0.1 on {:.1}%, cost <= 1.25 x NLP on {:.1}%",
        a.robot,
        t.epoch,
        s.epochs,
        t.val_size.min(s.val_queries),
        100.0 * t.score.reach,
        100.0 * t.score.cost
    );
    println!(
        "reward: alpha {}, beta {}, mu {}, n {} steps of {} s; trained on {} trajectories ({} samples) in {:.0} s",
        t.steer.alpha, t.steer.beta, t.steer.mu, t.steer.steps, s.prop.tau, t.train_size.0, t.train_size.1, t.secs
    );
    println!("wrote {} ({} bytes)", a.out.display(), t.blob.len());
    let _ = std::fs::metadata(&a.out).with_context(|| "model not written")?;
    let _ = a.robot.name();
    Ok(())
}

#[allow(dead_code)]
fn _uses<D: Dynamics<4, 2>>() {}
