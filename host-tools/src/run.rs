//! Planner runs on the host: build a problem from file values, drive a
//! planner against a clock (wall or the thread's CPU time) or an iteration
//! budget, and report what
//! happened in plain vectors (so the CLI, benches and plots need no const
//! generics).

use crate::nlp_steer::NlpSteer;
use crate::{HostMap, HOST_CAP};
use s3f_core::edge::SegmentPool;
use s3f_core::integrate::Propagator;
use s3f_core::planner::{
    Planner, Problem, Propagation, Rrt, RrtSettings, RrtStarSettings, SearchCounts, Sst,
    SstSettings, StarMemory, SteerRrtStar, Step,
};
use s3f_core::policy::MlpPolicy;
use s3f_core::robot::Dynamics;
use s3f_core::space::GoalRegion;
use s3f_core::steer::{PolicySteer, SteerSettings};
use s3f_core::Real;
use std::time::{Duration, Instant};

/// The planners the CLI offers.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum PlannerKind {
    /// Kinodynamic RRT (random propagation).
    Rrt,
    /// Stable Sparse RRT.
    Sst,
    /// RRT* steered by the collocation solver (host only, slow by nature).
    #[value(name = "nlp-rrt*")]
    NlpRrtStar,
    /// S3F-RRT*: RRT* steered by a learned policy (needs a model blob).
    #[value(name = "s3f-rrt*")]
    S3fRrtStar,
}

impl PlannerKind {
    /// The name written in CSV files.
    pub fn name(self) -> &'static str {
        match self {
            PlannerKind::Rrt => "rrt",
            PlannerKind::Sst => "sst",
            PlannerKind::NlpRrtStar => "nlp-rrt*",
            PlannerKind::S3fRrtStar => "s3f-rrt*",
        }
    }
}

/// Everything a run needs besides the problem.
#[derive(Clone, Debug)]
pub struct RunSettings {
    /// Which planner.
    pub planner: PlannerKind,
    /// Time budget by `clock` (`Duration::MAX`: none).
    pub time_limit: Duration,
    /// What the time budget and the reported times count.
    pub clock: RunClock,
    /// Iteration budget (`None`: none). The run ends at whichever budget
    /// runs out first; with this one alone, what the run does is
    /// independent of the machine's speed.
    pub iterations: Option<u64>,
    /// Planner seed.
    pub seed: u64,
    /// Integration (collision is checked continuously through every
    /// sub-step).
    pub prop: Propagator,
    /// Random propagation settings (RRT, SST).
    pub propagation: Propagation,
    /// SST radii (its propagation and seed fields are overridden).
    pub sst: SstSettings,
    /// RRT* settings (its seed and goal bias are overridden).
    pub rrt_star: RrtStarSettings,
    /// Iterations per `step()` call between clock reads.
    pub batch: u32,
    /// Keep the tree's edges for a plot.
    pub collect_edges: bool,
    /// Model blob for S3F-RRT*.
    pub model: Option<std::sync::Arc<[u8]>>,
    /// Ensemble members steered beside it (see `steering::load_models`).
    pub ensemble: Vec<Vec<u8>>,
    /// How S3F's policy steers: arithmetic, bounds, refinement (the onboard
    /// default: f32, bounded, unrefined).
    pub steering: crate::steering::Options,
    /// Most policy steps per S3F steer inside the planner (its connections
    /// span the near radius, a few seconds; the model's n covers the whole
    /// state space).
    pub steer_steps: u16,
    /// Let S3F-RRT* use the model's learned cost-to-go T̂ where it has one
    /// (off: the planner is given none, so NearTo keeps the metric's order
    /// and NearFrom and goal connections use the admissible bound; for the
    /// ablation).
    pub cost_to_go: bool,
}

impl Default for RunSettings {
    fn default() -> Self {
        Self {
            planner: PlannerKind::Sst,
            time_limit: Duration::from_secs(5),
            clock: RunClock::Wall,
            iterations: None,
            seed: 0,
            prop: Propagator::default(),
            propagation: Propagation::default(),
            sst: SstSettings::default(),
            rrt_star: RrtStarSettings::default(),
            batch: 32,
            collect_edges: false,
            model: None,
            ensemble: Vec::new(),
            steering: crate::steering::Options::default(),
            steer_steps: SteerSettings::PLANNER_STEPS,
            cost_to_go: true,
        }
    }
}

