//! What the control tick and the planner task share: requests one way,
//! replies the other, and the trajectory the task computes for the tick.
//!
//! Why this shape: on the chip the tick runs in the SysTick interrupt and
//! the planner in thread mode, so whatever they share sits behind a
//! critical section ([`Shared`]: `critical_section::Mutex<RefCell<_>>`,
//! the single-core implementation on the chip, a global lock on the host).
//! The tick holds it for its whole (short) run; the task only for a copy
//! in or out, never while it plans. Nothing is allocated: the trajectory
//! is fixed memory written by the task only while the tick does not read
//! it (the robot is held at rest while a plan is made), and handed over by
//! a reply.

use crate::firmware::{Cause, Fault};
use crate::mailbox::Mailbox;
use crate::trajectory::Trajectory;
use core::cell::RefCell;
use s3f_core::map::MapRef;
use s3f_core::Real;

/// Shared between an interrupt and thread mode.
pub type Shared<T> = critical_section::Mutex<RefCell<T>>;

/// Lend `shared` to `f` inside a critical section.
pub fn with<T, R>(shared: &Shared<T>, f: impl FnOnce(&mut T) -> R) -> R {
    critical_section::with(|cs| f(&mut shared.borrow_ref_mut(cs)))
}

/// How the robot stops for a replan.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stop {
    /// The robot's brake ([`crate::stop::SafeStop::brake`]), along the plan.
    Brake,
    /// The tracker, to rest at the plan's point where it was slow.
    Hold,
}

/// A request of the tick's to the planner task.
#[derive(Clone, Copy, Debug)]
pub enum Request<'a, const NX: usize, const NU: usize> {
    /// Plan from rest at `start` on `map`. `episode`: the robot just came
    /// to rest (the margin it plans with starts full again), not a restart
    /// on a changed map while waiting.
    Plan {
        /// Where the robot rests.
        start: [Real; NX],
        /// The map the tick knows.
        map: MapRef<'a>,
        /// A new wait for a plan.
        episode: bool,
    },
    /// When and how to stop for a replan, decided at trajectory step `at`
    /// with the robot measured at `x` after control `last`. `blocked_only`:
    /// a map update; stop only if it blocks what is left of the plan.
    Stop {
        /// The map the tick knows.
        map: MapRef<'a>,
        /// The measured state.
        x: [Real; NX],
        /// The control applied last.
        last: [Real; NU],
        /// The tick's step on the trajectory.
        at: u32,
        /// Only a map update: stop if the plan is blocked.
        blocked_only: bool,
    },
}

/// A reply of the planner task's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Reply<D> {
    /// The trajectory holds a verified plan, made for `robot` (the
    /// footprint grown by the margin it planned with).
    Plan {
        /// The robot the plan was made for.
        robot: D,
    },
    /// The planner has a first solution for the latest plan request (and
    /// improves it before the trajectory comes).
    Solution,
    /// Stop at trajectory step `at` (now, if the tick is past it), `how`.
    Stop {
        /// Trajectory step at which to stop.
        at: u32,
        /// How.
        how: Stop,
    },
    /// The map update leaves what is left of the plan free.
    Clear,
    /// The planner task restarted its planner (reported, not fatal).
    Restarted(Cause),
    /// No plan can be made: the mission ends.
    Failed(Fault),
}

/// Replies in flight at most (a planner restart and a plan can come
/// between two ticks).
pub const REPLIES: usize = 4;

/// The tick's and the task's shared state.
pub struct Link<'a, D, const NX: usize, const NU: usize, const S: usize> {
    /// The latest request and its number (a newer one replaces it: the
    /// task answers only the latest).
    pub requests: Mailbox<(u32, Request<'a, NX, NU>)>,
    /// Replies with the number of the request they answer.
    pub replies: heapless::Deque<(u32, Reply<D>), REPLIES>,
    /// The plan the tick follows.
    pub trajectory: Trajectory<NX, NU, S>,
}

impl<D, const NX: usize, const NU: usize, const S: usize> Default for Link<'_, D, NX, NU, S> {
    fn default() -> Self {
        Self::new()
    }
}

impl<D, const NX: usize, const NU: usize, const S: usize> Link<'_, D, NX, NU, S> {
    /// Nothing asked, nothing answered (`const`: a static on the chip).
    pub const fn new() -> Self {
        Self {
            requests: Mailbox::new(),
            replies: heapless::Deque::new(),
            trajectory: Trajectory::new(),
        }
    }

    /// Post a reply to request `id`; the oldest is dropped when full (a
    /// reply to a request the tick has since replaced).
    pub fn reply(&mut self, id: u32, r: Reply<D>) {
        if self.replies.is_full() {
            self.replies.pop_front();
        }
        let _ = self.replies.push_back((id, r));
    }
}
