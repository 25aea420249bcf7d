//! Training S3F's policy by state supervision (paper, "Learning the
//! Policy"), and the control-supervised ablation.
//!
//! Data path: dataset shards → [`samples`] (G*(t), goal, G*(t + tau),
//! tau-averaged control) → inputs encoded exactly as s3f-core encodes them
//! onboard, normalised by training-set mean and standard deviation →
//! mini-batch Adam on [`net::Net`] with the [`loss`] gradients. After every
//! epoch the network is exported to a blob and rolled out *through
//! s3f-core* on held-out trajectories (the validation split); the blob kept
//! is the epoch with the best validation steering, and alpha, beta and mu
//! of the reward are then chosen on the same validation rollouts.
//!
//! Determinism: every random draw comes from the seed; gradients are summed
//! over fixed chunks of a batch in a fixed order, so the thread count does
//! not change the result.

pub mod export;
pub mod loss;
pub mod net;
pub mod samples;

mod checkpoint;

use crate::dataset::{files_in, read_log, Entry};
use crate::steering;
use anyhow::{bail, ensure, Context, Result};
use checkpoint::{load_checkpoint, save_checkpoint, Checkpoint};
use indicatif::{ProgressBar, ProgressStyle};
use loss::{Loss, Supervise};
use net::{Adam, Net};
use rayon::prelude::*;
use s3f_core::integrate::Propagator;
use s3f_core::mlp::MAX_INPUTS;
use s3f_core::policy::{encode_as, input_len, MlpPolicy};
use s3f_core::rng::Rng;
use s3f_core::robot::Dynamics;
use s3f_core::space::{distance, validate_state};
use s3f_core::steer::{cut, SteerSettings, Steering};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Training settings (`s3f train` flags).
#[derive(Clone, Debug)]
pub struct TrainSettings {
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Passes over the training samples.
    pub epochs: usize,
    /// Samples per Adam step.
    pub batch: usize,
    /// Initial learning rate (cosine decay to `lr_final`).
    pub lr: f32,
    /// Final learning rate.
    pub lr_final: f32,
    /// Decoupled weight decay (AdamW), 0 for none.
    pub weight_decay: f32,
    /// Sample times drawn per trajectory.
    pub samples_per_traj: usize,
    /// Fraction of samples whose goal is a later state of their trajectory
    /// (see `samples`), 0 for the paper's x_f only.
    pub subgoal: f64,
    /// Draw fresh sample times (and sub-goals) every epoch instead of once.
    pub resample: bool,
    /// Perturbation of the sampled states (metric units), 0 for none.
    pub state_noise: f64,
    /// Weigh training samples by `1 / (d + near_goal)`, d their metric
    /// distance to their goal (mean weight 1), to buy precision at the end
    /// of a connection; `None` for equal weights.
    pub near_goal: Option<f64>,
    /// Add every training trajectory's images under the robot's symmetries
    /// (`Dynamics::SYMMETRIES`) to the training set.
    pub symmetries: bool,
    /// Fraction of trajectories held out (by pair index).
    pub val_fraction: f64,
    /// Held-out trajectories rolled out after each epoch (at most).
    pub val_queries: usize,
    /// Seed of initialisation, sampling and shuffling.
    pub seed: u64,
    /// State (S3F) or control (ablation) supervision, or both.
    pub supervise: Supervise,
    /// Weight of the control term under `Supervise::Both`.
    pub control_weight: f64,
    /// Weight of the penalty on one-step predictions past the velocity and
    /// rate bounds (see `loss`), 0 for none.
    pub bound_weight: f64,
    /// Input encoding (see `s3f_core::policy`).
    pub encoding: u8,
    /// Policy step and its RK4 sub-steps.
    pub prop: Propagator,
    /// Rollout length (alpha, beta, mu are tuned after training).
    pub steps: u16,
    /// Width of the exported fixed-point weights: int16 by default, which
    /// on the 1500 evaluation queries changed 2-7 times fewer outcomes
    /// between f32 and fixed point than int8 (models/README.md), for 20 %
    /// more blob.
    pub weight_bits: s3f_core::mlp::WeightBits,
    /// Tune alpha, beta, mu on the validation rollouts.
    pub tune_reward: bool,
    /// Tune them on the steering as deployed by default: the policy and its
    /// symmetric images, the best reward kept (s3f-core's
    /// `SteerSettings::symmetric`), instead of the policy's single rollout
    /// (how the shipped models were tuned). Not in the fingerprint: it acts
    /// after the last epoch, so a finished run resumed with it only retunes.
    pub tune_symmetric: bool,
    /// Stop (as if killed) after this many epochs of the run, checkpoint
    /// written; for testing resumption.
    pub stop_after: Option<usize>,
    /// Start from this model blob's f32 network (same robot, encoding and
    /// widths) instead of random weights: new data for a shipped model
    /// without relearning what it knows ([`init_net`]).
    pub init: Option<PathBuf>,
}

