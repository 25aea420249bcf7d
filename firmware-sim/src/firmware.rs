//! The loop's settings, phases and reports, and [`Firmware`]: the control
//! tick and the planner task in one thread, the way the host flies them.
//!
//! On the chip the two run apart: the tick ([`Control::tick`]) in the
//! SysTick interrupt, the planner task ([`PlannerTask::step`]) in thread
//! mode, preempted by the tick; they share a [`Link`] behind a critical
//! section. [`Firmware`] runs the same two pieces of code in turn: before
//! each tick the task answers the tick's request, if any
//! ([`PlannerTask::service`]), and every `planner_period` ticks it runs
//! one planner step of `iterations_per_step` iterations (or, once the
//! plan is ready, computes its trajectory): the ratio the chip's measured
//! cost sets (the car's
//! S3F-RRT\* iteration is about 30.7 M instructions, ten 50 ms ticks'
//! worth of a 64 MHz Cortex-M4F, see `docs/firmware.md`).

use crate::clock::Clock;
use crate::control::Control;
use crate::link::{self, Link, Shared};
use crate::plant::Plant;
use crate::replan::Replan;
use crate::stop::SafeStop;
use crate::task::{PlannerTask, StepReport, TaskStats};
use crate::track::TrackSettings;
use crate::trajectory::{GainWork, DEFAULT_STEPS};
use core::cell::RefCell;
use s3f_core::map::MapRef;
use s3f_core::planner::Problem;
use s3f_core::verify::{Path, MAX_LEGS};
use s3f_core::{Error, Real};

/// Loop settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FirmwareSettings {
    /// Planner iterations per planner step (one call of the task): fixed,
    /// so that the work per call is bounded and a run does the same work
    /// on any chip.
    pub iterations_per_step: u32,
    /// Ticks per planner step when [`Firmware`] runs the two tasks in one
    /// thread (1: a step after every tick). On the chip the task runs
    /// whenever the tick does not, so the ratio is the chip's own.
    pub planner_period: u32,
    /// A tick's work budget by the caller's clock, in microseconds (the
    /// control period less what the rest of the firmware needs).
    pub deadline_us: u64,
    /// Planner steps from the one that found the first solution (it
    /// included) to the plan's adoption: the plan improves meanwhile.
    pub refine_steps: u32,
    /// Ticks the robot may wait for a plan (planner restarts included)
    /// before the mission fails.
    pub max_plan_ticks: u32,
    /// Planner steps without a solution after which the planner starts
    /// over with another seed (0: never; a full tree restarts it anyway).
    pub restart_steps: u32,
    /// Tracking error (state metric, from the nominal) beyond which the loop
    /// stops and replans.
    pub tolerance: Real,
    /// Error of a wrapped angle (a heading, the quadrotor's yaw), radians,
    /// beyond which the loop stops and replans as for `tolerance`
    /// (infinite, the default: off). Why: the quadrotor's yaw, whose torque
    /// is small, drifts from the plan's while the error in the state metric
    /// stays small, and a manoeuvre flown with the thrust turned that much
    /// strays. Measured and left off: 0.28 rad lifted the host sweep
    /// (`docs/firmware.md`, "The quadrotor's yaw", 2026-12-22) and made the
    /// chip's default mission collide.
    pub heading_tolerance: Real,
    /// Ticks after the nominal's end to settle into the goal region before
    /// replanning.
    pub settle_ticks: u32,
    /// Ticks allowed to come to rest before the mission fails.
    pub max_stop_ticks: u32,
    /// At rest: every velocity within this (m/s)...
    pub rest_speed: Real,
    /// ...and every angular rate within this (rad/s).
    pub rest_rate: Real,
    /// Replans of the robot (strayed, map changed, goal missed; planner
    /// restarts do not count) before the mission fails: a robot that keeps
    /// replanning is stuck.
    pub max_replans: u32,
    /// A plan's point this close to rest (state metric) is where the robot
    /// stops for a replan, if one comes soon enough: the tracker brings it
    /// to rest there, gentler than braking out of a fast manoeuvre.
    pub slow: Real,
    /// Metres added to the robot's footprint for planning (and for
    /// checking what is left of a plan against a new map): room for the
    /// tracking error. A robot stopped closer than this to an obstacle
    /// plans with half of it, or with its own footprint.
    pub margin: Real,
    /// The tracking law.
    pub track: TrackSettings,
}

