//! The planner task: everything of the loop's that takes longer than a
//! tick, beside the control tick instead of inside it.
//!
//! It answers the tick's [`Request`]s through the [`Link`]: it plans (a
//! fixed number of planner iterations per [`PlannerTask::step`], so the
//! work per call is bounded), turns an adopted plan into the
//! [`crate::trajectory::Trajectory`] the tick follows (every step's nominal
//! state, control and feedback gain, a ring's worth ahead of the tick: the
//! first window in the step after the plan is ready, the rest as the tick
//! frees slots, the link taken for one step at a time), and decides where
//! and how to stop for a replan (simulated stops along the plan, by the
//! model).
//! On the chip it runs in thread mode and the tick preempts it; on the
//! host [`crate::Firmware`] interleaves the two.

use crate::control::{catch_up, HoldLaw};
use crate::firmware::{Cause, Fault, FirmwareSettings};
use crate::link::{self, Link, Reply, Request, Shared, Stop};
use crate::replan::Replan;
use crate::stop::{at_rest, SafeStop};
use crate::track::{apply_gain, linearise, nominal_step};
use crate::trajectory::{GainWork, Point};
use s3f_core::collision::{propagate_checked, state_valid};
use s3f_core::map::MapRef;
use s3f_core::planner::{Problem, Step};
use s3f_core::robot::DimKind;
use s3f_core::space::distance;
use s3f_core::verify::{Path, MAX_LEGS};
use s3f_core::{Error, Real};

/// Counters of the planner task.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TaskStats {
    /// Planner steps run (each `iterations_per_step` iterations).
    pub steps: u64,
    /// Planner iterations.
    pub iterations: u64,
    /// Planner steps in which the tree was full.
    pub full_steps: u32,
    /// Planner restarts after a full tree without a solution.
    pub restarts_full: u32,
    /// Planner restarts after `restart_steps` without a solution.
    pub restarts_stalled: u32,
    /// Plans made with less than the margin (the robot had stopped, or the
    /// goal lies, closer than that to an obstacle).
    pub reduced_margins: u32,
    /// Plans handed to the tick.
    pub plans: u32,
    /// Stop searches (where and how to stop for a replan).
    pub stop_searches: u32,
    /// Stop searches that found no stop clear of the map by the model
    /// (the robot stops at once all the same: nothing safer is known).
    pub unsafe_stops: u32,
}

impl TaskStats {
    /// Restarts of the planner while waiting for a plan.
    pub fn restarts(&self) -> u32 {
        self.restarts_full + self.restarts_stalled
    }
}

/// What one call did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepReport {
    /// Planner iterations run.
    pub iterations: u32,
    /// The planner found a better plan.
    pub improved: bool,
    /// The planner's tree was full.
    pub tree_full: bool,
    /// The planner restarted (a full tree or a stall).
    pub restart: Option<Cause>,
    /// A request was answered.
    pub answered: bool,
    /// Trajectory steps computed (their states and gains).
    pub expanded: u32,
}

impl StepReport {
    /// Whether the call did anything (else the task is idle: on the chip,
    /// it waits for the next interrupt).
    pub fn worked(&self) -> bool {
        self.iterations > 0 || self.answered || self.expanded > 0
    }
}

/// Where the task is.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Work {
    /// Nothing to do.
    Idle,
    /// Planning.
    Searching,
    /// Writing the adopted plan's trajectory ahead of the tick; `replied`
    /// once the tick has it.
    Expanding { replied: bool },
}

/// Where the nominal is on the task's plan: leg, step within it, and the
/// nominal state there.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Cursor<const NX: usize> {
    leg: usize,
    step: u16,
    x: [Real; NX],
}

/// The planner task.
pub struct PlannerTask<'a, P, D, const NX: usize, const NU: usize> {
    problem: Problem<'a, D, NX, NU>,
    /// The robot the current plan is made for (inflated by the margin, or
    /// not where that did not fit).
    plan_robot: D,
    planner: P,
    settings: FirmwareSettings,
    work: Work,
    /// The request being answered.
    id: u32,
    /// Planner restarts for want of a solution since the robot began to
    /// wait: each two of them shrink the margin it plans with.
    episode_stalls: u32,
    /// Planner steps since the planner was last restarted.
    steps: u32,
    first_plan_step: Option<u32>,
    /// While expanding: the plan's cursor.
    cursor: Cursor<NX>,
    stats: TaskStats,
}