impl TrainSettings {
    /// The paper's sizes: two hidden layers of 256 (three for the quadrotor).
    pub fn for_robot(nx: usize) -> Self {
        Self {
            hidden: if nx >= 12 {
                vec![256, 256, 256]
            } else {
                vec![256, 256]
            },
            epochs: 40,
            batch: 256,
            lr: 1e-3,
            lr_final: 2e-5,
            weight_decay: 0.0,
            samples_per_traj: 64,
            subgoal: 0.0,
            resample: false,
            state_noise: 0.0,
            symmetries: false,
            near_goal: None,
            val_fraction: 0.1,
            val_queries: 300,
            seed: 0,
            supervise: Supervise::State,
            control_weight: 0.1,
            bound_weight: 0.0,
            encoding: s3f_core::policy::ENCODING,
            prop: Propagator::default(),
            steps: SteerSettings::default().steps,
            weight_bits: s3f_core::mlp::WeightBits::I16,
            tune_reward: true,
            tune_symmetric: false,
            stop_after: None,
            init: None,
        }
    }

    /// Everything that must match for a checkpoint to be resumed.
    fn fingerprint(&self, robot: &str, data: &str) -> String {
        format!(
            "{robot}|{data}|{:?}|{:?}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}|{}",
            self.hidden,
            self.near_goal,
            self.symmetries,
            self.supervise.weights(self.control_weight).1,
            self.state_noise,
            self.subgoal,
            self.resample,
            self.weight_decay,
            self.epochs,
            self.batch,
            self.lr,
            self.lr_final,
            self.samples_per_traj,
            self.val_fraction,
            self.seed,
            self.supervise.name(),
            self.encoding,
            self.prop.tau
        ) + &if self.bound_weight != 0.0 {
            format!("|bw{}", self.bound_weight)
        } else {
            String::new()
        } + &self
            .init
            .as_ref()
            .map_or(String::new(), |p| format!("|init{}", p.display()))
    }
}

/// The f32 network of the model blob `path` as a starting point, its first
/// layer re-expressed for the normalisation `mean`, `scale` of this run's
/// inputs, so that it computes the blob's function of the raw inputs
/// exactly: with x_old = (r - m_old) s_old and r = x / s + m,
/// W x_old + b = (W s_old / s) x + b + W (m - m_old) s_old.
pub fn init_net(
    path: &Path,
    robot: &str,
    encoding: u8,
    widths: &[usize],
    (mean, scale): (&[f32], &[f32]),
) -> Result<Net> {
    use s3f_core::model::{checked_body, decode_body};
    let blob =
        std::fs::read(path).with_context(|| format!("cannot read model {}", path.display()))?;
    let bad = |e: s3f_core::model::ModelError| anyhow::anyhow!("{}: {e}", path.display());
    let (version, body) = checked_body(&blob).map_err(bad)?;
    let (h, _) = decode_body(version, body).map_err(bad)?;
    ensure!(
        h.robot == robot && h.encoding == encoding,
        "{} is a {} model of input encoding {}, not {robot} of encoding {encoding}",
        path.display(),
        h.robot,
        h.encoding
    );
    let w: Vec<usize> = h.widths.iter().map(|&w| w as usize).collect();
    ensure!(
        w == widths,
        "{} has layers {w:?}, this run {widths:?} (set --hidden to match)",
        path.display()
    );
    ensure!(
        !h.f32_weights.is_empty(),
        "{} is fixed-point only: start from its f32 blob",
        path.display()
    );
    let mut params = export::f32_layers(&w, h.f32_weights)
        .with_context(|| format!("{}: malformed f32 layers", path.display()))?;
    let n_in = w[0];
    let (wt, b) = params[0].split_at_mut(n_in * w[1]);
    for (o, row) in wt.chunks_exact_mut(n_in).enumerate() {
        for (i, v) in row.iter_mut().enumerate() {
            let (m0, s0) = (h.input_mean[i], h.input_scale[i]);
            b[o] += *v * (mean[i] - m0) * s0;
            *v *= s0 / scale[i];
        }
    }
    Ok(Net { widths: w, params })
}

/// Validation steering figures of one model.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SteerScore {
    /// Fraction of queries with d_f / d_s <= 0.1.
    pub reach: f64,
    /// Fraction with cost below 1.25 x the optimum.
    pub cost: f64,
}

impl SteerScore {
    fn key(&self) -> f64 {
        self.reach.min(self.cost) + 1e-3 * (self.reach + self.cost)
    }
}

/// What `train` returns.
#[derive(Clone, Debug)]
pub struct Trained {
    /// The blob written.
    pub blob: Vec<u8>,
    /// Validation score of the kept blob (after reward tuning).
    pub score: SteerScore,
    /// Epoch kept (1-based).
    pub epoch: usize,
    /// Training trajectories (solved, not counting symmetric images) and
    /// samples per epoch.
    pub train_size: (usize, usize),
    /// Symmetric images added to the training trajectories.
    pub images: usize,
    /// Validation trajectories.
    pub val_size: usize,
    /// Wall time, seconds (this run; a resumed run counts its own part).
    pub secs: f64,
    /// The reward settings chosen.
    pub steer: SteerSettings,
}

