//! The control tick: one [`Control::tick`] per control period, and
//! nothing in it that takes longer than a tick.
//!
//! A tick reads the plant, takes the messages (a map update), checks the
//! state is safe, takes the planner task's replies, computes one control by
//! the phase the mission is in and applies it. The planning, the plan's
//! gains and the search for where to stop all run in the planner task
//! ([`crate::task`]), which the tick asks through the [`Link`]: the tick
//! follows the stored [`crate::trajectory::Trajectory`] (a table look-up
//! and a gain times the error), holds at rest with a gain computed once
//! per rest point, and brakes with the robot's law. The caller's clock
//! times the tick's work against the deadline; an overrun is reported and
//! counted, never silent.
//!
//! The phases:
//! - [`Phase::Planning`]: the robot is held at rest where the planning
//!   started; the task plans from there and replies with a plan.
//! - [`Phase::Executing`]: the tick follows the trajectory step by step
//!   (closed loop). The robot arrives when the nominal has run out and the
//!   measured state is in the goal region (within `settle_ticks`).
//!   Tracking error beyond `tolerance` or into the margin, or a map update
//!   that blocks what is left of the plan, asks the task where to stop; the
//!   robot keeps to the plan meanwhile, and until the point the task
//!   names (at once when the task finds no stop clear by the model). A
//!   missed goal brakes at once, and so does a step the tracker aims at
//!   that the map blocks (the robot's own footprint), whatever the task
//!   has answered so far.
//! - [`Phase::Stopping`]: the tracker to rest at that slow point, or the
//!   robot's brake ([`SafeStop`], along the plan), until at rest; then the
//!   task plans from there: back to Planning.
//! - [`Phase::Arrived`] and [`Phase::Failed`] end the mission.

use crate::clock::Clock;
use crate::firmware::{Cause, Fault, FirmwareSettings, LoopStats, Phase, TickReport};
use crate::link::{self, Link, Reply, Request, Shared, Stop};
use crate::plant::Plant;
use crate::stop::{at_rest, SafeStop};
use crate::task::{creep, rest_of};
use crate::track::{apply_gain, hold_gain, nominal_step, Gain};
use crate::trajectory::Trajectory;
use s3f_core::collision::state_valid;
use s3f_core::integrate::Propagator;
use s3f_core::map::MapRef;
use s3f_core::planner::Problem;
use s3f_core::robot::{DimKind, Dynamics};
use s3f_core::space::{difference, distance, wrap_angle};
use s3f_core::{Error, Real};

/// Most heading error (rad) the hold aims to correct at once.
const HOLD_TURN: Real = 0.2;

/// A stop search asked of the task: its cause, and whether the replan was
/// counted already.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Awaiting {
    cause: Cause,
    counted: bool,
}

/// The control tick's state.
pub struct Control<'a, D, const NX: usize, const NU: usize> {
    problem: Problem<'a, D, NX, NU>,
    /// The robot the current plan was made for.
    plan_robot: D,
    settings: FirmwareSettings,
    /// The state measured at the last tick (where a map update between
    /// two ticks predicts the robot from).
    last_x: [Real; NX],
    phase: Phase,
    /// The trajectory's step the tracker aims at.
    cursor: usize,
    /// While stopping: the trajectory's step nearest the robot.
    nearest: Option<usize>,
    /// A replan decided while executing: its cause, the steps the robot
    /// keeps to the plan before stopping and how it stops then.
    pending: Option<(Cause, u32, Stop)>,
    /// A stop search asked of the task, not answered yet.
    awaiting: Option<Awaiting>,
    /// A stop search to ask at the end of this tick (`true`: only if a
    /// map update blocks the plan).
    ask: Option<bool>,
    /// A replan a map update started between two ticks, for the next
    /// tick's report.
    posted: Option<Cause>,
    /// The number of the latest request (replies to older ones are stale).
    request: u32,
    /// The trajectory step of a stop search asked and not answered yet:
    /// the task keeps it in the ring until it answers.
    asked: Option<usize>,
    /// How the robot stops, while stopping.
    stop: Stop,
    /// The tracker's hold to rest: where, and its gain.
    hold_law: HoldLaw<NX, NU>,
    last_u: [Real; NU],
    /// Ticks since the robot began to wait for a plan.
    episode_ticks: u32,
    /// The task has a solution for the latest plan request (it is
    /// improving it): the wait no longer counts against `max_plan_ticks`.
    found: bool,
    settle: u32,
    stop_ticks: u32,
    stats: LoopStats,
}

