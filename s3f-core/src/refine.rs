//! Terminal refinement of a rollout (an addition to the paper): a few
//! damped Gauss-Newton steps on the kept controls so that the end lands on
//! the goal, then dropping end steps while it still does.
//!
//! Why: the learned policy's end error is about constant in absolute terms
//! (measured on the quadrotor: median 0.23 in the state metric at any
//! distance), so short queries miss by a large fraction of `d_s`, and a
//! policy that loiters before the reward's cut costs time. Its rollout is a
//! good warm start: a local correction of a near miss needs no NLP, only the
//! sensitivities of the end state to each control, which finite differences
//! of the same RK4 step give (`NX + NU` step pairs per control step).
//!
//! The correction is the minimum-norm one in controls scaled by their
//! half-ranges, `dz = -G^T (G G^T + lambda I)^-1 e` over the controls not held
//! at a bound, with a backtracking line search; a trial whose states leave
//! the state bounds is refused, so a refined trajectory is as admissible as
//! the rollout it came from. Only the last [`REFINE_CAP`] steps move.
//!
//! Measured (`s3f eval-steer --refine 10`, 1500 queries of seed 9001, the
//! shipped models): d_f/d_s <= 0.1 on dubins 96.3 -> 97.4 %, trailer
//! 83.3 -> 89.8 %, quadrotor 46.7 -> 48.3 %, for 0.2-2 ms more per steer
//! (prototype on 400 queries).

use crate::integrate::Propagator;
use crate::planner::MAX_EDGE_SEGMENTS;
use crate::robot::Dynamics;
use crate::space::{difference, distance, in_bounds};
use crate::steer::{merge_steps, Rollout, SteerSettings};
use crate::{Error, Real};
use nalgebra::{SMatrix, SVector};

/// Steps at the end of a rollout that refinement may change.
pub const REFINE_CAP: usize = 256;

/// Refinement settings. `Default` is off (the paper's steering function).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct RefineSettings {
    /// Gauss-Newton iterations per duration tried; 0 turns refinement off.
    pub iterations: u8,
    /// Stop once the end is within this fraction of the start-goal distance.
    pub tolerance: Real,
    /// At most this many end steps dropped, one at a time, while the end can
    /// still be brought within `tolerance` (0: keep the reward's duration).
    pub shorten: u16,
}

impl Default for RefineSettings {
    fn default() -> Self {
        Self {
            iterations: 0,
            tolerance: 0.02,
            shorten: 0,
        }
    }
}

impl RefineSettings {
    /// Refuse settings refinement cannot honour.
    pub fn validate(&self) -> Result<(), Error> {
        if !(self.tolerance.is_finite() && self.tolerance > 0.0) {
            return Err(Error::InvalidSetting("refine tolerance"));
        }
        Ok(())
    }
}

/// Scratch memory for [`refine`] (about 70 KB for the quadrotor): kept by
/// the caller so nothing large lives on the stack of a steering call.
pub struct RefineWork<const NX: usize, const NU: usize> {
    /// States at the start of each refined step, then the end.
    xs: heapless::Vec<[Real; NX], { REFINE_CAP + 1 }>,
    /// Sensitivity of the weighted end residual to each scaled control.
    g: heapless::Vec<[[Real; NX]; NU], REFINE_CAP>,
    /// Which controls are free (not held at a bound by the last step).
    free: heapless::Vec<[bool; NU], REFINE_CAP>,
    /// A line-search trial of the controls.
    trial: heapless::Vec<[Real; NU], REFINE_CAP>,
    /// The controls before a shortening attempt, restored if it fails.
    saved: heapless::Vec<[Real; NU], REFINE_CAP>,
}

impl<const NX: usize, const NU: usize> Default for RefineWork<NX, NU> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const NX: usize, const NU: usize> RefineWork<NX, NU> {
    /// Empty scratch memory.
    pub const fn new() -> Self {
        Self {
            xs: heapless::Vec::new(),
            g: heapless::Vec::new(),
            free: heapless::Vec::new(),
            trial: heapless::Vec::new(),
            saved: heapless::Vec::new(),
        }
    }
}

/// One control step as the rollout takes it: bounded ([`crate::steer::bounded_step`]),
/// angles wrapped. Refinement differentiates this same map.
fn step<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x: &[Real; NX],
    u: &[Real; NU],
) -> [Real; NX] {
    crate::steer::bounded_step(robot, prop, x, *u).0
}

/// Roll `us` out from `x0`, recording the states in `xs`; `None` when a state
/// is not finite or leaves the bounds.
fn forward<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x0: &[Real; NX],
    us: &[[Real; NU]],
    xs: &mut heapless::Vec<[Real; NX], { REFINE_CAP + 1 }>,
) -> Option<[Real; NX]> {
    xs.clear();
    let mut x = *x0;
    xs.push(x).ok()?;
    for u in us {
        x = step(robot, prop, &x, u);
        if x.iter().any(|v| !v.is_finite()) || !in_bounds(robot, &x) {
            return None;
        }
        xs.push(x).ok()?;
    }
    Some(x)
}