struct Data {
    inputs: Vec<f32>,
    /// Per-sample loss weights (empty: all 1).
    weight: Vec<f64>,
    x: Vec<f64>,
    target: Vec<f64>,
    u_avg: Vec<f64>,
    n: usize,
}

impl Data {
    /// Samples with their encoded, normalised inputs and loss weights
    /// (empty: all 1).
    fn new(s: samples::Samples, inputs: Vec<f32>, weight: Vec<f64>, nx: usize) -> Self {
        Self {
            n: s.len(nx),
            inputs,
            weight,
            x: s.x,
            target: s.target,
            u_avg: s.u_avg,
        }
    }
}

fn encode_all<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    s: &samples::Samples,
    encoding: u8,
    n_in: usize,
) -> Vec<f32> {
    let n = s.len(NX);
    let mut out = Vec::with_capacity(n * n_in);
    let mut buf = [0.0f32; MAX_INPUTS];
    for k in 0..n {
        let x: [f32; NX] = core::array::from_fn(|i| s.x[k * NX + i] as f32);
        let g: [f32; NX] = core::array::from_fn(|i| s.goal[k * NX + i] as f32);
        let m = encode_as::<D, NX, NU>(encoding, &x, &g, &mut buf);
        debug_assert_eq!(m, n_in);
        out.extend_from_slice(&buf[..n_in]);
    }
    out
}

/// Every entry of a dataset folder, and the reader's warnings about
/// damaged records it skipped.
pub struct Dataset {
    /// Entries, one per (seed, index) pair, in file order.
    pub entries: Vec<Entry>,
    /// One warning per file with damaged stretches.
    pub warnings: Vec<String>,
}

/// Read every shard of `dir` for `robot`.
pub fn read_dataset(dir: &Path, robot: &str) -> Result<Dataset> {
    let files = files_in(dir)?;
    ensure!(!files.is_empty(), "no dataset files in {}", dir.display());
    let mut all = Vec::new();
    let mut warnings = Vec::new();
    let mut seen = std::collections::HashSet::new();
    for f in files {
        let log = read_log(&f)?;
        ensure!(
            log.header.robot == robot,
            "{} holds {} trajectories, not {robot}",
            f.display(),
            log.header.robot
        );
        warnings.extend(log.warning(&f));
        for e in log.entries {
            if seen.insert((log.header.seed, e.index())) {
                all.push(e);
            }
        }
    }
    Ok(Dataset {
        entries: all,
        warnings,
    })
}

/// [`read_dataset`]'s entries, its warnings printed to stderr.
fn read_dataset_warning(dir: &Path, robot: &str) -> Result<Vec<Entry>> {
    let d = read_dataset(dir, robot)?;
    for w in &d.warnings {
        eprintln!("warning: {w}");
    }
    Ok(d.entries)
}

/// A validation query in the onboard number type.
struct ValQuery<const NX: usize> {
    start: [f32; NX],
    goal: [f32; NX],
    tf: f64,
}

/// Full rollouts of the validation queries by the policy and, with
/// `symmetric`, by its images under the robot's time-preserving symmetries
/// (s3f-core's `steer::Conjugate`): per query, one distance sequence per
/// candidate, the policy's first.
fn val_candidates<D: Dynamics<NX, NU> + Send + Sync, const NX: usize, const NU: usize>(
    robot: D,
    blob: &[u8],
    queries: &[ValQuery<NX>],
    prop: &Propagator,
    steps: usize,
    symmetric: bool,
) -> Result<Vec<Vec<Vec<f32>>>> {
    let m = steering::load::<D, NX, NU>(blob)?;
    queries
        .par_iter()
        .map(|q| {
            let mut p = MlpPolicy::new(robot, &m, false).map_err(|e| anyhow::anyhow!("{e}"))?;
            // The policy as trained, without the carrot: it is judged on
            // its own turns (and the training's choices, the epoch and the
            // reward, are those of before the carrot).
            let st = Steering {
                robot,
                prop: *prop,
                settings: SteerSettings {
                    carrot: f32::INFINITY,
                    ..SteerSettings::default()
                },
            };
            let mut out = vec![steering::distances(&st, &mut p, steps, &q.start, &q.goal)];
            let images = D::SYMMETRIES
                .iter()
                .filter(|m| symmetric && !m.reverses_time);
            for sym in images {
                let mut c = s3f_core::steer::Conjugate::<D, _, NX, NU>::new(&mut p, sym);
                out.push(steering::distances(&st, &mut c, steps, &q.start, &q.goal));
            }
            Ok(out)
        })
        .collect()
}