impl Default for FirmwareSettings {
    /// Four iterations per planner step, a step per tick, a 40 ms deadline
    /// (of the 50 ms control period) for the tick; replan beyond
    /// 0.5 of tracking error (the goal region's size in the metric); plan
    /// 10 cm wider than the robot.
    fn default() -> Self {
        Self {
            iterations_per_step: 4,
            planner_period: 1,
            deadline_us: 40_000,
            refine_steps: 20,
            max_plan_ticks: 2000,
            restart_steps: 0,
            tolerance: 0.5,
            heading_tolerance: Real::INFINITY,
            settle_ticks: 40,
            max_stop_ticks: 200,
            rest_speed: 0.05,
            rest_rate: 0.1,
            max_replans: 20,
            slow: 0.25,
            margin: 0.1,
            track: TrackSettings::default(),
        }
    }
}

impl FirmwareSettings {
    /// Refuse budgets of zero and tolerances that are not positive.
    pub fn validate(&self) -> Result<(), Error> {
        if self.iterations_per_step == 0 {
            return Err(Error::InvalidSetting("iterations_per_step"));
        }
        if self.planner_period == 0 {
            return Err(Error::InvalidSetting("planner_period"));
        }
        if self.deadline_us == 0 {
            return Err(Error::InvalidSetting("deadline_us"));
        }
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return Err(Error::InvalidSetting("margin"));
        }
        // Positive; infinite turns it off.
        if self.heading_tolerance.is_nan() || self.heading_tolerance <= 0.0 {
            return Err(Error::InvalidSetting("heading_tolerance"));
        }
        for (v, name) in [
            (self.tolerance, "tolerance"),
            (self.rest_speed, "rest_speed"),
            (self.rest_rate, "rest_rate"),
            (self.slow, "slow"),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::InvalidSetting(name));
            }
        }
        self.track.validate()
    }
}

/// Where the mission is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Held at rest while the planner searches.
    Planning,
    /// Following a plan.
    Executing,
    /// Braking to rest before replanning.
    Stopping,
    /// In the goal region after the plan.
    Arrived,
    /// Stopped for good.
    Failed(Fault),
}

/// Why the mission stopped for good.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// No plan within `max_plan_ticks` of planning.
    NoPlan,
    /// The measured state left the bounds or overlaps an obstacle of the
    /// loop's map.
    Unsafe,
    /// The robot did not come to rest within `max_stop_ticks`.
    CannotStop,
    /// The planner refused the problem from where the robot stopped.
    Replan(Error),
    /// More than `max_replans` replans.
    TooManyReplans,
}

/// Why a replan started.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cause {
    /// The robot strayed beyond the tolerance from the nominal, or into
    /// the margin the plan keeps from obstacles.
    Tracking,
    /// A map update blocks what is left of the plan (or arrived while
    /// planning on the old map).
    MapChanged,
    /// The plan ended and the robot did not settle into the goal region.
    MissedGoal,
    /// The planner task fell behind the tick: the trajectory's next step
    /// had no gain yet (the robot brakes and plans again from rest).
    Behind,
    /// The tree filled up without a solution: the planner starts over.
    TreeFull,
    /// No solution within `restart_steps`: the planner starts over with
    /// another seed (a randomised planner's time to a first solution has a
    /// long tail; fresh starts cut it).
    Stalled,
}

