//! Robot models: continuous dynamics `xdot = f(x, u)` written once, generic
//! over the scalar ([`Scalar`]), so the same function serves f32 onboard, f64 in the
//! collocation solver and dual numbers for exact Jacobians on the host.

mod dubins;
mod quadrotor;
mod symmetry;
mod trailer;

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

    /// A backup controller for the steering's safety filter
    /// ([`crate::steer::safe_step`]): a simple feedback that brings the robot
    /// toward rest while keeping its velocity and rate bounds, used to check
    /// that the policy's next step still leaves a way back inside them.
    /// `None` (the default): no backup known, the filter is off and only the
    /// one-step projection ([`crate::steer::bounded_step`]) holds the bounds.
    fn recovery(&self, _x: &[Real; NX]) -> Option<[Real; NU]> {
        None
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

/// A constant in any scalar.
#[inline]
pub fn c<S: Scalar>(v: f64) -> S {
    nalgebra::convert(v)
}
