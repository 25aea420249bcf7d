//! Options several commands share: NLP solver settings, planner settings
//! and budgets, how S3F's policy is rolled out, and state values.

use anyhow::{bail, Context, Result};
use clap::Args;
use host_tools::args::{above, at_least, in_half_open, in_range};
use host_tools::collocation::Settings;
use host_tools::robot::RobotKind;
use host_tools::run::{PlannerKind, RunSettings};
use host_tools::with_robot;
use s3f_core::planner::{Near, NearFrom, Propagation, RrtStarSettings, MAX_NEAR};
use s3f_core::robot::Dynamics;
use s3f_core::Real;
use std::path::{Path, PathBuf};
use std::time::Duration;

#[derive(Args, Clone)]
pub struct NlpOpts {
    /// Collocation nodes.
    #[arg(long, default_value_t = Settings::default().nodes, value_parser = at_least(2usize))]
    nodes: usize,
    /// Nodes of the multi-start solves.
    #[arg(long, default_value_t = Settings::default().coarse_nodes, value_parser = at_least(2usize))]
    coarse_nodes: usize,
    /// Noisy guesses beyond the structured ones.
    #[arg(long, default_value_t = Settings::default().noisy_guesses, value_parser = in_range(0usize, 1000))]
    noisy_guesses: usize,
    /// Skip the re-solve at twice the nodes.
    #[arg(long)]
    no_refine_check: bool,
    /// Pull every velocity bound in by this fraction of its half range at
    /// the interior nodes, so optima leave a tracking policy room (0: the
    /// robot's bounds; the dataset header records it).
    #[arg(long, default_value_t = 0.0, value_parser = in_half_open(0.0f64, 0.5))]
    velocity_margin: f64,
    /// A wide search instead of the default multi-start: exactly K guesses
    /// (every structured family, the rest random), the best --refine
    /// distinct coarse solutions refined and the fastest kept.
    #[arg(long, value_parser = in_range(1usize, 1000))]
    starts: Option<usize>,
    /// Coarse solutions refined at full resolution (default: the solver's,
    /// 6 with --starts).
    #[arg(long, value_parser = in_range(1usize, 1000))]
    refine: Option<usize>,
    /// Without the trailer's extra guess families (hitch folding either
    /// way, one-cusp manoeuvres).
    #[arg(long)]
    no_hitch_families: bool,
}

impl NlpOpts {
    /// The wide search's guess count, if asked for.
    pub fn starts(&self) -> Option<usize> {
        self.starts
    }

    /// These settings without the wide search: the default multi-start
    /// (with `--no-hitch-families`, the one before the trailer's extra
    /// families), for pictures beside a wide search.
    pub fn default_settings(&self) -> Settings {
        Self {
            starts: None,
            refine: None,
            ..self.clone()
        }
        .settings()
    }

    pub fn settings(&self) -> Settings {
        let base = match self.starts {
            Some(k) => Settings::wide(k, self.refine.unwrap_or(6)),
            None => Settings {
                refine: self.refine.unwrap_or(Settings::default().refine),
                ..Settings::default()
            },
        };
        Settings {
            nodes: self.nodes,
            coarse_nodes: self.coarse_nodes,
            noisy_guesses: self.noisy_guesses,
            refine_check: !self.no_refine_check,
            velocity_margin: self.velocity_margin,
            hitch_families: base.hitch_families && !self.no_hitch_families,
            ..base
        }
    }
}

