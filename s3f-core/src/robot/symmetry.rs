//! Symmetries of a robot's dynamics: maps of states and controls (and
//! possibly of the direction of time) that carry every trajectory onto
//! another trajectory of the same robot, with the same duration.
//!
//! Why: a minimum-time connection mapped by a symmetry is again a
//! minimum-time connection (a faster one would map back to a faster
//! original), so each solved trajectory is worth several for learning. The
//! frame-invariant policy encoding already removes translations and yaw
//! rotations; what is left is listed per robot:
//! - car-like robots: the mirror image (y, heading, steering and hitch
//!   negated) and time reversal (the path driven backwards, speed negated);
//! - quadrotor: the body turned half a turn in yaw (pitch and roll negated,
//!   motors 1 and 3, 2 and 4 exchanged) and time reversal (velocities and
//!   rates negated, the same thrusts). It has no mirror: the yaw torque's
//!   sign, set by the propellers' spin, has no reflection.
//!
//! Each map is `image[i] = sign[i] * x[src[i]] + offset[i]` on states and
//! `sign[j] * u[src[j]]` on controls. A time-reversing map sends the
//! trajectory x(t) on [0, T] to M x(T - t), so it also swaps start and goal.
//! [`Symmetry::check`] tests a map against the dynamics.

use super::{c, Dynamics, Scalar};
use crate::Real;

/// One symmetry of a robot (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Symmetry<const NX: usize, const NU: usize> {
    /// A short name for reports.
    pub name: &'static str,
    /// Source dimension of each image state dimension.
    pub state_src: [usize; NX],
    /// Sign of each image state dimension.
    pub state_sign: [Real; NX],
    /// Offset of each image state dimension (radians on wrapped angles;
    /// wrap the image afterwards).
    pub state_offset: [Real; NX],
    /// Source control of each image control.
    pub control_src: [usize; NU],
    /// Sign of each image control.
    pub control_sign: [Real; NU],
    /// Whether the map runs trajectories backwards in time.
    pub reverses_time: bool,
}

impl<const NX: usize, const NU: usize> Symmetry<NX, NU> {
    /// A map that only changes signs (no permutation, no offset): every
    /// car-like symmetry.
    pub const fn signs(
        name: &'static str,
        state_sign: [Real; NX],
        control_sign: [Real; NU],
        reverses_time: bool,
    ) -> Self {
        Self {
            name,
            state_src: identity(),
            state_sign,
            state_offset: [0.0; NX],
            control_src: identity(),
            control_sign,
            reverses_time,
        }
    }

    /// The image of a state (wrapped angles are not re-wrapped).
    pub fn state<S: Scalar>(&self, x: &[S; NX]) -> [S; NX] {
        core::array::from_fn(|i| {
            let v = x[self.state_src[i]] * c::<S>(self.state_sign[i] as f64);
            v + c::<S>(self.state_offset[i] as f64)
        })
    }

    /// The image of a state derivative (the linear part of [`Self::state`]).
    pub fn tangent<S: Scalar>(&self, dx: &[S; NX]) -> [S; NX] {
        core::array::from_fn(|i| dx[self.state_src[i]] * c::<S>(self.state_sign[i] as f64))
    }

    /// The image of a control.
    pub fn control<S: Scalar>(&self, u: &[S; NU]) -> [S; NU] {
        core::array::from_fn(|j| u[self.control_src[j]] * c::<S>(self.control_sign[j] as f64))
    }

    /// The control whose image is `v` (signs are ±1 and the sources a
    /// permutation, so `u[src[j]] = sign[j] v[j]`).
    pub fn control_inverse<S: Scalar>(&self, v: &[S; NU]) -> [S; NU] {
        let mut u = *v;
        for (j, &vj) in v.iter().enumerate() {
            if let Some(uj) = u.get_mut(self.control_src[j]) {
                *uj = vj * c::<S>(self.control_sign[j] as f64);
            }
        }
        u
    }