/// The clock a run's budget and times are read from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RunClock {
    /// Wall-clock time: what a user waiting for a plan sees (`s3f plan`).
    Wall,
    /// The CPU time of the thread that plans (every planner runs on one
    /// thread): what the planner itself spent, whatever else the machine
    /// runs, so that benchmarks on a shared machine give each planner the
    /// same budget (`s3f bench`). On a quiet machine, one planner per
    /// core, both clocks agree.
    ThreadCpu,
}

/// A started [`RunClock`].
enum Started {
    Wall(Instant),
    ThreadCpu(cpu_time::ThreadTime),
}

impl Started {
    fn start(clock: RunClock) -> anyhow::Result<Self> {
        Ok(match clock {
            RunClock::Wall => Self::Wall(Instant::now()),
            RunClock::ThreadCpu => {
                Self::ThreadCpu(cpu_time::ThreadTime::try_now().map_err(|e| {
                    anyhow::anyhow!("this system cannot read the thread's CPU time: {e}")
                })?)
            }
        })
    }

    fn elapsed(&self) -> anyhow::Result<Duration> {
        match self {
            Self::Wall(t) => Ok(t.elapsed()),
            Self::ThreadCpu(t) => t
                .try_elapsed()
                .map_err(|e| anyhow::anyhow!("reading the thread's CPU time: {e}")),
        }
    }
}

/// A [`RunSettings`] a run cannot honour.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SettingsError {
    /// Neither budget would end the run, or one is empty.
    #[error("a run needs a positive wall-clock budget or iteration budget")]
    Budget,
    /// Zero iterations per `step()` call.
    #[error("a run needs at least one iteration per batch")]
    Batch,
}

impl RunSettings {
    /// Refuse budgets that end a run at once or never.
    pub fn validate(&self) -> Result<(), SettingsError> {
        if self.time_limit.is_zero()
            || self.iterations == Some(0)
            || (self.time_limit == Duration::MAX && self.iterations.is_none())
        {
            return Err(SettingsError::Budget);
        }
        if self.batch == 0 {
            return Err(SettingsError::Batch);
        }
        Ok(())
    }
}

/// What a run produced.
#[derive(Clone, Debug, Default)]
pub struct Report {
    /// Whether a verified solution was found.
    pub solved: bool,
    /// Seconds until the first solution.
    pub time_to_first: Option<f64>,
    /// Cost (s) of the first solution.
    pub first_cost: Option<f64>,
    /// Cost (s) of the best solution.
    pub best_cost: Option<f64>,
    /// Iterations run.
    pub iterations: u64,
    /// Live tree nodes at the end.
    pub nodes: usize,
    /// The best cost at every improvement.
    pub trace: Vec<Improvement>,
    /// Best solution: (duration in s, control) per leg.
    pub legs: Vec<(f64, Vec<Real>)>,
    /// Best solution re-integrated at sub-step resolution.
    pub path_states: Vec<Vec<Real>>,
    /// Tree edges as (parent, child) planar positions, if collected.
    pub edges: Vec<([Real; 2], [Real; 2])>,
    /// Tree node positions (x, y, and z for the quadrotor), if collected.
    pub nodes_xyz: Vec<[Real; 3]>,
    /// Where a steering RRT*'s iterations and steer calls went (and the
    /// nodes its rewiring moved); `None` for the other planners.
    pub search: Option<(SearchCounts, u64)>,
}

/// One improvement of the best cost during a run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Improvement {
    /// Seconds since the start of the run (wall clock).
    pub t_s: f64,
    /// Planner iterations run by then (reproducible, unlike `t_s`).
    pub iteration: u64,
    /// The new best cost, seconds.
    pub cost: f64,
}

fn to_array<const N: usize>(v: &[Real], what: &str) -> anyhow::Result<[Real; N]> {
    <[Real; N]>::try_from(v)
        .map_err(|_| anyhow::anyhow!("{what} has {} values, expected {N}", v.len()))
}

/// Drive `planner` until a budget runs out; fill the report.
fn drive<
    P: Planner<NX, NU, LEGS>,
    D: Dynamics<NX, NU>,
    const NX: usize,
    const NU: usize,
    const LEGS: usize,