#[derive(Args, Clone)]
pub struct PlannerOpts {
    /// Planner seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Seconds per control step (tau).
    #[arg(long, default_value_t = 0.05, value_parser = above(0.0f32))]
    tau: Real,
    /// RK4 sub-steps per control step (collision is checked continuously
    /// through each).
    #[arg(long, default_value_t = 2, value_parser = at_least(1u16))]
    substeps: u16,
    /// Most control steps per random propagation.
    #[arg(long, default_value_t = 10, value_parser = at_least(1u16))]
    max_steps: u16,
    /// Random controls tried per extension (best toward the sample is kept).
    #[arg(long, default_value_t = Propagation::default().control_samples,
          value_parser = at_least(1u16))]
    control_samples: u16,
    /// Probability of sampling the goal.
    #[arg(long, default_value_t = 0.05, value_parser = in_range(0.0f32, 1.0))]
    goal_bias: Real,
    /// SST best-near selection radius (state metric).
    #[arg(long, default_value_t = s3f_core::planner::SstSettings::default().selection_radius,
          value_parser = above(0.0f32))]
    selection_radius: Real,
    /// SST witness pruning radius (state metric).
    #[arg(long, default_value_t = s3f_core::planner::SstSettings::default().pruning_radius,
          value_parser = above(0.0f32))]
    pruning_radius: Real,
    /// Model blob for s3f-rrt* (default: the shipped models/ROBOT-plan.s3f,
    /// else models/ROBOT.s3f).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Run s3f-rrt*'s policy in f32. By default it runs in fixed point, as
    /// the firmware does: the same steering quality (within 0.1 point on
    /// 1500 queries per robot) at 2-3x fewer host cycles per steer call.
    #[arg(long)]
    f32: bool,
    /// Most policy steps per s3f-rrt* steer call.
    #[arg(long, default_value_t = RunSettings::default().steer_steps, value_parser = at_least(1u16))]
    steer_steps: u16,
    /// RRT*s' NearTo order: by the state metric (the paper as first read
    /// here; with --steer-from 32 it steers from every candidate), or by
    /// cost-to-come plus the model's learned cost-to-go to the sample (the
    /// metric's order for a model without one).
    #[arg(long, value_enum, default_value_t = NearArg::Time)]
    near: NearArg,
    /// RRT*s steer from at most this many NearTo candidates, the first in
    /// --near's order [default: the robot's, 2 for the car and the trailer,
    /// 3 for the quadrotor].
    #[arg(long, value_parser = in_range(1usize, MAX_NEAR))]
    steer_from: Option<usize>,
    /// Which near nodes RRT*s' rewiring steers to: all (the paper), those
    /// the admissible time bound says could get cheaper (exact), or those
    /// the learned estimate says could (a heuristic; the bound for a model
    /// without one).
    #[arg(long, value_enum, default_value_t = NearFromArg::Estimate)]
    near_from: NearFromArg,
    /// No informed pruning of samples and NearTo candidates by the time
    /// bounds once a solution exists.
    #[arg(long)]
    no_prune: bool,
    /// RRT*s do not steer each new node to the goal (by default they do
    /// when it is estimated within one steer call's horizon).
    #[arg(long)]
    no_connect_goal: bool,
    /// RRT*s' best-path shortcuts once a solution exists: every this many
    /// iterations re-parent a node of the best path, picked at random,
    /// under an earlier one or a near node when a steer call gets there
    /// more cheaply (0: never). Default: 1 for the car and the trailer, 0
    /// for the quadrotor.
    #[arg(long)]
    shortcut_every: Option<u32>,
    /// RRT*s' best-path waypoint moves once a solution exists: every this
    /// many iterations a node of the best path is replaced by a state drawn
    /// near it when the two steers through it are cheaper and the rest of
    /// the path still reaches the goal (0: never). Default: 1 for the
    /// trailer, 0 for the car and the quadrotor.
    #[arg(long)]
    smooth_every: Option<u32>,
    /// How far a moved waypoint is drawn from the node it replaces (a
    /// metric distance, the standard deviation of a normal).
    #[arg(long, value_parser = above(0.0f32))]
    smooth_sigma: Option<Real>,
    /// S3F-RRT* plans without the model's learned cost-to-go T̂: NearTo in
    /// the metric's order, NearFrom and goal connections by the admissible
    /// time bound (as with a model that has none); for the ablation.
    #[arg(long)]
    no_cost_to_go: bool,
    /// RRT*s search as the paper does (`RrtStarSettings::paper`): NearTo by
    /// the state metric steering from every candidate, rewiring every near
    /// node, no informed pruning, no goal connections (it keeps the
    /// default's partial extension every iteration, for every robot); for
    /// the ablation beside the default search. The flags it sets do not
    /// combine with it.
    #[arg(long, conflicts_with_all = ["near", "steer_from", "near_from", "no_prune", "no_connect_goal", "shortcut_every", "smooth_every", "smooth_sigma"])]
    paper_search: bool,
    #[command(flatten)]
    rollout: RolloutArgs,
}

/// `--near`: NearTo's order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum NearArg {
    /// Cost-to-come plus the estimated time to the sample.
    Time,
    /// The state metric, closest first.
    Metric,
}

/// `--near-from`: which near nodes rewiring steers to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum NearFromArg {
    /// Every near node.
    All,
    /// Those the admissible bound says could get cheaper.
    Bound,
    /// Those the time estimate says could get cheaper.
    Estimate,
}

