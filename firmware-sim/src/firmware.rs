//! The loop itself: one [`Firmware::tick`] per control period.
//!
//! A tick reads the plant, takes the messages (a map update), checks the
//! state is safe, computes one control by the phase the mission is in,
//! applies it, then gives the planner its fixed number of iterations while
//! a plan is being made. The caller's clock times the tick's work against
//! the deadline; an overrun is reported in the tick's report and counted,
//! never silent, and never changes what the loop does (the work is bounded
//! in iterations, so a slow chip runs late, not differently).
//!
//! The phases:
//! - [`Phase::Planning`]: the robot is held at rest where the planning
//!   started (the tracker about that rest point); the planner runs; once
//!   it has a plan and `refine_ticks` more ticks to improve it, the loop
//!   moves.
//! - [`Phase::Executing`]: the tracker follows the plan's nominal states
//!   step by step (closed loop). The robot arrives when the nominal has run
//!   out and the measured state is in the goal region (within
//!   `settle_ticks`). Tracking error beyond `tolerance`, a map update that
//!   blocks what is left of the plan, or a missed goal start a replan.
//! - [`Phase::Stopping`]: the robot's brake ([`SafeStop`]) until at rest,
//!   then the planner restarts from there: back to Planning.
//! - [`Phase::Arrived`] and [`Phase::Failed`] end the mission.

use crate::clock::Clock;
use crate::mailbox::Mailbox;
use crate::plant::Plant;
use crate::replan::Replan;
use crate::stop::{at_rest, SafeStop};
use crate::track::{lqr_control, nominal_step, Reference, TrackSettings};
use s3f_core::collision::{propagate_checked, state_valid};
use s3f_core::map::MapRef;
use s3f_core::planner::{Problem, Step};
use s3f_core::robot::DimKind;
use s3f_core::space::distance;
use s3f_core::verify::{Path, MAX_LEGS};
use s3f_core::{Error, Real};

/// Loop settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FirmwareSettings {
    /// Planner iterations per tick while planning: the planner's whole
    /// budget, fixed so that the work per tick is bounded.
    pub iterations_per_tick: u32,
    /// A tick's work budget by the caller's clock, in microseconds (the
    /// control period less what the rest of the firmware needs).
    pub deadline_us: u64,
    /// Ticks spent improving the plan after the first solution, before moving.
    pub refine_ticks: u32,
    /// Ticks one planning episode may take without a plan before the
    /// mission fails.
    pub max_plan_ticks: u32,
    /// Tracking error (state metric, from the nominal) beyond which the loop
    /// stops and replans.
    pub tolerance: Real,
    /// Ticks after the nominal's end to settle into the goal region before
    /// replanning.
    pub settle_ticks: u32,
    /// Ticks allowed to come to rest before the mission fails.
    pub max_stop_ticks: u32,
    /// At rest: every velocity within this (m/s)...
    pub rest_speed: Real,
    /// ...and every angular rate within this (rad/s).
    pub rest_rate: Real,
    /// Replans (of any cause) before the mission fails: a robot that keeps
    /// replanning is stuck.
    pub max_replans: u32,
    /// The tracking law.
    pub track: TrackSettings,
}

impl Default for FirmwareSettings {
    /// Four iterations per 50 ms tick within a 40 ms deadline; replan beyond
    /// 0.5 of tracking error (the goal region's size in the metric).
    fn default() -> Self {
        Self {
            iterations_per_tick: 4,
            deadline_us: 40_000,
            refine_ticks: 20,
            max_plan_ticks: 2000,
            tolerance: 0.5,
            settle_ticks: 40,
            max_stop_ticks: 200,
            rest_speed: 0.05,
            rest_rate: 0.1,
            max_replans: 20,
            track: TrackSettings::default(),
        }
    }
}