>(
    planner: &mut P,
    problem: &Problem<'_, D, NX, NU>,
    s: &RunSettings,
) -> anyhow::Result<Report> {
    let mut r = Report::default();
    let t0 = Started::start(s.clock)?;
    // Iterations asked of the planner so far: a full tree stops counting
    // its own, and the budget must still run out.
    let mut asked = 0u64;
    loop {
        if t0.elapsed()? >= s.time_limit {
            break;
        }
        let batch = match s.iterations {
            Some(n) if asked >= n => break,
            Some(n) => (n - asked).min(s.batch as u64) as u32,
            None => s.batch,
        };
        asked += batch as u64;
        if let Step::Improved { cost } = planner.step(batch) {
            let t = t0.elapsed()?.as_secs_f64();
            if r.time_to_first.is_none() {
                r.time_to_first = Some(t);
                r.first_cost = Some(cost as f64);
            }
            r.trace.push(Improvement {
                t_s: t,
                iteration: planner.stats().iterations,
                cost: cost as f64,
            });
        }
    }
    let stats = planner.stats();
    r.iterations = stats.iterations;
    r.nodes = stats.nodes;
    if let Some(best) = planner.best() {
        // Every reported solution is verified once more here.
        let cost = problem.verify(best).map_err(|e| {
            anyhow::anyhow!("internal error: the planner's best solution fails verification: {e}")
        })?;
        r.solved = true;
        r.best_cost = Some(cost as f64);
        if r.time_to_first.is_none() {
            // Start already in the goal region.
            r.time_to_first = Some(0.0);
            r.first_cost = Some(cost as f64);
        }
        r.legs = best
            .legs
            .iter()
            .map(|l| (l.steps as f64 * problem.prop.tau as f64, l.u.to_vec()))
            .collect();
        let mut x = best.start;
        r.path_states.push(x.to_vec());
        let sub = Propagator {
            tau: problem.prop.h(),
            substeps: 1,
        };
        for l in &best.legs {
            for _ in 0..l.steps as u32 * problem.prop.substeps as u32 {
                x = sub.propagate(&problem.robot, &x, &l.u, 1);
                r.path_states.push(x.to_vec());
            }
        }
    }
    if s.collect_edges {
        // Edges come as control segments; a steered edge is several in a
        // row, each starting where the last ended. A node ends a chain.
        let mut segs: Vec<([Real; NX], [Real; NX])> = Vec::new();
        planner.for_each_edge(&mut |a, _, _, b| segs.push((*a, *b)));
        for (i, (a, b)) in segs.iter().enumerate() {
            r.edges.push(([a[0], a[1]], [b[0], b[1]]));
            if segs.get(i + 1).is_none_or(|(next, _)| next != b) {
                // The height, for robots that fly (the robot's frame says
                // which dimension it is).
                let z = D::FRAME.and_then(|f| f.height()).map_or(0.0, |iz| b[iz]);
                r.nodes_xyz.push([b[0], b[1], z]);
            }
        }
    }
    Ok(r)
}