/// What happened in one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickReport {
    /// The phase after this tick.
    pub phase: Phase,
    /// A replan started (the robot stops), or the planner task restarted
    /// its planner.
    pub replan: Option<Cause>,
    /// Distance from the nominal in the state metric (0 unless executing).
    pub tracking_error: Real,
    /// The tick's work by the caller's clock, microseconds.
    pub work_us: u64,
    /// `work_us` exceeded the deadline.
    pub overrun: bool,
}

impl Default for TickReport {
    fn default() -> Self {
        Self {
            phase: Phase::Planning,
            replan: None,
            tracking_error: 0.0,
            work_us: 0,
            overrun: false,
        }
    }
}

/// The control tick's counters over the whole mission (the planner
/// task's are [`TaskStats`]).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopStats {
    /// Ticks run (those after the mission ended do nothing and do not count).
    pub ticks: u32,
    /// Ticks whose work exceeded the deadline.
    pub overruns: u32,
    /// The longest tick's work, microseconds.
    pub worst_work_us: u64,
    /// Plans the loop started to follow.
    pub plans: u32,
    /// Replans because the robot strayed from the nominal.
    pub replans_tracking: u32,
    /// Replans because the map changed.
    pub replans_map: u32,
    /// Replans because the robot missed the goal region.
    pub replans_goal: u32,
    /// Replans because the planner task fell behind the tick (the
    /// trajectory's next step had no gain yet): never, when the task keeps
    /// up.
    pub replans_behind: u32,
    /// The largest tracking error seen while executing.
    pub max_tracking_error: Real,
}

impl LoopStats {
    /// Replans of the robot: strayed, map changed, goal missed, the task
    /// behind.
    pub fn replans(&self) -> u32 {
        self.replans_tracking + self.replans_map + self.replans_goal + self.replans_behind
    }
}

/// The loop in one thread: the control tick, then the planner task's
/// share of the period (see the module's documentation), over one
/// [`Link`] whose trajectory ring holds `S` steps. What the host's tests
/// fly; the chip runs the same two pieces apart.
pub struct Firmware<'a, P, D, const NX: usize, const NU: usize, const S: usize = DEFAULT_STEPS> {
    control: Control<'a, D, NX, NU>,
    task: PlannerTask<'a, P, D, NX, NU>,
    link: Shared<Link<'a, D, NX, NU, S>>,
    gains: GainWork<NX, NU>,
    last_step: StepReport,
}

impl<'a, P, D, const NX: usize, const NU: usize> Firmware<'a, P, D, NX, NU, DEFAULT_STEPS>
where
    P: Replan<'a, D, NX, NU>,
    D: SafeStop<NX, NU>,
{
    /// The loop for `problem` (its robot as it is: the monitor's), starting
    /// at the robot's state at boot, with a ring of [`DEFAULT_STEPS`]
    /// (every host mission's plan whole; [`Firmware::with_ring`] for the
    /// chip's). The task builds every problem its planner solves, the first
    /// one too: `planner` is restarted on it, whatever it was built for.
    pub fn new(
        problem: Problem<'a, D, NX, NU>,
        planner: P,
        settings: FirmwareSettings,
    ) -> Result<Self, Error> {
        Self::with_ring(problem, planner, settings)
    }
}