impl<'a, D, const NX: usize, const NU: usize> Control<'a, D, NX, NU>
where
    D: SafeStop<NX, NU>,
{
    /// The tick for `problem` (its robot as it is: the monitor's), starting
    /// at the robot's state at boot: asks the task for the first plan.
    pub fn new<const S: usize>(
        problem: Problem<'a, D, NX, NU>,
        settings: FirmwareSettings,
        link: &Shared<Link<'a, D, NX, NU, S>>,
    ) -> Result<Self, Error> {
        settings.validate()?;
        let mut c = Self {
            problem,
            plan_robot: problem.robot,
            settings,
            last_x: problem.start,
            phase: Phase::Planning,
            cursor: 0,
            nearest: None,
            pending: None,
            awaiting: None,
            ask: None,
            posted: None,
            request: 0,
            asked: None,
            stop: Stop::Brake,
            hold_law: HoldLaw::new(problem.start, Real::INFINITY),
            last_u: problem.robot.hold_control(),
            episode_ticks: 0,
            found: false,
            settle: 0,
            stop_ticks: 0,
            stats: LoopStats::default(),
        };
        link::with(link, |l| c.plan_from(problem.start, true, l));
        Ok(c)
    }

    /// The current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The loop's settings.
    pub fn settings(&self) -> FirmwareSettings {
        self.settings
    }

    /// Counters so far.
    pub fn stats(&self) -> &LoopStats {
        &self.stats
    }

    /// The problem being planned or executed (its start is where the last
    /// planning started; its map the latest the loop knows).
    pub fn problem(&self) -> &Problem<'a, D, NX, NU> {
        &self.problem
    }

    /// The trajectory's step the tracker aims at, while executing.
    pub fn cursor(&self) -> Option<usize> {
        (self.phase == Phase::Executing).then_some(self.cursor)
    }

    /// A map update, between two ticks: adopted now, so that the task
    /// answers before the next tick (while planning, it plans again on the
    /// new map; while executing, it checks what is left of the plan from
    /// where the model says the robot will be at the next tick, and where
    /// to stop if the map blocks it).
    pub fn post_map<const S: usize>(
        &mut self,
        map: MapRef<'a>,
        link: &Shared<Link<'a, D, NX, NU, S>>,
    ) {
        if self.done() {
            return;
        }
        let mut r = TickReport::default();
        link::with(link, |l| self.adopt_map(map, l, &mut r));
        if let Some(blocked_only) = self.ask.take() {
            let p = self.problem;
            let next = nominal_step(&p.robot, &p.prop, &self.last_x, &self.last_u);
            link::with(link, |l| {
                self.ask_stop(&next, blocked_only, l);
                l.trajectory.set_floor(self.floor());
            });
        }
        self.posted = r.replan;
    }

    /// Whether the mission is over (arrived or failed).
    pub fn done(&self) -> bool {
        matches!(self.phase, Phase::Arrived | Phase::Failed(_))
    }

    /// One control period: read `plant`, compute and apply one control;
    /// timed by `clock`. The link is held for the whole tick.
    pub fn tick<const S: usize>(
        &mut self,
        plant: &mut impl Plant<NX, NU>,
        clock: &impl Clock,
        link: &Shared<Link<'a, D, NX, NU, S>>,
    ) -> TickReport {
        let t0 = clock.now_us();
        let mut r = TickReport {
            phase: self.phase,
            ..TickReport::default()
        };
        if self.done() {
            return r;
        }
        link::with(link, |l| self.control(plant, l, &mut r));
        r.work_us = clock.now_us().saturating_sub(t0);
        r.overrun = r.work_us > self.settings.deadline_us;
        self.stats.overruns += r.overrun as u32;
        self.stats.worst_work_us = self.stats.worst_work_us.max(r.work_us);
        r.phase = self.phase;
        r
    }

    fn control<const S: usize>(
        &mut self,
        plant: &mut impl Plant<NX, NU>,
        l: &mut Link<'a, D, NX, NU, S>,
        r: &mut TickReport,
    ) {
        self.stats.ticks += 1;
        self.episode_ticks += 1;
        let x = plant.state();
        self.last_x = x;
        // A replan a map update started between the ticks is this tick's.
        if let Some(c) = self.posted.take() {
            r.replan = Some(c);
        }
        while let Some((id, reply)) = l.replies.pop_front() {
            if id == self.request {
                self.asked = None;
                self.take_reply(reply, r);
            }
        }
        let p = self.problem;
        if !state_valid(&p.robot, &p.map, &x) {
            self.phase = Phase::Failed(Fault::Unsafe);
        }
        let u = match self.phase {
            Phase::Planning => self.planning(&x, l, r),
            Phase::Executing => self.executing(&x, l, r),
            Phase::Stopping => self.stopping(&x, l, r),
            Phase::Arrived | Phase::Failed(_) => None,
        };
        if let Some(u) = u {
            plant.apply(&u);
            self.last_u = u;
        }
        if let Some(blocked_only) = self.ask.take() {
            if matches!(self.phase, Phase::Executing | Phase::Stopping) {
                // The earliest the tick can act on the answer is the next
                // tick: the search starts where the model says the robot
                // will be then, at the step the tick will aim at.
                let next = nominal_step(&p.robot, &p.prop, &x, &self.last_u);
                self.ask_stop(&next, blocked_only, l);
            }
        }
        l.trajectory.set_floor(self.floor());
    }

    /// The lowest trajectory step the tick still reads: its cursor, where
    /// it brakes along the plan, and a stop search it asked for.
    fn floor(&self) -> usize {
        let nearest = self.nearest.filter(|_| self.phase == Phase::Stopping);
        [nearest, self.asked]
            .into_iter()
            .flatten()
            .fold(self.cursor, usize::min)
    }

    /// A reply of the task's to the latest request.
    fn take_reply(&mut self, reply: Reply<D>, r: &mut TickReport) {
        match reply {
            Reply::Plan { robot } if self.phase == Phase::Planning => {
                self.plan_robot = robot;
                self.cursor = 0;
                self.settle = 0;
                self.stats.plans += 1;
                self.phase = Phase::Executing;
            }
            Reply::Stop { at, how } if self.phase == Phase::Executing => {
                let Some(a) = self.awaiting.take() else {
                    return;
                };
                if !a.counted && !self.count(a.cause, r) {
                    return;
                }
                let left = (at as usize).saturating_sub(self.cursor) as u32;
                self.pending = Some((a.cause, left, how));
            }
            // The stop begun at once for a robot off its plan: kept (the
            // way the task says) if stopping now is right, else back to
            // the plan up to where the task says to stop.
            Reply::Stop { at, how } if self.phase == Phase::Stopping => {
                let Some(a) = self.awaiting.take() else {
                    return;
                };
                if at as usize <= self.cursor {
                    self.stop = how;
                } else {
                    let left = (at as usize - self.cursor) as u32;
                    self.phase = Phase::Executing;
                    self.pending = Some((a.cause, left, how));
                }
            }
            Reply::Solution => self.found = true,
            Reply::Clear => self.awaiting = None,
            Reply::Restarted(cause) => r.replan = Some(cause),
            Reply::Failed(f) if !self.done() => self.phase = Phase::Failed(f),
            _ => {}
        }
    }

    /// Ask the task for a plan from `x` (at rest): back to Planning.
    fn plan_from<const S: usize>(
        &mut self,
        x: [Real; NX],
        episode: bool,
        l: &mut Link<'a, D, NX, NU, S>,
    ) {
        self.request += 1;
        let map = self.problem.map;
        l.requests.post((
            self.request,
            Request::Plan {
                start: x,
                map,
                episode,
            },
        ));
        self.problem.start = x;
        self.found = false;
        self.phase = Phase::Planning;
        self.cursor = 0;
        self.asked = None;
        self.pending = None;
        self.awaiting = None;
        self.ask = None;
        self.nearest = None;
    }

    /// Ask the task where to stop, from the tick's step now.
    fn ask_stop<const S: usize>(
        &mut self,
        x: &[Real; NX],
        blocked_only: bool,
        l: &mut Link<'a, D, NX, NU, S>,
    ) {
        self.request += 1;
        self.asked = Some(self.cursor);
        l.requests.post((
            self.request,
            Request::Stop {
                map: self.problem.map,
                x: *x,
                last: self.last_u,
                at: self.cursor as u32,
                blocked_only,
            },
        ));
    }

    /// Take a new map: while planning, plan again on it; while executing,
    /// ask the task whether it blocks what is left of the plan.
    fn adopt_map<const S: usize>(
        &mut self,
        map: MapRef<'a>,
        l: &mut Link<'a, D, NX, NU, S>,
        r: &mut TickReport,
    ) {
        self.problem.map = map;
        let phase = self.phase;
        match phase {
            // The tree grew on the old map: start over on the new one
            // (unless that replan was one too many).
            Phase::Planning if self.count(Cause::MapChanged, r) => {
                self.plan_from(self.problem.start, false, l);
            }
            Phase::Executing => {
                // A search under way (the robot strayed) is asked again on
                // the new map; otherwise the map is counted once it blocks
                // the plan (a second update recomputes when to stop).
                let a = match self.awaiting {
                    Some(a) => a,
                    None => Awaiting {
                        cause: Cause::MapChanged,
                        counted: self.pending.is_some(),
                    },
                };
                let blocked_only = a.cause == Cause::MapChanged;
                self.awaiting = Some(a);
                self.ask = Some(blocked_only);
            }
            _ => {}
        }
    }

    /// Count a replan of `cause`; `false` (and the mission failed) past
    /// `max_replans` replans.
    fn count(&mut self, cause: Cause, r: &mut TickReport) -> bool {
        let s = &mut self.stats;
        match cause {
            Cause::Tracking => s.replans_tracking += 1,
            Cause::MapChanged => s.replans_map += 1,
            Cause::MissedGoal => s.replans_goal += 1,
            Cause::Behind => s.replans_behind += 1,
            Cause::TreeFull | Cause::Stalled => {}
        }
        r.replan = Some(cause);
        if s.replans() > self.settings.max_replans {
            self.phase = Phase::Failed(Fault::TooManyReplans);
            return false;
        }
        true
    }

    /// Hold at rest at the planning start until the task's plan comes.
    fn planning<const S: usize>(
        &mut self,
        x: &[Real; NX],
        l: &mut Link<'a, D, NX, NU, S>,
        r: &mut TickReport,
    ) -> Option<[Real; NU]> {
        if self.phase == Phase::Executing {
            return self.executing(x, l, r);
        }
        if !self.found && self.episode_ticks > self.settings.max_plan_ticks {
            self.phase = Phase::Failed(Fault::NoPlan);
            return None;
        }
        Some(self.hold(x, rest_of::<D, NX, NU>(&self.problem.start)))
    }

    /// Track the trajectory; detect arrival, straying and a missed goal. A
    /// replan keeps to the plan until the step the task names for the stop.
    fn executing<const S: usize>(
        &mut self,
        x: &[Real; NX],
        l: &mut Link<'a, D, NX, NU, S>,
        r: &mut TickReport,
    ) -> Option<[Real; NU]> {
        let p = self.problem;
        let t = &l.trajectory;
        // A robot ahead of its nominal (pushed along the plan) follows the
        // plan from where it is on it, not from where the clock says: the
        // nominal moves forward to the plan's point nearest the robot, so
        // that the robot turns where the plan turns instead of cutting the
        // corner late (measured: a car shoved 0.8 m/s forward toward a
        // wall the plan turned away from hit it while its time-indexed
        // reference was still 0.4 m behind).
        self.cursor = catch_up::<D, NX, NU, S>(self.cursor, t, x);
        let finished = self.cursor >= t.steps();
        let Some(point) = t.at(self.cursor).copied() else {
            // The planner task has not computed this step's gain yet (it
            // fell behind the tick), or the plan vanished: the robot's
            // brake holds it safe, and it plans again from rest.
            if self.pending.is_none() && self.awaiting.is_none() && !self.count(Cause::Behind, r) {
                return None;
            }
            return Some(self.begin_stop(x, Stop::Brake, &l.trajectory));
        };
        let err = distance(&p.robot, x, &point.x);
        if !finished {
            r.tracking_error = err;
            self.stats.max_tracking_error = self.stats.max_tracking_error.max(err);
        }
        if !finished && !state_valid(&p.robot, &p.map, &point.x) {
            // The step the tracker aims at runs into the map (an update
            // whose stop search has not answered yet, or a stop named too
            // late): brake now along the plan, never drive on into it.
            let cause = match (self.pending, self.awaiting) {
                (Some(_), _) | (_, Some(Awaiting { counted: true, .. })) => None,
                (_, Some(a)) => Some(a.cause),
                (None, None) => Some(Cause::MapChanged),
            };
            if cause.is_some_and(|c| !self.count(c, r)) {
                return None;
            }
            return Some(self.begin_stop(x, Stop::Brake, &l.trajectory));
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
                return Some(self.begin_stop(x, Stop::Brake, &l.trajectory));
            }
        } else if self.pending.is_none()
            && self.awaiting.is_none()
            && (err > self.settings.tolerance
                || (self.settings.heading_tolerance.is_finite()
                    && heading_error::<D, NX, NU>(x, &point.x) > self.settings.heading_tolerance)
                || !state_valid(&self.plan_robot, &p.map, x))
        {
            // Strayed, or into the margin the plan kept from obstacles.
            if !self.count(Cause::Tracking, r) {
                return None;
            }
            // Stop now (the tracker's hold where the robot is slow, else
            // the brake): what the task's search answers for a robot off
            // its plan when that is safe by the model. The task checks it
            // from where the stop takes the robot by the next tick, and may
            // send the robot back to the plan up to a safer place instead.
            let p = &self.problem;
            let slow = distance(&p.robot, x, &rest_of::<D, NX, NU>(x)) <= self.settings.slow;
            let how = if slow { Stop::Hold } else { Stop::Brake };
            let u = self.begin_stop(x, how, &l.trajectory);
            self.awaiting = Some(Awaiting {
                cause: Cause::Tracking,
                counted: true,
            });
            self.ask = Some(false);
            return Some(u);
        }
        if let Some((cause, left, how)) = self.pending {
            if left == 0 {
                return Some(self.begin_stop(x, how, &l.trajectory));
            }
            self.pending = Some((cause, left - 1, how));
        }
        let u = if finished {
            // At the plan's end: hold at its rest point.
            let rest = *l.trajectory.rest();
            let hold = p.robot.hold_control();
            point
                .gain
                .map_or(hold, |g| apply_gain(&p.robot, &g, &rest, &hold, x))
        } else {
            self.cursor += 1;
            point
                .gain
                .map_or(point.u, |g| apply_gain(&p.robot, &g, &point.x, &point.u, x))
        };
        Some(u)
    }

    /// Brake until at rest, then ask for a plan from there; at rest inside
    /// the goal region, the mission has arrived.
    ///
    /// Why the goal check: a plan that ends just outside the goal region
    /// (`MissedGoal`) can brake the robot to rest inside it, and a planner
    /// started there has its solution at once, the empty path, which never
    /// improves: the loop waited for a first improvement until
    /// `max_plan_ticks` (`Fault::NoPlan`, the quadrotor on BARN grid 97
    /// with seed 2).
    fn stopping<const S: usize>(
        &mut self,
        x: &[Real; NX],
        l: &mut Link<'a, D, NX, NU, S>,
        r: &mut TickReport,
    ) -> Option<[Real; NU]> {
        let s = &self.settings;
        if at_rest::<D, NX, NU>(x, s.rest_speed, s.rest_rate) {
            if self.problem.goal.contains::<D, NU>(x) {
                // Judged on the measurement, as at a plan's end.
                self.phase = Phase::Arrived;
                return None;
            }
            self.episode_ticks = 0;
            self.plan_from(*x, true, l);
            return self.planning(x, l, r);
        }
        self.stop_ticks += 1;
        if self.stop_ticks > s.max_stop_ticks {
            self.phase = Phase::Failed(Fault::CannotStop);
            return None;
        }
        Some(self.stop_control(x, &l.trajectory))
    }

    /// Start stopping `how`, from the tick's step on.
    fn begin_stop<const S: usize>(
        &mut self,
        x: &[Real; NX],
        how: Stop,
        t: &Trajectory<NX, NU, S>,
    ) -> [Real; NU] {
        self.phase = Phase::Stopping;
        self.pending = None;
        self.awaiting = None;
        self.ask = None;
        self.stop_ticks = 0;
        self.stop = how;
        self.nearest = Some(self.cursor);
        let at = t.at(self.cursor).map_or(*x, |p| p.x);
        let at = rest_of::<D, NX, NU>(&at);
        self.hold_law = HoldLaw::new(at, distance(&self.problem.robot, x, &at));
        self.stop_control(x, t)
    }

    /// The stopping control: the brake, or the tracker to rest
    /// ([`HoldLaw`], which gives way to the brake for the rest of the stop
    /// when it moves the robot away from its rest point).
    fn stop_control<const S: usize>(
        &mut self,
        x: &[Real; NX],
        t: &Trajectory<NX, NU, S>,
    ) -> [Real; NU] {
        if self.stop == Stop::Hold {
            let p = &self.problem;
            if let Some(u) = self.hold_law.control(&p.robot, &p.prop, &self.settings, x) {
                return u;
            }
            self.stop = Stop::Brake;
        }
        self.brake(x, t)
    }

    /// The tracker to rest at `at` while planning ([`HoldLaw`], which
    /// never gives way to the brake here: the robot is at rest already).
    fn hold(&mut self, x: &[Real; NX], at: [Real; NX]) -> [Real; NU] {
        if self.hold_law.at != at || self.hold_law.from.is_finite() {
            self.hold_law = HoldLaw::new(at, Real::INFINITY);
        }
        let p = &self.problem;
        let (s, law) = (&self.settings, &mut self.hold_law);
        law.control(&p.robot, &p.prop, s, x)
            .unwrap_or_else(|| p.robot.hold_control())
    }

    /// The brake, along the plan where the robot is on it.
    fn brake<const S: usize>(&mut self, x: &[Real; NX], t: &Trajectory<NX, NU, S>) -> [Real; NU] {
        let p = &self.problem;
        let Some(i) = self.nearest else {
            return p.robot.brake(x, &self.last_u, &p.prop);
        };
        let i = catch_up::<D, NX, NU, S>(i, t, x);
        self.nearest = Some(i);
        match t.get(i) {
            Some(pt) if i < t.steps() => p.robot.brake(x, &pt.u, &p.prop),
            _ => p.robot.brake(x, &self.last_u, &p.prop),
        }
    }
}