    /// Whether the map is a symmetry of `robot` at (x, u): the image
    /// dynamics equal the mapped dynamics, negated if time is reversed,
    /// within `tol` per dimension.
    pub fn check<D: Dynamics<NX, NU>>(
        &self,
        robot: &D,
        x: &[f64; NX],
        u: &[f64; NU],
        tol: f64,
    ) -> bool {
        let lhs = robot.derivative(&self.state(x), &self.control(u));
        let rhs = self.tangent(&robot.derivative(x, u));
        let s = if self.reverses_time { -1.0 } else { 1.0 };
        lhs.iter().zip(rhs).all(|(a, b)| (a - s * b).abs() <= tol)
    }

    /// Whether the map sends the robot's state and control bounds onto
    /// themselves (wrapped angles excepted: any offset keeps the circle).
    pub fn keeps_bounds<D: Dynamics<NX, NU>>(&self, robot: &D) -> bool {
        let (sb, cb) = (robot.state_bounds(), robot.control_bounds());
        let same = |(lo, hi): (Real, Real), (a, b): (Real, Real)| {
            let (a, b) = if a <= b { (a, b) } else { (b, a) };
            (lo - a).abs() < 1e-6 && (hi - b).abs() < 1e-6
        };
        let states = (0..NX).all(|i| {
            let k = D::KINDS[i];
            let (lo, hi) = sb[self.state_src[i]];
            let (s, o) = (self.state_sign[i], self.state_offset[i]);
            k == (super::DimKind::Angle { wrap: true }) || same(sb[i], (s * lo + o, s * hi + o))
        });
        let controls = (0..NU).all(|j| {
            let (lo, hi) = cb[self.control_src[j]];
            let s = self.control_sign[j];
            same(cb[j], (s * lo, s * hi))
        });
        states && controls
    }
}

/// `[0, 1, ..., N - 1]`.
pub const fn identity<const N: usize>() -> [usize; N] {
    let mut v = [0; N];
    let mut i = 0;
    while i < N {
        v[i] = i;
        i += 1;
    }
    v
}

#[cfg(test)]
mod tests {
    use crate::rng::Rng;
    use crate::robot::{Dubins, Dynamics, Quadrotor, Trailer};

    fn all_hold<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(robot: D) {
        assert!(!D::SYMMETRIES.is_empty());
        let mut rng = Rng::new(11);
        let (sb, cb) = (robot.state_bounds(), robot.control_bounds());
        for sym in D::SYMMETRIES {
            assert!(sym.keeps_bounds(&robot), "{}: {}", D::NAME, sym.name);
            for _ in 0..200 {
                let x: [f64; NX] = core::array::from_fn(|i| rng.uniform(sb[i].0, sb[i].1) as f64);
                let u: [f64; NU] = core::array::from_fn(|j| rng.uniform(cb[j].0, cb[j].1) as f64);
                // 1e-5: offsets are f32 (pi to 9e-8, times thrusts of ~30 N / kg).
                assert!(sym.check(&robot, &x, &u, 1e-5), "{}: {}", D::NAME, sym.name);
                let u32_: [f32; NU] = core::array::from_fn(|j| u[j] as f32);
                assert_eq!(sym.control_inverse(&sym.control(&u32_)), u32_);
                assert_eq!(sym.control(&sym.control_inverse(&u32_)), u32_);
            }
        }
    }

    #[test]
    fn listed_symmetries_hold_for_every_robot() {
        all_hold(Dubins::default());
        all_hold(Trailer::default());
        all_hold(Quadrotor::default());
    }

    #[test]
    fn a_wrong_map_is_caught() {
        // Mirroring the car without negating its curvature is not a symmetry.
        let mut m = Dubins::SYMMETRIES[0];
        m.control_sign = [1.0, 1.0];
        let (x, u) = ([0.3, -1.0, 0.7, 1.5], [0.2, 0.5]);
        assert!(!m.check(&Dubins::default(), &x, &u, 1e-9));
        // Reversing time without negating the speed is not one either.
        let mut r = Dubins::SYMMETRIES[1];
        r.state_sign = [1.0; 4];
        assert!(!r.check(&Dubins::default(), &x, &u, 1e-9));
    }
}