impl FirmwareSettings {
    /// Refuse budgets of zero and tolerances that are not positive.
    pub fn validate(&self) -> Result<(), Error> {
        if self.iterations_per_tick == 0 {
            return Err(Error::InvalidSetting("iterations_per_tick"));
        }
        if self.deadline_us == 0 {
            return Err(Error::InvalidSetting("deadline_us"));
        }
        for (v, name) in [
            (self.tolerance, "tolerance"),
            (self.rest_speed, "rest_speed"),
            (self.rest_rate, "rest_rate"),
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
    /// The robot strayed beyond the tolerance from the nominal.
    Tracking,
    /// A map update blocks what is left of the plan (or arrived while
    /// planning on the old map).
    MapChanged,
    /// The plan ended and the robot did not settle into the goal region.
    MissedGoal,
    /// The tree filled up without a solution: the planner starts over.
    TreeFull,
}

/// What happened in one tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TickReport {
    /// The phase after this tick.
    pub phase: Phase,
    /// Planner iterations run.
    pub iterations: u32,
    /// The planner found a better plan.
    pub improved: bool,
    /// The planner's tree was full.
    pub tree_full: bool,
    /// A replan started (the robot brakes, or the planner restarts).
    pub replan: Option<Cause>,
    /// Distance from the nominal in the state metric (0 unless executing).
    pub tracking_error: Real,
    /// The tick's work by the caller's clock, microseconds.
    pub work_us: u64,
    /// Of which the planner's, microseconds.
    pub planner_us: u64,
    /// `work_us` exceeded the deadline.
    pub overrun: bool,
}

impl Default for TickReport {
    fn default() -> Self {
        Self {
            phase: Phase::Planning,
            iterations: 0,
            improved: false,
            tree_full: false,
            replan: None,
            tracking_error: 0.0,
            work_us: 0,
            planner_us: 0,
            overrun: false,
        }
    }
}

/// Counters over the whole mission.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LoopStats {
    /// Ticks run (those after the mission ended do nothing and do not count).
    pub ticks: u32,
    /// Ticks whose work exceeded the deadline.
    pub overruns: u32,
    /// The longest tick's work, microseconds.
    pub worst_work_us: u64,
    /// Planner iterations.
    pub iterations: u64,
    /// Ticks in which the planner's tree was full.
    pub full_ticks: u32,
    /// Plans the loop started to follow.
    pub plans: u32,
    /// Replans because the robot strayed from the nominal.
    pub replans_tracking: u32,
    /// Replans because the map changed.
    pub replans_map: u32,
    /// Replans because the robot missed the goal region.
    pub replans_goal: u32,
    /// Planner restarts after a full tree without a solution.
    pub restarts_full: u32,
    /// The largest tracking error seen while executing.
    pub max_tracking_error: Real,
}

impl LoopStats {
    /// Replans of every cause.
    pub fn replans(&self) -> u32 {
        self.replans_tracking + self.replans_map + self.replans_goal + self.restarts_full
    }
}

/// Where the nominal is: leg, step within it, and the nominal state there.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Cursor<const NX: usize> {
    leg: usize,
    step: u16,
    x: [Real; NX],
}

/// The onboard loop: planner, tracker, brake and the mission's state.
pub struct Firmware<'a, P, D, const NX: usize, const NU: usize> {
    problem: Problem<'a, D, NX, NU>,
    planner: P,
    settings: FirmwareSettings,
    maps: Mailbox<MapRef<'a>>,
    phase: Phase,
    cursor: Cursor<NX>,
    reference: Reference<NX, NU>,
    last_u: [Real; NU],
    episode_ticks: u32,
    first_plan_tick: Option<u32>,
    settle: u32,
    stop_ticks: u32,
    stats: LoopStats,
}