/// Step `i` of `t` moved forward to the step nearest the robot at `x`
/// ([`creep`]).
pub(crate) fn catch_up<D: SafeStop<NX, NU>, const NX: usize, const NU: usize, const S: usize>(
    i: usize,
    t: &Trajectory<NX, NU, S>,
    x: &[Real; NX],
) -> usize {
    let Some(a) = t.get(i) else {
        return i;
    };
    let next = |&(j, _): &(usize, [Real; NX])| t.get(j + 1).map(|b| (j + 1, b.x));
    creep::<D, _, NX, NU>((i, a.x), x, next, |c| c.1).0
}

/// How far (rad) the hold's heading aim moves before its gain is computed
/// again.
const HOLD_REAIM: Real = 0.05;

/// The tracker's hold to rest at a point: one law for the tick's stop and
/// the planner task's simulated ones, so that the stop the task judges is
/// the stop the tick flies. Each heading is aimed at most [`HOLD_TURN`]
/// from where it is: a quadrotor's yaw, which its small yaw torque
/// corrects slowly, would otherwise skew the linearisation of every
/// horizontal correction (measured: a yaw 0.6 rad off kept a hold
/// oscillating by 0.3 m/s until it hit an obstacle). The gain is computed
/// again when the aim moves by more than [`HOLD_REAIM`]. A hold that moves
/// the robot away from its rest point, more than twice the tolerance
/// beyond where it began (the linearisation far from where it holds:
/// measured, a quadrotor whose yaw drifted rolled past 1.4 rad), gives
/// way to the robot's brake.
#[derive(Clone, Copy, Debug)]
pub(crate) struct HoldLaw<const NX: usize, const NU: usize> {
    /// The rest point.
    pub(crate) at: [Real; NX],
    /// How far (state metric) the robot was from `at` when the hold began
    /// (infinite: never give way).
    from: Real,
    /// The gain and the aim it was computed for.
    gain: Option<([Real; NX], Option<Gain<NX, NU>>)>,
    /// The hold has given way to the brake.
    braking: bool,
}