/// The weighted end residual `W (x - goal)`, angles the short way.
fn residual<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    x: &[Real; NX],
    goal: &[Real; NX],
) -> SVector<Real, NX> {
    let d = difference::<D, NX, NU>(goal, x);
    let w = robot.metric_weights();
    SVector::from_fn(|i, _| w[i] * d[i])
}

/// Refine `us` (the controls of a rollout from `xa`, one per step) so that
/// their end approaches `xb`; returns the end distance of the controls left
/// in `us`. `us` only changes to controls that end closer to `xb` (and, when
/// shortening, within the tolerance), inside the control bounds, with every
/// state inside the state bounds.
#[allow(clippy::too_many_arguments)]
pub fn refine<D, const NX: usize, const NU: usize, const CAP: usize>(
    robot: &D,
    prop: &Propagator,
    settings: &RefineSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
    us: &mut heapless::Vec<[Real; NU], CAP>,
    work: &mut RefineWork<NX, NU>,
) -> Real
where
    D: Dynamics<NX, NU>,
{
    let ds = distance(robot, xa, xb);
    let n = us.len();
    let start = n.saturating_sub(REFINE_CAP);
    let mut x0 = *xa;
    for u in &us[..start] {
        x0 = step(robot, prop, &x0, u);
    }
    let end_of = |us: &[[Real; NU]], xs: &mut _| forward(robot, prop, &x0, us, xs);
    let Some(end) = end_of(&us[start..], &mut work.xs) else {
        // The rollout itself leaves the bounds: nothing admissible to refine.
        let mut x = x0;
        for u in &us[start..] {
            x = step(robot, prop, &x, u);
        }
        return distance(robot, &x, xb);
    };
    let mut d = distance(robot, &end, xb);
    if settings.iterations == 0 || ds.is_nan() || ds <= 0.0 || n == 0 {
        return d;
    }
    let tol = settings.tolerance * ds;
    d = gauss_newton(robot, prop, settings, &x0, xb, tol, &mut us[start..], work);
    // Shorter durations, while the end still gets within the tolerance.
    let mut dropped = 0;
    while d <= tol && dropped < settings.shorten && us.len() > start + 1 {
        work.saved.clear();
        for u in &us[start..] {
            let _ = work.saved.push(*u);
        }
        us.pop();
        if end_of(&us[start..], &mut work.xs).is_none() {
            restore(us, start, work);
            break;
        }
        let d2 = gauss_newton(robot, prop, settings, &x0, xb, tol, &mut us[start..], work);
        if d2 <= tol {
            d = d2;
            dropped += 1;
        } else {
            restore(us, start, work);
            break;
        }
    }
    // Store the controls as applied (the bounded step may have changed them),
    // so a plain replay lands where the refinement did.
    let mut x = x0;
    for u in us[start..].iter_mut() {
        (x, *u) = crate::steer::bounded_step(robot, prop, &x, *u);
    }
    d
}

fn restore<const NX: usize, const NU: usize, const CAP: usize>(
    us: &mut heapless::Vec<[Real; NU], CAP>,
    start: usize,
    work: &RefineWork<NX, NU>,
) {
    us.truncate(start);
    for u in &work.saved {
        let _ = us.push(*u);
    }
}

