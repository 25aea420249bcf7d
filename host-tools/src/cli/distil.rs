//! `s3f distil`: a smaller student policy trained on a teacher model's
//! steering (`host_tools::distil`), no NLP data needed.

use crate::opts::parse_weight_bits;
use anyhow::{Context, Result};
use clap::Args;
use host_tools::args::{above, count, count_u64, fraction};
use host_tools::distil::{distil, DistilSettings};
use host_tools::robot::RobotKind;
use host_tools::train::loss::Supervise;
use host_tools::train::TrainSettings;
use host_tools::with_robot;
use std::path::PathBuf;

#[derive(Args)]
pub struct DistilArgs {
    /// Robot.
    #[arg(long, value_enum)]
    robot: RobotKind,
    /// The teacher's model blob (e.g. models/dubins.s3f).
    #[arg(long)]
    teacher: PathBuf,
    /// Student blob to write (also OUT.ckpt and OUT.train.csv; with DAgger
    /// rounds, OUT.round<r>.s3f per round, the last copied to OUT).
    #[arg(long)]
    out: PathBuf,
    /// Folder of the teacher's data, one sub-folder per round (default:
    /// OUT.data); kept, and read back by a resumed run.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Continue: reuse the rounds' data and the trainings' checkpoints.
    #[arg(long)]
    resume: bool,
    /// Hidden layer widths of the student, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "128,128")]
    hidden: Vec<usize>,
    /// Random pairs the teacher steers (its reaching rollouts are the data).
    #[arg(long, default_value_t = DistilSettings::default().pairs, value_parser = count_u64)]
    pairs: u64,
    /// Seed of the pairs and of the training (keep it apart from 9001, the
    /// evaluation's).
    #[arg(long, default_value_t = DistilSettings::default().seed)]
    seed: u64,
    /// Keep a teacher rollout when d_f / d_s is at most this.
    #[arg(long, default_value_t = DistilSettings::default().reach, value_parser = above(0.0f64))]
    reach: f64,
    /// DAgger rounds: the student's visited states labelled by the teacher,
    /// then training anew on all the data.
    #[arg(long, default_value_t = 0)]
    dagger: usize,
    /// Student rollouts per DAgger round (one visited state each).
    #[arg(long, default_value_t = DistilSettings::default().dagger_pairs, value_parser = count_u64)]
    dagger_pairs: u64,
    /// Epochs per training.
    #[arg(long, default_value_t = 40, value_parser = count)]
    epochs: usize,
    /// Mini-batch size.
    #[arg(long, value_parser = count)]
    batch: Option<usize>,
    /// Initial learning rate (cosine decay).
    #[arg(long, value_parser = above(0.0f32))]
    lr: Option<f32>,
    /// Sample times per trajectory.
    #[arg(long, default_value_t = 16, value_parser = count)]
    samples_per_traj: usize,
    /// Fraction of samples aimed at a later state of their own trajectory.
    #[arg(long, default_value_t = 0.0, value_parser = fraction)]
    subgoal: f64,
    /// Draw fresh sample times every epoch.
    #[arg(long)]
    resample: bool,
    /// Also train on the trajectories' images under the robot's symmetries.
    #[arg(long)]
    symmetries: bool,
    /// What supervises the student: the teacher's next state (through RK4),
    /// its controls, or both.
    #[arg(long, value_enum, default_value = "both")]
    supervise: Supervise,
    /// Weight of the control term with `--supervise both`.
    #[arg(long, default_value_t = 1.0, value_parser = host_tools::args::at_least(0.0f64))]
    control_weight: f64,
    /// Tune the reward on the policy's single rollout instead of the
    /// default steering (the policy and its symmetric images).
    #[arg(long)]
    tune_single: bool,
    /// Bits per fixed-point weight: 8 or 16 (default 16).
    #[arg(long, value_parser = parse_weight_bits)]
    weight_bits: Option<s3f_core::mlp::WeightBits>,
    /// Worker threads (default: all cores).
    #[arg(long, value_parser = host_tools::args::threads)]
    threads: Option<usize>,
}

pub fn run(a: DistilArgs) -> Result<()> {
    let teacher = std::fs::read(&a.teacher)
        .with_context(|| format!("cannot read teacher {}", a.teacher.display()))?;
    host_tools::steering::check_blob(a.robot, &teacher)?;
    let mut t = TrainSettings::for_robot(a.robot.nx());
    t.hidden = a.hidden;
    t.epochs = a.epochs;
    if let Some(b) = a.batch {
        t.batch = b;
    }
    if let Some(lr) = a.lr {
        t.lr = lr;
    }
    if let Some(w) = a.weight_bits {
        t.weight_bits = w;
    }
    t.samples_per_traj = a.samples_per_traj;
    t.subgoal = a.subgoal;
    t.resample = a.resample;
    t.symmetries = a.symmetries;
    t.supervise = a.supervise;
    t.control_weight = a.control_weight;
    t.tune_symmetric = !a.tune_single;
    t.seed = a.seed;
    let s = DistilSettings {
        pairs: a.pairs,
        seed: a.seed,
        reach: a.reach,
        dagger_rounds: a.dagger,
        dagger_pairs: a.dagger_pairs,
    };
    let data = a
        .data
        .unwrap_or_else(|| PathBuf::from(format!("{}.data", a.out.display())));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads.unwrap_or(0))
        .build()?;
    let rounds = pool.install(|| {
        with_robot!(a.robot, |r| distil(
            r, a.robot, &teacher, &data, &a.out, &s, &t, a.resume
        ))
    })?;
    for r in &rounds {
        let tr = &r.trained;
        println!(
            "{} round {}: {} of {} teacher rollouts kept{} ({} in all); kept epoch {} of {}; validation steering (f32, {} held-out): d_f/d_s <= 0.1 on {:.1}%, cost <= 1.25 x teacher on {:.1}%; alpha {}, beta {}, mu {}; {:.0} s; wrote {} ({} bytes)",
            a.robot,
            r.round,
            r.kept,
            r.pairs,
            if r.reused { " (data reused)" } else { "" },
            r.total,
            tr.epoch,
            t.epochs,
            tr.val_size.min(t.val_queries),
            100.0 * tr.score.reach,
            100.0 * tr.score.cost,
            tr.steer.alpha,
            tr.steer.beta,
            tr.steer.mu,
            tr.secs,
            r.out.display(),
            tr.blob.len()
        );
    }
    if s.dagger_rounds > 0 {
        println!("wrote {} (the last round's student)", a.out.display());
    }
    Ok(())
}
