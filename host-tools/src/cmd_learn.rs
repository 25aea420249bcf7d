//! `s3f train`, `s3f eval-steer`, `s3f steer`: the learning side of the CLI.

use anyhow::{Context, Result};
use clap::Args;
use host_tools::robot::RobotKind;
use host_tools::train::loss::Supervise;
use host_tools::train::{train, TrainSettings};
use host_tools::with_robot;
use s3f_core::robot::Dynamics;
use std::path::{Path, PathBuf};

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
    /// Decoupled weight decay (AdamW).
    #[arg(long)]
    weight_decay: Option<f32>,
    /// Fraction of samples aimed at a later state of their own optimal
    /// trajectory instead of its goal (principle of optimality), 0..1.
    #[arg(long)]
    subgoal: Option<f64>,
    /// Draw fresh sample times every epoch.
    #[arg(long)]
    resample: bool,
    /// Perturb the sampled states by this much (state-metric units, standard
    /// deviation); the targets stay on the optimum.
    #[arg(long)]
    state_noise: Option<f64>,
    /// Also train on every trajectory's images under the robot's
    /// symmetries (mirror, time reversal, ...: `Dynamics::SYMMETRIES`), each
    /// with its own sample times; scale `--samples-per-traj` down to keep the
    /// epoch's size.
    #[arg(long)]
    symmetries: bool,
    /// Weigh each training sample by 1 / (d + D0), d its metric distance to
    /// its goal (mean weight 1): precision where it reaches the end state.
    #[arg(long, value_name = "D0")]
    near_goal: Option<f64>,
    /// Fraction of trajectories held out for validation.
    #[arg(long)]
    val_fraction: Option<f64>,
    /// What supervises the policy.
    #[arg(long, value_enum, default_value = "state")]
    supervise: Supervise,
    /// Weight of the control term with `--supervise both`.
    #[arg(long)]
    control_weight: Option<f64>,
    /// Weight of a penalty on one-step predictions past the velocity and
    /// rate bounds (0: none).
    #[arg(long)]
    bound_weight: Option<f64>,
    /// Input encoding: 1 frame-invariant (default), 0 raw.
    #[arg(long)]
    encoding: Option<u8>,
    /// Rollout steps n stored with the model.
    #[arg(long)]
    steps: Option<u16>,
    /// Bits per fixed-point weight: 8 or 16 (default 16).
    #[arg(long, value_parser = parse_weight_bits)]
    weight_bits: Option<s3f_core::mlp::WeightBits>,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    /// Tune the reward on the steering as deployed by default (the policy
    /// and its symmetric images, best reward kept) instead of the policy's
    /// single rollout. Acts after the last epoch: `--resume` of a finished
    /// run with it only retunes.
    #[arg(long)]
    tune_symmetric: bool,
    /// Stop after this many epochs, as if killed (tests resumption).
    #[arg(long, hide = true)]
    stop_after: Option<usize>,
}