/// Gauss-Newton on `us` from `x0` (whose states `work.xs` holds); returns the
/// end distance of the controls left in `us`.
#[allow(clippy::too_many_arguments)]
fn gauss_newton<D, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    settings: &RefineSettings,
    x0: &[Real; NX],
    xb: &[Real; NX],
    tol: Real,
    us: &mut [[Real; NU]],
    work: &mut RefineWork<NX, NU>,
) -> Real
where
    D: Dynamics<NX, NU>,
{
    let bounds = robot.control_bounds();
    let half: [Real; NU] = core::array::from_fn(|j| 0.5 * (bounds[j].1 - bounds[j].0));
    let w = robot.metric_weights();
    let Some(&end) = work.xs.last() else {
        return Real::INFINITY;
    };
    let mut e = residual(robot, &end, xb);
    for _ in 0..settings.iterations {
        if e.norm() <= tol {
            break;
        }
        // Backward pass: P = W dx_N/dx_k, G_k = P dx_{k+1}/du_k scaled.
        work.g.clear();
        work.free.clear();
        let mut p = SMatrix::<Real, NX, NX>::from_fn(|i, j| if i == j { w[i] } else { 0.0 });
        for k in (0..us.len()).rev() {
            let (a, b) = jacobians(robot, prop, &work.xs[k], &us[k], &half);
            let gk = p * b;
            let _ = work.g.push(core::array::from_fn(|j| {
                core::array::from_fn(|i| gk[(i, j)])
            }));
            let _ = work.free.push([true; NU]);
            p *= a;
        }
        // The backward pass filled g last step first.
        work.g.reverse();
        let mut dz_ok = false;
        let mut y = SVector::<Real, NX>::zeros();
        for _pass in 0..4 {
            let mut mat = SMatrix::<Real, NX, NX>::zeros();
            for (gk, fk) in work.g.iter().zip(work.free.iter()) {
                for j in 0..NU {
                    if fk[j] {
                        let c = SVector::<Real, NX>::from_column_slice(&gk[j]);
                        mat += c * c.transpose();
                    }
                }
            }
            let lambda = 1e-6 * (mat.trace() / NX as Real).max(1e-12);
            for i in 0..NX {
                mat[(i, i)] += lambda;
            }
            let Some(ch) = mat.cholesky() else {
                break;
            };
            y = ch.solve(&e);
            // Hold at their bound the controls this step would push out.
            let mut changed = false;
            for (k, uk) in us.iter().enumerate() {
                for j in 0..NU {
                    if !work.free[k][j] {
                        continue;
                    }
                    let c = SVector::<Real, NX>::from_column_slice(&work.g[k][j]);
                    let dz = -c.dot(&y);
                    let (lo, hi) = bounds[j];
                    let eps = 1e-6 * half[j];
                    if (uk[j] <= lo + eps && dz < 0.0) || (uk[j] >= hi - eps && dz > 0.0) {
                        work.free[k][j] = false;
                        changed = true;
                    }
                }
            }
            dz_ok = true;
            if !changed {
                break;
            }
        }
        if !dz_ok {
            break;
        }
        // Backtracking line search on the end residual.
        let e0 = e.norm();
        let mut accepted = false;
        let mut alpha = 1.0;
        for _ in 0..5 {
            work.trial.clear();
            for (k, u) in us.iter().enumerate() {
                let t: [Real; NU] = core::array::from_fn(|j| {
                    if !work.free[k][j] {
                        return u[j];
                    }
                    let c = SVector::<Real, NX>::from_column_slice(&work.g[k][j]);
                    let dz = -c.dot(&y);
                    (u[j] + alpha * dz * half[j]).clamp(bounds[j].0, bounds[j].1)
                });
                let _ = work.trial.push(t);
            }
            if let Some(end) = forward(robot, prop, x0, &work.trial, &mut work.xs) {
                let e1 = residual(robot, &end, xb);
                if e1.norm() < e0 {
                    us.copy_from_slice(&work.trial);
                    e = e1;
                    accepted = true;
                    break;
                }
            }
            alpha *= 0.5;
        }
        if !accepted {
            // Leave work.xs describing `us` again.
            let _ = forward(robot, prop, x0, us, &mut work.xs);
            break;
        }
    }
    // The distance of the state metric is the norm of the weighted residual.
    e.norm()
}

/// Central-difference Jacobians of one step with respect to the state and
/// to the controls scaled by `half` (their half-ranges).
fn jacobians<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x: &[Real; NX],
    u: &[Real; NU],
    half: &[Real; NU],
) -> (SMatrix<Real, NX, NX>, SMatrix<Real, NX, NU>) {
    const H: Real = 1e-3;
    let mut a = SMatrix::<Real, NX, NX>::zeros();
    let mut b = SMatrix::<Real, NX, NU>::zeros();
    for i in 0..NX {
        let (mut xp, mut xm) = (*x, *x);
        xp[i] += H;
        xm[i] -= H;
        let d = difference::<D, NX, NU>(&step(robot, prop, &xm, u), &step(robot, prop, &xp, u));
        for r in 0..NX {
            a[(r, i)] = d[r] / (2.0 * H);
        }
    }
    for j in 0..NU {
        let h = H * half[j];
        let (mut up, mut um) = (*u, *u);
        up[j] += h;
        um[j] -= h;
        let d = difference::<D, NX, NU>(&step(robot, prop, x, &um), &step(robot, prop, x, &up));
        for r in 0..NX {
            b[(r, j)] = d[r] / (2.0 * H);
        }
    }
    (a, b)
}

