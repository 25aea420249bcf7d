//! One step of a policy: the policy's control held for one `tau`, through
//! the step filters that hold the velocity and rate bounds (the one-step
//! projection [`bounded_step`], the look-ahead safety filter [`safe_step`]).

use super::Steering;
use crate::integrate::Propagator;
use crate::robot::{DimKind, Dynamics};
use crate::space::normalize;
use crate::Real;

/// A feedback policy `pi(x, x_goal) -> u`, held constant for one `tau`.
pub trait Policy<const NX: usize, const NU: usize> {
    /// The control to apply at `x` on the way to `goal`.
    fn control(&mut self, x: &[Real; NX], goal: &[Real; NX]) -> [Real; NU];

    /// [`Policy::control`] of several (state, goal) pairs at once, into
    /// `out` (over the shortest of the three). A policy that can share work
    /// between them (a network's batched forward pass) overrides this; the
    /// controls must be exactly [`Policy::control`]'s. By default one by one.
    fn control_batch(&mut self, xs: &[[Real; NX]], goals: &[[Real; NX]], out: &mut [[Real; NU]]) {
        for ((x, g), u) in xs.iter().zip(goals).zip(out) {
            *u = self.control(x, g);
        }
    }

    /// The estimated minimum time from `x` to `goal` (see
    /// [`crate::edge::Steer::time_to`]); `None` for a policy without an
    /// estimate, the default.
    fn time_to(&mut self, x: &[Real; NX], goal: &[Real; NX]) -> Option<Real> {
        let _ = (x, goal);
        None
    }
}

/// One policy step from `x` toward `goal`: the policy's control toward the
/// goal it is shown (`goal` limited by the settings' carrot,
/// [`Dynamics::limit_goal`]; NaN to the lower bound, clamped into the
/// bounds) held for one `tau`, angles wrapped; with `settings.bounded` of
/// `steering`, through [`safe_step`] (the safety filter when the robot has
/// a recovery controller and `settings.lookahead > 0`, else
/// [`bounded_step`]). Returns the new state and the control applied: the
/// step every rollout takes.
pub fn policy_step<D, P, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    x: &[Real; NX],
    goal: &[Real; NX],
) -> ([Real; NX], [Real; NU])
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let seen = steering.robot.limit_goal(x, goal, steering.settings.carrot);
    let u = policy.control(x, &seen);
    control_step(steering, x, u)
}

/// The step of [`policy_step`] once the policy's control `u` is known.
pub(super) fn control_step<D, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    x: &[Real; NX],
    mut u: [Real; NU],
) -> ([Real; NX], [Real; NU])
where
    D: Dynamics<NX, NU>,
{
    let Steering {
        robot,
        prop,
        settings,
    } = steering;
    for (ui, (lo, hi)) in u.iter_mut().zip(robot.control_bounds()) {
        *ui = if ui.is_nan() { lo } else { ui.clamp(lo, hi) };
    }
    if settings.bounded {
        return safe_step(robot, prop, x, u, settings.lookahead);
    }
    let mut y = prop.propagate(robot, x, &u, 1);
    normalize::<D, NX, NU>(&mut y);
    (y, u)
}

/// Whether the dimensions a step can influence (velocities, rates and the
/// bounded angles) are within their bounds.
pub(super) fn held_in_bounds<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    x: &[Real; NX],
) -> bool {
    let b = robot.state_bounds();
    (0..NX).all(|i| {
        let held = matches!(
            D::KINDS[i],
            DimKind::Velocity | DimKind::Rate | DimKind::Angle { wrap: false }
        );
        !held || (x[i].is_finite() && (b[i].0..=b[i].1).contains(&x[i]))
    })
}