/// Score candidate rollouts under reward settings `s`: per query the
/// candidate whose cut has the best reward (the first on ties), as the
/// onboard steering keeps it.
fn score_candidates<const NX: usize>(
    c: &[Vec<Vec<f32>>],
    queries: &[ValQuery<NX>],
    ds: &[f32],
    tau: f32,
    s: &SteerSettings,
) -> SteerScore {
    let kept: Vec<Vec<f32>> = c
        .iter()
        .zip(ds)
        .map(|(cands, &dsq)| {
            let mut best: Option<(f32, &Vec<f32>)> = None;
            for d in cands {
                let r = cut(s, dsq, tau, d.iter().copied()).reward;
                if best.is_none_or(|(b, _)| r > b) {
                    best = Some((r, d));
                }
            }
            best.map(|(_, d)| d.clone()).unwrap_or_default()
        })
        .collect();
    score(&kept, queries, ds, tau, s)
}

/// The validation queries of `records` (at most `max`; states outside the
/// robot's bounds dropped) in the onboard number type, and their start-goal
/// distances.
fn val_queries<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    records: &[&crate::dataset::Record],
    max: usize,
) -> (Vec<ValQuery<NX>>, Vec<f32>) {
    let queries: Vec<ValQuery<NX>> = samples::queries::<NX>(records)
        .into_iter()
        .filter_map(|q| {
            let a: [f32; NX] = core::array::from_fn(|i| q.start[i] as f32);
            let b: [f32; NX] = core::array::from_fn(|i| q.goal[i] as f32);
            Some(ValQuery {
                start: validate_state(robot, &a).ok()?,
                goal: validate_state(robot, &b).ok()?,
                tf: q.tf,
            })
        })
        .take(max)
        .collect();
    let ds = queries
        .iter()
        .map(|q| distance(robot, &q.start, &q.goal))
        .collect();
    (queries, ds)
}

/// The reward settings (alpha, beta, mu over a fixed grid, the rest from
/// `base`) under which the candidates `c` score best, and that score;
/// `base` itself wins ties, so a model already at its best is left as it is.
fn tune_grid<const NX: usize>(
    c: &[Vec<Vec<f32>>],
    queries: &[ValQuery<NX>],
    ds: &[f32],
    tau: f32,
    base: SteerSettings,
) -> (SteerSettings, SteerScore) {
    let mut steer = base;
    let mut best = score_candidates(c, queries, ds, tau, &base);
    for alpha in [2.0f32, 5.0, 10.0, 20.0, 40.0, 80.0] {
        for beta in [0.0f32, 2.0, 5.0, 10.0, 20.0] {
            for mu in [0.05f32, 0.1, 0.2, 0.3, 0.5] {
                let st = SteerSettings {
                    alpha,
                    beta,
                    mu,
                    ..base
                };
                let sc = score_candidates(c, queries, ds, tau, &st);
                if sc.key() > best.key() {
                    best = sc;
                    steer = st;
                }
            }
        }
    }
    (steer, best)
}

/// What [`retune`] returns.
#[derive(Clone, Debug)]
pub struct Retuned {
    /// The blob with the new reward settings (weights byte for byte kept).
    pub blob: Vec<u8>,
    /// The model's own reward settings.
    pub base: SteerSettings,
    /// Their score on the queries.
    pub before: SteerScore,
    /// Score of the chosen settings.
    pub after: SteerScore,
    /// The chosen settings.
    pub steer: SteerSettings,
    /// Queries scored.
    pub queries: usize,
}

/// Choose a trained model's reward settings (alpha, beta, mu) anew on the
/// trajectories in `data`, which should be ones the model was not trained
/// on, steering as deployed (`symmetric`: the policy and its images, the
/// best reward kept; with `ensemble`, those models' candidates after its
/// own, all cut by its reward). For a model whose checkpoint is gone, or
/// whose reward was tuned on another steering; the network is untouched.
/// With `reward` (alpha, beta, mu) those settings are written instead of
/// the grid's choice (e.g. an earlier model's reward on a retrained
/// network), and scored on the same queries beside the model's own.
pub fn retune<D: Dynamics<NX, NU> + Send + Sync, const NX: usize, const NU: usize>(
    robot: D,
    blob: &[u8],
    ensemble: &[Vec<u8>],
    data: &Path,
    max_queries: usize,
    symmetric: bool,
    reward: Option<(f32, f32, f32)>,
) -> Result<Retuned> {
    // The members are checked against the model (robot, integration step).
    let ms = steering::load_models::<D, NX, NU>(blob, ensemble)?;
    let (prop, base) = (ms.main.header.propagator(), ms.main.header.steer_settings());
    let entries = read_dataset_warning(data, D::NAME)?;
    let records: Vec<&crate::dataset::Record> = entries
        .iter()
        .filter_map(|e| match e {
            Entry::Optimum(r) => Some(r),
            _ => None,
        })
        .collect();
    let (queries, ds) = val_queries(&robot, &records, max_queries);
    ensure!(
        !queries.is_empty(),
        "{} holds no converged {} trajectory within the state bounds",
        data.display(),
        D::NAME
    );
    let steps = base.steps as usize;
    let mut c = val_candidates::<D, NX, NU>(robot, blob, &queries, &prop, steps, symmetric)?;
    // An ensemble's members after the main model's candidates, as onboard.
    for other in ensemble {
        let more = val_candidates::<D, NX, NU>(robot, other, &queries, &prop, steps, symmetric)?;
        for (q, m) in c.iter_mut().zip(more) {
            q.extend(m);
        }
    }
    let before = score_candidates(&c, &queries, &ds, prop.tau, &base);
    let (steer, after) = match reward {
        Some((alpha, beta, mu)) => {
            let st = SteerSettings {
                alpha,
                beta,
                mu,
                ..base
            };
            st.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
            (st, score_candidates(&c, &queries, &ds, prop.tau, &st))
        }
        None => tune_grid(&c, &queries, &ds, prop.tau, base),
    };
    Ok(Retuned {
        blob: export::with_reward(blob, &steer)?,
        base,
        before,
        after,
        steer,
        queries: queries.len(),
    })
}

