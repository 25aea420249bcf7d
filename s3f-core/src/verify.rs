//! Solutions and their verifier. Every solution that leaves a planner or a
//! command is re-integrated from the start with the same propagator and the
//! planners' own check: within bounds at every sub-step, collision-free
//! through every sub-step (continuously, see [`crate::collision`]), ending
//! in the goal region.

use crate::collision::{propagate_checked, state_valid, Blocked};
use crate::integrate::Propagator;
use crate::map::MapRef;
use crate::robot::Dynamics;
use crate::space::{distance, validate_control, validate_state, GoalRegion};
use crate::Real;
use core::fmt;

/// Longest path (in legs) that planners extract.
pub const MAX_LEGS: usize = 512;

/// One piece of a solution: a constant control held for `steps` control
/// steps, and the state the planner recorded at its end.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Leg<const NX: usize, const NU: usize> {
    /// The control held constant.
    pub u: [Real; NU],
    /// How many steps of the propagator's `tau` it is held.
    pub steps: u16,
    /// State at the end of the leg.
    pub end: [Real; NX],
}

/// A solution: piecewise-constant controls from a start state.
#[derive(Clone, Debug, PartialEq)]
pub struct Path<const NX: usize, const NU: usize, const MAX: usize = MAX_LEGS> {
    /// The start state.
    pub start: [Real; NX],
    /// The legs in order.
    pub legs: heapless::Vec<Leg<NX, NU>, MAX>,
    /// Seconds per control step (the propagator's `tau`).
    pub tau: Real,
}

impl<const NX: usize, const NU: usize, const MAX: usize> Path<NX, NU, MAX> {
    /// An empty path at `start`.
    pub fn new(start: [Real; NX], tau: Real) -> Self {
        Self {
            start,
            legs: heapless::Vec::new(),
            tau,
        }
    }

    /// Total control steps.
    pub fn total_steps(&self) -> u32 {
        self.legs.iter().map(|l| l.steps as u32).sum()
    }

    /// Duration in seconds: the cost minimised by the planners.
    pub fn duration(&self) -> Real {
        self.total_steps() as Real * self.tau
    }

    /// The final recorded state.
    pub fn end(&self) -> [Real; NX] {
        self.legs.last().map_or(self.start, |l| l.end)
    }
}

/// Why a path failed verification.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum VerifyError {
    /// The start state is not finite, out of bounds or in collision.
    BadStart,
    /// A leg's control is not finite or out of bounds, or it has zero steps.
    BadControl {
        /// Index of the leg.
        leg: usize,
    },
    /// Re-integration left the state bounds.
    OutOfBounds {
        /// Index of the leg.
        leg: usize,
        /// Control step within the leg.
        step: u32,
    },
    /// Re-integration hit an obstacle.
    Collision {
        /// Index of the leg.
        leg: usize,
        /// Control step within the leg.
        step: u32,
    },
    /// A leg's recorded end state is not where its control leads.
    StateMismatch {
        /// Index of the leg.
        leg: usize,
    },
    /// The re-integrated end state is outside the goal region.
    MissesGoal,
}

impl fmt::Display for VerifyError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            VerifyError::BadStart => write!(f, "the start state is invalid"),
            VerifyError::BadControl { leg } => {
                write!(f, "leg {leg} has an invalid control or no steps")
            }
            VerifyError::OutOfBounds { leg, step } => {
                write!(f, "leg {leg} leaves the state bounds at step {step}")
            }
            VerifyError::Collision { leg, step } => write!(f, "leg {leg} collides at step {step}"),
            VerifyError::StateMismatch { leg } => {
                write!(
                    f,
                    "leg {leg}'s recorded end state does not match its control"
                )
            }
            VerifyError::MissesGoal => write!(f, "the path does not end in the goal region"),
        }
    }
}

impl core::error::Error for VerifyError {}

