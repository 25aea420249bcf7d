//! # firmware-sim
//!
//! The onboard loop of an s3f robot, run on the host: a controller on a
//! fixed tick applies the current plan's control to a simulated plant, and
//! the planner's `step()` runs in each tick's slack, handing better plans to
//! the controller through a one-slot mailbox (only the latest plan matters).
//!
//! Everything the loop touches is fixed-capacity (s3f-core types); time
//! comes from a [`Clock`] so tests run on a mock clock and stay
//! deterministic. The plant integrates the same dynamics as the planner, so
//! a verified plan executed open loop must arrive in the goal region: the
//! sim checks bounds and collisions at every tick, as a safety monitor would.

pub mod boot;
pub mod memory;

use s3f_core::collision::state_valid;
use s3f_core::planner::{Planner, Problem, Step};
use s3f_core::robot::Dynamics;
use s3f_core::verify::{Path, MAX_LEGS};
use s3f_core::Real;

/// Microsecond time source.
pub trait Clock {
    /// Microseconds since an arbitrary origin.
    fn now_us(&self) -> u64;
}

/// A deterministic clock for tests: it moves when told, and also by
/// `per_read` microseconds at every read, which models the cost of the work
/// done between two reads (one planner batch).
#[derive(Debug, Default)]
pub struct MockClock {
    now: core::cell::Cell<u64>,
    per_read: u64,
}

impl MockClock {
    /// A clock charging `per_read` microseconds per read.
    pub fn new(per_read: u64) -> Self {
        Self {
            now: core::cell::Cell::new(0),
            per_read,
        }
    }

    /// Move time forward.
    pub fn advance(&self, us: u64) {
        self.now.set(self.now.get() + us);
    }
}

impl Clock for MockClock {
    fn now_us(&self) -> u64 {
        let t = self.now.get();
        self.now.set(t + self.per_read);
        t
    }
}

/// The host's monotonic clock.
#[derive(Debug)]
pub struct StdClock(std::time::Instant);

impl Default for StdClock {
    fn default() -> Self {
        Self(std::time::Instant::now())
    }
}

impl Clock for StdClock {
    fn now_us(&self) -> u64 {
        self.0.elapsed().as_micros() as u64
    }
}

/// A one-slot mailbox: a newer value replaces an unread one (like
/// embassy's `Signal`).
#[derive(Debug)]
pub struct Mailbox<T> {
    slot: Option<T>,
}

impl<T> Default for Mailbox<T> {
    fn default() -> Self {
        Self { slot: None }
    }
}

impl<T> Mailbox<T> {
    /// Post a value, dropping any unread one.
    pub fn post(&mut self, v: T) {
        self.slot = Some(v);
    }
    /// Take the latest value, if any.
    pub fn take(&mut self) -> Option<T> {
        self.slot.take()
    }
}

/// Loop settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FirmwareSettings {
    /// Ticks spent improving the plan after the first solution, before moving.
    pub refine_ticks: u32,
    /// Give up (stay put) after this many ticks without a plan.
    pub max_plan_ticks: u32,
    /// Share of each tick the planner may use (the rest is the controller's).
    pub slack: Real,
    /// Planner iterations per `step()` call inside the slack.
    pub batch: u32,
}

impl Default for FirmwareSettings {
    fn default() -> Self {
        Self {
            refine_ticks: 20,
            max_plan_ticks: 2000,
            slack: 0.8,
            batch: 8,
        }
    }
}

/// Where the mission is.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Phase {
    /// Holding still while the planner searches.
    Planning,
    /// Following a plan.
    Executing,
    /// The plan ran out inside the goal region.
    Arrived,
    /// Stopped: no plan in time, or the monitor saw an invalid state.
    Failed(Fault),
}

/// Why the mission stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fault {
    /// No plan within `max_plan_ticks`.
    NoPlan,
    /// The plant left the bounds or hit an obstacle.
    Unsafe,
    /// The plan ended outside the goal region.
    MissedGoal,
}

