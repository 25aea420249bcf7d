//! What a steering call is given: the robot and its integration step
//! ([`Steering`]), and the settings ([`SteerSettings`]): the paper's rollout
//! length and reward R(t), and the runtime choices of the additions (bounded
//! steps, safety filter, aim-point corrections, symmetric images, backwards
//! candidates).

use crate::edge::MAX_EDGE_SEGMENTS;
use crate::integrate::Propagator;
use crate::{Error, Real};

/// What every rollout of a steering call shares: the robot, its integration
/// step (the planner's) and the rollout settings. One value instead of three
/// parameters to every function of the steering.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Steering<D> {
    /// The robot.
    pub robot: D,
    /// Integration of one control step.
    pub prop: Propagator,
    /// Rollout length, reward and the runtime choices.
    pub settings: SteerSettings,
}

/// Rollout settings (stored with a trained model).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SteerSettings {
    /// Steps rolled out (`n tau` must exceed the longest optimal connection:
    /// 200 steps of 0.05 s are 10 s, beyond the longest dubins optimum over
    /// the full state space, 9.2 s in a 2500-pair dataset; the trailer, at
    /// most 1 m/s, needs about 22 s, so its model stores n = 480).
    pub steps: u16,
    /// Weight of the normalised progress term.
    pub alpha: Real,
    /// Bonus for ending within `mu` of the goal.
    pub beta: Real,
    /// Radius of the bonus, in the state metric.
    pub mu: Real,
    /// Hold the velocity and rate bounds by projecting the policy's control
    /// ([`bounded_step`](super::bounded_step)); a runtime choice, not stored in a model.
    pub bounded: bool,
    /// With `bounded`, the safety filter's look-ahead in steps
    /// ([`safe_step`](super::safe_step); 0: off). Used only by robots with a
    /// [`Dynamics::recovery`](crate::robot::Dynamics::recovery) controller (the quadrotor); a runtime choice,
    /// not stored in a model. 20 steps (1 s at tau = 0.05 s) measured best
    /// for the quadrotor: 10 and 15 see too little of the levelling, 30
    /// makes the steering slow.
    pub lookahead: u16,
    /// Aim-point corrections after the rollout (0: the paper's single
    /// rollout). While the best rollout's end is farther than `mu` from the
    /// goal, the policy is rolled out again toward an aim point moved by the
    /// last rollout's miss (`aim += goal - end`, angles the short way,
    /// clamped into the state bounds: a fixed-point iteration on the aim),
    /// and the rollout whose end has the best reward toward the real goal
    /// is kept. (Stepping by the best rollout's miss instead, so that a
    /// rejected correction is followed by a longer step the same way,
    /// measured worse: trailer all three 65.9 against 66.9 %, quadrotor
    /// 49.6 against 51.2 %.) A runtime choice, not stored in a model.
    pub retarget: u8,
    /// Also roll out the policy conjugated by each of the robot's
    /// time-preserving symmetries ([`Dynamics::SYMMETRIES`](crate::robot::Dynamics::SYMMETRIES): the car's and
    /// the trailer's mirror image, the quadrotor's half turn in yaw) and keep
    /// the rollout with the best reward (not in the paper), on demand: after
    /// the other candidates (the policy's own rollout, its corrections, the
    /// backwards candidates), only when none arrived (ended within `mu` and
    /// within a tenth of the start's distance), unless the policy's own
    /// cost-to-go puts the goal beyond the rollout's steps, and when the
    /// arrival took more than 1.25 times that estimate. Why the images: a
    /// learned policy is not exactly equivariant, so its image under a
    /// symmetry is a second, different steering function of the same
    /// robot, and which of the two arrives varies from query to query; the
    /// reward, known onboard, picks (1500 queries, images against none:
    /// trailer reach / cost 83.3 / 83.0 → 89.9 / 88.7 %, quadrotor 70.3 /
    /// 73.4 → 81.1 / 76.5 %, dubins 96.3 / 96.0 → 96.7 / 97.4 %). Why on
    /// demand: rolled out on every call they doubled its cost, while a call
    /// that arrives, about as fast as estimated, has nothing to gain from
    /// them. `false`: the paper's single rollout. A runtime choice, not
    /// stored in a model.
    pub symmetric: bool,
    /// Also steer backwards in time through each time-reversing symmetry R
    /// (not in the paper): roll the policy out from `R x_b` toward `R x_a`,
    /// run the kept controls backwards (mapped by `R_u^-1`) from `x_a`, cut
    /// at the best reward toward `x_b`, and keep it if it beats the others.
    /// The image ends near `R x_a`, not on it, so the replay from `x_a`
    /// starts off that trajectory: its reward, computed on the replay, says
    /// how much that costs, and the replay ends where it leaves the state
    /// bounds (no projection holds them open loop). One more rollout per
    /// symmetry. A runtime choice, not stored in a model.
    pub reversed: bool,
    /// The largest heading error, in radians, the policy is shown (the
    /// carrot; not in the paper): at each step the policy aims at the goal
    /// limited by [`Dynamics::limit_goal`](crate::robot::Dynamics::limit_goal)
    /// (the quadrotor: the yaw error clamped to ±`carrot`, the rest of the
    /// goal as it is), while the reward, the cut and every arrival are
    /// measured against the goal itself. A policy whose data turned by at
    /// most pi/2 then turns to any heading at the rate it learned, and the
    /// carrot meets the goal once the error falls within `carrot`.
    /// Infinite: the policy sees the goal (the paper), as inside the
    /// planners ([`SteerSettings::for_planner`]). Used only by robots that
    /// limit their goal (the quadrotor); a runtime choice, not stored in a
    /// model. 0.7 rad measured best for the shipped quadrotor model
    /// (0.3 to 1.57 and none, on its 1500 near-hover queries of seed 9001
    /// and 108 at any yaw of seed 9101): reach 85.5 → 88.1 % and 48.1 →
    /// 61.1 % (f32); smaller limits steer near hover a little better and
    /// turn far more slowly, larger ones turn faster but leave what the
    /// policy learned.
    pub carrot: Real,
}