pub fn cmd_train(a: TrainArgs) -> Result<()> {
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

fn parse_weight_bits(s: &str) -> Result<s3f_core::mlp::WeightBits, String> {
    s.parse::<u8>()
        .ok()
        .and_then(s3f_core::mlp::WeightBits::from_bits)
        .ok_or_else(|| format!("{s}: fixed-point weights are 8 or 16 bits"))
}

#[derive(Args)]
pub struct RequantizeArgs {
    /// Model blob to read (this format or the previous one).
    #[arg(long)]
    model: PathBuf,
    /// Bits per fixed-point weight: 8 or 16.
    #[arg(long, value_parser = parse_weight_bits)]
    bits: s3f_core::mlp::WeightBits,
    /// Blob to write (may be the same file).
    #[arg(long)]
    out: PathBuf,
}

/// `s3f requantize`: the same f32 policy with fixed-point weights of
/// another width, in the current blob format.
pub fn cmd_requantize(a: RequantizeArgs) -> Result<()> {
    let (_, out, robot) = rewrite_blob(&a.model, &a.out, "requantize", |b| {
        host_tools::train::export::requantize(b, a.bits)
    })?;
    println!(
        "wrote {} ({} bytes, {robot}, {}-bit fixed-point weights)",
        a.out.display(),
        out.len(),
        a.bits.bits()
    );
    Ok(())
}

/// Read the blob `model`, rewrite it with `f` (which also names its robot),
/// check that the result loads as that robot's model, write it to `out`;
/// returns both blobs and the robot.
fn rewrite_blob(
    model: &Path,
    out: &Path,
    what: &str,
    f: impl FnOnce(&[u8]) -> Result<(Vec<u8>, String)>,
) -> Result<(Vec<u8>, Vec<u8>, RobotKind)> {
    let blob =
        std::fs::read(model).with_context(|| format!("cannot read model {}", model.display()))?;
    let (new, robot) = f(&blob).with_context(|| format!("cannot {what} {}", model.display()))?;
    let robot: RobotKind = robot.parse().map_err(|e| anyhow::anyhow!("{e}"))?;
    host_tools::steering::check_blob(robot, &new)?;
    std::fs::write(out, &new).with_context(|| format!("cannot write {}", out.display()))?;
    Ok((blob, new, robot))
}

#[derive(Args)]
pub struct StripArgs {
    /// Model blob to read (this format).
    #[arg(long)]
    model: PathBuf,
    /// Blob to write (may be the same file).
    #[arg(long)]
    out: PathBuf,
}

/// `s3f strip`: the blob without its f32 network, for an MCU that runs the
/// fixed-point policy only.
pub fn cmd_strip(a: StripArgs) -> Result<()> {
    let (blob, out, robot) = rewrite_blob(
        &a.model,
        &a.out,
        "strip",
        host_tools::train::export::fixed_only,
    )?;
    println!(
        "wrote {} ({} bytes of {}, {robot}, fixed point only)",
        a.out.display(),
        out.len(),
        blob.len()
    );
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
    #[arg(long, default_value_t = 2000)]
    queries: usize,
    /// Tune on the policy's rollout alone (the paper's steering) instead of
    /// the policy and its symmetric images (the default steering).
    #[arg(long)]
    no_symmetric: bool,
    /// Tune for steering with these models too (an ensemble: see
    /// `--ensemble` of `eval-steer`); the reward is written to --out alone.
    #[arg(long)]
    ensemble: Vec<PathBuf>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
}

/// `s3f retune`: a model's reward settings (alpha, beta, mu) chosen anew on
/// fresh trajectories under the deployed steering, network untouched.
pub fn cmd_retune(a: RetuneArgs) -> Result<()> {
    let blob = std::fs::read(&a.model)
        .with_context(|| format!("cannot read model {}", a.model.display()))?;
    anyhow::ensure!(a.queries > 0, "--queries must be positive");
    let ensemble = a
        .ensemble
        .iter()
        .map(|p| std::fs::read(p).with_context(|| format!("cannot read model {}", p.display())))
        .collect::<Result<Vec<_>>>()?;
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
            !a.no_symmetric
        ))
    })?;
    host_tools::steering::check_blob(a.robot, &t.blob)?;
    std::fs::write(&a.out, &t.blob).with_context(|| format!("cannot write {}", a.out.display()))?;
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
    #[arg(long, value_delimiter = ',', default_value = "1500")]
    queries: Vec<usize>,
    /// Seed of the random pairs (use one the training data did not).
    #[arg(long, default_value_t = 9001)]
    seed: u64,
    /// Output folder (CSV per model, plots, the NLP reference cache).
    #[arg(long)]
    out: PathBuf,
    /// Worker threads for the NLP references (default: all cores).
    #[arg(long)]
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

/// One NLP reference: pair index, status, optimal time, solve time.
#[derive(Clone, Debug)]
struct Reference {
    index: u64,
    status: String,
    tf: f64,
    solve_s: f64,
}