/// What happened in one tick.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TickReport {
    /// Planner iterations run in this tick's slack.
    pub iterations: u32,
    /// Microseconds the planner used.
    pub planner_us: u64,
    /// A better plan was found in this tick.
    pub improved: bool,
}

/// The simulated firmware: planner, controller and plant.
pub struct Firmware<'a, P, D, const NX: usize, const NU: usize> {
    problem: Problem<'a, D, NX, NU>,
    planner: P,
    settings: FirmwareSettings,
    mailbox: Mailbox<Path<NX, NU, MAX_LEGS>>,
    plan: Option<Path<NX, NU, MAX_LEGS>>,
    leg: usize,
    step_in_leg: u16,
    plant: [Real; NX],
    tick: u32,
    first_plan_tick: Option<u32>,
    phase: Phase,
}

impl<'a, P: Planner<NX, NU>, D: Dynamics<NX, NU>, const NX: usize, const NU: usize>
    Firmware<'a, P, D, NX, NU>
{
    /// Boot with the robot at the problem's start.
    pub fn new(problem: Problem<'a, D, NX, NU>, planner: P, settings: FirmwareSettings) -> Self {
        Self {
            problem,
            planner,
            settings,
            mailbox: Mailbox::default(),
            plan: None,
            leg: 0,
            step_in_leg: 0,
            plant: problem.start,
            tick: 0,
            first_plan_tick: None,
            phase: Phase::Planning,
        }
    }

    /// Current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// The plant's state.
    pub fn plant(&self) -> &[Real; NX] {
        &self.plant
    }

    /// The plan being executed, once moving.
    pub fn plan(&self) -> Option<&Path<NX, NU, MAX_LEGS>> {
        self.plan.as_ref()
    }

    /// Ticks elapsed.
    pub fn ticks(&self) -> u32 {
        self.tick
    }

    /// The planner.
    pub fn planner(&self) -> &P {
        &self.planner
    }

    /// One control period of `tau`: controller, plant, then the planner in
    /// the slack until `slack * tau` has passed on `clock`.
    pub fn tick(&mut self, clock: &impl Clock) -> TickReport {
        let tick_start = clock.now_us();
        let tau = self.problem.prop.tau;
        let mut report = TickReport::default();
        if matches!(self.phase, Phase::Arrived | Phase::Failed(_)) {
            return report;
        }
        self.tick += 1;
        // Controller: adopt a new plan only before moving (the plan starts
        // at the start state), then apply the current leg's control.
        if self.phase == Phase::Planning {
            if let Some(p) = self.mailbox.take() {
                self.plan = Some(p);
            }
            let ready = self
                .first_plan_tick
                .is_some_and(|t| self.tick >= t + self.settings.refine_ticks);
            if ready && self.plan.is_some() {
                self.phase = Phase::Executing;
            } else if self.first_plan_tick.is_none() && self.tick > self.settings.max_plan_ticks {
                self.phase = Phase::Failed(Fault::NoPlan);
                return report;
            }
        }
        let u = match (&self.plan, self.phase) {
            (Some(p), Phase::Executing) => match p.legs.get(self.leg) {
                Some(l) => l.u,
                None => self.problem.robot.hold_control(),
            },
            _ => self.problem.robot.hold_control(),
        };
        // Plant.
        self.plant = self
            .problem
            .prop
            .propagate(&self.problem.robot, &self.plant, &u, 1);
        s3f_core::space::normalize::<D, NX, NU>(&mut self.plant);
        if !state_valid(&self.problem.robot, &self.problem.map, &self.plant) {
            self.phase = Phase::Failed(Fault::Unsafe);
            return report;
        }
        if self.phase == Phase::Executing {
            if let Some(p) = &self.plan {
                self.step_in_leg += 1;
                if p.legs
                    .get(self.leg)
                    .is_some_and(|l| self.step_in_leg >= l.steps)
                {
                    self.leg += 1;
                    self.step_in_leg = 0;
                }
                if self.leg >= p.legs.len() {
                    self.phase = if self.problem.goal.contains::<D, NU>(&self.plant) {
                        Phase::Arrived
                    } else {
                        Phase::Failed(Fault::MissedGoal)
                    };
                }
            }
        }
        // Planner in the slack (only while a plan can still be adopted).
        if self.phase == Phase::Planning {
            let budget = (tau as f64 * 1e6 * self.settings.slack as f64) as u64;
            let t0 = clock.now_us();
            while clock.now_us().saturating_sub(tick_start) < budget {
                let before = self.planner.stats().iterations;
                let step = self.planner.step(self.settings.batch);
                report.iterations += (self.planner.stats().iterations - before) as u32;
                if let Step::Improved { .. } = step {
                    report.improved = true;
                    if let Some(best) = self.planner.best() {
                        self.mailbox.post(best.clone());
                        self.first_plan_tick.get_or_insert(self.tick);
                    }
                }
                if step == Step::TreeFull && self.planner.best().is_none() {
                    break;
                }
            }
            report.planner_us = clock.now_us() - t0;
        }
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use s3f_core::integrate::Propagator;
    use s3f_core::map::Grid;
    use s3f_core::planner::{Sst, SstSettings};
    use s3f_core::robot::Dubins;
    use s3f_core::space::GoalRegion;

    #[test]
    fn plans_in_the_slack_then_drives_to_the_goal() {
        let g = Grid::<900>::new(30).unwrap();
        let pr = Problem::new(
            Dubins::default(),
            g.view(),
            [-1.0, 0.0, 0.0, 0.0],
            GoalRegion::new([1.0, 0.0, 0.0, 0.0]),
            Propagator::default(),
        )
        .unwrap();
        let mut planner =
            Box::new(Sst::<_, 4, 2, 8000, 8000>::new(pr, SstSettings::default()).unwrap());
        let mut fw = Firmware::new(pr, planner.as_mut(), FirmwareSettings::default());
        // Each batch of 8 iterations costs 1 ms of a 50 ms tick.
        let clock = MockClock::new(1000);
        let mut ticks_planning = 0;
        while !matches!(fw.phase(), Phase::Arrived | Phase::Failed(_)) && fw.ticks() < 5000 {
            let r = fw.tick(&clock);
            if fw.phase() == Phase::Planning {
                ticks_planning += 1;
                assert!(r.iterations > 0 && r.planner_us <= 41_000, "{r:?}");
                assert_eq!(*fw.plant(), pr.start, "holds still while planning");
            }
        }
        assert_eq!(fw.phase(), Phase::Arrived, "after {} ticks", fw.ticks());
        assert!(pr.goal.contains::<Dubins, 2>(fw.plant()));
        let plan = fw.plan().unwrap();
        assert_eq!(
            fw.ticks() as usize,
            ticks_planning + plan.total_steps() as usize
        );
    }

    #[test]
    fn gives_up_without_a_plan() {
        let mut g = Grid::<900>::new(30).unwrap();
        for r in 0..30 {
            g.set(15, r, s3f_core::map::FULL).unwrap();
        }
        let pr = Problem::new(
            Dubins::default(),
            g.view(),
            [-2.0, 0.0, 0.0, 0.0],
            GoalRegion::new([2.0, 0.0, 0.0, 0.0]),
            Propagator::default(),
        )
        .unwrap();
        let mut planner =
            Box::new(Sst::<_, 4, 2, 2000, 2000>::new(pr, SstSettings::default()).unwrap());
        let settings = FirmwareSettings {
            max_plan_ticks: 50,
            ..FirmwareSettings::default()
        };
        let mut fw = Firmware::new(pr, planner.as_mut(), settings);
        let clock = MockClock::new(1000);
        for _ in 0..60 {
            fw.tick(&clock);
        }
        assert_eq!(fw.phase(), Phase::Failed(Fault::NoPlan));
    }
}