/// Plan for `robot` on `map` from `start` to `goal` (file values) with the
/// default goal tolerances. Needs a large stack: see [`with_big_stack`].
pub fn run<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    map: &HostMap,
    start: &[Real],
    goal: &[Real],
    s: &RunSettings,
) -> anyhow::Result<Report> {
    s.validate()?;
    let start = to_array::<NX>(start, "start")?;
    let goal = to_array::<NX>(goal, "goal")?;
    let problem = Problem::new(robot, map.view(), start, GoalRegion::new(goal), s.prop)?;
    match s.planner {
        PlannerKind::Rrt => {
            let settings = RrtSettings {
                propagation: s.propagation,
                seed: s.seed,
            };
            let mut p = Box::new(Rrt::<D, NX, NU, HOST_CAP>::new(problem, settings)?);
            drive(p.as_mut(), &problem, s)
        }
        PlannerKind::Sst => {
            let settings = SstSettings {
                propagation: s.propagation,
                seed: s.seed,
                ..s.sst
            };
            let mut p = Box::new(Sst::<D, NX, NU, HOST_CAP, HOST_CAP>::new(
                problem, settings,
            )?);
            drive(p.as_mut(), &problem, s)
        }
        PlannerKind::NlpRrtStar => {
            // The solver's edges have no step cap, and each goal connection
            // would be one more solve.
            let settings = RrtStarSettings {
                seed: s.seed,
                goal_bias: s.propagation.goal_bias.max(0.1),
                steer_horizon: Real::INFINITY,
                connect_goal: false,
                ..s.rrt_star
            };
            let steer = NlpSteer::new(robot, NlpSteer::<D>::fast_settings(), s.prop.tau);
            let mut p = Box::new(
                SteerRrtStar::<D, NlpSteer<D>, NX, NU, 4096, { 4096 * 64 }>::new(
                    problem, steer, settings,
                )?,
            );
            // One iteration is several solves: check the clock after each.
            let s1 = RunSettings {
                batch: 1,
                ..s.clone()
            };
            drive(p.as_mut(), &problem, &s1)
        }
        PlannerKind::S3fRrtStar => {
            let blob = s
                .model
                .as_deref()
                .ok_or_else(|| anyhow::anyhow!("s3f-rrt* needs a model (--model)"))?;
            let mut ms = crate::steering::load_models::<D, NX, NU>(blob, &s.ensemble)?;
            if !s.cost_to_go {
                ms.main.cost = None;
                ms.others.iter_mut().for_each(|o| o.cost = None);
            }
            let m = &ms.main;
            let (mprop, model_steer) = (m.header.propagator(), m.header.steer_settings());
            // The runtime choices first, then the planner's cap, so that a
            // `--rollout-steps` is capped at `--steer-steps` too; the
            // planner steers without the carrot unless one is asked for.
            let mut steer_settings = s
                .steering
                .apply(model_steer)
                .for_planner(s.rrt_star.r_error, s.steer_steps);
            if let Some(c) = s.steering.carrot {
                steer_settings.carrot = c;
            }
            anyhow::ensure!(
                mprop == s.prop,
                "the model steps tau = {} s in {} sub-steps; plan with the same (--tau, --substeps)",
                mprop.tau,
                mprop.substeps
            );
            let policy = MlpPolicy::new(robot, m, s.steering.fixed_point)?;
            let others = ms
                .others
                .iter()
                .map(|o| MlpPolicy::new(robot, o, s.steering.fixed_point))
                .collect::<Result<Vec<_>, _>>()?;
            let mut steer = PolicySteer::new(robot, policy, s.prop, steer_settings)?
                .with_others(others)?
                .with_refine(s.steering.refine);
            if s.steering.refine_goal_only {
                steer = steer.refining_only_toward(problem.goal.state);
            }
            // One steer call's longest edge: its step cap.
            let settings = RrtStarSettings {
                seed: s.seed,
                goal_bias: s.propagation.goal_bias.max(0.1),
                steer_horizon: steer_settings.steps as Real * s.prop.tau,
                ..s.rrt_star
            };
            type Pool<const NU: usize> = SegmentPool<NU, { S3F_CAP * 48 }>;
            let mut p = Box::new(SteerRrtStar::<
                D,
                PolicySteer<D, MlpPolicy<'_, '_, D>, NX, NU>,
                NX,
                NU,
                S3F_CAP,
                { S3F_CAP * 48 },
                Pool<NU>,
                StarMemory<NX, NU, S3F_CAP, Pool<NU>, S3F_LEGS>,
                S3F_LEGS,
            >::new(problem, steer, settings)?);
            let s1 = RunSettings {
                batch: 1,
                ..s.clone()
            };
            let mut r = drive(p.as_mut(), &problem, &s1)?;
            r.search = Some((p.counts(), p.rewired()));
            Ok(r)
        }
    }
}

/// Tree capacity of S3F-RRT* runs (every node keeps its edge's controls).
pub const S3F_CAP: usize = 16_384;

/// Legs a solution of an S3F-RRT* run holds: a learned edge is a leg per
/// control step, so this is 204.8 s of motion at 0.05 s a step. The
/// planner's default (`MAX_LEGS`, 512: 25.6 s, what a firmware can hold)
/// lost every trailer solution longer than that.
pub const S3F_LEGS: usize = 4096;

/// Run `f` on a thread with a 1 GiB stack: the planners keep their trees
/// inline (no allocator in s3f-core), which is too large for a default stack.
pub fn with_big_stack<T: Send>(f: impl FnOnce() -> T + Send) -> T {
    std::thread::scope(|sc| {
        std::thread::Builder::new()
            .stack_size(1 << 30)
            .spawn_scoped(sc, f)
            .expect("cannot spawn the planning thread")
            .join()
            .unwrap_or_else(|e| std::panic::resume_unwind(e))
    })
}