impl<'a, P, D, const NX: usize, const NU: usize> PlannerTask<'a, P, D, NX, NU>
where
    P: Replan<'a, D, NX, NU>,
    D: SafeStop<NX, NU>,
{
    /// The task for `problem` (its robot as it is); idle until the tick's
    /// first request. `planner` is restarted on every problem the task
    /// plans, whatever it was built for.
    pub fn new(
        problem: Problem<'a, D, NX, NU>,
        planner: P,
        settings: FirmwareSettings,
    ) -> Result<Self, Error> {
        settings.validate()?;
        Ok(Self {
            problem,
            plan_robot: problem.robot,
            planner,
            settings,
            work: Work::Idle,
            id: 0,
            episode_stalls: 0,
            steps: 0,
            first_plan_step: None,
            cursor: Cursor {
                leg: 0,
                step: 0,
                x: problem.start,
            },
            stats: TaskStats::default(),
        })
    }

    /// The planner.
    pub fn planner(&self) -> &P {
        &self.planner
    }

    /// The problem last planned (its map the latest the task was told).
    pub fn problem(&self) -> &Problem<'a, D, NX, NU> {
        &self.problem
    }

    /// The plan handed to the tick, or being expanded for it.
    pub fn plan(&self) -> Option<&Path<NX, NU, MAX_LEGS>> {
        match self.work {
            Work::Searching => None,
            _ => self.planner.best(),
        }
    }

    /// Counters so far.
    pub fn stats(&self) -> &TaskStats {
        &self.stats
    }

    /// Whether there is planning to do (else only requests and the
    /// trajectory: [`PlannerTask::service`] does those).
    pub fn searching(&self) -> bool {
        self.work == Work::Searching
    }

    /// Whether the task is writing the adopted plan's trajectory ahead of
    /// the tick (each [`PlannerTask::step`] fills what the tick has freed).
    pub fn expanding(&self) -> bool {
        matches!(self.work, Work::Expanding { .. })
    }

    /// One bounded unit of work: answer a request, or run
    /// `iterations_per_step` planner iterations, or (the plan ready) start
    /// its trajectory, or fill the trajectory's ring as far as the tick has
    /// freed it.
    pub fn step<const S: usize, const H: usize>(
        &mut self,
        link: &Shared<Link<'a, D, NX, NU, S>>,
        gains: &mut GainWork<NX, NU, H>,
    ) -> StepReport {
        let mut r = self.service(link);
        if !r.worked() {
            match self.work {
                Work::Searching => self.plan_step(link, gains, &mut r),
                Work::Expanding { .. } => self.fill(link, gains, &mut r),
                Work::Idle => {}
            }
        }
        r
    }

    /// The plan's nominal states after trajectory step `at`, step by step
    /// as the trajectory holds them (`None` once past the plan's end):
    /// where the robot will be if it keeps to the plan, however far the
    /// ring reaches.
    pub fn nominal_after<const S: usize>(
        &self,
        link: &Shared<Link<'a, D, NX, NU, S>>,
        at: usize,
    ) -> impl Iterator<Item = [Real; NX]> + '_ {
        let plan = self.plan();
        let mut c = self.cursor_at(link, at);
        core::iter::from_fn(move || {
            let (plan, c) = (plan?, c.as_mut()?);
            if c.leg >= plan.legs.len() {
                return None;
            }
            advance(c, plan, &self.problem);
            Some(c.x)
        })
    }

    /// Whether a robot at trajectory step `at` that keeps to the plan for
    /// `delay` more steps (the ticks until the loop can react to a map
    /// update: the task's stop search, then the tick that takes its
    /// answer) and then brakes along it with its brake law comes to rest
    /// within `max_stop_ticks` steps clear of `map`'s new cells, by the
    /// model: every state's footprint grown by the loop's margin clear of
    /// `map`, or already touching the task's map (the old cells). Why: no
    /// firmware stops short of
    /// an obstacle that appears inside its stopping distance, so a fair
    /// scenario puts one only where this holds. States for which `near` is
    /// false are taken as clear of the new cells without a check.
    pub fn stop_clear<const S: usize>(
        &self,
        link: &Shared<Link<'a, D, NX, NU, S>>,
        at: usize,
        delay: u32,
        map: &MapRef<'_>,
        near: impl Fn(&[Real; NX]) -> bool,
    ) -> bool {
        let p = &self.problem;
        let s = &self.settings;
        // The trajectory's steps as written (no propagation: on the chip
        // a quadrotor's RK4 step is 21 000 instructions), the plan past
        // what the ring holds.
        let step = |i: usize| link::with(link, |l| l.trajectory.state_at(i).map(|q| (q.x, q.u)));
        let Some((mut y, mut along)) = step(at) else {
            return false;
        };
        let grown = p.robot.inflated(s.margin);
        // Clear of the new cells: the grown footprint clear of `map`, or
        // touching the task's map already (a stop that grazes the margin
        // of the old obstacles is the loop's business, not the scenario's).
        // `near` says whether a state can touch them at all (the footprint
        // checks are most of the cost: the caller knows where they are).
        let clear = |y: &[Real; NX]| {
            !near(y) || state_valid(&grown, map, y) || !state_valid(&grown, &p.map, y)
        };
        if !clear(&y) {
            return false;
        }
        let mut i = at;
        for _ in 0..delay {
            (y, along) = match step(i + 1) {
                Some(q) => q,
                None => (nominal_step(&p.robot, &p.prop, &y, &along), along),
            };
            i += 1;
            if !clear(&y) {
                return false;
            }
        }
        // The brake along the plan: the control of the written step
        // nearest the robot, as the tick's brake takes it.
        let mut near_step = step(i).map(|q| q.0);
        for _ in 0..s.max_stop_ticks {
            if at_rest::<D, NX, NU>(&y, s.rest_speed, s.rest_rate) {
                return true;
            }
            if let Some(a) = near_step {
                let next = |&(j, _, _): &_| step(j + 1).map(|(b, u)| (j + 1, b, u));
                let (j, b, u) = creep::<D, _, NX, NU>((i, a, along), &y, next, |c| c.1);
                (i, near_step, along) = (j, Some(b), u);
            }
            let u = p.robot.brake(&y, &along, &p.prop);
            y = nominal_step(&p.robot, &p.prop, &y, &u);
            if !clear(&y) {
                return false;
            }
        }
        false
    }

    /// [`PlannerTask::step`] without planning: answer the latest request,
    /// if any.
    pub fn service<const S: usize>(&mut self, link: &Shared<Link<'a, D, NX, NU, S>>) -> StepReport {
        let mut r = StepReport::default();
        if let Some((id, req)) = link::with(link, |l| l.requests.take()) {
            self.id = id;
            r.answered = true;
            self.answer(req, link);
        }
        r
    }

    fn answer<const S: usize>(
        &mut self,
        req: Request<'a, NX, NU>,
        link: &Shared<Link<'a, D, NX, NU, S>>,
    ) {
        match req {
            Request::Plan {
                start,
                map,
                episode,
            } => {
                self.problem.map = map;
                if episode {
                    self.episode_stalls = 0;
                }
                match self.plan_from(start) {
                    Ok(()) => self.work = Work::Searching,
                    Err(e) => {
                        self.work = Work::Idle;
                        self.reply(link, Reply::Failed(Fault::Replan(e)));
                    }
                }
            }
            Request::Stop {
                map,
                x,
                last,
                at,
                blocked_only,
            } => {
                self.problem.map = map;
                self.stats.stop_searches += 1;
                let Some(c) = self.cursor_at(link, at as usize) else {
                    self.reply(
                        link,
                        Reply::Stop {
                            at,
                            how: Stop::Brake,
                        },
                    );
                    return;
                };
                if blocked_only && !self.rest_blocked(&c) {
                    self.reply(link, Reply::Clear);
                    return;
                }
                let (k, how, clear) = self.stop_plan(link, at as usize, &x, &c, &last);
                self.stats.unsafe_stops += !clear as u32;
                self.reply(link, Reply::Stop { at: at + k, how });
            }
        }
    }

    fn reply<const S: usize>(&self, link: &Shared<Link<'a, D, NX, NU, S>>, r: Reply<D>) {
        let id = self.id;
        link::with(link, |l| l.reply(id, r));
    }

    /// The plan's cursor at trajectory step `i`.
    fn cursor_at<const S: usize>(
        &self,
        link: &Shared<Link<'a, D, NX, NU, S>>,
        i: usize,
    ) -> Option<Cursor<NX>> {
        let p = link::with(link, |l| l.trajectory.state_at(i).copied())?;
        Some(Cursor {
            leg: p.leg as usize,
            step: p.step,
            x: p.x,
        })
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
        self.steps = 0;
        self.first_plan_step = None;
        Ok(())
    }

    /// Restart from the same start after a full tree or a stall.
    fn restart<const S: usize>(
        &mut self,
        cause: Cause,
        link: &Shared<Link<'a, D, NX, NU, S>>,
        r: &mut StepReport,
    ) {
        match cause {
            Cause::TreeFull => self.stats.restarts_full += 1,
            _ => self.stats.restarts_stalled += 1,
        }
        r.restart = Some(cause);
        self.episode_stalls += 1;
        self.reply(link, Reply::Restarted(cause));
        if let Err(e) = self.plan_from(self.problem.start) {
            self.work = Work::Idle;
            self.reply(link, Reply::Failed(Fault::Replan(e)));
        }
    }

    /// The planner's iterations for this step; once it has a plan and
    /// has run `refine_steps` steps from the one that found it (that one
    /// included), the trajectory's first window instead, and the reply.
    fn plan_step<const S: usize, const H: usize>(
        &mut self,
        link: &Shared<Link<'a, D, NX, NU, S>>,
        gains: &mut GainWork<NX, NU, H>,
        r: &mut StepReport,
    ) {
        if self.ready() {
            let Some(plan) = self.planner.best() else {
                return;
            };
            let (total, rest) = (
                plan.total_steps() as usize,
                rest_of::<D, NX, NU>(&plan.end()),
            );
            self.cursor = Cursor {
                leg: 0,
                step: 0,
                x: self.problem.start,
            };
            link::with(link, |l| l.trajectory.start(total, rest));
            gains.reset();
            self.work = Work::Expanding { replied: false };
            self.fill(link, gains, r);
            return;
        }
        self.steps += 1;
        self.stats.steps += 1;
        let before = self.planner.stats().iterations;
        let step = self.planner.step(self.settings.iterations_per_step);
        let ran = self.planner.stats().iterations.saturating_sub(before);
        r.iterations = ran as u32;
        self.stats.iterations += ran;
        match step {
            Step::Improved { .. } => {
                r.improved = true;
                if self.first_plan_step.is_none() {
                    self.first_plan_step = Some(self.steps);
                    self.reply(link, Reply::Solution);
                }
            }
            Step::TreeFull => {
                r.tree_full = true;
                self.stats.full_steps += 1;
                if self.planner.best().is_none() {
                    self.restart(Cause::TreeFull, link, r);
                    return;
                }
            }
            Step::Searching => {}
        }
        let stalled = self.settings.restart_steps > 0
            && self.steps >= self.settings.restart_steps
            && self.planner.best().is_none();
        if stalled {
            self.restart(Cause::Stalled, link, r);
        }
    }

    /// Whether the plan is ready to follow: `refine_steps` planner steps
    /// since the first solution's (it included).
    fn ready(&self) -> bool {
        self.planner.best().is_some()
            && self
                .first_plan_step
                .is_some_and(|t| self.steps + 1 >= t + self.settings.refine_steps)
    }

    /// Fill the trajectory's ring as far as the tick has freed it: each
    /// step's state (the plan's nominal from its start, step by step as
    /// the planners' checked propagation takes it, leg ends snapped to the
    /// plan's recorded states), and its gain once the `horizon` states
    /// after it are in. The reply goes out with the first window (or the
    /// whole plan, if shorter); the link is taken for one step at a time,
    /// and a request of the tick's that comes meanwhile ends the step (it
    /// is answered at the next).
    fn fill<const S: usize, const H: usize>(
        &mut self,
        link: &Shared<Link<'a, D, NX, NU, S>>,
        gains: &mut GainWork<NX, NU, H>,
        r: &mut StepReport,
    ) {
        let Work::Expanding { replied } = self.work else {
            return;
        };
        let track = self.settings.track;
        if !GainWork::<NX, NU, H>::holds(&track) || S <= track.horizon as usize {
            self.work = Work::Idle;
            let e = Error::InvalidSetting("track horizon");
            self.reply(link, Reply::Failed(Fault::Replan(e)));
            return;
        }
        let Some(plan) = self.planner.best() else {
            self.work = Work::Searching;
            return;
        };
        let (robot, prop) = (self.problem.robot, self.problem.prop);
        let hold = robot.hold_control();
        let h = track.horizon as usize;
        let complete = loop {
            let (written, gained, total, room, rest, asked) = link::with(link, |l| {
                let t = &l.trajectory;
                let asked = l.requests.is_full();
                (
                    t.written(),
                    t.gained(),
                    t.steps(),
                    t.has_room(),
                    *t.rest(),
                    asked,
                )
            });
            if gained > total {
                break true;
            }
            // A request waits (on the chip it came while this step ran):
            // answered first, at the next step; the ring holds the lead.
            if asked {
                break false;
            }
            // The next gain's window (the end's past it) is written: its gain.
            if written >= (gained + h).min(total + 1) {
                let lin = |j: usize| {
                    let p = link::with(link, |l| {
                        (j <= total)
                            .then(|| l.trajectory.state(j).map(|p| (p.x, p.u)))
                            .flatten()
                    });
                    let (x, u) = p.unwrap_or((rest, hold));
                    linearise(&robot, &prop, &x, &u)
                };
                let Some(g) = gains.next_gain(&robot, &track, total, lin) else {
                    break true;
                };
                let ahead = link::with(link, |l| {
                    l.trajectory.set_gain(gained, g);
                    l.trajectory.half_gained()
                });
                r.expanded += 1;
                // Once the plan is out and half the ring is ahead of the
                // tick, one gain a step: the chip's thread mode then runs
                // between gains (measured: the quadrotor's stayed in this
                // loop 45 ticks into a plan, its obstacle searched for too
                // late).
                if replied && ahead {
                    break false;
                }
                continue;
            }
            if !room {
                break false;
            }
            let c = self.cursor;
            let point = Point {
                x: c.x,
                u: plan.legs.get(c.leg).map_or(hold, |l| l.u),
                gain: None,
                leg: c.leg as u16,
                step: c.step,
            };
            if !link::with(link, |l| l.trajectory.push(point)) {
                break false;
            }
            advance(&mut self.cursor, plan, &self.problem);
        };
        if !replied {
            self.stats.plans += 1;
            let robot = self.plan_robot;
            self.reply(link, Reply::Plan { robot });
        }
        self.work = if complete {
            Work::Idle
        } else {
            Work::Expanding { replied: true }
        };
    }

    /// Whether the plan from `c` on crosses an obstacle of the task's map.
    fn rest_blocked(&self, c: &Cursor<NX>) -> bool {
        let left = self.planner.best().map_or(0, |plan| remaining(plan, c));
        self.free_steps(c, left) < left
    }

    /// Nominal steps from `c`, up to `max`, that stay clear of the map
    /// with the plan's margin.
    fn free_steps(&self, c: &Cursor<NX>, max: u32) -> u32 {
        let Some(plan) = self.planner.best() else {
            return 0;
        };
        let p = &self.problem;
        let mut c = *c;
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

    /// When and how to stop for a replan decided at cursor `cursor`
    /// (trajectory step `at`), with the robot measured at `x`: the robot
    /// keeps to the part of the plan still free (at most
    /// [`MAX_BRAKE_DELAY`] steps) up to the first point where the plan is
    /// slow (within `slow` of rest in the state metric) and from which the
    /// tracker's hold comes to rest clear of the map (with the plan's
    /// margin, by the model), and the tracker brings it to rest there;
    /// without one, it brakes from the first of 0, 2, 4, ... steps ahead
    /// from which the robot's brake comes to rest clear of the map (with
    /// the plan's margin, or else half of it); and without that, it stops
    /// now. Every stop is simulated from where the tick's own tracking
    /// takes the robot from `x` by then (the trajectory's stored gains,
    /// [`PlannerTask::track_tick`]), with the tick's own stopping laws
    /// ([`HoldLaw`] to the rest point of the step the tick aims at then,
    /// the brake along the plan): the stop judged is the stop flown, up to
    /// the noise. A robot far off the plan stops now where that is clear by
    /// the model, and searches the plan as above where not. The last of the
    /// three says whether the stop is clear of the map by the model.
    fn stop_plan<const S: usize>(
        &self,
        link: &Shared<Link<'a, D, NX, NU, S>>,
        at: usize,
        x: &[Real; NX],
        cursor: &Cursor<NX>,
        last: &[Real; NU],
    ) -> (u32, Stop, bool) {
        let p = &self.problem;
        let slow =
            |y: &[Real; NX]| distance(&p.robot, y, &rest_of::<D, NX, NU>(y)) <= self.settings.slow;
        if self.planner.best().is_none() {
            return (0, Stop::Brake, false);
        }
        let half = p.robot.inflated(0.5 * self.settings.margin);
        // The tick holds at the rest point of the step it aims at.
        let here = rest_of::<D, NX, NU>(&cursor.x);
        // Off the plan by more than half the tolerance (a shove), the
        // nominal says little about where the robot will be: stop now,
        // if stopping from here is clear by the model; if it is not (a
        // shove toward an obstacle the plan turns away from), the tracker
        // is the safer way back, and the search below picks where to stop.
        if distance(&p.robot, x, &cursor.x) > 0.5 * self.settings.tolerance {
            let (how, safe) = if slow(x) {
                (Stop::Hold, self.hold_is_safe(x, here, *cursor))
            } else {
                let brake = |robot: &D| self.brake_is_safe(robot, x, *cursor, last);
                (Stop::Brake, brake(&self.plan_robot) || brake(&half))
            };
            if safe {
                return (0, how, true);
            }
        }
        let free = self.free_steps(cursor, MAX_BRAKE_DELAY);
        let (mut i, mut y, mut c, mut tries) = (at, *x, *cursor, 0);
        for k in 0..=free {
            let tick = self.track_tick(link, i, &y);
            if k % HOLD_STRIDE == 0 && tries < MAX_HOLD_TRIES && slow(&c.x) {
                tries += 1;
                let to = match (k, tick) {
                    (0, _) => here,
                    (_, Some((_, aim, _))) => rest_of::<D, NX, NU>(&aim.x),
                    (_, None) => break,
                };
                if self.hold_is_safe(&y, to, c) {
                    return (k, Stop::Hold, true);
                }
            }
            let Some((j, aim, next)) = tick else {
                break;
            };
            (i, y) = (j + 1, next);
            c = Cursor {
                leg: aim.leg as usize,
                step: aim.step,
                x: aim.x,
            };
        }
        for robot in [&self.plan_robot, &half] {
            let (mut i, mut y, mut c) = (at, *x, *cursor);
            let mut k = 0;
            'ahead: while k <= free {
                if self.brake_is_safe(robot, &y, c, last) {
                    return (k, Stop::Brake, true);
                }
                for _ in 0..2 {
                    let Some((j, aim, next)) = self.track_tick(link, i, &y) else {
                        break 'ahead;
                    };
                    (i, y) = (j + 1, next);
                    c = Cursor {
                        leg: aim.leg as usize,
                        step: aim.step,
                        x: aim.x,
                    };
                }
                k += 2;
            }
        }
        (0, if slow(x) { Stop::Hold } else { Stop::Brake }, false)
    }

    /// One tick of the tick's tracking, by the model: from `y`, aiming at
    /// trajectory step `i` moved forward to the step nearest the robot (as
    /// the tick does), the stored gain times the error; the step aimed at
    /// and the state after. `None` where the tick would not track (no gain
    /// computed there yet, or the plan's end).
    fn track_tick<const S: usize>(
        &self,
        link: &Shared<Link<'a, D, NX, NU, S>>,
        i: usize,
        y: &[Real; NX],
    ) -> Option<(usize, Point<NX, NU>, [Real; NX])> {
        let p = &self.problem;
        let (j, aim) = link::with(link, |l| {
            let t = &l.trajectory;
            let j = catch_up::<D, NX, NU, S>(i, t, y);
            (j < t.steps()).then(|| t.at(j).map(|a| (j, *a))).flatten()
        })?;
        let u = aim
            .gain
            .map_or(aim.u, |g| apply_gain(&p.robot, &g, &aim.x, &aim.u, y));
        Some((j, aim, nominal_step(&p.robot, &p.prop, y, &u)))
    }

    /// Whether the tick's hold ([`HoldLaw`]) at `at` brings the robot from
    /// `x` to rest within `max_stop_ticks` steps with the plan's margin
    /// clear of the map, by the model; where the hold gives way to the
    /// brake, the brake along the plan from `c` on.
    fn hold_is_safe(&self, x: &[Real; NX], at: [Real; NX], c: Cursor<NX>) -> bool {
        let p = &self.problem;
        let s = &self.settings;
        let plan = self.planner.best();
        let mut law = HoldLaw::new(at, distance(&p.robot, x, &at));
        let mut nearest = Some(c);
        let (mut y, mut last) = (*x, p.robot.hold_control());
        for _ in 0..s.max_stop_ticks {
            if !state_valid(&self.plan_robot, &p.map, &y) {
                return false;
            }
            if at_rest::<D, NX, NU>(&y, s.rest_speed, s.rest_rate) {
                return true;
            }
            last = match law.control(&p.robot, &p.prop, s, &y) {
                Some(u) => u,
                None => brake_along(p, plan, &mut nearest, &y, &last),
            };
            y = nominal_step(&p.robot, &p.prop, &y, &last);
        }
        false
    }

    /// Whether braking from `x` (the plan's nearest point starting at `c`,
    /// the last control `last`) comes to rest within `max_stop_ticks`
    /// steps without `robot`'s footprint touching the map, by the model.
    fn brake_is_safe(&self, robot: &D, x: &[Real; NX], c: Cursor<NX>, last: &[Real; NU]) -> bool {
        let p = &self.problem;
        let s = &self.settings;
        let plan = self.planner.best();
        let mut nearest = Some(c);
        let (mut y, mut last) = (*x, *last);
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
}

