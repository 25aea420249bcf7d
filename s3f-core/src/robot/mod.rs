//! Robot models: continuous dynamics `xdot = f(x, u)` written once, generic
//! over the scalar ([`Scalar`]), so the same function serves f32 onboard, f64 in the
//! collocation solver and dual numbers for exact Jacobians on the host.

mod bound;
mod dubins;
mod quadrotor;
mod symmetry;
mod trailer;

pub use bound::{double_integrator_time, Slack};
pub use dubins::Dubins;
pub use quadrotor::Quadrotor;
pub use symmetry::Symmetry;
pub use trailer::Trailer;

use crate::rng::Rng;
use crate::Real;

/// What a state dimension measures; the metric, the goal region and angle
/// wrapping are all driven by it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum DimKind {
    /// A position coordinate in metres (goal: Euclidean norm over all of them).
    Position,
    /// An angle in radians; `wrap` angles live on the circle `[-pi, pi)`,
    /// the others (quadrotor pitch and roll) are bounded intervals.
    Angle {
        /// Whether values are taken modulo 2 pi.
        wrap: bool,
    },
    /// A linear velocity in m/s (goal: Euclidean norm over all of them).
    Velocity,
    /// An angular rate in rad/s (goal: each on its own).
    Rate,
}

/// Where a robot's pose and motion lie in its state vector. Code that works
/// in the robot's own frame (the frame-invariant policy encoding, a start
/// placed on a map, plots) reads the indices here instead of guessing the
/// robot from the size of its state.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Frame {
    /// A ground vehicle in the plane (the car, the tractor trailer).
    Planar {
        /// The position in the plane, x then y.
        position: [usize; 2],
        /// The heading (a circular angle).
        heading: usize,
        /// The signed speed along the heading.
        speed: usize,
        /// The heading of a towed trailer (the hitch angle is the heading
        /// minus it); `None` without one.
        trailer: Option<usize>,
    },
    /// A vehicle in space (the quadrotor).
    Spatial {
        /// The position, x, y and z (up).
        position: [usize; 3],
        /// The velocity in the world frame, in the same order.
        velocity: [usize; 3],
        /// The yaw (a circular angle).
        yaw: usize,
        /// Pitch and roll (bounded angles).
        tilt: [usize; 2],
        /// The rates of pitch, roll and yaw.
        rates: [usize; 3],
    },
}

impl Frame {
    /// The indices of the position in the plane (x, y).
    pub const fn ground_position(&self) -> [usize; 2] {
        match self {
            Frame::Planar { position, .. } => *position,
            Frame::Spatial { position, .. } => [position[0], position[1]],
        }
    }

    /// The index of the height (`None` in the plane).
    pub const fn height(&self) -> Option<usize> {
        match self {
            Frame::Planar { .. } => None,
            Frame::Spatial { position, .. } => Some(position[2]),
        }
    }

    /// The index of the direction the robot faces in the plane (the heading,
    /// or the yaw).
    pub const fn heading(&self) -> usize {
        match self {
            Frame::Planar { heading, .. } => *heading,
            Frame::Spatial { yaw, .. } => *yaw,
        }
    }

    /// Whether every index is below `nx` (a frame that fits a state of `nx`
    /// dimensions).
    pub fn fits(&self, nx: usize) -> bool {
        let below = |i: &usize| *i < nx;
        match self {
            Frame::Planar {
                position,
                heading,
                speed,
                trailer,
            } => {
                position.iter().all(below)
                    && below(heading)
                    && below(speed)
                    && trailer.as_ref().is_none_or(below)
            }
            Frame::Spatial {
                position,
                velocity,
                yaw,
                tilt,
                rates,
            } => {
                position
                    .iter()
                    .chain(velocity)
                    .chain(tilt)
                    .chain(rates)
                    .all(below)
                    && below(yaw)
            }
        }
    }
}