/// A safety filter over [`bounded_step`]: the policy's control `u` is kept
/// when the robot's recovery controller ([`Dynamics::recovery`]), run for
/// `lookahead` steps from the state it reaches, keeps the velocities, rates
/// and bounded angles within their bounds; otherwise the control becomes the
/// blend `u + l (u_r - u)` toward the recovery control `u_r` with the
/// smallest `l` (bisected, 4 halvings) that passes the same test. When not
/// even `u_r` passes, no way back is certified and the policy's step stands.
/// Every candidate goes through [`bounded_step`]. Without a recovery
/// controller, with `lookahead` 0, or from a state already past those
/// bounds, this is [`bounded_step`].
///
/// Why: a one-step projection cannot hold bounds that take several steps to
/// approach safely. The quadrotor reaches its 3 m/s bound tilted, where
/// even minimum thrust keeps accelerating past it while it levels; the
/// look-ahead sees that coming while there is still room to level.
pub fn safe_step<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x: &[Real; NX],
    u: [Real; NU],
    lookahead: u16,
) -> ([Real; NX], [Real; NU]) {
    let first = bounded_step(robot, prop, x, u);
    let ur = match robot.recovery(x) {
        Some(ur) if lookahead > 0 && held_in_bounds(robot, x) => ur,
        _ => return first,
    };
    let recoverable = |y: &[Real; NX]| -> bool {
        let mut z = *y;
        for _ in 0..lookahead {
            if !held_in_bounds(robot, &z) {
                return false;
            }
            let Some(v) = robot.recovery(&z) else {
                return true;
            };
            z = prop.propagate(robot, &z, &v, 1);
            normalize::<D, NX, NU>(&mut z);
        }
        held_in_bounds(robot, &z)
    };
    if recoverable(&first.0) {
        return first;
    }
    let last = bounded_step(robot, prop, x, ur);
    if !recoverable(&last.0) {
        // No way back is certified either way: keep the policy's step
        // rather than hand its progress to the backup (measured: handing it
        // over halved the queries meeting all three criteria).
        return first;
    }
    let (mut lo, mut hi, mut best) = (0.0 as Real, 1.0 as Real, last);
    for _ in 0..4 {
        let mid = 0.5 * (lo + hi);
        let c = bounded_step(
            robot,
            prop,
            x,
            core::array::from_fn(|j| u[j] + mid * (ur[j] - u[j])),
        );
        if recoverable(&c.0) {
            (hi, best) = (mid, c);
        } else {
            lo = mid;
        }
    }
    best
}