/// Score rollouts under reward settings `s`.
fn score<const NX: usize>(
    d: &[Vec<f32>],
    queries: &[ValQuery<NX>],
    ds: &[f32],
    tau: f32,
    s: &SteerSettings,
) -> SteerScore {
    let (mut reach, mut cost) = (0usize, 0usize);
    for ((dq, q), &dsq) in d.iter().zip(queries).zip(ds) {
        let k = cut(s, dsq, tau, dq.iter().copied()).steps;
        let df = if k == 0 { dsq } else { dq[k - 1] };
        if df <= 0.1 * dsq {
            reach += 1;
        }
        if (k as f64 * tau as f64) <= 1.25 * q.tf {
            cost += 1;
        }
    }
    let n = queries.len().max(1) as f64;
    SteerScore {
        reach: reach as f64 / n,
        cost: cost as f64 / n,
    }
}

/// Train a policy for robot `D` on the dataset in `data`; write the blob to
/// `out`, a checkpoint to `out.ckpt` after each epoch, and a per-epoch log to
/// `out.train.csv`. With `resume`, continue from the checkpoint.
pub fn train<D: Dynamics<NX, NU> + Send + Sync, const NX: usize, const NU: usize>(
    robot: D,
    data: &Path,
    out: &Path,
    s: &TrainSettings,
    resume: bool,
) -> Result<Trained> {
    let t0 = Instant::now();
    let n_in = input_len::<D, NX, NU>(s.encoding)
        .with_context(|| format!("input encoding {} is unknown for {}", s.encoding, D::NAME))?;
    ensure!(
        s.batch > 0 && s.epochs > 0,
        "batch and epochs must be positive"
    );
    ensure!(
        s.hidden
            .iter()
            .all(|&h| (1..=s3f_core::mlp::MAX_WIDTH).contains(&h))
            && s.hidden.len() < s3f_core::mlp::MAX_LAYERS,
        "hidden widths must be 1..={} and at most {} layers",
        s3f_core::mlp::MAX_WIDTH,
        s3f_core::mlp::MAX_LAYERS - 1
    );
    let entries = read_dataset_warning(data, D::NAME)?;
    let (mut tr, va) = samples::split(&entries, s.val_fraction);
    let images = if s.symmetries {
        samples::images::<D, NX, NU>(&tr)
    } else {
        Vec::new()
    };
    ensure!(
        tr.len() >= 10,
        "{} has {} converged training trajectories; at least 10 are needed",
        data.display(),
        tr.len()
    );
    ensure!(
        !va.is_empty(),
        "no validation trajectories (raise --val-fraction or the dataset)"
    );
    let originals = tr.len();
    tr.extend(images.iter());
    let tau = s.prop.tau as f64;
    let substeps = s.prop.substeps as usize;
    let sampling = samples::Sampling {
        tau,
        per_traj: s.samples_per_traj,
        subgoal: s.subgoal,
        noise: s.state_noise,
        seed: s.seed,
    };
    sampling.validate()?;
    ensure!(
        s.bound_weight.is_finite() && s.bound_weight >= 0.0,
        "the bound weight must be finite and non-negative"
    );
    ensure!(
        s.near_goal.is_none_or(|d| d.is_finite() && d > 0.0),
        "the near-goal offset must be finite and positive"
    );
    ensure!(
        s.control_weight.is_finite() && s.control_weight >= 0.0,
        "the control weight must be finite and non-negative"
    );
    let draw = |seed: u64| {
        samples::build::<D, NX, NU>(robot, &tr, &samples::Sampling { seed, ..sampling })
    };
    let train_s = draw(s.seed);
    // Validation keeps the real task: the trajectory's own goal.
    let val_sampling = samples::Sampling {
        tau,
        per_traj: 16,
        seed: s.seed ^ 1,
        ..samples::Sampling::default()
    };
    let val_s = samples::build::<D, NX, NU>(robot, &va, &val_sampling);
    let mut tr_in = encode_all::<D, NX, NU>(&train_s, s.encoding, n_in);
    let mut va_in = encode_all::<D, NX, NU>(&val_s, s.encoding, n_in);
    let n = train_s.len(NX);
    // Normalisation from the training inputs.
    let mut mean = vec![0.0f64; n_in];
    let mut var = vec![0.0f64; n_in];
    for r in tr_in.chunks_exact(n_in) {
        for i in 0..n_in {
            mean[i] += r[i] as f64 / n as f64;
        }
    }
    for r in tr_in.chunks_exact(n_in) {
        for i in 0..n_in {
            var[i] += (r[i] as f64 - mean[i]).powi(2) / n as f64;
        }
    }
    let mean: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
    let scale: Vec<f32> = var
        .iter()
        .map(|&v| {
            if v > 1e-12 {
                (1.0 / v.sqrt()) as f32
            } else {
                1.0
            }
        })
        .collect();
    let normalise = |buf: &mut Vec<f32>| {
        for r in buf.chunks_exact_mut(n_in) {
            for i in 0..n_in {
                r[i] = (r[i] - mean[i]) * scale[i];
            }
        }
    };
    normalise(&mut tr_in);
    normalise(&mut va_in);
    let weigh = |d: &samples::Samples| match s.near_goal {
        Some(d0) => samples::near_goal_weights::<D, NX, NU>(robot, d, d0),
        None => Vec::new(),
    };
    let w0 = weigh(&train_s);
    let mut train = Data::new(train_s, tr_in, w0, NX);
    let val = Data::new(val_s, va_in, Vec::new(), NX);
    let (queries, ds) = val_queries(&robot, &va, s.val_queries);

    let mut widths = vec![n_in];
    widths.extend(&s.hidden);
    widths.push(NU);
    let fp = s.fingerprint(D::NAME, &format!("{}:{}", data.display(), entries.len()));
    let ckpt_path = PathBuf::from(format!("{}.ckpt", out.display()));
    let mut ck = if resume && ckpt_path.exists() {
        let c = load_checkpoint(&ckpt_path, &fp, &widths, s.epochs)?;
        eprintln!(
            "resuming from {} after epoch {}",
            ckpt_path.display(),
            c.epoch
        );
        c
    } else {
        if ckpt_path.exists() && !resume {
            bail!(
                "{} exists: pass --resume to continue it, or remove it",
                ckpt_path.display()
            );
        }
        let net = match &s.init {
            Some(p) => init_net(p, D::NAME, s.encoding, &widths, (&mean, &scale))?,
            None => Net::new(&widths, s.seed),
        };
        let adam = Adam::new(&net);
        Checkpoint {
            epoch: 0,
            net,
            adam,
            best: None,
        }
    };
    let info = |st: SteerSettings| export::BlobInfo {
        robot: D::NAME,
        encoding: s.encoding,
        mean: &mean,
        scale: &scale,
        tau: s.prop.tau,
        substeps: s.prop.substeps,
        steer: st,
        weight_bits: s.weight_bits,
    };
    let base_steer = SteerSettings {
        steps: s.steps,
        ..SteerSettings::default()
    };
    base_steer.validate().map_err(|e| anyhow::anyhow!("{e}"))?;
    let log_path = PathBuf::from(format!("{}.train.csv", out.display()));
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("cannot write {}", log_path.display()))?;
    if ck.epoch == 0 {
        log.set_len(0)?;
        writeln!(log, "epoch,train_loss,val_loss,val_reach,val_cost,seconds")?;
    }
    let batches = n.div_ceil(s.batch);
    let total = s.epochs * batches;
    let bar = ProgressBar::new(total as u64).with_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:30}] epoch {msg} ({eta} left)")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_position((ck.epoch * batches) as u64);
    const CHUNK: usize = 64;
    let lf = LossFn {
        loss: Loss {
            robot: &robot,
            weights: s.supervise.weights(s.control_weight),
            bound_weight: s.bound_weight,
            tau,
            substeps,
        },
        n_in,
    };
    let first_epoch = ck.epoch;
    while ck.epoch < s.epochs {
        if s.stop_after.is_some_and(|k| ck.epoch - first_epoch >= k) {
            bail!(
                "stopped after {} epochs as asked (--stop-after); resume with --resume",
                ck.epoch - first_epoch
            );
        }
        let epoch = ck.epoch;
        if s.resample && epoch > 0 {
            // A function of the epoch alone, so a resumed run draws the same.
            let fresh = draw(s.seed ^ (epoch as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let mut inputs = encode_all::<D, NX, NU>(&fresh, s.encoding, n_in);
            normalise(&mut inputs);
            ensure!(fresh.len(NX) == n, "resampling changed the sample count");
            let w = weigh(&fresh);
            train = Data::new(fresh, inputs, w, NX);
        }
        let mut order: Vec<usize> = (0..n).collect();
        let mut rng = Rng::new(s.seed.wrapping_add(1 + epoch as u64));
        for i in (1..n).rev() {
            let j = rng.below(i as u32 + 1) as usize;
            order.swap(i, j);
        }
        let mut loss_sum = 0.0;
        for (b, idx) in order.chunks(s.batch).enumerate() {
            let step = (epoch * batches + b) as f32 / total as f32;
            let lr = s.lr_final
                + 0.5 * (s.lr - s.lr_final) * (1.0 + (std::f32::consts::PI * step).cos());
            let parts: Vec<(f64, Vec<Vec<f32>>)> = idx
                .par_chunks(CHUNK)
                .map(|rows| lf.grad::<NX, NU>(&ck.net, &train, rows))
                .collect();
            let mut grads = parts[0].1.clone();
            let mut l = parts[0].0;
            for (pl, pg) in &parts[1..] {
                l += pl;
                for (g, h) in grads.iter_mut().zip(pg) {
                    for (a, b) in g.iter_mut().zip(h) {
                        *a += b;
                    }
                }
            }
            let inv = 1.0 / idx.len() as f32;
            grads
                .iter_mut()
                .for_each(|g| g.iter_mut().for_each(|v| *v *= inv));
            ck.adam.step(&mut ck.net, &grads, lr, s.weight_decay);
            loss_sum += l;
            bar.inc(1);
            bar.set_message(format!(
                "{}/{} loss {:.4}",
                epoch + 1,
                s.epochs,
                l / idx.len() as f64
            ));
        }
        let train_loss = loss_sum / n as f64;
        let all: Vec<usize> = (0..val.n).collect();
        let val_loss: f64 = all
            .par_chunks(CHUNK)
            .map(|rows| lf.loss::<NX, NU>(&ck.net, &val, rows))
            .sum::<f64>()
            / val.n.max(1) as f64;
        let b = export::blob(&ck.net, &info(base_steer))?;
        let d: Vec<Vec<f32>> =
            val_candidates::<D, NX, NU>(robot, &b, &queries, &s.prop, s.steps as usize, false)?
                .into_iter()
                .map(|mut c| c.swap_remove(0))
                .collect();
        let sc = score(&d, &queries, &ds, s.prop.tau, &base_steer);
        ck.epoch += 1;
        if ck.best.as_ref().is_none_or(|(_, k, _)| sc.key() > *k) {
            ck.best = Some((ck.epoch, sc.key(), ck.net.clone()));
        }
        writeln!(
            log,
            "{},{train_loss:.6},{val_loss:.6},{:.4},{:.4},{:.1}",
            ck.epoch,
            sc.reach,
            sc.cost,
            t0.elapsed().as_secs_f64()
        )?;
        bar.println(format!(
            "epoch {:>3}: train loss {train_loss:.5}, val loss {val_loss:.5}, val steering: reach {:.1}%, cost {:.1}%",
            ck.epoch,
            100.0 * sc.reach,
            100.0 * sc.cost
        ));
        save_checkpoint(&ckpt_path, &fp, &ck)?;
    }
    bar.finish_and_clear();
    let (best_epoch, _, best) = ck.best.clone().context("no epoch was trained")?;
    // Reward settings: a grid over alpha, beta, mu on the validation rollouts.
    let b = export::blob(&best, &info(base_steer))?;
    let d = val_candidates::<D, NX, NU>(
        robot,
        &b,
        &queries,
        &s.prop,
        s.steps as usize,
        s.tune_symmetric,
    )?;
    let (steer, best_score) = if s.tune_reward {
        tune_grid(&d, &queries, &ds, s.prop.tau, base_steer)
    } else {
        let sc = score_candidates(&d, &queries, &ds, s.prop.tau, &base_steer);
        (base_steer, sc)
    };
    let blob = export::blob(&best, &info(steer))?;
    if let Some(dir) = out.parent() {
        if !dir.as_os_str().is_empty() {
            std::fs::create_dir_all(dir)?;
        }
    }
    crate::io::atomic_write(out, &blob)
        .with_context(|| format!("cannot write {}", out.display()))?;
    Ok(Trained {
        blob,
        score: best_score,
        epoch: best_epoch,
        train_size: (originals, n),
        images: images.len(),
        val_size: va.len(),
        secs: t0.elapsed().as_secs_f64(),
        steer,
    })
}

/// The loss of every sample (s3f's [`Loss`]) over encoded batches of
/// `n_in` inputs.
struct LossFn<'r, D> {
    loss: Loss<'r, D>,
    n_in: usize,
}

