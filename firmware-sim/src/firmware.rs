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
//!   started (the tracker about that rest point); the planner runs on the
//!   problem from there, with the robot's footprint grown by `margin`; once
//!   it has a plan and `refine_ticks` more ticks to improve it, the loop
//!   moves.
//! - [`Phase::Executing`]: the tracker follows the plan's nominal states
//!   step by step (closed loop). The robot arrives when the nominal has run
//!   out and the measured state is in the goal region (within
//!   `settle_ticks`). Tracking error beyond `tolerance` or into the margin,
//!   a map update that blocks what is left of the plan, or a missed goal
//!   decide a replan, and when to stop for it: the robot keeps to the part
//!   of the plan still free up to a point where the plan is slow, or where
//!   braking is safe by the model, or stops now when there is neither.
//! - [`Phase::Stopping`]: the tracker to rest at that slow point, or the
//!   robot's brake ([`SafeStop`], along the plan), until at rest; then the
//!   planner restarts from there: back to Planning.
//! - [`Phase::Arrived`] and [`Phase::Failed`] end the mission.

use crate::clock::Clock;
use crate::mailbox::Mailbox;
use crate::plant::Plant;
use crate::replan::Replan;
use crate::stop::{at_rest, SafeStop};
use crate::track::{apply_gain, lqr_control, lqr_gain, nominal_step, Reference, TrackSettings};
use s3f_core::collision::{propagate_checked, state_valid};
use s3f_core::map::MapRef;
use s3f_core::planner::{Problem, Step};
use s3f_core::robot::DimKind;
use s3f_core::space::{distance, wrap_angle};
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
    /// Ticks the robot may wait for a plan (planner restarts included)
    /// before the mission fails.
    pub max_plan_ticks: u32,
    /// Ticks without a solution after which the planner starts over with
    /// another seed (0: never; a full tree restarts it anyway).
    pub restart_ticks: u32,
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
    /// Four iterations per 50 ms tick within a 40 ms deadline; replan beyond
    /// 0.5 of tracking error (the goal region's size in the metric); plan
    /// 10 cm wider than the robot.
    fn default() -> Self {
        Self {
            iterations_per_tick: 4,
            deadline_us: 40_000,
            refine_ticks: 20,
            max_plan_ticks: 2000,
            restart_ticks: 0,
            tolerance: 0.5,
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
        if self.iterations_per_tick == 0 {
            return Err(Error::InvalidSetting("iterations_per_tick"));
        }
        if self.deadline_us == 0 {
            return Err(Error::InvalidSetting("deadline_us"));
        }
        if !(self.margin.is_finite() && self.margin >= 0.0) {
            return Err(Error::InvalidSetting("margin"));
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
    /// The tree filled up without a solution: the planner starts over.
    TreeFull,
    /// No solution within `restart_ticks`: the planner starts over with
    /// another seed (a randomised planner's time to a first solution has a
    /// long tail; fresh starts cut it).
    Stalled,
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
    /// Planner restarts after `restart_ticks` without a solution.
    pub restarts_stalled: u32,
    /// The largest tracking error seen while executing.
    pub max_tracking_error: Real,
    /// Plans made with less than the margin (the robot had stopped, or the
    /// goal lies, closer than that to an obstacle).
    pub reduced_margins: u32,
}

impl LoopStats {
    /// Replans of the robot: strayed, map changed, goal missed.
    pub fn replans(&self) -> u32 {
        self.replans_tracking + self.replans_map + self.replans_goal
    }

    /// Restarts of the planner while waiting for a plan.
    pub fn restarts(&self) -> u32 {
        self.restarts_full + self.restarts_stalled
    }
}

/// How the robot stops for a replan.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Stop {
    /// The robot's brake ([`SafeStop::brake`]), along the plan.
    Brake,
    /// The tracker, to rest at the plan's point where it was slow.
    Hold,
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
    /// The robot the current plan was made for (inflated by the margin, or
    /// not where that did not fit).
    plan_robot: D,
    planner: P,
    settings: FirmwareSettings,
    maps: Mailbox<MapRef<'a>>,
    phase: Phase,
    cursor: Cursor<NX>,
    /// While stopping: the point of the plan nearest the robot.
    nearest: Option<Cursor<NX>>,
    /// A replan decided while executing: its cause, the steps the robot
    /// keeps to the plan before stopping and how it stops then (see
    /// `stop_plan`).
    pending: Option<(Cause, u32, Stop)>,
    /// How the robot stops, while stopping.
    stop: Stop,
    /// Where the robot comes to rest with [`Stop::Hold`].
    hold_at: [Real; NX],
    /// How far (state metric) the robot was from `hold_at` when the hold
    /// began.
    hold_from: Real,
    reference: Reference<NX, NU>,
    last_u: [Real; NU],
    /// Ticks since the robot began to wait for a plan.
    episode_ticks: u32,
    /// Planner restarts for want of a solution since the robot began to
    /// wait: each two of them shrink the margin it plans with.
    episode_stalls: u32,
    /// Ticks since the planner was last restarted.
    planner_ticks: u32,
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
    /// The loop for `problem` (its robot as it is: the monitor's), starting
    /// at the robot's state at boot. The loop builds every problem its
    /// planner solves, the first one too: `planner` is restarted on it
    /// here, whatever it was built for.
    pub fn new(
        problem: Problem<'a, D, NX, NU>,
        planner: P,
        settings: FirmwareSettings,
    ) -> Result<Self, Error> {
        settings.validate()?;
        let mut fw = Self {
            problem,
            plan_robot: problem.robot,
            planner,
            settings,
            maps: Mailbox::new(),
            phase: Phase::Planning,
            cursor: Cursor {
                leg: 0,
                step: 0,
                x: problem.start,
            },
            nearest: None,
            pending: None,
            stop: Stop::Brake,
            hold_at: problem.start,
            hold_from: 0.0,
            reference: Reference::new(),
            last_u: problem.robot.hold_control(),
            episode_ticks: 0,
            episode_stalls: 0,
            planner_ticks: 0,
            first_plan_tick: None,
            settle: 0,
            stop_ticks: 0,
            stats: LoopStats::default(),
        };
        fw.plan_from(problem.start)?;
        Ok(fw)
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

    /// The nominal state `steps` control steps ahead of now, while
    /// executing (`None` past the plan's end): where the robot will be if
    /// it keeps to the plan.
    pub fn nominal_ahead(&self, steps: u32) -> Option<[Real; NX]> {
        let plan = self.plan()?;
        let mut c = self.cursor;
        for _ in 0..steps {
            if c.leg >= plan.legs.len() {
                return None;
            }
            advance(&mut c, plan, &self.problem);
        }
        Some(c.x)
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
        self.planner_ticks += 1;
        let x = plant.state();
        if let Some(map) = self.maps.take() {
            self.adopt_map(map, &x, &mut r);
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
    fn adopt_map(&mut self, map: MapRef<'a>, x: &[Real; NX], r: &mut TickReport) {
        self.problem.map = map;
        let phase = self.phase;
        match phase {
            // The tree grew on the old map: start over on the new one
            // (unless that replan was one too many).
            Phase::Planning if self.count(Cause::MapChanged, r) => {
                self.restart(self.problem.start);
            }
            // Counted once; a second update recomputes when to brake.
            Phase::Executing
                if self.rest_blocked()
                    && (self.pending.is_some() || self.count(Cause::MapChanged, r)) =>
            {
                let (k, how) = self.stop_plan(x);
                self.pending = Some((Cause::MapChanged, k, how));
            }
            _ => {}
        }
    }

    /// Whether the plan from the nominal on now crosses an obstacle.
    fn rest_blocked(&self) -> bool {
        let left = self
            .planner
            .best()
            .map_or(0, |plan| remaining(plan, &self.cursor));
        self.free_steps(left) < left
    }

    /// Nominal steps from now, up to `max`, that stay clear of the loop's
    /// map with the plan's margin.
    fn free_steps(&self, max: u32) -> u32 {
        let Some(plan) = self.planner.best() else {
            return 0;
        };
        let p = &self.problem;
        let mut c = self.cursor;
        for k in 0..max {
            let Some(leg) = plan.legs.get(c.leg) else {
                return k;
            };
            if propagate_checked(&self.plan_robot, &p.map, &p.prop, &c.x, &leg.u, 1).is_err() {
                return k;
            }
            advance(&mut c, plan, p);
        }
        max
    }

    /// Count a replan or a restart of `cause`; `false` (and the mission
    /// failed) past `max_replans` replans.
    fn count(&mut self, cause: Cause, r: &mut TickReport) -> bool {
        let s = &mut self.stats;
        match cause {
            Cause::Tracking => s.replans_tracking += 1,
            Cause::MapChanged => s.replans_map += 1,
            Cause::MissedGoal => s.replans_goal += 1,
            Cause::TreeFull => s.restarts_full += 1,
            Cause::Stalled => s.restarts_stalled += 1,
        }
        r.replan = Some(cause);
        if s.replans() > self.settings.max_replans {
            self.phase = Phase::Failed(Fault::TooManyReplans);
            return false;
        }
        true
    }

    /// Start stopping `how`, from the nominal on.
    fn begin_stop(&mut self, x: &[Real; NX], how: Stop) -> [Real; NU] {
        self.phase = Phase::Stopping;
        self.pending = None;
        self.stop_ticks = 0;
        self.stop = how;
        self.nearest = Some(self.cursor);
        self.hold_at = rest_of::<D, NX, NU>(&self.cursor.x);
        self.hold_from = distance(&self.problem.robot, x, &self.hold_at);
        self.stop_control(x)
    }

    /// When and how to stop for a replan decided now, at the measured state
    /// `x`: the robot keeps to the part of the plan still free (at most
    /// [`MAX_BRAKE_DELAY`] steps) up to the first point where the plan is
    /// slow (within `slow` of rest in the state metric) and from which the
    /// tracker's hold comes to rest clear of the map (with the plan's
    /// margin, by the model), and the tracker brings it to rest there;
    /// without one, it brakes from the first of
    /// 0, 2, 4, ... steps ahead from which the robot's brake comes to rest
    /// clear of the map (with the plan's margin, or else half of it; by
    /// the model, from the measured state now and the nominal later); and
    /// without that, it stops now. A robot far off the plan stops now where
    /// that is clear by the model, and searches the plan as above where not.
    fn stop_plan(&self, x: &[Real; NX]) -> (u32, Stop) {
        let p = &self.problem;
        let slow =
            |y: &[Real; NX]| distance(&p.robot, y, &rest_of::<D, NX, NU>(y)) <= self.settings.slow;
        let Some(plan) = self.planner.best() else {
            return (0, Stop::Brake);
        };
        let half = p.robot.inflated(0.5 * self.settings.margin);
        // Off the plan by more than half the tolerance (a shove), the
        // nominal says little about where the robot will be: stop now,
        // if stopping from here is clear by the model; if it is not (a
        // shove toward an obstacle the plan turns away from), the tracker
        // is the safer way back, and the search below picks where to stop.
        if distance(&p.robot, x, &self.cursor.x) > 0.5 * self.settings.tolerance {
            let (how, safe) = if slow(x) {
                (Stop::Hold, self.hold_is_safe(x, rest_of::<D, NX, NU>(x)))
            } else {
                let brake = |robot: &D| self.brake_is_safe(robot, x, self.cursor);
                (Stop::Brake, brake(&self.plan_robot) || brake(&half))
            };
            if safe {
                return (0, how);
            }
        }
        let free = self.free_steps(MAX_BRAKE_DELAY);
        let (mut c, mut tries) = (self.cursor, 0);
        for k in 0..=free {
            if k % HOLD_STRIDE == 0 && tries < MAX_HOLD_TRIES && slow(&c.x) {
                tries += 1;
                let from = if k == 0 { *x } else { c.x };
                if self.hold_is_safe(&from, rest_of::<D, NX, NU>(&c.x)) {
                    return (k, Stop::Hold);
                }
            }
            advance(&mut c, plan, p);
        }
        for robot in [&self.plan_robot, &half] {
            let (mut c, mut y) = (self.cursor, *x);
            let mut k = 0;
            while k <= free {
                if self.brake_is_safe(robot, &y, c) {
                    return (k, Stop::Brake);
                }
                advance(&mut c, plan, p);
                advance(&mut c, plan, p);
                (y, k) = (c.x, k + 2);
            }
        }
        (0, if slow(x) { Stop::Hold } else { Stop::Brake })
    }

    /// Whether the tracker's hold at `at` brings the robot from `x` to rest
    /// within `max_stop_ticks` steps with the plan's margin clear of the
    /// loop's map, by the model (the gain of the rest point kept for the
    /// whole stop, heading included).
    fn hold_is_safe(&self, x: &[Real; NX], at: [Real; NX]) -> bool {
        let p = &self.problem;
        let s = &self.settings;
        let u = p.robot.hold_control();
        let mut reference = Reference::new();
        reference.hold(at, u, s.track.horizon as usize);
        let Some(gain) = lqr_gain(&p.robot, &p.prop, &s.track, &reference) else {
            return false;
        };
        let mut y = *x;
        for _ in 0..s.max_stop_ticks {
            if !state_valid(&self.plan_robot, &p.map, &y) {
                return false;
            }
            if at_rest::<D, NX, NU>(&y, s.rest_speed, s.rest_rate) {
                return true;
            }
            let v = apply_gain(&p.robot, &gain, &at, &u, &y);
            y = nominal_step(&p.robot, &p.prop, &y, &v);
        }
        false
    }

    /// Whether braking from `x` (the plan's nearest point starting at `c`)
    /// comes to rest within `max_stop_ticks` steps without `robot`'s
    /// footprint touching the loop's map, by the model.
    fn brake_is_safe(&self, robot: &D, x: &[Real; NX], c: Cursor<NX>) -> bool {
        let p = &self.problem;
        let s = &self.settings;
        let plan = self.planner.best();
        let mut nearest = Some(c);
        let (mut y, mut last) = (*x, self.last_u);
        if !state_valid(robot, &p.map, &y) {
            return false;
        }
        for _ in 0..s.max_stop_ticks {
            if at_rest::<D, NX, NU>(&y, s.rest_speed, s.rest_rate) {
                return true;
            }
            last = brake_along(p, plan, &mut nearest, &y, &last);
            y = nominal_step(&p.robot, &p.prop, &y, &last);
            if !state_valid(robot, &p.map, &y) {
                return false;
            }
        }
        false
    }

    /// Restart the planner from `x` (at rest): back to Planning.
    fn restart(&mut self, x: [Real; NX]) {
        match self.plan_from(x) {
            Ok(()) => self.phase = Phase::Planning,
            Err(e) => self.phase = Phase::Failed(Fault::Replan(e)),
        }
    }

    /// Restart the planner on the problem from `x`: with the footprint
    /// inflated by the margin, or by half of it, or the robot's own, the
    /// first whose start and goal are clear; after two restarts without a
    /// solution, from half the margin on, and after four, with the robot's
    /// own footprint (the margin is room for tracking errors, and a
    /// passage narrower than it, after an obstacle appeared, may be the
    /// only way left).
    fn plan_from(&mut self, x: [Real; NX]) -> Result<(), Error> {
        let p = self.problem;
        let m = self.settings.margin;
        let shrink = (self.episode_stalls / 2).min(2) as usize;
        let mut problem = Err(Error::StartInCollision);
        for (i, margin) in [m, 0.5 * m, 0.0].into_iter().enumerate().skip(shrink) {
            problem = Problem::new(p.robot.inflated(margin), p.map, x, p.goal, p.prop);
            if problem.is_ok() {
                if i > 0 {
                    self.stats.reduced_margins += 1;
                }
                break;
            }
        }
        let problem = problem?;
        self.planner.restart(problem)?;
        self.problem.start = problem.start;
        self.plan_robot = problem.robot;
        self.cursor = Cursor {
            leg: 0,
            step: 0,
            x: problem.start,
        };
        self.planner_ticks = 0;
        self.first_plan_tick = None;
        self.pending = None;
        self.nearest = None;
        Ok(())
    }

    /// Hold at rest at the planning start; move once the plan is ready.
    fn planning(&mut self, x: &[Real; NX], r: &mut TickReport) -> Option<[Real; NU]> {
        let ready = self
            .first_plan_tick
            .is_some_and(|t| self.planner_ticks >= t + self.settings.refine_ticks);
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
        Some(self.hold(x, rest_of::<D, NX, NU>(&self.problem.start)))
    }

    /// Track the nominal; detect arrival, straying and a missed goal. A
    /// replan brakes as soon as braking is safe; until then the robot keeps
    /// to the plan (whose part up to the robot's stop is still free).
    fn executing(&mut self, x: &[Real; NX], r: &mut TickReport) -> Option<[Real; NU]> {
        let p = self.problem;
        let Some(plan) = self.planner.best() else {
            // Cannot happen (a plan was adopted and the planner is idle),
            // but a plan that vanished is a reason to stop, not to panic.
            return Some(self.begin_stop(x, Stop::Brake));
        };
        // A robot ahead of its nominal (pushed along the plan) follows the
        // plan from where it is on it, not from where the clock says: the
        // nominal moves forward to the plan's point nearest the robot, so
        // that the robot turns where the plan turns instead of cutting the
        // corner late (measured: a car shoved 0.8 m/s forward toward a
        // wall the plan turned away from hit it while its time-indexed
        // reference was still 0.4 m behind).
        catch_up(&mut self.cursor, plan, &p, x);
        let finished = self.cursor.leg >= plan.legs.len();
        let err = distance(&p.robot, x, &self.cursor.x);
        if !finished {
            r.tracking_error = err;
            self.stats.max_tracking_error = self.stats.max_tracking_error.max(err);
        }
        if finished && p.goal.contains::<D, NU>(x) {
            // Judged on the measurement; what the robot does next is the
            // next mission's.
            self.phase = Phase::Arrived;
            return None;
        }
        if finished {
            self.settle += 1;
            if self.settle > self.settings.settle_ticks || self.pending.is_some() {
                if self.pending.is_none() && !self.count(Cause::MissedGoal, r) {
                    return None;
                }
                return Some(self.begin_stop(x, Stop::Brake));
            }
        } else if self.pending.is_none()
            && (err > self.settings.tolerance || !state_valid(&self.plan_robot, &p.map, x))
        {
            // Strayed, or into the margin the plan kept from obstacles.
            if !self.count(Cause::Tracking, r) {
                return None;
            }
            let (k, how) = self.stop_plan(x);
            self.pending = Some((Cause::Tracking, k, how));
        }
        if let Some((cause, left, how)) = self.pending {
            if left == 0 {
                return Some(self.begin_stop(x, how));
            }
            self.pending = Some((cause, left - 1, how));
        }
        // The plan borrowed again: `count` and the safety check needed all
        // of `self`.
        let Some(plan) = self.planner.best() else {
            return Some(self.begin_stop(x, Stop::Brake));
        };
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
        let s = &self.settings;
        if at_rest::<D, NX, NU>(x, s.rest_speed, s.rest_rate) {
            self.episode_ticks = 0;
            self.episode_stalls = 0;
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
        Some(self.stop_control(x))
    }

    /// The stopping control: the brake, or the tracker to rest.
    fn stop_control(&mut self, x: &[Real; NX]) -> [Real; NU] {
        match self.stop {
            Stop::Brake => self.brake(x),
            // A hold that moves the robot away from its rest point (the
            // linearisation far from where it holds: measured, a quadrotor
            // whose yaw drifted rolled past 1.4 rad) gives way to the
            // robot's brake for the rest of the stop.
            Stop::Hold
                if distance(&self.problem.robot, x, &self.hold_at)
                    > self.hold_from + 2.0 * self.settings.tolerance =>
            {
                self.stop = Stop::Brake;
                self.brake(x)
            }
            Stop::Hold => self.hold(x, self.hold_at),
        }
    }

    /// The tracker to rest at `at` (the hold control there), with each
    /// heading aimed at most [`HOLD_TURN`] from where it is: a quadrotor's
    /// yaw, which its small yaw torque corrects slowly, would otherwise
    /// skew the linearisation of every horizontal correction (measured: a
    /// yaw 0.6 rad off kept a hold oscillating by 0.3 m/s until it hit an
    /// obstacle).
    fn hold(&mut self, x: &[Real; NX], at: [Real; NX]) -> [Real; NU] {
        let p = &self.problem;
        let n = self.settings.track.horizon as usize;
        let at: [Real; NX] = core::array::from_fn(|i| match D::KINDS[i] {
            DimKind::Angle { wrap: true } => {
                x[i] + wrap_angle(at[i] - x[i]).clamp(-HOLD_TURN, HOLD_TURN)
            }
            _ => at[i],
        });
        self.reference.hold(at, p.robot.hold_control(), n);
        lqr_control(&p.robot, &p.prop, &self.settings.track, &self.reference, x)
    }

    /// The brake, along the plan where the robot is on it.
    fn brake(&mut self, x: &[Real; NX]) -> [Real; NU] {
        let plan = match self.nearest {
            Some(_) => self.planner.best(),
            None => None,
        };
        brake_along(&self.problem, plan, &mut self.nearest, x, &self.last_u)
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
                self.first_plan_tick.get_or_insert(self.planner_ticks);
            }
            Step::TreeFull => {
                r.tree_full = true;
                self.stats.full_ticks += 1;
                if self.planner.best().is_none() && self.count(Cause::TreeFull, r) {
                    self.episode_stalls += 1;
                    self.restart(self.problem.start);
                }
            }
            Step::Searching => {}
        }
        let stalled = self.settings.restart_ticks > 0
            && self.planner_ticks >= self.settings.restart_ticks
            && self.planner.best().is_none();
        if self.phase == Phase::Planning && stalled && self.count(Cause::Stalled, r) {
            self.episode_stalls += 1;
            self.restart(self.problem.start);
        }
    }
}

/// Steps between the slow points of a plan tried as places to stop.
const HOLD_STRIDE: u32 = 5;

/// Most slow points tried (each a simulated stop).
const MAX_HOLD_TRIES: u32 = 12;

/// Most heading error (rad) the hold aims to correct at once.
const HOLD_TURN: Real = 0.2;

/// Nominal steps the brake's nearest-point search may move per tick.
const MAX_SEARCH: usize = 40;

/// Most steps the loop keeps to a plan after deciding to replan, waiting
/// for a point from which braking is safe: 5 s at the default step, longer
/// than an S3F edge of 80 steps, whose ends (the tree's nodes) are states
/// the robot's brake handles well (the quadrotor's are near hover: its
/// recovery law needs seconds to stop out of a banked turn).
pub const MAX_BRAKE_DELAY: u32 = 100;

/// Control steps of `plan` left from cursor `c`.
fn remaining<const NX: usize, const NU: usize>(
    plan: &Path<NX, NU, MAX_LEGS>,
    c: &Cursor<NX>,
) -> u32 {
    plan.legs
        .iter()
        .skip(c.leg)
        .map(|l| l.steps as u32)
        .sum::<u32>()
        .saturating_sub(c.step as u32)
}

/// The robot's brake from `x`, along `plan` where the robot is on it:
/// `nearest` (the plan's point nearest the robot, `None` without a plan)
/// moves forward while the next nominal position is closer to the robot's,
/// and its control is the brake's `along`; without a plan, `last`.
fn brake_along<D: SafeStop<NX, NU>, const NX: usize, const NU: usize>(
    p: &Problem<'_, D, NX, NU>,
    plan: Option<&Path<NX, NU, MAX_LEGS>>,
    nearest: &mut Option<Cursor<NX>>,
    x: &[Real; NX],
    last: &[Real; NU],
) -> [Real; NU] {
    let (Some(plan), Some(c)) = (plan, nearest.as_mut()) else {
        return p.robot.brake(x, last, &p.prop);
    };
    catch_up(c, plan, p, x);
    match plan.legs.get(c.leg) {
        Some(leg) => p.robot.brake(x, &leg.u, &p.prop),
        None => p.robot.brake(x, last, &p.prop),
    }
}

/// Squared distance of the position dimensions of `a` and `b`.
fn gap<D: SafeStop<NX, NU>, const NX: usize, const NU: usize>(
    a: &[Real; NX],
    b: &[Real; NX],
) -> Real {
    (0..NX)
        .filter(|&i| D::KINDS[i] == DimKind::Position)
        .map(|i| (a[i] - b[i]) * (a[i] - b[i]))
        .sum()
}

/// Move cursor `c` forward along `plan` (at most [`MAX_SEARCH`] steps)
/// while the next nominal position is closer to the robot's at `x`.
fn catch_up<D: SafeStop<NX, NU>, const NX: usize, const NU: usize>(
    c: &mut Cursor<NX>,
    plan: &Path<NX, NU, MAX_LEGS>,
    p: &Problem<'_, D, NX, NU>,
    x: &[Real; NX],
) {
    for _ in 0..MAX_SEARCH {
        let mut next = *c;
        advance(&mut next, plan, p);
        if next == *c || gap::<D, NX, NU>(&next.x, x) >= gap::<D, NX, NU>(&c.x, x) {
            break;
        }
        *c = next;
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