/// Solve (or read back) NLP references for `robot` until `want` converged.
/// Each solve is appended to `path` as it finishes, so a killed run resumes.
fn references(
    robot: RobotKind,
    seed: u64,
    want: usize,
    path: &std::path::Path,
    threads: Option<usize>,
) -> Result<Vec<Reference>> {
    let mut have: Vec<Reference> = Vec::new();
    if path.exists() {
        let mut r = csv::Reader::from_path(path)?;
        for row in r.records() {
            let Ok(row) = row else { break };
            let (Some(s), Some(i), Some(st), Some(tf), Some(t)) =
                (row.get(0), row.get(1), row.get(2), row.get(3), row.get(4))
            else {
                continue;
            };
            anyhow::ensure!(
                s.parse::<u64>().ok() == Some(seed),
                "{} holds references of seed {s}, not {seed}: use another --out",
                path.display()
            );
            have.push(Reference {
                index: i.parse()?,
                status: st.to_string(),
                tf: tf.parse().unwrap_or(f64::NAN),
                solve_s: t.parse()?,
            });
        }
    }
    let fresh = !path.exists();
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    let w = std::sync::Mutex::new(csv::Writer::from_writer(file));
    if fresh {
        let mut g = w.lock().map_err(|_| anyhow::anyhow!("lock"))?;
        g.write_record(["seed", "index", "status", "tf", "solve_s"])?;
        g.flush()?;
    }
    let settings = host_tools::collocation::Settings::default();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads.unwrap_or(0))
        .build()?;
    let done: std::collections::HashSet<u64> = have.iter().map(|r| r.index).collect();
    let mut next = 0u64;
    loop {
        let ok = have.iter().filter(|r| r.status == "converged").count();
        if ok >= want {
            break;
        }
        let need = ((want - ok) as f64 * 1.15).ceil() as u64 + 4;
        let mut batch = Vec::new();
        while (batch.len() as u64) < need {
            if !done.contains(&next) {
                batch.push(next);
            }
            next += 1;
        }
        let pb = crate::progress(batch.len() as u64, &format!("nlp references {robot}"));
        let got: Vec<Result<Reference>> = pool.install(|| {
            use rayon::prelude::*;
            batch
                .par_iter()
                .map(|&i| {
                    let pair = host_tools::pairs::random_pair(robot, seed, i);
                    let r = host_tools::nlp::solve_pair(robot, &pair, &settings);
                    let rf = Reference {
                        index: i,
                        status: r.status.to_string(),
                        tf: r.tf.unwrap_or(f64::NAN),
                        solve_s: r.solve_s,
                    };
                    let mut g = w.lock().map_err(|_| anyhow::anyhow!("lock"))?;
                    g.write_record([
                        seed.to_string(),
                        i.to_string(),
                        rf.status.clone(),
                        format!("{:.6}", rf.tf),
                        format!("{:.6}", rf.solve_s),
                    ])?;
                    g.flush()?;
                    pb.inc(1);
                    Ok(rf)
                })
                .collect()
        });
        pb.finish_and_clear();
        for r in got {
            have.push(r?);
        }
    }
    have.sort_by_key(|r| r.index);
    Ok(have)
}

/// Per-query figures of one model in one arithmetic.
struct Steered {
    df: Vec<f64>,
    cost: Vec<f64>,
    admissible: Vec<bool>,
    secs: Vec<f64>,
}