impl<D> LossFn<'_, D> {
    /// Loss sum over `rows`, the forward pass, and the loss gradient with
    /// respect to the outputs.
    fn forward<const NX: usize, const NU: usize>(
        &self,
        net: &Net,
        data: &Data,
        rows: &[usize],
    ) -> (f64, net::Activations, Vec<f32>)
    where
        D: Dynamics<NX, NU>,
    {
        let n_in = self.n_in;
        let mut x = Vec::with_capacity(rows.len() * n_in);
        for &r in rows {
            x.extend_from_slice(&data.inputs[r * n_in..(r + 1) * n_in]);
        }
        let act = net.forward(&x, rows.len());
        let y = act.a.last().map(Vec::as_slice).unwrap_or(&[]);
        let mut dy = vec![0.0f32; rows.len() * NU];
        let mut loss = 0.0;
        for (j, &r) in rows.iter().enumerate() {
            let xs: [f64; NX] = core::array::from_fn(|i| data.x[r * NX + i]);
            let tg: [f64; NX] = core::array::from_fn(|i| data.target[r * NX + i]);
            let ua: [f64; NU] = core::array::from_fn(|i| data.u_avg[r * NU + i]);
            let w = data.weight.get(r).copied().unwrap_or(1.0);
            let dyj = &mut dy[j * NU..(j + 1) * NU];
            let l = self
                .loss
                .sample(&y[j * NU..(j + 1) * NU], &xs, &tg, &ua, dyj);
            if w != 1.0 {
                dyj.iter_mut().for_each(|d| *d *= w as f32);
            }
            loss += w * l;
        }
        (loss, act, dy)
    }

    /// Loss sum over `rows` (validation: no backward pass).
    fn loss<const NX: usize, const NU: usize>(&self, net: &Net, data: &Data, rows: &[usize]) -> f64
    where
        D: Dynamics<NX, NU>,
    {
        self.forward::<NX, NU>(net, data, rows).0
    }

    /// Loss sum and parameter gradients (not yet averaged) over `rows`.
    fn grad<const NX: usize, const NU: usize>(
        &self,
        net: &Net,
        data: &Data,
        rows: &[usize],
    ) -> (f64, Vec<Vec<f32>>)
    where
        D: Dynamics<NX, NU>,
    {
        let (loss, act, dy) = self.forward::<NX, NU>(net, data, rows);
        (loss, net.backward(&act, &dy))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A warm start computes the blob's function of the raw inputs under
    /// the new normalisation, and refuses a network of other widths.
    #[test]
    fn a_warm_start_keeps_the_blobs_function() {
        let widths = [4, 6, 2];
        let net = Net::new(&widths, 3);
        let (m0, s0) = ([0.5f32, -1.0, 2.0, 0.0], [2.0f32, 0.5, 1.0, 4.0]);
        let blob = export::blob(
            &net,
            &export::BlobInfo {
                robot: "dubins",
                encoding: 1,
                mean: &m0,
                scale: &s0,
                tau: 0.05,
                substeps: 2,
                steer: SteerSettings::default(),
                weight_bits: s3f_core::mlp::WeightBits::I16,
            },
        )
        .unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.s3f");
        std::fs::write(&path, &blob).unwrap();
        let (m1, s1) = ([0.0f32, 1.0, -2.0, 3.0], [1.0f32, 3.0, 0.25, 0.5]);
        let warm = init_net(&path, "dubins", 1, &widths, (&m1, &s1)).unwrap();
        let raw = [0.3f32, -0.7, 1.9, 2.2];
        let norm = |m: &[f32], s: &[f32]| -> Vec<f32> {
            raw.iter()
                .zip(m.iter().zip(s))
                .map(|(r, (m, s))| (r - m) * s)
                .collect()
        };
        let old = net.forward(&norm(&m0, &s0), 1);
        let new = warm.forward(&norm(&m1, &s1), 1);
        let (a, b) = (old.a.last().unwrap(), new.a.last().unwrap());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-5, "{a:?} {b:?}");
        }
        let e = init_net(&path, "dubins", 1, &[4, 5, 2], (&m1, &s1)).unwrap_err();
        assert!(e.to_string().contains("has layers"), "{e}");
        let e = init_net(&path, "trailer", 1, &widths, (&m1, &s1)).unwrap_err();
        assert!(e.to_string().contains("not trailer"), "{e}");
    }

    /// The candidate kept is the one whose cut has the best reward, as
    /// onboard; with one candidate the score is the single rollout's.
    #[test]
    fn candidates_are_scored_by_their_best_reward() {
        let q = [ValQuery::<4> {
            start: [0.0; 4],
            goal: [1.0, 0.0, 0.0, 0.0],
            tf: 1.0,
        }];
        let (ds, tau) = ([1.0f32], 0.1f32);
        let st = SteerSettings {
            alpha: 10.0,
            beta: 5.0,
            mu: 0.05,
            ..SteerSettings::default()
        };
        // A slow near miss and a fast arrival.
        let miss: Vec<f32> = (1..=30).map(|k| 1.0 - 0.02 * k as f32).collect();
        let hit: Vec<f32> = (1..=10).map(|k| 1.0 - 0.1 * k as f32).collect();
        let alone = score_candidates(&[vec![miss.clone()]], &q, &ds, tau, &st);
        assert_eq!(alone, score(std::slice::from_ref(&miss), &q, &ds, tau, &st));
        assert_eq!((alone.reach, alone.cost), (0.0, 0.0));
        let both = score_candidates(&[vec![miss, hit]], &q, &ds, tau, &st);
        assert_eq!((both.reach, both.cost), (1.0, 1.0));
    }
}