/// Steps between the slow points of a plan tried as places to stop.
const HOLD_STRIDE: u32 = 5;

/// Most slow points tried (each a simulated stop).
const MAX_HOLD_TRIES: u32 = 12;

/// Nominal steps the brake's nearest-point search ([`creep`]) may move
/// per step.
pub(crate) const MAX_SEARCH: usize = 40;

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
    let next = |c: &Cursor<NX>| {
        let mut n = *c;
        advance(&mut n, plan, p);
        (n != *c).then_some(n)
    };
    *c = creep::<D, _, NX, NU>(*c, x, next, |c| c.x);
    match plan.legs.get(c.leg) {
        Some(leg) => p.robot.brake(x, &leg.u, &p.prop),
        None => p.robot.brake(x, last, &p.prop),
    }
}

/// The point of a path nearest the robot at `x`, searched forward from
/// `c`: move to `next(c)` (at most [`MAX_SEARCH`] times) while its
/// position `pos` is closer to `x`'s. `None` from `next` ends the path.
/// One rule for the tick's brake, the loop's stop along a trajectory and
/// the scenario's stop check, so that they brake alike.
pub(crate) fn creep<D: SafeStop<NX, NU>, C, const NX: usize, const NU: usize>(
    mut c: C,
    x: &[Real; NX],
    mut next: impl FnMut(&C) -> Option<C>,
    pos: impl Fn(&C) -> [Real; NX],
) -> C {
    for _ in 0..MAX_SEARCH {
        let Some(n) = next(&c) else {
            break;
        };
        if gap::<D, NX, NU>(&pos(&n), x) >= gap::<D, NX, NU>(&pos(&c), x) {
            break;
        }
        c = n;
    }
    c
}

/// Squared distance of the position dimensions of `a` and `b`.
pub(crate) fn gap<D: SafeStop<NX, NU>, const NX: usize, const NU: usize>(
    a: &[Real; NX],
    b: &[Real; NX],
) -> Real {
    (0..NX)
        .filter(|&i| D::KINDS[i] == DimKind::Position)
        .map(|i| (a[i] - b[i]) * (a[i] - b[i]))
        .sum()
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
pub(crate) fn rest_of<D: SafeStop<NX, NU>, const NX: usize, const NU: usize>(
    x: &[Real; NX],
) -> [Real; NX] {
    core::array::from_fn(|i| match D::KINDS[i] {
        DimKind::Position | DimKind::Angle { wrap: true } => x[i],
        _ => 0.0,
    })
}