/// Steer every reference query in f32 and in fixed point (model loaded
/// once); returns the start distances and both arithmetics' figures.
#[allow(clippy::too_many_arguments)]
fn eval_model<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    kind: RobotKind,
    blob: &[u8],
    ensemble: &[Vec<u8>],
    seed: u64,
    opts: host_tools::steering::Options,
    refs: &[&Reference],
) -> Result<(Vec<f64>, [Steered; 2])> {
    let m = host_tools::steering::load_models::<D, NX, NU>(blob, ensemble)?;
    let mut work = host_tools::steering::Work::boxed();
    let mut out = [false, true].map(|_| Steered {
        df: vec![],
        cost: vec![],
        admissible: vec![],
        secs: vec![],
    });
    let mut ds = vec![];
    // One thread: the steer times are the figures.
    for r in refs {
        let (a, b) = host_tools::pairs::random_pair(kind, seed, r.index);
        for (fixed_point, st) in [false, true].into_iter().zip(out.iter_mut()) {
            let o = host_tools::steering::Options {
                fixed_point,
                ..opts
            };
            let o = host_tools::steering::steer(robot, &m, &o, &mut work, &a, &b)?;
            if !fixed_point {
                ds.push(o.ds);
            }
            st.df.push(o.df);
            st.cost.push(o.duration);
            st.admissible.push(o.admissible);
            st.secs.push(o.secs);
        }
    }
    Ok((ds, out))
}

fn frac(v: impl Iterator<Item = bool>) -> f64 {
    let (mut k, mut n) = (0usize, 0usize);
    for b in v {
        k += b as usize;
        n += 1;
    }
    k as f64 / n.max(1) as f64
}