/// A file shipped in the repository, `rel` (e.g. `models/dubins.s3f`):
/// under the current folder, else under the workspace this binary was
/// built from.
pub fn shipped(rel: &Path) -> Option<PathBuf> {
    [
        rel.to_path_buf(),
        PathBuf::from(env!("CARGO_MANIFEST_DIR"))
            .join("..")
            .join(rel),
    ]
    .into_iter()
    .find(|p| p.exists())
}

/// The shipped model S3F-RRT\* plans with for `robot` (see [`shipped`]):
/// `models/ROBOT-plan.s3f` where one is shipped (a smaller student that
/// plans better than the steering model; its card has the figures), else
/// `models/ROBOT.s3f`.
fn shipped_model(robot: RobotKind) -> Option<PathBuf> {
    [format!("{robot}-plan.s3f"), format!("{robot}.s3f")]
        .iter()
        .find_map(|f| shipped(&Path::new("models").join(f)).filter(|p| p.is_file()))
}

impl PlannerOpts {
    /// The planner to use when none is named: S3F-RRT* when a model exists.
    pub fn default_planner(&self, robot: RobotKind) -> PlannerKind {
        if self.model.is_some() || shipped_model(robot).is_some() {
            PlannerKind::S3fRrtStar
        } else {
            eprintln!("note: no model for {robot} (models/{robot}.s3f); planning with SST");
            PlannerKind::Sst
        }
    }

    pub fn settings_for(
        &self,
        robot: RobotKind,
        planner: PlannerKind,
        budget: &Budget,
    ) -> Result<RunSettings> {
        let mut s = self.settings(planner, budget)?;
        if self.paper_search {
            s.rrt_star = RrtStarSettings::paper();
        } else {
            let base = with_robot!(robot, |r| rrt_star_defaults(&r));
            s.rrt_star.partial_after = base.partial_after;
            s.rrt_star.steer_from = self.steer_from.unwrap_or(base.steer_from);
            s.rrt_star.shortcut_every = self.shortcut_every.unwrap_or(base.shortcut_every);
            s.rrt_star.smooth_every = self.smooth_every.unwrap_or(base.smooth_every);
            s.rrt_star.smooth_sigma = self.smooth_sigma.unwrap_or(base.smooth_sigma);
        }
        if planner == PlannerKind::S3fRrtStar {
            let path = self
                .model
                .clone()
                .or_else(|| shipped_model(robot))
                .with_context(|| {
                    format!("s3f-rrt* needs a model: no models/{robot}.s3f, pass --model")
                })?;
            let blob = std::fs::read(&path)
                .with_context(|| format!("cannot read model {}", path.display()))?;
            s.model = Some(blob.into());
            s.steering = self.rollout.options(!self.f32)?;
            s.ensemble = self.rollout.ensemble_for(robot, &[robot])?;
            s.steer_steps = self.steer_steps;
            s.cost_to_go = !self.no_cost_to_go;
        }
        Ok(s)
    }

    fn settings(&self, planner: PlannerKind, budget: &Budget) -> Result<RunSettings> {
        let mut s = RunSettings {
            planner,
            time_limit: budget.time_limit()?,
            iterations: budget.iterations,
            seed: self.seed,
            ..RunSettings::default()
        };
        s.prop.tau = self.tau;
        s.prop.substeps = self.substeps;
        s.propagation.max_steps = self.max_steps;
        s.propagation.control_samples = self.control_samples;
        s.propagation.goal_bias = self.goal_bias;
        s.sst.selection_radius = self.selection_radius;
        s.sst.pruning_radius = self.pruning_radius;
        s.rrt_star.near = match self.near {
            NearArg::Time => Near::Time,
            NearArg::Metric => Near::Metric,
        };
        s.rrt_star.near_from = match self.near_from {
            NearFromArg::All => NearFrom::All,
            NearFromArg::Bound => NearFrom::Bound,
            NearFromArg::Estimate => NearFrom::Estimate,
        };
        s.rrt_star.prune = !self.no_prune;
        s.rrt_star.connect_goal = !self.no_connect_goal;
        Ok(s)
    }
}

/// A planner run's budget, from `--time` and `--iterations`: the wall
/// clock unless `--iterations` alone is given, then the iterations only (a
/// run independent of the machine); with both, whichever ends first.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Budget {
    /// Wall-clock seconds, if any.
    pub time: Option<f64>,
    /// Planner iterations, if any.
    pub iterations: Option<u64>,
}