impl<'a, P, D, const NX: usize, const NU: usize> Firmware<'a, P, D, NX, NU>
where
    P: Replan<'a, D, NX, NU>,
    D: SafeStop<NX, NU>,
{
    /// The loop for `problem`, with `planner` already rooted at its start
    /// (the robot's state at boot).
    pub fn new(
        problem: Problem<'a, D, NX, NU>,
        planner: P,
        settings: FirmwareSettings,
    ) -> Result<Self, Error> {
        settings.validate()?;
        Ok(Self {
            problem,
            planner,
            settings,
            maps: Mailbox::new(),
            phase: Phase::Planning,
            cursor: Cursor {
                leg: 0,
                step: 0,
                x: problem.start,
            },
            reference: Reference::new(),
            last_u: problem.robot.hold_control(),
            episode_ticks: 0,
            first_plan_tick: None,
            settle: 0,
            stop_ticks: 0,
            stats: LoopStats::default(),
        })
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Counters so far.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// The planner.
    pub fn planner(&self) -> &P {
        &self.planner
    }

    /// The problem being planned or executed (its start is where the last
    /// planning started; its map the latest the loop knows).
    pub fn problem(&self) -> &Problem<'a, D, NX, NU> {
        &self.problem
    }

    /// The plan being followed, while executing.
    pub fn plan(&self) -> Option<&Path<NX, NU, MAX_LEGS>> {
        match self.phase {
            Phase::Executing => self.planner.best(),
            _ => None,
        }
    }

    /// The nominal state the tracker aims at now.
    pub fn nominal(&self) -> &[Real; NX] {
        &self.cursor.x
    }

    /// A map update: the loop adopts `map` at its next tick.
    pub fn post_map(&mut self, map: MapRef<'a>) {
        self.maps.post(map);
    }

    /// Whether the mission is over (arrived or failed).
    pub fn done(&self) -> bool {
        matches!(self.phase, Phase::Arrived | Phase::Failed(_))
    }

    /// One control period: read `plant`, compute and apply one control,
    /// then plan for the tick's iterations if planning; timed by `clock`.
    pub fn tick(&mut self, plant: &mut impl Plant<NX, NU>, clock: &impl Clock) -> TickReport {
        let t0 = clock.now_us();
        let mut r = TickReport {
            phase: self.phase,
            ..TickReport::default()
        };
        if self.done() {
            return r;
        }
        self.stats.ticks += 1;
        self.episode_ticks += 1;
        let x = plant.state();
        if let Some(map) = self.maps.take() {
            self.adopt_map(map, &mut r);
        }
        let p = self.problem;
        if !state_valid(&p.robot, &p.map, &x) {
            self.phase = Phase::Failed(Fault::Unsafe);
        }
        let u = match self.phase {
            Phase::Planning => self.planning(&x, &mut r),
            Phase::Executing => self.executing(&x, &mut r),
            Phase::Stopping => self.stopping(&x, &mut r),
            Phase::Arrived | Phase::Failed(_) => None,
        };
        if let Some(u) = u {
            plant.apply(&u);
            self.last_u = u;
        }
        if self.phase == Phase::Planning {
            let t = clock.now_us();
            self.plan_step(&mut r);
            r.planner_us = clock.now_us().saturating_sub(t);
        }
        r.work_us = clock.now_us().saturating_sub(t0);
        r.overrun = r.work_us > self.settings.deadline_us;
        self.stats.overruns += r.overrun as u32;
        self.stats.worst_work_us = self.stats.worst_work_us.max(r.work_us);
        r.phase = self.phase;
        r
    }

    /// Take a new map: replan if what is left of the plan crosses it.
    fn adopt_map(&mut self, map: MapRef<'a>, r: &mut TickReport) {
        self.problem.map = map;
        match self.phase {
            Phase::Planning => {
                // The tree grew on the old map: start over on the new one.
                let start = self.problem.start;
                self.replan(Cause::MapChanged, r);
                if self.phase == Phase::Stopping {
                    self.restart(start);
                }
            }
            Phase::Executing if self.rest_blocked() => self.replan(Cause::MapChanged, r),
            _ => {}
        }
    }

    /// Whether the plan from the nominal on now crosses an obstacle.
    fn rest_blocked(&self) -> bool {
        let Some(plan) = self.planner.best() else {
            return false;
        };
        let p = &self.problem;
        let mut x = self.cursor.x;
        for (i, leg) in plan.legs.iter().enumerate().skip(self.cursor.leg) {
            let done = if i == self.cursor.leg {
                self.cursor.step
            } else {
                0
            };
            let steps = leg.steps.saturating_sub(done) as u32;
            match propagate_checked(&p.robot, &p.map, &p.prop, &x, &leg.u, steps) {
                Ok(y) => x = y,
                Err(_) => return true,
            }
        }
        false
    }

    /// Count a replan of `cause` and brake (or fail past `max_replans`).
    fn replan(&mut self, cause: Cause, r: &mut TickReport) {
        let s = &mut self.stats;
        match cause {
            Cause::Tracking => s.replans_tracking += 1,
            Cause::MapChanged => s.replans_map += 1,
            Cause::MissedGoal => s.replans_goal += 1,
            Cause::TreeFull => s.restarts_full += 1,
        }
        r.replan = Some(cause);
        if s.replans() > self.settings.max_replans {
            self.phase = Phase::Failed(Fault::TooManyReplans);
        } else {
            self.phase = Phase::Stopping;
            self.stop_ticks = 0;
        }
    }

    /// Restart the planner from `x` (at rest): back to Planning.
    fn restart(&mut self, x: [Real; NX]) {
        let p = self.problem;
        let problem = match Problem::new(p.robot, p.map, x, p.goal, p.prop) {
            Ok(problem) => problem,
            Err(e) => {
                self.phase = Phase::Failed(Fault::Replan(e));
                return;
            }
        };
        if let Err(e) = self.planner.restart(problem) {
            self.phase = Phase::Failed(Fault::Replan(e));
            return;
        }
        self.problem = problem;
        self.cursor = Cursor {
            leg: 0,
            step: 0,
            x: problem.start,
        };
        self.episode_ticks = 0;
        self.first_plan_tick = None;
        self.phase = Phase::Planning;
    }

    /// Hold at rest at the planning start; move once the plan is ready.
    fn planning(&mut self, x: &[Real; NX], r: &mut TickReport) -> Option<[Real; NU]> {
        let ready = self
            .first_plan_tick
            .is_some_and(|t| self.episode_ticks >= t + self.settings.refine_ticks);
        if ready && self.planner.best().is_some() {
            self.cursor = Cursor {
                leg: 0,
                step: 0,
                x: self.problem.start,
            };
            self.settle = 0;
            self.stats.plans += 1;
            self.phase = Phase::Executing;
            return self.executing(x, r);
        }
        if self.first_plan_tick.is_none() && self.episode_ticks > self.settings.max_plan_ticks {
            self.phase = Phase::Failed(Fault::NoPlan);
            return None;
        }
        let p = &self.problem;
        let n = self.settings.track.horizon as usize;
        self.reference
            .hold(rest_of::<D, NX, NU>(&p.start), p.robot.hold_control(), n);
        Some(lqr_control(
            &p.robot,
            &p.prop,
            &self.settings.track,
            &self.reference,
            x,
        ))
    }

    /// Track the nominal; detect arrival, straying and a missed goal.
    fn executing(&mut self, x: &[Real; NX], r: &mut TickReport) -> Option<[Real; NU]> {
        let p = self.problem;
        let Some(plan) = self.planner.best() else {
            // Cannot happen (a plan was adopted and the planner is idle),
            // but a plan that vanished is a reason to stop, not to panic.
            self.replan(Cause::Tracking, r);
            return Some(p.robot.brake(x, &self.last_u, &p.prop));
        };
        let finished = self.cursor.leg >= plan.legs.len();
        let err = distance(&p.robot, x, &self.cursor.x);
        if !finished {
            r.tracking_error = err;
            self.stats.max_tracking_error = self.stats.max_tracking_error.max(err);
        }
        if finished && p.goal.contains::<D, NU>(x) {
            self.phase = Phase::Arrived;
            return Some(p.robot.brake(x, &self.last_u, &p.prop));
        }
        if finished {
            self.settle += 1;
            if self.settle > self.settings.settle_ticks {
                self.replan(Cause::MissedGoal, r);
                return Some(p.robot.brake(x, &self.last_u, &p.prop));
            }
        } else if err > self.settings.tolerance {
            self.replan(Cause::Tracking, r);
            return Some(p.robot.brake(x, &self.last_u, &p.prop));
        }
        // The reference: the next `horizon` nominal steps, then rest at the
        // plan's end.
        let end = rest_of::<D, NX, NU>(&plan.end());
        let mut c = self.cursor;
        self.reference.reset(c.x);
        for _ in 0..self.settings.track.horizon {
            let (u, y) = match plan.legs.get(c.leg) {
                Some(leg) => {
                    advance(&mut c, plan, &p);
                    (leg.u, c.x)
                }
                None => (p.robot.hold_control(), end),
            };
            self.reference.push(u, y);
        }
        if finished {
            self.reference.xs[0] = end;
        }
        let u = lqr_control(&p.robot, &p.prop, &self.settings.track, &self.reference, x);
        if !finished {
            advance(&mut self.cursor, plan, &p);
        }
        Some(u)
    }

    /// Brake until at rest, then restart the planner there.
    fn stopping(&mut self, x: &[Real; NX], r: &mut TickReport) -> Option<[Real; NU]> {
        let p = self.problem;
        let s = &self.settings;
        if at_rest::<D, NX, NU>(x, s.rest_speed, s.rest_rate) {
            self.restart(*x);
            if self.phase != Phase::Planning {
                return None;
            }
            return self.planning(x, r);
        }
        self.stop_ticks += 1;
        if self.stop_ticks > s.max_stop_ticks {
            self.phase = Phase::Failed(Fault::CannotStop);
            return None;
        }
        Some(p.robot.brake(x, &self.last_u, &p.prop))
    }

    /// The planner's iterations for this tick.
    fn plan_step(&mut self, r: &mut TickReport) {
        let before = self.planner.stats().iterations;
        let step = self.planner.step(self.settings.iterations_per_tick);
        let ran = self.planner.stats().iterations.saturating_sub(before);
        r.iterations = ran as u32;
        self.stats.iterations += ran;
        match step {
            Step::Improved { .. } => {
                r.improved = true;
                self.first_plan_tick.get_or_insert(self.episode_ticks);
            }
            Step::TreeFull => {
                r.tree_full = true;
                self.stats.full_ticks += 1;
                if self.planner.best().is_none() {
                    let start = self.problem.start;
                    self.replan(Cause::TreeFull, r);
                    if self.phase == Phase::Stopping {
                        self.restart(start);
                    }
                }
            }
            Step::Searching => {}
        }
    }
}

/// One nominal step along `plan` from cursor `c`; leg ends are snapped to
/// the plan's recorded states (the same numbers, kept exact).
fn advance<D: SafeStop<NX, NU>, const NX: usize, const NU: usize>(
    c: &mut Cursor<NX>,
    plan: &Path<NX, NU, MAX_LEGS>,
    p: &Problem<'_, D, NX, NU>,
) {
    let Some(leg) = plan.legs.get(c.leg) else {
        return;
    };
    c.x = nominal_step(&p.robot, &p.prop, &c.x, &leg.u);
    c.step += 1;
    if c.step >= leg.steps {
        c.x = leg.end;
        c.leg += 1;
        c.step = 0;
    }
}

/// `x` brought to rest: velocities, rates and the bounded angles (the
/// quadrotor's pitch and roll) zero; positions and circular angles kept.
fn rest_of<D: SafeStop<NX, NU>, const NX: usize, const NU: usize>(x: &[Real; NX]) -> [Real; NX] {
    core::array::from_fn(|i| match D::KINDS[i] {
        DimKind::Position | DimKind::Angle { wrap: true } => x[i],
        _ => 0.0,
    })
}