pub fn cmd_eval_steer(a: EvalArgs) -> Result<()> {
    use host_tools::plot::{cdf_plot, Curve};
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
            let path = cache.join(format!("{robot}-nlp-seed{}.csv", a.seed));
            let refs = references(robot, a.seed, queries(k), &path, a.threads)?;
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
    summary.write_record([
        "label",
        "robot",
        "queries",
        "reach_f32",
        "cost_f32",
        "reach_fixed",
        "cost_fixed",
        "both_f32",
        "both_fixed",
        "admissible_f32",
        "admissible_fixed",
        "all_f32",
        "all_fixed",
        "steer_ms_f32",
        "steer_ms_fixed",
        "nlp_ms",
        "nlp_over_steer",
    ])?;
    for (k, (&robot, model)) in a.robot.iter().zip(&a.model).enumerate() {
        let blob = std::fs::read(model)
            .with_context(|| format!("cannot read model {}", model.display()))?;
        let refs = references(
            robot,
            a.seed,
            queries(k),
            &cache.join(format!("{robot}-nlp-seed{}.csv", a.seed)),
            a.threads,
        )?;
        let conv: Vec<&Reference> = refs
            .iter()
            .filter(|r| r.status == "converged" && r.tf.is_finite())
            .take(queries(k))
            .collect();

        let attempted = refs
            .iter()
            .take_while(|r| conv.last().is_none_or(|l| r.index <= l.index))
            .count();
        let ensemble = a.rollout.ensemble_for(robot, &a.robot)?;
        let (ds, [f, q]) = with_robot!(robot, |r| eval_model(
            r,
            robot,
            &blob,
            &ensemble,
            a.seed,
            a.rollout.options(false)?,
            &conv
        ))?;
        let stem = model
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_else(|| robot.to_string());
        let label = if a
            .model
            .iter()
            .filter(|m| m.file_stem() == model.file_stem())
            .count()
            > 1
        {
            format!("{stem}#{k}")
        } else {
            stem
        };
        let mut w = csv::Writer::from_path(a.out.join(format!("{label}.csv")))?;
        w.write_record([
            "index",
            "d_s",
            "d_f",
            "s3f_cost",
            "nlp_cost",
            "d_f_fixed",
            "s3f_cost_fixed",
            "steer_s",
            "steer_s_fixed",
            "nlp_s",
            "admissible",
            "admissible_fixed",
        ])?;
        for (i, r) in conv.iter().enumerate() {
            w.write_record([
                r.index.to_string(),
                format!("{:.6}", ds[i]),
                format!("{:.6}", f.df[i]),
                format!("{:.4}", f.cost[i]),
                format!("{:.6}", r.tf),
                format!("{:.6}", q.df[i]),
                format!("{:.4}", q.cost[i]),
                format!("{:.6}", f.secs[i]),
                format!("{:.6}", q.secs[i]),
                format!("{:.6}", r.solve_s),
                (f.admissible[i] as u8).to_string(),
                (q.admissible[i] as u8).to_string(),
            ])?;
        }
        w.flush()?;
        let ratio_d =
            |s: &Steered| -> Vec<f64> { s.df.iter().zip(&ds).map(|(f, d)| f / d).collect() };
        let ratio_c =
            |s: &Steered| -> Vec<f64> { s.cost.iter().zip(&conv).map(|(c, r)| c / r.tf).collect() };
        let reach = |s: &Steered| frac(ratio_d(s).into_iter().map(|v| v <= 0.1));
        let cost = |s: &Steered| frac(ratio_c(s).into_iter().map(|v| v <= 1.25));
        // Queries meeting both criteria at once (reach and cost can trade
        // against each other through the reward; this cannot).
        let meets = |s: &Steered| -> Vec<bool> {
            ratio_d(s)
                .into_iter()
                .zip(ratio_c(s))
                .map(|(d, c)| d <= 0.1 && c <= 1.25)
                .collect()
        };
        let both = |s: &Steered| frac(meets(s).into_iter());
        // Trajectories within the state bounds (the paper does not say; the
        // NLP's always are), and queries meeting both criteria admissibly.
        let admissible = |s: &Steered| frac(s.admissible.iter().copied());
        let all = |s: &Steered| {
            frac(
                meets(s)
                    .into_iter()
                    .zip(&s.admissible)
                    .map(|(m, &ok)| m && ok),
            )
        };
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
        let nlp_s = mean(&conv.iter().map(|r| r.solve_s).collect::<Vec<_>>());
        let (sf, sq) = (mean(&f.secs), mean(&q.secs));
        println!(
            "{label} ({robot}, {} queries of {attempted} random pairs; the rest had no NLP optimum):",
            conv.len()
        );
        println!(
            "  f32:         d_f/d_s <= 0.1 on {:5.1}%, cost <= 1.25 x NLP on {:5.1}%, both {:5.1}%; within the state bounds {:5.1}%, all three {:5.1}%; mean steer {:.3} ms",
            100.0 * reach(&f),
            100.0 * cost(&f),
            100.0 * both(&f),
            100.0 * admissible(&f),
            100.0 * all(&f),
            1e3 * sf
        );
        println!(
            "  fixed point: d_f/d_s <= 0.1 on {:5.1}%, cost <= 1.25 x NLP on {:5.1}%, both {:5.1}%; within the state bounds {:5.1}%, all three {:5.1}%; mean steer {:.3} ms",
            100.0 * reach(&q),
            100.0 * cost(&q),
            100.0 * both(&q),
            100.0 * admissible(&q),
            100.0 * all(&q),
            1e3 * sq
        );
        println!(
            "  NLP mean solve {:.1} ms: S3F (f32) steers {:.0}x faster",
            1e3 * nlp_s,
            nlp_s / sf.max(1e-12)
        );
        summary.write_record([
            label.clone(),
            robot.to_string(),
            conv.len().to_string(),
            format!("{:.4}", reach(&f)),
            format!("{:.4}", cost(&f)),
            format!("{:.4}", reach(&q)),
            format!("{:.4}", cost(&q)),
            format!("{:.4}", both(&f)),
            format!("{:.4}", both(&q)),
            format!("{:.4}", admissible(&f)),
            format!("{:.4}", admissible(&q)),
            format!("{:.4}", all(&f)),
            format!("{:.4}", all(&q)),
            format!("{:.4}", 1e3 * sf),
            format!("{:.4}", 1e3 * sq),
            format!("{:.2}", 1e3 * nlp_s),
            format!("{:.1}", nlp_s / sf.max(1e-12)),
        ])?;
        for (s, dashed, tag) in [(&f, false, "f32"), (&q, true, "fixed")] {
            dist_curves.push(Curve {
                label: format!("{label} {tag}"),
                values: ratio_d(s),
                dashed,
                colour: k,
            });
            cost_curves.push(Curve {
                label: format!("{label} {tag}"),
                values: ratio_c(s),
                dashed,
                colour: k,
            });
        }
    }
    summary.flush()?;
    for ext in ["svg", "png"] {
        cdf_plot(
            &a.out.join(format!("dist_cdf.{ext}")),
            "S3F steering: distance left to the goal",
            "d_f / d_s",
            &dist_curves,
            (0.0, 0.5),
            Some(0.1),
        )?;
        cdf_plot(
            &a.out.join(format!("cost_cdf.{ext}")),
            "S3F steering: cost against the NLP optimum",
            "S3F cost / NLP cost",
            &cost_curves,
            (0.5, 2.0),
            Some(1.25),
        )?;
    }
    println!(
        "wrote {}/{{summary.csv, dist_cdf.svg, cost_cdf.svg}} (and .png) and one CSV per model",
        a.out.display()
    );
    Ok(())
}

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