impl Budget {
    /// The budget of `--time` (`default_time` when neither flag is given)
    /// and `--iterations`.
    pub fn new(time: Option<f64>, default_time: f64, iterations: Option<u64>) -> Result<Self> {
        let time = match (time, iterations) {
            (None, None) => Some(default_time),
            (t, _) => t,
        };
        if let Some(t) = time {
            if !(t.is_finite() && t > 0.0) {
                bail!("--time must be a positive number of seconds");
            }
        }
        if iterations == Some(0) {
            bail!("--iterations must be at least 1");
        }
        Ok(Self { time, iterations })
    }

    /// The wall-clock limit (`Duration::MAX` for none).
    pub fn time_limit(&self) -> Result<Duration> {
        match self.time {
            None => Ok(Duration::MAX),
            Some(t) => Duration::try_from_secs_f64(t)
                .map_err(|_| anyhow::anyhow!("--time {t}: too long a budget")),
        }
    }
}

impl std::fmt::Display for Budget {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match (self.time, self.iterations) {
            (Some(t), None) => write!(f, "{t:.1} s budget"),
            (None, Some(n)) => write!(f, "{n}-iteration budget"),
            (Some(t), Some(n)) => write!(f, "{n}-iteration or {t:.1} s budget"),
            (None, None) => write!(f, "no budget"),
        }
    }
}

pub fn parse_weight_bits(s: &str) -> Result<s3f_core::mlp::WeightBits, String> {
    s.parse::<u8>()
        .ok()
        .and_then(s3f_core::mlp::WeightBits::from_bits)
        .ok_or_else(|| format!("{s}: fixed-point weights are 8 or 16 bits"))
}

/// How S3F's policy is rolled out (`steer`, `eval-steer`, `plan`, `bench`):
/// bounded or the paper's plain rollout, and terminal refinement (s3f-core's
/// `refine`; off unless `--refine N`).
#[derive(clap::Args, Debug, Clone)]
pub struct RolloutArgs {
    /// Roll out without holding the velocity and rate bounds (the paper's
    /// plain rollout; see s3f-core's `steer::bounded_step`).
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
    /// turn in yaw), which by default are rolled out too when the policy's
    /// rollout misses the goal, and the best reward kept (s3f-core's
    /// `SteerSettings::symmetric`).
    #[arg(long)]
    no_symmetric: bool,
    /// Also steer backwards in time through the robot's time-reversing
    /// symmetries (the path driven backwards): roll the policy out from the
    /// goal's image toward the start's and replay it in reverse from the
    /// start (s3f-core's `SteerSettings::reversed`).
    #[arg(long)]
    reversed: bool,
    /// The largest heading error, in radians, the policy is shown (the
    /// carrot, s3f-core's `SteerSettings::carrot`): the quadrotor's policy
    /// aims at the goal with its yaw error clamped to this, the reward
    /// and the arrival measured against the goal itself; the other robots
    /// ignore it. Default: 0.7 rad, but none inside the planners (`plan`,
    /// `bench`: `SteerSettings::for_planner`).
    #[arg(long, value_parser = above(0.0f32))]
    carrot: Option<f32>,
    /// Show the policy the goal itself (no carrot; the paper).
    #[arg(long, conflicts_with = "carrot")]
    no_carrot: bool,
    /// Steps rolled out per steer call in place of the model's stored n
    /// (at most 512; the planners cap them at --steer-steps anyway).
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=512))]
    rollout_steps: Option<u16>,
    /// Iterative-LQR iterations on the rollout's controls (0: the paper's
    /// steering function, unrefined).
    #[arg(long, default_value_t = 0)]
    refine: u8,
    /// Refinement stops once the end is within this fraction of d_s.
    #[arg(long, default_value_t = 0.02, value_parser = above(0.0f32))]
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
    pub fn ensemble_for(&self, robot: RobotKind, robots: &[RobotKind]) -> Result<Vec<Vec<u8>>> {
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
    pub fn options(&self, fixed_point: bool) -> Result<host_tools::steering::Options> {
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
            carrot: if self.no_carrot {
                Some(f32::INFINITY)
            } else {
                self.carrot
            },
            steps: self.rollout_steps,
        })
    }
}

/// The pairs of the pairs file `path` (start values then goal values per line).
pub fn read_pairs(path: &Path, robot: RobotKind) -> Result<Vec<host_tools::pairs::Pair>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    host_tools::pairs::parse_pairs(&text, robot, &path.display().to_string())
}

/// [`RrtStarSettings::for_robot`] for the robot `_r` is.
fn rrt_star_defaults<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    _r: &D,
) -> RrtStarSettings {
    RrtStarSettings::for_robot::<D, NX, NU>()
}
