//! State spaces: validation, angle wrapping, the metric, uniform sampling and
//! goal regions, all derived from a robot's [`DimKind`]s and bounds.

use crate::robot::{DimKind, Dynamics};
use crate::{Error, Real};
use core::f32::consts::PI;

/// Wrap an angle to `[-pi, pi)`.
#[inline]
pub fn wrap_angle(a: Real) -> Real {
    // Within 3 rad the formula below returns `a` itself (the quotient's
    // floor is 0): skip it (a steering step wraps several angles, most of
    // them already in range).
    if a.abs() < 3.0 {
        return a;
    }
    let two_pi = 2.0 * PI;
    let mut w = a - two_pi * crate::float::floor((a + PI) / two_pi);
    // Rounding can land exactly on +pi; keep the interval half-open.
    if w >= PI {
        w -= two_pi;
    }
    if w < -PI {
        w = -PI;
    }
    w
}

/// Wrap every circular angle of `x` in place.
pub fn normalize<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(x: &mut [Real; NX]) {
    for (v, k) in x.iter_mut().zip(D::KINDS) {
        if k == (DimKind::Angle { wrap: true }) {
            *v = wrap_angle(*v);
        }
    }
}

/// Whether `x` lies within the robot's bounds (circular angles always do).
pub fn in_bounds<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    x: &[Real; NX],
) -> bool {
    x.iter()
        .zip(robot.state_bounds())
        .zip(D::KINDS)
        .all(|((&v, (lo, hi)), k)| {
            v.is_finite() && (k == DimKind::Angle { wrap: true } || (lo..=hi).contains(&v))
        })
}

/// Check a user-supplied state and return it normalised: finite, circular
/// angles wrapped, every other dimension within bounds.
pub fn validate_state<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    x: &[Real; NX],
) -> Result<[Real; NX], Error> {
    let mut out = *x;
    for (i, v) in out.iter().enumerate() {
        if !v.is_finite() {
            return Err(Error::NonFiniteState(i));
        }
    }
    normalize::<D, NX, NU>(&mut out);
    if let Some(i) = (0..NX).find(|&i| {
        let (lo, hi) = robot.state_bounds()[i];
        !(lo..=hi).contains(&out[i])
    }) {
        return Err(Error::OutOfBounds(i));
    }
    Ok(out)
}

/// Check a control: finite and within bounds.
pub fn validate_control<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    u: &[Real; NU],
) -> Result<(), Error> {
    for (i, (v, (lo, hi))) in u.iter().zip(robot.control_bounds()).enumerate() {
        if !(v.is_finite() && (lo..=hi).contains(v)) {
            return Err(Error::InvalidControl(i));
        }
    }
    Ok(())
}

/// Per-dimension difference `b - a`, circular angles taking the short way.
pub fn difference<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    a: &[Real; NX],
    b: &[Real; NX],
) -> [Real; NX] {
    let mut d = [0.0; NX];
    for i in 0..NX {
        d[i] = b[i] - a[i];
        if D::KINDS[i] == (DimKind::Angle { wrap: true }) {
            d[i] = wrap_angle(d[i]);
        }
    }
    d
}

/// The state metric: a weighted Euclidean norm of [`difference`],
/// `sqrt(sum_i (w_i d_i)^2)` with the robot's [`Dynamics::metric_weights`]
/// (1 per metre of position, 0.5 per radian and per m/s, 0.25 per rad/s for
/// the shipped robots). Symmetric, and zero exactly between equal states
/// modulo 2 pi.
pub fn distance<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    a: &[Real; NX],
    b: &[Real; NX],
) -> Real {
    crate::float::sqrt(distance_sq(robot, a, b))
}

/// The square of [`distance`] (cheaper for nearest-neighbour scans).
pub fn distance_sq<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    a: &[Real; NX],
    b: &[Real; NX],
) -> Real {
    let d = difference::<D, NX, NU>(a, b);
    let w = robot.metric_weights();
    (0..NX).map(|i| (w[i] * d[i]) * (w[i] * d[i])).sum()
}

/// Goal tolerances; defaults are those of the planning problems.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Tolerances {
    /// Euclidean distance over all position dimensions, in metres.
    pub position: Real,
    /// Each angle on its own, in radians.
    pub angle: Real,
    /// Euclidean norm over all linear velocities, in m/s.
    pub velocity: Real,
    /// Each angular rate on its own, in rad/s.
    pub rate: Real,
}

impl Default for Tolerances {
    fn default() -> Self {
        Self {
            position: 0.3,
            angle: 0.3,
            velocity: 0.5,
            rate: 0.5,
        }
    }
}

/// The set of states close enough to a goal state.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GoalRegion<const NX: usize> {
    /// The goal state.
    pub state: [Real; NX],
    /// How far from it still counts.
    pub tol: Tolerances,
}

impl<const NX: usize> GoalRegion<NX> {
    /// A goal region around `state` with the default tolerances.
    pub fn new(state: [Real; NX]) -> Self {
        Self {
            state,
            tol: Tolerances::default(),
        }
    }