/// The shape a state occupies, for collision checking.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Footprint {
    /// One or two discs of a common radius in the plane (car, tractor trailer).
    Discs {
        /// Disc centres; only the first `count` are used.
        centers: [[Real; 2]; 2],
        /// Number of discs used.
        count: usize,
        /// Disc radius in metres.
        radius: Real,
    },
    /// A sphere in space, checked against obstacle columns (quadrotor).
    Sphere {
        /// Sphere centre.
        center: [Real; 3],
        /// Sphere radius in metres.
        radius: Real,
    },
}

/// A robot: dimensions, bounds, continuous dynamics and footprint.
///
/// `NX` and `NU` are const generics (associated consts cannot size arrays on
/// stable Rust). Bounds are closed intervals; wrapped angles use `[-pi, pi)`.
pub trait Dynamics<const NX: usize, const NU: usize>: Copy {
    /// Short name used on the command line and in files (`dubins`, ...).
    const NAME: &'static str;
    /// Names of the state dimensions, in order (CSV headers, plots).
    const STATE_NAMES: [&'static str; NX];
    /// Names of the controls, in order.
    const CONTROL_NAMES: [&'static str; NU];
    /// What each state dimension measures.
    const KINDS: [DimKind; NX];
    /// Symmetries of the dynamics other than the identity, translations and
    /// yaw rotations (see [`Symmetry`]); training multiplies its data by them.
    const SYMMETRIES: &'static [Symmetry<NX, NU>] = &[];
    /// Where the pose and motion lie in the state; `None` (the default): not
    /// known, so only encodings that need no frame apply (see
    /// [`crate::policy`]).
    const FRAME: Option<Frame> = None;

    /// The state derivative under a control held constant.
    fn derivative<S: Scalar>(&self, x: &[S; NX], u: &[S; NU]) -> [S; NX];

    /// Closed bounds on every state dimension.
    fn state_bounds(&self) -> [(Real, Real); NX];

    /// Closed bounds on every control.
    fn control_bounds(&self) -> [(Real, Real); NU];

    /// The shape occupied at state `x`.
    fn footprint(&self, x: &[Real; NX]) -> Footprint;

    /// An upper bound, in m/s^2, on the acceleration of every footprint
    /// centre while `u` is held from `x0` to `x1` (the two ends of one RK4
    /// sub-step): it bounds how far the motion strays from the straight
    /// line between the checked states ([`crate::collision`]). It must hold
    /// for the whole sub-step, not only at its ends.
    fn footprint_accel_bound(&self, x0: &[Real; NX], x1: &[Real; NX], u: &[Real; NU]) -> Real;

    /// Per-dimension weights of the state metric (see [`crate::space::distance`]).
    fn metric_weights(&self) -> [Real; NX];

    /// A control that holds a state at rest (zero for the ground robots;
    /// hover thrust for the quadrotor). Used by a controller waiting for a plan.
    fn hold_control(&self) -> [Real; NU] {
        [0.0; NU]
    }

    /// A state at rest at (x, y) facing `heading` (yaw), as a problem's
    /// start or goal: every velocity and rate zero, a trailer aligned with
    /// its tractor, a quadrotor level at 1.5 m.
    fn rest_state(&self, x: Real, y: Real, heading: Real) -> [Real; NX];

    /// A backup controller for the steering's safety filter
    /// ([`crate::steer::safe_step`]): a simple feedback that brings the robot
    /// toward rest while keeping its velocity and rate bounds, used to check
    /// that the policy's next step still leaves a way back inside them.
    /// `None` (the default): no backup known, the filter is off and only the
    /// one-step projection ([`crate::steer::bounded_step`]) holds the bounds.
    fn recovery(&self, _x: &[Real; NX]) -> Option<[Real; NU]> {
        None
    }

    /// The goal the policy is shown at `x` when steering toward `g` (the
    /// reward and the arrival are always measured against `g` itself): a
    /// robot whose policy learned only part of its errors shows an
    /// intermediate goal that moves with the robot, a "carrot", whose
    /// error is limited to what it learned. `limit` is the steering's
    /// [`SteerSettings::carrot`](crate::steer::SteerSettings::carrot), in
    /// radians of heading error (infinite: no limit). `g` itself (the
    /// default): no limit known. The quadrotor limits its yaw error
    /// (its data turns by at most pi/2).
    fn limit_goal(&self, _x: &[Real; NX], g: &[Real; NX], _limit: Real) -> [Real; NX] {
        *g
    }

    /// A lower bound, in seconds, on the time of any trajectory from `a` to
    /// within `slack` of `b` under the dynamics and the state and control
    /// bounds: admissible, so a planner may prune with it and never lose
    /// the optimum (see [`Slack`]). 0 (the default): no bound known.
    fn min_time_bound(&self, a: &[Real; NX], b: &[Real; NX], slack: Slack) -> Real {
        let _ = (a, b, slack);
        0.0
    }

    /// A planner's random target state. Uniform over the bounds (circular
    /// angles over the circle) unless a robot knows better.
    fn sample_state(&self, rng: &mut Rng) -> [Real; NX] {
        let mut x = [0.0; NX];
        for (v, (lo, hi)) in x.iter_mut().zip(self.state_bounds()) {
            *v = rng.uniform(lo, hi);
        }
        x
    }

    /// A control for random propagation (RRT, SST). Uniform over the bounds
    /// unless a robot knows better.
    fn sample_control(&self, rng: &mut Rng) -> [Real; NU] {
        let b = self.control_bounds();
        let mut u = [0.0; NU];
        for (ui, (lo, hi)) in u.iter_mut().zip(b) {
            *ui = rng.uniform(lo, hi);
        }
        u
    }
}

/// The scalars dynamics are generic over: `f32` onboard, `f64` in the
/// solver, and num-dual's dual numbers (which implement nalgebra's
/// `RealField`) for exact Jacobians on the host.
pub trait Scalar: nalgebra::RealField + Copy {}
impl<T: nalgebra::RealField + Copy> Scalar for T {}

/// The sine and cosine of `a`: in `f32` (every propagation of the
/// planners, the steering and the firmware, and the policy's input
/// encoding) [`crate::trig::sin_cos`], single precision throughout, which
/// a Cortex-M4F computes in 46 instructions instead of `libm`'s 2 376
/// (its reduction is in double precision); in any other scalar
/// (`f64` in the collocation solver and the datasets, dual numbers for
/// Jacobians) the scalar's own. The choice is made by type at compile
/// time.
#[inline]
pub fn sin_cos<S: Scalar>(a: S) -> (S, S) {
    match (&a as &dyn core::any::Any).downcast_ref::<f32>() {
        Some(&v) => {
            let (s, co) = crate::trig::sin_cos(v);
            (c(s as f64), c(co as f64))
        }
        None => a.sin_cos(),
    }
}

/// A constant in any scalar.
#[inline]
pub fn c<S: Scalar>(v: f64) -> S {
    nalgebra::convert(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Each robot's frame fits its state and names dimensions of the kind
    /// it says: positions, circular headings, speeds and rates.
    fn frame_agrees<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>() {
        let f = D::FRAME.expect("every shipped robot has a frame");
        assert!(f.fits(NX) && !f.fits(NX - 1), "{}", D::NAME);
        let is = |i: usize, k: DimKind| assert_eq!(D::KINDS[i], k, "{} state {i}", D::NAME);
        let circle = DimKind::Angle { wrap: true };
        f.ground_position()
            .iter()
            .chain(f.height().as_slice())
            .for_each(|&i| is(i, DimKind::Position));
        is(f.heading(), circle);
        match f {
            Frame::Planar { speed, trailer, .. } => {
                is(speed, DimKind::Velocity);
                trailer.into_iter().for_each(|t| is(t, circle));
            }
            Frame::Spatial {
                velocity,
                tilt,
                rates,
                ..
            } => {
                velocity.iter().for_each(|&i| is(i, DimKind::Velocity));
                tilt.iter()
                    .for_each(|&i| is(i, DimKind::Angle { wrap: false }));
                rates.iter().for_each(|&i| is(i, DimKind::Rate));
            }
        }
    }

    #[test]
    fn frames_name_the_right_dimensions() {
        frame_agrees::<Dubins, 4, 2>();
        frame_agrees::<Trailer, 5, 2>();
        frame_agrees::<Quadrotor, 12, 4>();
    }
}