/// Refine a rollout from `xa` toward `xb` in place: afterwards its controls,
/// states, duration and reward (under `steer`) describe the refined
/// trajectory. Returns whether it changed.
#[allow(clippy::too_many_arguments)]
pub fn refine_rollout<D, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    steer: &SteerSettings,
    settings: &RefineSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
    r: &mut Rollout<NX, NU>,
    work: &mut RefineWork<NX, NU>,
) -> bool
where
    D: Dynamics<NX, NU>,
{
    if settings.iterations == 0 || settings.validate().is_err() {
        return false;
    }
    let mut us: heapless::Vec<[Real; NU], MAX_EDGE_SEGMENTS> = heapless::Vec::new();
    for s in &r.controls {
        for _ in 0..s.steps {
            if us.push(s.u).is_err() {
                return false;
            }
        }
    }
    let before = us.clone();
    let d = refine(robot, prop, settings, xa, xb, &mut us, work);
    if us == before {
        return false;
    }
    // `us` is no longer than the rollout it came from: both fit.
    let Some(controls) = merge_steps(&us) else {
        return false;
    };
    r.states.clear();
    let mut x = *xa;
    for u in &us {
        x = step(robot, prop, &x, u);
        let _ = r.states.push(x);
    }
    r.controls = controls;
    r.duration = us.len() as Real * prop.tau;
    r.reward = steer.reward(distance(robot, xa, xb), d, r.duration);
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::planner::{Controls, Segment};
    use crate::robot::Dubins;
    use crate::space::distance;

    /// The rollout of `segments` (control, steps) from `xa`, unrewarded.
    fn rollout_of(
        d: &Dubins,
        p: &Propagator,
        xa: [Real; 4],
        segments: &[([Real; 2], u16)],
    ) -> Rollout<4, 2> {
        let mut controls = Controls::new();
        let mut states = heapless::Vec::new();
        let mut x = xa;
        for &(u, steps) in segments {
            controls.push(Segment { u, steps }).unwrap();
            for _ in 0..steps {
                x = step(d, p, &x, &u);
                states.push(x).unwrap();
            }
        }
        let duration = states.len() as Real * p.tau;
        Rollout {
            controls,
            states,
            duration,
            reward: 0.0,
        }
    }

    /// A rollout that misses: constant controls that end 0.3 m short and
    /// to the side of the goal; refinement brings the end within tolerance,
    /// keeps the bounds, and a replay of its controls lands where it says.
    #[test]
    fn refinement_lands_a_near_miss() {
        let d = Dubins::default();
        let p = Propagator::default();
        let xa = [0.0, 0.0, 0.0, 1.0];
        let mut r = rollout_of(&d, &p, xa, &[([0.2, 0.1], 40)]);
        let x = *r.states.last().unwrap();
        let xb = [x[0] + 0.3, x[1] - 0.2, x[2] + 0.1, x[3]];
        let ds = distance(&d, &xa, &xb);
        assert_eq!(r.duration, 2.0);
        let st = SteerSettings::default();
        let rs = RefineSettings {
            iterations: 10,
            ..RefineSettings::default()
        };
        let mut work = RefineWork::new();
        assert!(refine_rollout(
            &d, &p, &st, &rs, &xa, &xb, &mut r, &mut work
        ));
        let end = *r.states.last().unwrap();
        assert!(
            distance(&d, &end, &xb) <= rs.tolerance * ds * 1.01,
            "{end:?}"
        );
        let mut y = xa;
        for s in &r.controls {
            y = p.propagate(&d, &y, &s.u, s.steps as u32);
            for (v, (lo, hi)) in s.u.iter().zip(d.control_bounds()) {
                assert!((lo..=hi).contains(v));
            }
        }
        assert!(distance(&d, &y, &end) < 1e-4);
        assert!(r.states.iter().all(|x| in_bounds(&d, x)));
        assert_eq!(r.duration, 2.0);
        // Off: nothing changes.
        let before = r.clone();
        let off = RefineSettings::default();
        assert!(!refine_rollout(
            &d, &p, &st, &off, &xa, &xb, &mut r, &mut work
        ));
        assert_eq!(r, before);
    }

    /// Shortening drops steps while the goal stays reachable: a rollout that
    /// dawdles after arriving comes back shorter.
    #[test]
    fn shortening_cuts_a_dawdle() {
        let d = Dubins::default();
        let p = Propagator::default();
        let xa = [0.0, 0.0, 0.0, 0.0];
        // 1 s of full throttle then 1 s coasting: the goal is where the
        // throttle alone would get in 1.2 s.
        let mut r = rollout_of(&d, &p, xa, &[([1.0, 0.0], 20), ([0.0, 0.0], 20)]);
        let xb = [0.72, 0.0, 0.0, 1.2];
        assert_eq!(r.duration, 2.0);
        let rs = RefineSettings {
            iterations: 10,
            tolerance: 0.05,
            shorten: 30,
        };
        let mut work = RefineWork::new();
        refine_rollout(
            &d,
            &p,
            &SteerSettings::default(),
            &rs,
            &xa,
            &xb,
            &mut r,
            &mut work,
        );
        let end = *r.states.last().unwrap();
        assert!(distance(&d, &end, &xb) <= 0.05 * distance(&d, &xa, &xb) * 1.01);
        assert!(r.duration < 1.6, "{}", r.duration);
    }
}