/// One step from `x` under `u`; when a velocity or rate would leave its
/// bounds, under the control nearest `u` (controls scaled by their
/// half-ranges) that keeps every velocity and rate within them, to first
/// order, inside the control bounds: the projection onto a polytope of
/// linearised constraints (Dykstra's alternating projections), re-linearised
/// up to three times. The result is never worse than `u` by the largest
/// violation. Returns the new state (angles wrapped) and the control applied.
///
/// Why: time-optimal connections ride the speed bounds, and a learned policy
/// overshoots them (measured before this existed: 97.5 % of trailer
/// rollouts left the bounds, nearly all by driving over 1 m/s; quadrotor
/// climbs reached 1.28 m/s against 1 m/s), which makes the trajectory
/// inadmissible and a planner's bounds check cuts the edge there. Positions
/// and angles past their bounds cannot be pulled back within a step; they
/// are left for the caller's check.
pub fn bounded_step<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x: &[Real; NX],
    u: [Real; NU],
) -> ([Real; NX], [Real; NU]) {
    let step = |u: &[Real; NU]| {
        let mut y = prop.propagate(robot, x, u, 1);
        normalize::<D, NX, NU>(&mut y);
        y
    };
    let (sb, cb) = (robot.state_bounds(), robot.control_bounds());
    let held = |i: usize| matches!(D::KINDS[i], DimKind::Velocity | DimKind::Rate);
    // The largest relative excess over a held bound (0: admissible). By
    // comparisons, not `Real::max` (a library call on the M4F): no operand
    // is NaN (a NaN state is an infinite excess), and the result is only
    // compared, so a zero's sign does not matter.
    let larger = |a: Real, b: Real| if b > a { b } else { a };
    let excess = |y: &[Real; NX]| -> Real {
        (0..NX).filter(|&i| held(i)).fold(0.0, |m, i| {
            let (lo, hi) = sb[i];
            let e = if y[i].is_nan() {
                Real::INFINITY
            } else {
                larger(y[i] - hi, lo - y[i]) / (hi - lo)
            };
            larger(m, e)
        })
    };
    let y0 = step(&u);
    let e0 = excess(&y0);
    if e0 <= 0.0 {
        return (y0, u);
    }
    let half: [Real; NU] = core::array::from_fn(|j| 0.5 * (cb[j].1 - cb[j].0));
    let (mut best, mut cur) = ((y0, u, e0), (y0, u));
    for _ in 0..3 {
        let (y, uc) = cur;
        // Sensitivities of the held dimensions to each scaled control.
        let mut jac = [[0.0 as Real; NU]; NX];
        for j in 0..NU {
            let mut up = uc;
            let h = if uc[j] + 1e-3 * half[j] > cb[j].1 {
                -1e-3
            } else {
                1e-3
            };
            up[j] += h * half[j];
            let yp = step(&up);
            for (i, row) in jac.iter_mut().enumerate() {
                if held(i) {
                    row[j] = (yp[i] - y[i]) / h;
                }
            }
        }
        // Project dz = 0 onto {lo + m <= y + J dz <= hi - m} and the control
        // box, in scaled controls: Dykstra over the half-spaces and the box.
        let lo_z: [Real; NU] = core::array::from_fn(|j| (cb[j].0 - uc[j]) / half[j]);
        let hi_z: [Real; NU] = core::array::from_fn(|j| (cb[j].1 - uc[j]) / half[j]);
        let mut z = [0.0 as Real; NU];
        // Dykstra's corrections: one per half-space (upper, lower per
        // dimension) and one for the box.
        let mut pr = [[[0.0 as Real; NU]; 2]; NX];
        let mut pb = [0.0 as Real; NU];
        for _ in 0..60 {
            for i in (0..NX).filter(|&i| held(i)) {
                let (lo, hi) = sb[i];
                let m = 1e-4 * (hi - lo);
                for (side, p) in pr[i].iter_mut().enumerate() {
                    // a . v <= b with a = +-J_i.
                    let (sign, b) = if side == 0 {
                        (1.0, hi - m - y[i])
                    } else {
                        (-1.0, y[i] - (lo + m))
                    };
                    let v: [Real; NU] = core::array::from_fn(|j| z[j] + p[j]);
                    let (mut av, mut aa) = (0.0, 0.0);
                    for j in 0..NU {
                        av += sign * jac[i][j] * v[j];
                        aa += jac[i][j] * jac[i][j];
                    }
                    let out: [Real; NU] = if av <= b || aa <= 1e-12 {
                        v
                    } else {
                        core::array::from_fn(|j| v[j] - (av - b) / aa * sign * jac[i][j])
                    };
                    *p = core::array::from_fn(|j| v[j] - out[j]);
                    z = out;
                }
            }
            let v: [Real; NU] = core::array::from_fn(|j| z[j] + pb[j]);
            let out: [Real; NU] = core::array::from_fn(|j| v[j].clamp(lo_z[j], hi_z[j]));
            pb = core::array::from_fn(|j| v[j] - out[j]);
            z = out;
        }
        let un: [Real; NU] =
            core::array::from_fn(|j| (uc[j] + z[j] * half[j]).clamp(cb[j].0, cb[j].1));
        let yn = step(&un);
        let en = excess(&yn);
        if en < best.2 {
            best = (yn, un, en);
        }
        if en <= 0.0 {
            break;
        }
        cur = (yn, un);
    }
    (best.0, best.1)
}
