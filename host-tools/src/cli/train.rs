//! `s3f train` and `s3f retune`: a policy learnt from a dataset, and its
//! reward settings chosen anew (`host_tools::train`).

use crate::opts::parse_weight_bits;
use anyhow::{bail, Context, Result};
use clap::Args;
use host_tools::args::{above, at_least, count, fraction, in_range};
use host_tools::robot::RobotKind;
use host_tools::train::loss::Supervise;
use host_tools::train::{train, TrainSettings};
use host_tools::with_robot;
use s3f_core::edge::MAX_EDGE_SEGMENTS;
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
    #[arg(long, value_parser = count)]
    epochs: Option<usize>,
    /// Mini-batch size.
    #[arg(long, value_parser = count)]
    batch: Option<usize>,
    /// Initial learning rate (cosine decay).
    #[arg(long, value_parser = above(0.0f32))]
    lr: Option<f32>,
    /// Sample times per trajectory.
    #[arg(long, value_parser = count)]
    samples_per_traj: Option<usize>,
    /// Decoupled weight decay (AdamW).
    #[arg(long, value_parser = at_least(0.0f32))]
    weight_decay: Option<f32>,
    /// Fraction of samples aimed at a later state of their own optimal
    /// trajectory instead of its goal (principle of optimality), 0..1.
    #[arg(long, value_parser = fraction)]
    subgoal: Option<f64>,
    /// Draw fresh sample times every epoch.
    #[arg(long)]
    resample: bool,
    /// Perturb the sampled states by this much (state-metric units, standard
    /// deviation); the targets stay on the optimum.
    #[arg(long, value_parser = at_least(0.0f64))]
    state_noise: Option<f64>,
    /// Also train on every trajectory's images under the robot's
    /// symmetries (mirror, time reversal, ...: `Dynamics::SYMMETRIES`), each
    /// with its own sample times; scale `--samples-per-traj` down to keep the
    /// epoch's size.
    #[arg(long)]
    symmetries: bool,
    /// Weigh each training sample by 1 / (d + D0), d its metric distance to
    /// its goal (mean weight 1): precision where it reaches the end state.
    #[arg(long, value_name = "D0", value_parser = above(0.0f64))]
    near_goal: Option<f64>,
    /// Fraction of trajectories held out for validation.
    #[arg(long, value_parser = fraction)]
    val_fraction: Option<f64>,
    /// What supervises the policy.
    #[arg(long, value_enum, default_value = "state")]
    supervise: Supervise,
    /// Weight of the control term with `--supervise both`.
    #[arg(long, value_parser = at_least(0.0f64))]
    control_weight: Option<f64>,
    /// Weight of a penalty on one-step predictions past the velocity and
    /// rate bounds (0: none).
    #[arg(long, value_parser = at_least(0.0f64))]
    bound_weight: Option<f64>,
    /// Input encoding: 1 frame-invariant (default), 0 raw.
    #[arg(long, value_parser = in_range(0u8, 1))]
    encoding: Option<u8>,
    /// Rollout steps n stored with the model.
    #[arg(long, value_parser = in_range(1u16, MAX_EDGE_SEGMENTS as u16))]
    steps: Option<u16>,
    /// Bits per fixed-point weight: 8 or 16 (default 16).
    #[arg(long, value_parser = parse_weight_bits)]
    weight_bits: Option<s3f_core::mlp::WeightBits>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = host_tools::args::threads)]
    threads: Option<usize>,
    /// Tune the reward on the steering as deployed by default (the policy
    /// and its symmetric images, best reward kept) instead of the policy's
    /// single rollout. Acts after the last epoch: `--resume` of a finished
    /// run with it only retunes.
    #[arg(long)]
    tune_symmetric: bool,
    /// Start from this model's f32 network (same robot, encoding and
    /// widths) instead of random weights; its first layer is re-expressed
    /// for this run's input normalisation. Give it again with --resume.
    #[arg(long, value_name = "MODEL")]
    init: Option<PathBuf>,
    /// Stop after this many epochs, as if killed (tests resumption).
    #[arg(long, hide = true)]
    stop_after: Option<usize>,
}