impl<'a, P, D, const NX: usize, const NU: usize, const S: usize> Firmware<'a, P, D, NX, NU, S>
where
    P: Replan<'a, D, NX, NU>,
    D: SafeStop<NX, NU>,
{
    /// [`Firmware::new`] with a trajectory ring of `S` steps (the chip's
    /// size, to fly the chip's loop on the host).
    pub fn with_ring(
        problem: Problem<'a, D, NX, NU>,
        planner: P,
        settings: FirmwareSettings,
    ) -> Result<Self, Error> {
        let link = Shared::new(RefCell::new(Link::new()));
        let control = Control::new(problem, settings, &link)?;
        let mut fw = Self {
            control,
            task: PlannerTask::new(problem, planner, settings)?,
            link,
            gains: GainWork::new(),
            last_step: StepReport::default(),
        };
        // The first request: a refused problem shows now, as before.
        fw.task.service(&fw.link);
        let failed = link::with(&fw.link, |l| {
            l.replies.iter().find_map(|(_, r)| match r {
                crate::link::Reply::Failed(Fault::Replan(e)) => Some(*e),
                _ => None,
            })
        });
        match failed {
            Some(e) => Err(e),
            None => Ok(fw),
        }
    }

    /// One control period: the task's share, then the tick (which takes
    /// the task's replies at once, as the chip's tick takes those of the
    /// period before it).
    pub fn tick(&mut self, plant: &mut impl Plant<NX, NU>, clock: &impl Clock) -> TickReport {
        if !self.control.done() {
            let next = self.control.stats().ticks + 1;
            let period = self.control.settings().planner_period;
            let plan = self.task.searching() && next.is_multiple_of(period);
            self.last_step = if plan || self.task.expanding() {
                self.task.step(&self.link, &mut self.gains)
            } else {
                self.task.service(&self.link)
            };
        }
        self.control.tick(plant, clock, &self.link)
    }

    /// What the planner task did before the last tick.
    pub fn last_step(&self) -> &StepReport {
        &self.last_step
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.control.phase()
    }

    /// The tick's counters.
    pub fn stats(&self) -> &LoopStats {
        self.control.stats()
    }

    /// The planner task's counters.
    pub fn task_stats(&self) -> &TaskStats {
        self.task.stats()
    }

    /// The planner.
    pub fn planner(&self) -> &P {
        self.task.planner()
    }

    /// The problem being planned or executed (its start is where the last
    /// planning started; its map the latest the loop knows).
    pub fn problem(&self) -> &Problem<'a, D, NX, NU> {
        self.control.problem()
    }

    /// The plan being followed, while executing.
    pub fn plan(&self) -> Option<&Path<NX, NU, MAX_LEGS>> {
        match self.phase() {
            Phase::Executing => self.task.plan(),
            _ => None,
        }
    }

    /// The nominal state the tracker aims at now.
    pub fn nominal(&self) -> [Real; NX] {
        let i = self.control.cursor().unwrap_or(0);
        link::with(&self.link, |l| l.trajectory.at(i).map(|p| p.x)).unwrap_or(self.problem().start)
    }

    /// The nominal state `steps` control steps ahead of now, while
    /// executing (`None` past the plan's end): where the robot will be if
    /// it keeps to the plan (from the plan itself, however far the
    /// trajectory's ring reaches).
    pub fn nominal_ahead(&self, steps: u32) -> Option<[Real; NX]> {
        let i = self.control.cursor()?;
        match steps {
            0 => link::with(&self.link, |l| l.trajectory.state_at(i).map(|p| p.x)),
            k => self.task.nominal_after(&self.link, i).nth(k as usize - 1),
        }
    }

    /// The plan's nominal states after the tracker's step, one a control
    /// step, to the plan's end (nothing unless executing).
    pub fn nominal_path(&self) -> impl Iterator<Item = [Real; NX]> + use<'_, 'a, P, D, NX, NU, S> {
        let at = self.control.cursor();
        at.into_iter()
            .flat_map(move |i| self.task.nominal_after(&self.link, i))
    }

    /// Whether the robot, keeping to the plan for `delay` steps from the
    /// tracker's step and then braking along it, stops clear of `map`'s
    /// new cells by the model ([`PlannerTask::stop_clear`]; `false`
    /// unless executing): where a fair scenario may put an obstacle.
    pub fn stop_clear(&self, delay: u32, map: &MapRef<'_>) -> bool {
        self.control
            .cursor()
            .is_some_and(|at| self.task.stop_clear(&self.link, at, delay, map, |_| true))
    }

    /// A map update between two ticks ([`Control::post_map`]).
    pub fn post_map(&mut self, map: MapRef<'a>) {
        self.control.post_map(map, &self.link);
    }

    /// Whether the mission is over (arrived or failed).
    pub fn done(&self) -> bool {
        self.control.done()
    }
}