    /// Whether `x` is in the region.
    pub fn contains<D: Dynamics<NX, NU>, const NU: usize>(&self, x: &[Real; NX]) -> bool {
        let d = difference::<D, NX, NU>(&self.state, x);
        let (mut pos, mut vel) = (0.0, 0.0);
        for (di, k) in d.iter().zip(D::KINDS) {
            match k {
                DimKind::Position => pos += di * di,
                DimKind::Velocity => vel += di * di,
                DimKind::Angle { .. } => {
                    if di.abs() > self.tol.angle {
                        return false;
                    }
                }
                DimKind::Rate => {
                    if di.abs() > self.tol.rate {
                        return false;
                    }
                }
            }
        }
        pos <= self.tol.position * self.tol.position && vel <= self.tol.velocity * self.tol.velocity
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{Dubins, Quadrotor};
    use proptest::prelude::*;

    #[test]
    fn wrapping() {
        assert!((wrap_angle(3.0 * PI) - (-PI)).abs() < 1e-6);
        assert!((wrap_angle(-PI) + PI).abs() < 1e-6);
        assert!(wrap_angle(PI) < PI);
        assert!((wrap_angle(0.5 + 4.0 * PI) - 0.5).abs() < 1e-5);
        assert!((wrap_angle(-0.5 - 2.0 * PI) + 0.5).abs() < 1e-5);
    }

    #[test]
    fn angles_take_the_short_way() {
        let d = Dubins::default();
        let a = [0.0, 0.0, PI - 0.1, 0.0];
        let b = [0.0, 0.0, -PI + 0.1, 0.0];
        assert!((distance(&d, &a, &b) - 0.5 * 0.2).abs() < 1e-5);
    }

    #[test]
    fn validation() {
        let d = Dubins::default();
        assert_eq!(
            validate_state(&d, &[0.0, f32::NAN, 0.0, 0.0]),
            Err(Error::NonFiniteState(1))
        );
        assert_eq!(
            validate_state(&d, &[0.0, 0.0, 0.0, 3.5]),
            Err(Error::OutOfBounds(3))
        );
        let ok = validate_state(&d, &[1.0, 2.0, 7.0, 1.0]).unwrap();
        assert!((ok[2] - wrap_angle(7.0)).abs() < 1e-6);
        assert_eq!(
            validate_control(&d, &[0.0, 1.5]),
            Err(Error::InvalidControl(1))
        );
        let q = Quadrotor::default();
        let mut x = [0.0; 12];
        x[2] = -0.1;
        assert_eq!(validate_state(&q, &x), Err(Error::OutOfBounds(2)));
    }

    #[test]
    fn goal_region_tolerances() {
        let g = GoalRegion::new([1.0, 1.0, 0.0, 0.0]);
        assert!(g.contains::<Dubins, 2>(&[1.2, 1.2, 0.29, 0.49]));
        assert!(!g.contains::<Dubins, 2>(&[1.25, 1.25, 0.0, 0.0]));
        assert!(!g.contains::<Dubins, 2>(&[1.0, 1.0, 0.31, 0.0]));
        assert!(!g.contains::<Dubins, 2>(&[1.0, 1.0, 0.0, -0.51]));
        let g = GoalRegion::new([1.0, 1.0, PI - 0.05, 0.0]);
        assert!(g.contains::<Dubins, 2>(&[1.0, 1.0, -PI + 0.05, 0.0]));
    }

    /// The fast path and the cheaper floor return what the formula with
    /// `libm::floorf` returns, bit for bit.
    #[test]
    fn wrapping_is_the_libm_formula_bit_for_bit() {
        let reference = |a: Real| {
            let two_pi = 2.0 * PI;
            let mut w = a - two_pi * libm::floorf((a + PI) / two_pi);
            if w >= PI {
                w -= two_pi;
            }
            if w < -PI {
                w = -PI;
            }
            w
        };
        let mut rng = crate::rng::Rng::new(7);
        let edges = [3.0f32, -3.0, PI, -PI, 2.0 * PI, -2.0 * PI, 0.0, -0.0];
        let near = edges.iter().flat_map(|&e| {
            (0..16u32).flat_map(move |d| {
                [
                    f32::from_bits(e.to_bits().wrapping_add(d)),
                    f32::from_bits(e.to_bits().wrapping_sub(d)),
                ]
            })
        });
        let random = (0..400_000).map(|i| match i % 3 {
            0 => rng.uniform(-10.0, 10.0),
            1 => rng.uniform(-1.0e4, 1.0e4),
            _ => f32::from_bits(rng.next_u32()),
        });
        for a in near.chain(random).chain([f32::NAN, f32::INFINITY]) {
            let (w, r) = (wrap_angle(a), reference(a));
            assert!(
                w.to_bits() == r.to_bits() || (w.is_nan() && r.is_nan()),
                "{a:e}: {w:e} vs {r:e}"
            );
        }
    }

    proptest! {
        #[test]
        fn metric_is_symmetric(a in prop::array::uniform4(-5.0f32..5.0), b in prop::array::uniform4(-5.0f32..5.0)) {
            let d = Dubins::default();
            let ab = distance(&d, &a, &b);
            let ba = distance(&d, &b, &a);
            prop_assert!((ab - ba).abs() <= 1e-4 * (1.0 + ab));
            prop_assert!(distance(&d, &a, &a) == 0.0);
        }

        #[test]
        fn wrap_is_in_range(a in -100.0f32..100.0) {
            let w = wrap_angle(a);
            prop_assert!((-PI..PI).contains(&w));
            prop_assert!(libm::cosf(w - a).abs() > 0.999);
        }
    }
}