impl Default for SteerSettings {
    fn default() -> Self {
        Self {
            steps: 200,
            alpha: 10.0,
            beta: 5.0,
            mu: 0.2,
            bounded: true,
            lookahead: 20,
            retarget: 0,
            symmetric: true,
            reversed: false,
            carrot: 0.7,
        }
    }
}

impl SteerSettings {
    /// The reward R(t) of ending at distance `d` from the goal after `t`
    /// seconds, for a start at distance `ds`.
    pub fn reward(&self, ds: Real, d: Real, t: Real) -> Real {
        self.alpha * (ds - d) / ds - t + if d <= self.mu { self.beta } else { 0.0 }
    }

    /// Most policy steps per steer call inside S3F-RRT* by default: its
    /// connections span the near radius, a few seconds, while a model's
    /// `steps` covers the whole state space.
    pub const PLANNER_STEPS: u16 = 80;

    /// The rollout settings S3F-RRT* steers with, from a model's: at most
    /// `max_steps` steps per call, the reward's bonus paid inside 0.9
    /// `r_error` (the planner keeps an edge only if it ends within `r_error`
    /// of its target) and large enough (at least 10) that the rollout is cut
    /// there, not before; without the carrot (the policy shown the goal
    /// itself: a planner's steer calls last at most a few seconds, and on
    /// the quadrotor's 25 evaluation problems S3F-RRT\* found its first
    /// solutions sooner and its paths cheaper without it). In s3f-core so
    /// that a firmware plans with exactly what the host's benchmarks
    /// measure.
    pub fn for_planner(self, r_error: Real, max_steps: u16) -> SteerSettings {
        SteerSettings {
            steps: self.steps.min(max_steps.max(1)),
            mu: 0.9 * r_error,
            beta: self.beta.max(10.0),
            carrot: Real::INFINITY,
            ..self
        }
    }

    /// Refuse settings the rollout cannot honour.
    pub fn validate(&self) -> Result<(), Error> {
        if self.steps == 0 || self.steps as usize > MAX_EDGE_SEGMENTS {
            return Err(Error::InvalidSetting("steps"));
        }
        for (v, name) in [(self.alpha, "alpha"), (self.beta, "beta"), (self.mu, "mu")] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidSetting(name));
            }
        }
        // Infinite is allowed (no carrot); NaN and 0 or less are not.
        if self.carrot.is_nan() || self.carrot <= 0.0 {
            return Err(Error::InvalidSetting("carrot"));
        }
        Ok(())
    }
}