/// How S3F's policy is rolled out (`steer`, `eval-steer`, `plan`, `bench`):
/// bounded or the paper's plain rollout, and terminal refinement (s3f-core's
/// `refine`; off unless `--refine N`).
#[derive(clap::Args, Debug, Clone)]
pub struct RolloutArgs {
    /// Roll out without holding the velocity and rate bounds (the paper's
    /// plain rollout, and this project's before session 5; see s3f-core's
    /// `steer::bounded_step`).
    #[arg(long)]
    unbounded: bool,
    /// Steps the safety filter looks ahead with the robot's recovery
    /// controller (s3f-core's `steer::safe_step`; 0: off; only robots with
    /// a recovery controller, the quadrotor, use it).
    #[arg(long, default_value_t = s3f_core::steer::SteerSettings::default().lookahead)]
    lookahead: u16,
    /// Aim-point corrections when the rollout misses the goal by more than
    /// the model's mu (s3f-core's `SteerSettings::retarget`; 0: off).
    #[arg(long, default_value_t = s3f_core::steer::SteerSettings::default().retarget)]
    retarget: u8,
    /// Roll out the policy alone: without its images under the robot's
    /// symmetries (the car's and trailer's mirror, the quadrotor's half
    /// turn in yaw), which by default are rolled out too and the best
    /// reward kept (s3f-core's `SteerSettings::symmetric`).
    #[arg(long)]
    no_symmetric: bool,
    /// Also steer backwards in time through the robot's time-reversing
    /// symmetries (the path driven backwards): roll the policy out from the
    /// goal's image toward the start's and replay it in reverse from the
    /// start (s3f-core's `SteerSettings::reversed`).
    #[arg(long)]
    reversed: bool,
    /// Iterative-LQR iterations on the rollout's controls (0: the paper's
    /// steering function, unrefined).
    #[arg(long, default_value_t = 0)]
    refine: u8,
    /// Refinement stops once the end is within this fraction of d_s.
    #[arg(long, default_value_t = 0.02)]
    refine_tolerance: f32,
    /// End steps refinement may drop while the goal stays within tolerance.
    #[arg(long, default_value_t = 0)]
    refine_shorten: u16,
    /// Planners only (`plan`, `bench`; the other commands steer toward their
    /// own goals): refine only the steer calls toward the planner's goal
    /// (s3f-core's `PolicySteer::refine_only_toward`), not those toward
    /// random samples.
    #[arg(long)]
    refine_goal_only: bool,
    /// Another model blob steered beside the main one, an ensemble
    /// (repeatable, at most 5; each applies to the robot it is for): every
    /// model's candidates are cut and compared by the main model's reward
    /// and the best kept (s3f-core's `rollout_ensemble_in`).
    #[arg(long)]
    ensemble: Vec<PathBuf>,
}