/// Largest metric distance tolerated between a recorded leg end and the
/// re-integrated one (floating-point noise only: same code, same inputs).
pub const STATE_MATCH_TOL: Real = 1e-3;

/// Re-integrate `path` from its start and check it; returns its duration.
pub fn verify_path<D: Dynamics<NX, NU>, const NX: usize, const NU: usize, const MAX: usize>(
    robot: &D,
    map: &MapRef<'_>,
    prop: &Propagator,
    goal: &GoalRegion<NX>,
    path: &Path<NX, NU, MAX>,
) -> Result<Real, VerifyError> {
    let start = validate_state(robot, &path.start).map_err(|_| VerifyError::BadStart)?;
    if !state_valid(robot, map, &start) {
        return Err(VerifyError::BadStart);
    }
    let mut x = start;
    for (i, leg) in path.legs.iter().enumerate() {
        if leg.steps == 0 || validate_control(robot, &leg.u).is_err() {
            return Err(VerifyError::BadControl { leg: i });
        }
        x = propagate_checked(robot, map, prop, &x, &leg.u, leg.steps as u32).map_err(
            |b| match b {
                Blocked::OutOfBounds(step) => VerifyError::OutOfBounds { leg: i, step },
                Blocked::Collision(step) => VerifyError::Collision { leg: i, step },
            },
        )?;
        let d = distance(robot, &x, &leg.end);
        if d.is_nan() || d > STATE_MATCH_TOL {
            return Err(VerifyError::StateMismatch { leg: i });
        }
    }
    if !goal.contains::<D, NU>(&x) {
        return Err(VerifyError::MissesGoal);
    }
    Ok(path.total_steps() as Real * prop.tau)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::{Grid, FULL};
    use crate::robot::Dubins;

    fn straight() -> (Grid<100>, Propagator, GoalRegion<4>, Path<4, 2, 8>) {
        let g = Grid::<100>::new(10).unwrap();
        let p = Propagator::default();
        let d = Dubins::default();
        let mut path = Path::new([-2.0, 0.5, 0.0, 0.0], p.tau);
        let mut x = path.start;
        for (u, steps) in [([1.0, 0.0], 20u16), ([-1.0, 0.0], 20)] {
            x = p.propagate(&d, &x, &u, steps as u32);
            path.legs.push(Leg { u, steps, end: x }).unwrap();
        }
        (g, p, GoalRegion::new([-1.0, 0.5, 0.0, 0.0]), path)
    }

    #[test]
    fn accepts_a_good_path() {
        let (g, p, goal, path) = straight();
        assert_eq!(
            verify_path(&Dubins::default(), &g.view(), &p, &goal, &path),
            Ok(2.0)
        );
    }

    #[test]
    fn rejects_tampering() {
        let d = Dubins::default();
        let (mut g, p, goal, path) = straight();
        let mut t = path.clone();
        t.legs[0].u[0] = 0.9;
        assert_eq!(
            verify_path(&d, &g.view(), &p, &goal, &t),
            Err(VerifyError::StateMismatch { leg: 0 })
        );
        let mut t = path.clone();
        t.legs[1].steps = 10;
        assert_eq!(
            verify_path(&d, &g.view(), &p, &goal, &t),
            Err(VerifyError::StateMismatch { leg: 1 })
        );
        let mut t = path.clone();
        t.legs[0].u[1] = 2.0;
        assert_eq!(
            verify_path(&d, &g.view(), &p, &goal, &t),
            Err(VerifyError::BadControl { leg: 0 })
        );
        let far = GoalRegion::new([3.0, 0.5, 0.0, 0.0]);
        assert_eq!(
            verify_path(&d, &g.view(), &p, &far, &path),
            Err(VerifyError::MissesGoal)
        );
        g.set(3, 4, FULL).unwrap(); // x in [-2, -1], y in [0, 1]
        assert!(matches!(
            verify_path(&d, &g.view(), &p, &goal, &path),
            Err(VerifyError::BadStart)
        ));
    }
}