impl<const NX: usize, const NU: usize> HoldLaw<NX, NU> {
    /// A hold to rest at `at`, begun `from` away from it.
    pub(crate) fn new(at: [Real; NX], from: Real) -> Self {
        Self {
            at,
            from,
            gain: None,
            braking: false,
        }
    }

    /// The hold's control at `x`; `None` once it has given way to the
    /// brake.
    pub(crate) fn control<D: SafeStop<NX, NU>>(
        &mut self,
        robot: &D,
        prop: &Propagator,
        s: &FirmwareSettings,
        x: &[Real; NX],
    ) -> Option<[Real; NU]> {
        if self.braking || distance(robot, x, &self.at) > self.from + 2.0 * s.tolerance {
            self.braking = true;
            return None;
        }
        let aim: [Real; NX] = core::array::from_fn(|i| match D::KINDS[i] {
            DimKind::Angle { wrap: true } => {
                x[i] + wrap_angle(self.at[i] - x[i]).clamp(-HOLD_TURN, HOLD_TURN)
            }
            _ => self.at[i],
        });
        let u = robot.hold_control();
        let stale = |a: &[Real; NX]| {
            (0..NX).any(|i| match D::KINDS[i] {
                DimKind::Angle { wrap: true } => wrap_angle(aim[i] - a[i]).abs() > HOLD_REAIM,
                _ => aim[i] != a[i],
            })
        };
        let gain = match self.gain {
            Some((a, g)) if !stale(&a) => g,
            _ => {
                let g = hold_gain(robot, prop, &s.track, &aim, &u);
                self.gain = Some((aim, g));
                g
            }
        };
        Some(gain.map_or(u, |g| apply_gain(robot, &g, &aim, &u, x)))
    }
}

/// The largest error of a wrapped angle of `x` from `nominal`, radians (0
/// for a robot without one).
fn heading_error<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    x: &[Real; NX],
    nominal: &[Real; NX],
) -> Real {
    let d = difference::<D, NX, NU>(nominal, x);
    (0..NX)
        .filter(|&i| D::KINDS[i] == DimKind::Angle { wrap: true })
        .fold(0.0, |m, i| m.max(d[i].abs()))
}