pub fn run(a: TrainArgs) -> Result<()> {
    let mut s = TrainSettings::for_robot(a.robot.nx());
    if let Some(h) = a.hidden {
        s.hidden = h;
    }
    macro_rules! set {
        ($($f:ident),*) => { $(if let Some(v) = a.$f { s.$f = v; })* };
    }
    set!(
        epochs,
        batch,
        lr,
        samples_per_traj,
        weight_decay,
        subgoal,
        state_noise,
        control_weight,
        bound_weight,
        val_fraction,
        encoding,
        steps,
        weight_bits
    );
    s.resample |= a.resample;
    s.symmetries |= a.symmetries;
    s.near_goal = a.near_goal;
    s.seed = a.seed;
    s.supervise = a.supervise;
    s.stop_after = a.stop_after;
    s.tune_symmetric = a.tune_symmetric;
    s.init = a.init;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()?;
    let t = pool.install(|| with_robot!(a.robot, |r| train(r, &a.data, &a.out, &s, a.resume)))?;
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
        "reward: alpha {}, beta {}, mu {}, n {} steps of {} s; trained on {} trajectories (+{} symmetric images, {} samples an epoch) in {:.0} s",
        t.steer.alpha, t.steer.beta, t.steer.mu, t.steer.steps, s.prop.tau, t.train_size.0, t.images, t.train_size.1, t.secs
    );
    println!("wrote {} ({} bytes)", a.out.display(), t.blob.len());
    Ok(())
}

#[derive(Args)]
pub struct RetuneArgs {
    /// Robot.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// Model blob to retune.
    #[arg(long)]
    model: PathBuf,
    /// Dataset folder of trajectories the model was not trained on (e.g. a
    /// fresh `s3f dataset` seed): its queries and optimal times.
    #[arg(long)]
    data: PathBuf,
    /// Blob to write (may be the same file).
    #[arg(long)]
    out: PathBuf,
    /// Queries to score, at most.
    #[arg(long, default_value_t = 2000, value_parser = count)]
    queries: usize,
    /// Tune on the policy's rollout alone (the paper's steering) instead of
    /// the policy and its symmetric images (the default steering).
    #[arg(long)]
    no_symmetric: bool,
    /// Tune for steering with these models too (an ensemble: see
    /// `--ensemble` of `eval-steer`); the reward is written to --out alone.
    #[arg(long)]
    ensemble: Vec<PathBuf>,
    /// Write these reward settings instead of choosing them on a grid:
    /// alpha, beta, mu (each finite and at least 0), e.g. an earlier
    /// model's reward on a retrained network; both the model's own and these
    /// are scored on --data.
    #[arg(long, value_name = "ALPHA,BETA,MU", value_delimiter = ',', num_args = 1,
          value_parser = at_least(0.0f32))]
    reward: Vec<f32>,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = host_tools::args::threads)]
    threads: Option<usize>,
}

/// `s3f retune`: a model's reward settings (alpha, beta, mu) chosen anew on
/// fresh trajectories under the deployed steering, network untouched.
pub fn retune(a: RetuneArgs) -> Result<()> {
    let blob = std::fs::read(&a.model)
        .with_context(|| format!("cannot read model {}", a.model.display()))?;
    let ensemble = a
        .ensemble
        .iter()
        .map(|p| std::fs::read(p).with_context(|| format!("cannot read model {}", p.display())))
        .collect::<Result<Vec<_>>>()?;
    let reward = match a.reward[..] {
        [] => None,
        [alpha, beta, mu] => Some((alpha, beta, mu)),
        _ => bail!(
            "--reward takes three values, alpha,beta,mu (got {})",
            a.reward.len()
        ),
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()?;
    let t = pool.install(|| {
        with_robot!(a.robot, |r| host_tools::train::retune(
            r,
            &blob,
            &ensemble,
            &a.data,
            a.queries,
            !a.no_symmetric,
            reward
        ))
    })?;
    host_tools::steering::check_blob(a.robot, &t.blob)?;
    host_tools::io::atomic_write(&a.out, &t.blob)
        .with_context(|| format!("cannot write {}", a.out.display()))?;
    println!(
        "{}: {} queries of {}, {} steering (f32): before (alpha {}, beta {}, mu {}) d_f/d_s <= 0.1 on {:.1}%, cost <= 1.25 x NLP on {:.1}%",
        a.robot,
        t.queries,
        a.data.display(),
        if a.no_symmetric { "single-rollout" } else { "symmetric" },
        t.base.alpha,
        t.base.beta,
        t.base.mu,
        100.0 * t.before.reach,
        100.0 * t.before.cost
    );
    println!(
        "after (alpha {}, beta {}, mu {}): {:.1}%, {:.1}%; wrote {} ({} bytes)",
        t.steer.alpha,
        t.steer.beta,
        t.steer.mu,
        100.0 * t.after.reach,
        100.0 * t.after.cost,
        a.out.display(),
        t.blob.len()
    );
    Ok(())
}