impl RolloutArgs {
    /// The refinement settings, refused with a clear error when unusable.
    fn refine_settings(&self) -> Result<s3f_core::steer::refine::RefineSettings> {
        let s = s3f_core::steer::refine::RefineSettings {
            iterations: self.refine,
            tolerance: self.refine_tolerance,
            shorten: self.refine_shorten,
        };
        s.validate()
            .map_err(|e| anyhow::anyhow!("--refine-tolerance must be positive ({e})"))?;
        Ok(s)
    }

    /// The `--ensemble` blobs for `robot`, read; refuses a blob that is for
    /// none of `robots` (the robots the command steers).
    pub(crate) fn ensemble_for(
        &self,
        robot: RobotKind,
        robots: &[RobotKind],
    ) -> Result<Vec<Vec<u8>>> {
        let mut out = Vec::new();
        for p in &self.ensemble {
            let blob =
                std::fs::read(p).with_context(|| format!("cannot read model {}", p.display()))?;
            let of = host_tools::steering::blob_robot(&blob)
                .with_context(|| format!("ensemble model {}", p.display()))?;
            anyhow::ensure!(
                robots.iter().any(|r| r.to_string() == of),
                "ensemble model {} is for {of}, which this command does not steer",
                p.display()
            );
            if of == robot.to_string() {
                out.push(blob);
            }
        }
        Ok(out)
    }

    /// Steering options in the given arithmetic.
    pub(crate) fn options(&self, fixed_point: bool) -> Result<host_tools::steering::Options> {
        anyhow::ensure!(
            !self.refine_goal_only || self.refine > 0,
            "--refine-goal-only needs refinement (--refine N)"
        );
        Ok(host_tools::steering::Options {
            fixed_point,
            bounded: !self.unbounded,
            lookahead: self.lookahead,
            retarget: self.retarget,
            symmetric: !self.no_symmetric,
            reversed: self.reversed,
            refine: self.refine_settings()?,
            refine_goal_only: self.refine_goal_only,
        })
    }
}

pub fn cmd_steer(a: SteerArgs) -> Result<()> {
    let blob = std::fs::read(&a.model)
        .with_context(|| format!("cannot read model {}", a.model.display()))?;
    host_tools::steering::check_blob(a.robot, &blob)
        .with_context(|| format!("model {}", a.model.display()))?;
    let text = std::fs::read_to_string(&a.pairs)
        .with_context(|| format!("cannot read {}", a.pairs.display()))?;
    let pairs = host_tools::pairs::parse_pairs(&text, a.robot, &a.pairs.display().to_string())?;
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
    #[arg(long, default_value_t = host_tools::dagger::DaggerSettings::default().count)]
    count: u64,
    /// Seed of those pairs (keep it apart from the training and evaluation seeds).
    #[arg(long, default_value_t = host_tools::dagger::DaggerSettings::default().seed)]
    seed: u64,
    /// States drawn per rollout.
    #[arg(long, default_value_t = host_tools::dagger::DaggerSettings::default().per_rollout)]
    per_rollout: usize,
    /// Pairs file to write (for `s3f dataset --pairs`).
    #[arg(long)]
    out: PathBuf,
    /// Use the fixed-point network.
    #[arg(long)]
    fixed_point: bool,
    /// Worker threads (default: all cores).
    #[arg(long)]
    threads: Option<usize>,
    #[command(flatten)]
    rollout: RolloutArgs,
}

/// `s3f dagger`: states the policy's own rollouts visit, paired with their
/// goals, as a pairs file for the NLP to label.
pub fn cmd_dagger(a: DaggerArgs) -> Result<()> {
    let blob = std::fs::read(&a.model)
        .with_context(|| format!("cannot read model {}", a.model.display()))?;
    host_tools::steering::check_blob(a.robot, &blob)
        .with_context(|| format!("model {}", a.model.display()))?;
    anyhow::ensure!(a.per_rollout > 0, "--per-rollout must be at least 1");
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
