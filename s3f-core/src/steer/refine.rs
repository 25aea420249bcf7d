//! Terminal refinement of a rollout (an addition to the paper): a few
//! iterative-LQR steps on the kept controls so that the end lands on the
//! goal, then dropping end steps while it still does.
//!
//! Why: the learned policy's end error is about constant in absolute terms
//! (measured on the quadrotor: median 0.23 in the state metric at any
//! distance), so short queries miss by a large fraction of `d_s`, and a
//! policy that loiters before the reward's cut costs time. Its rollout is a
//! good warm start: a local correction of a near miss needs no NLP, only the
//! sensitivities of each step to its state and control, which finite
//! differences of the same RK4 step give (`NX + NU` step pairs per step).
//!
//! Each iteration solves the linearised problem "end residual plus a
//! penalty on the control change" by a Riccati pass and rolls the change out
//! with its feedback gains (iLQR, with controls held at a bound dropping out
//! of the step as in box-DDP), with a line search and a Levenberg-Marquardt
//! style penalty; a trial whose states leave the state bounds is refused, so
//! a refined trajectory is as admissible as the rollout it came from. A
//! rollout that leaves them is first brought back inside by the same
//! iteration on the end residual plus a penalty on the bound excess (its
//! trials may leave the bounds), then refined as usual, and kept only if it
//! ends within the tolerance or no farther from the goal than it did. Only
//! the last [`REFINE_CAP`] steps move.
//!
//! Measured (`s3f eval-steer --refine 10`, 1500 queries of seed 9001): the
//! open-loop Gauss-Newton step of earlier versions took the car
//! from 96.3 to 97.4 % and the trailer from 83.3 to 89.8 % but moved none of
//! the quadrotor's in-bounds misses (its dynamics are open-loop unstable, so
//! an open-loop change of the controls is linear only for tiny steps); the
//! feedback form lands 57 of the 79 misses of its six-model ensemble (the
//! other 19 leave the state bounds before refinement starts).

use super::rollout::merge_steps_into;
use super::step::bounded_step;
use super::{Rollout, Steering};
use crate::edge::MAX_EDGE_SEGMENTS;
use crate::integrate::Propagator;
use crate::robot::{DimKind, Dynamics};
use crate::space::{difference, distance, in_bounds};
use crate::{Error, Real};
use nalgebra::{SMatrix, SVector};

/// Steps at the end of a rollout that refinement may change.
pub const REFINE_CAP: usize = 256;

/// Refinement settings. `Default` is off (the paper's steering function).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct RefineSettings {
    /// iLQR iterations (backward passes, refused ones included) per
    /// duration tried; 0 turns refinement off.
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

/// Scratch memory for [`refine`] (about 86 KB for the quadrotor): kept by
/// the caller so nothing large lives on the stack of a steering call.
pub struct RefineWork<const NX: usize, const NU: usize> {
    /// States at the start of each refined step, then the end.
    xs: heapless::Vec<[Real; NX], { REFINE_CAP + 1 }>,
    /// A line-search trial's states.
    xt: heapless::Vec<[Real; NX], { REFINE_CAP + 1 }>,
    /// Feedback gain of each step (scaled controls per state).
    kfb: heapless::Vec<[[Real; NX]; NU], REFINE_CAP>,
    /// Feed-forward change of each step (scaled controls).
    kff: heapless::Vec<[Real; NU], REFINE_CAP>,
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
            xt: heapless::Vec::new(),
            kfb: heapless::Vec::new(),
            kff: heapless::Vec::new(),
            trial: heapless::Vec::new(),
            saved: heapless::Vec::new(),
        }
    }
}

/// One control step as the rollout takes it: bounded ([`bounded_step`]),
/// angles wrapped. Refinement differentiates this same map.
fn step<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x: &[Real; NX],
    u: &[Real; NU],
) -> [Real; NX] {
    bounded_step(robot, prop, x, *u).0
}

/// Roll `us` out from `x0`, recording the states in `xs`; `None` when a state
/// is not finite or (with `check`) leaves the bounds.
fn forward<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x0: &[Real; NX],
    us: &[[Real; NU]],
    xs: &mut heapless::Vec<[Real; NX], { REFINE_CAP + 1 }>,
    check: bool,
) -> Option<[Real; NX]> {
    xs.clear();
    let mut x = *x0;
    xs.push(x).ok()?;
    for u in us {
        x = step(robot, prop, &x, u);
        if x.iter().any(|v| !v.is_finite()) || (check && !in_bounds(robot, &x)) {
            return None;
        }
        xs.push(x).ok()?;
    }
    Some(x)
}

/// How far `x` is outside the state bounds, per dimension, in the metric's
/// weights (zero inside; circular angles have no bounds).
fn excess<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    x: &[Real; NX],
) -> SVector<Real, NX> {
    let (sb, w) = (robot.state_bounds(), robot.metric_weights());
    SVector::from_fn(|i, _| {
        let (lo, hi) = sb[i];
        if D::KINDS[i] == (DimKind::Angle { wrap: true }) {
            0.0
        } else {
            w[i] * ((x[i] - hi).max(0.0) + (x[i] - lo).min(0.0))
        }
    })
}

/// Weight of the squared bound excess against the squared end residual
/// while a rollout that left the bounds is brought back inside.
const PENALTY: Real = 10.0;

/// The merit a recovering iteration decreases: the squared end residual
/// plus the weighted squared bound excess of every state after the first.
fn merit<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    e: &SVector<Real, NX>,
    xs: &[[Real; NX]],
) -> Real {
    let over: Real = xs
        .iter()
        .skip(1)
        .map(|x| excess(robot, x).norm_squared())
        .sum();
    e.norm_squared() + PENALTY * over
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
/// state inside the state bounds; when the rollout leaves the state bounds,
/// to controls whose states are all inside and whose end is within the
/// tolerance or no farther than the rollout's. Steps as the rollout did,
/// with the robot and integration of `steering` (its settings are the
/// rollout's and not read here).
pub fn refine<D, const NX: usize, const NU: usize, const CAP: usize>(
    steering: &Steering<D>,
    settings: &RefineSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
    us: &mut heapless::Vec<[Real; NU], CAP>,
    work: &mut RefineWork<NX, NU>,
) -> Real
where
    D: Dynamics<NX, NU>,
{
    let (robot, prop) = (&steering.robot, &steering.prop);
    let ds = distance(robot, xa, xb);
    let n = us.len();
    let start = n.saturating_sub(REFINE_CAP);
    // The steps before the refined ones, and whether they stay inside.
    let (mut x0, mut prefix_inside) = (*xa, true);
    for u in &us[..start] {
        x0 = step(robot, prop, &x0, u);
        prefix_inside &= in_bounds(robot, &x0);
    }
    let end_of = |us: &[[Real; NU]], xs: &mut _| forward(robot, prop, &x0, us, xs, true);
    let Some(end) = forward(robot, prop, &x0, &us[start..], &mut work.xs, false) else {
        return Real::INFINITY;
    };
    let inside = work.xs.iter().skip(1).all(|x| in_bounds(robot, x));
    let go = settings.iterations > 0 && ds.is_finite() && ds > 0.0 && n > start;
    let tol = settings.tolerance * ds;
    let lqr = Lqr::new(robot, prop, settings, x0, xb, tol);
    let solve = |us: &mut [[Real; NU]], work: &mut RefineWork<NX, NU>, recover: bool| {
        lqr.ilqr(us, work, recover)
    };
    let end = if inside {
        end
    } else {
        // The rollout leaves the bounds: bring it back inside first
        // (then refine as usual), or leave it as it is.
        let d0 = distance(robot, &end, xb);
        if !go || !prefix_inside {
            return d0;
        }
        save(us, start, work);
        let d = solve(&mut us[start..], work, true);
        if !d.is_finite() {
            restore(us, start, work);
            return d0;
        }
        let d = solve(&mut us[start..], work, false);
        if d > d0.max(tol) {
            // Inside, but farther than the rollout ended: not better.
            restore(us, start, work);
            return d0;
        }
        *work.xs.last().unwrap_or(&end)
    };
    let mut d = distance(robot, &end, xb);
    if !go {
        return d;
    }
    if inside {
        d = solve(&mut us[start..], work, false);
    }
    // Shorter durations, while the end still gets within the tolerance.
    let mut dropped = 0;
    while d <= tol && dropped < settings.shorten && us.len() > start + 1 {
        save(us, start, work);
        us.pop();
        if end_of(&us[start..], &mut work.xs).is_none() {
            restore(us, start, work);
            break;
        }
        let d2 = solve(&mut us[start..], work, false);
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
        (x, *u) = bounded_step(robot, prop, &x, *u);
    }
    d
}

/// Keep the refined controls in `work.saved`, for [`restore`].
fn save<const NX: usize, const NU: usize, const CAP: usize>(
    us: &heapless::Vec<[Real; NU], CAP>,
    start: usize,
    work: &mut RefineWork<NX, NU>,
) {
    work.saved.clear();
    for u in &us[start..] {
        let _ = work.saved.push(*u);
    }
}

/// Put the controls [`save`] kept back in place.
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

/// Control-change weight of the first iteration, in scaled controls against
/// the weighted end residual (landing, and bringing a rollout back inside);
/// its floor and the ceiling where a refinement gives up. Chosen on the
/// quadrotor: with the recovery's 1, penalty 10, three times
/// the iterations and six halvings it brought 45 of 62 out-of-bounds
/// rollouts inside, against 9 with the landing's settings.
const RHO_START: Real = 1e-2;
const RHO_RECOVER: Real = 1.0;
const RHO_MIN: Real = 1e-6;
const RHO_MAX: Real = 1e3;

/// What every iteration of one refinement shares: the robot and its step,
/// the settings, where the refined steps start and where they should end,
/// the tolerance, and the scales of the controls and of the state.
struct Lqr<'a, D, const NX: usize, const NU: usize> {
    robot: &'a D,
    prop: &'a Propagator,
    settings: &'a RefineSettings,
    /// The state the refined steps start from.
    x0: [Real; NX],
    /// The goal.
    xb: &'a [Real; NX],
    /// The end distance that is close enough.
    tol: Real,
    /// The controls' half-ranges: the scale of the scaled controls.
    half: [Real; NU],
    /// The state metric's weights.
    w: [Real; NX],
}

impl<'a, D: Dynamics<NX, NU>, const NX: usize, const NU: usize> Lqr<'a, D, NX, NU> {
    fn new(
        robot: &'a D,
        prop: &'a Propagator,
        settings: &'a RefineSettings,
        x0: [Real; NX],
        xb: &'a [Real; NX],
        tol: Real,
    ) -> Self {
        let bounds = robot.control_bounds();
        Self {
            robot,
            prop,
            settings,
            x0,
            xb,
            tol,
            half: core::array::from_fn(|j| 0.5 * (bounds[j].1 - bounds[j].0)),
            w: robot.metric_weights(),
        }
    }

    /// Iterative LQR on `us` from `x0` (whose states `work.xs` holds): each
    /// iteration linearises every step about the current trajectory, solves the
    /// LQR problem "end residual plus `rho` times the control change" backwards
    /// (controls held at a bound they would be pushed past drop out, as in
    /// box-DDP), and rolls the correction out *with its feedback gains*, so the
    /// new trajectory tracks the old one where the linearisation holds. Returns
    /// the end distance of the controls left in `us`.
    ///
    /// Why feedback: the quadrotor is open-loop unstable, so an open-loop
    /// change of its controls (the minimum-norm Gauss-Newton step of earlier versions)
    /// is linear only for tiny steps: on the six-model ensemble's 60 in-bounds
    /// misses, that step raised the end error at every step length down to a
    /// sixteenth, and refinement moved none of them. `rho` adapts as in
    /// Levenberg-Marquardt: halved after an accepted step, ten times after a
    /// refused one.
    ///
    /// With `recover`, `work.xs` may leave the state bounds: trials may too, the
    /// merit adds [`PENALTY`] times the squared bound excess of every state, and
    /// the iteration returns as soon as a trajectory is inside (`INFINITY` if
    /// none is within three times the iterations).
    fn ilqr(&self, us: &mut [[Real; NU]], work: &mut RefineWork<NX, NU>, recover: bool) -> Real {
        let (robot, settings, xb, tol) = (self.robot, self.settings, self.xb, self.tol);
        let Some(&end) = work.xs.last() else {
            return Real::INFINITY;
        };
        let n = us.len();
        let mut e = residual(robot, &end, xb);
        let mut m = merit(robot, &e, &work.xs);
        // Bringing a rollout inside takes larger changes than landing it: a
        // larger first penalty on the change, more iterations, a longer search.
        let (mut rho, iterations, halvings) = if recover {
            (RHO_RECOVER, 3 * settings.iterations as usize, 6)
        } else {
            (RHO_START, settings.iterations as usize, 4)
        };
        for _ in 0..iterations {
            if (!recover && e.norm() <= tol) || n == 0 {
                break;
            }
            self.backward(&e, rho, us, work, recover);
            // Line search on the feed-forward part, the feedback kept whole.
            let mut accepted = false;
            let mut alpha: Real = 1.0;
            for _ in 0..halvings {
                if let Some(end) = self.forward_lqr(alpha, us, work, !recover) {
                    let e1 = residual(robot, &end, xb);
                    let m1 = merit(robot, &e1, &work.xt);
                    if m1 < m {
                        us.copy_from_slice(&work.trial);
                        core::mem::swap(&mut work.xs, &mut work.xt);
                        (e, m) = (e1, m1);
                        accepted = true;
                        break;
                    }
                }
                alpha *= 0.5;
            }
            if accepted {
                if recover && work.xs.iter().all(|x| in_bounds(robot, x)) {
                    return e.norm();
                }
                rho = (rho * 0.5).max(RHO_MIN);
            } else {
                rho *= 10.0;
                if rho > RHO_MAX {
                    break;
                }
            }
        }
        if recover {
            // Still outside the bounds.
            return Real::INFINITY;
        }
        // The distance of the state metric is the norm of the weighted residual.
        e.norm()
    }

    /// The LQR backward pass about `work.xs` / `us`: fills the feed-forward
    /// steps `work.kff` and feedback gains `work.kfb` (scaled controls) that
    /// minimise `|W dx_N + e|^2 + rho |dz|^2` to first order.
    fn backward(
        &self,
        e: &SVector<Real, NX>,
        rho: Real,
        us: &[[Real; NU]],
        work: &mut RefineWork<NX, NU>,
        recover: bool,
    ) {
        let (robot, prop, half, w) = (self.robot, self.prop, &self.half, &self.w);
        let bounds = robot.control_bounds();
        let n = us.len();
        work.kff.clear();
        work.kfb.clear();
        for _ in 0..n {
            let _ = work.kff.push([0.0; NU]);
            let _ = work.kfb.push([[0.0; NX]; NU]);
        }
        // Value function of the deviation: V(dx) = dx^T P dx / 2 + v^T dx.
        let mut p = SMatrix::<Real, NX, NX>::from_fn(|i, j| if i == j { w[i] * w[i] } else { 0.0 });
        let mut v = SVector::<Real, NX>::from_fn(|i, _| w[i] * e[i]);
        for k in (0..n).rev() {
            if recover {
                // The bound excess of the state this step reaches (its gradient
                // and Gauss-Newton Hessian, on the dimensions outside).
                let over = excess(robot, &work.xs[k + 1]);
                for i in 0..NX {
                    if over[i] != 0.0 {
                        p[(i, i)] += PENALTY * w[i] * w[i];
                        v[i] += PENALTY * w[i] * over[i];
                    }
                }
            }
            let (a, b) = jacobians(robot, prop, &work.xs[k], &us[k], half);
            let pb = p * b;
            let quu0 = b.transpose() * pb + SMatrix::<Real, NU, NU>::identity() * rho;
            let qux0 = pb.transpose() * a;
            let qu0 = b.transpose() * v;
            // Controls at a bound that the step would push past are held.
            let mut held = [false; NU];
            let mut kk = SVector::<Real, NU>::zeros();
            let mut kf = SMatrix::<Real, NU, NX>::zeros();
            for _pass in 0..2 {
                let (mut quu, mut qux, mut qu) = (quu0, qux0, qu0);
                for (j, &h) in held.iter().enumerate() {
                    if h {
                        for c in 0..NU {
                            quu[(j, c)] = 0.0;
                            quu[(c, j)] = 0.0;
                        }
                        quu[(j, j)] = 1.0;
                        qu[j] = 0.0;
                        for c in 0..NX {
                            qux[(j, c)] = 0.0;
                        }
                    }
                }
                let Some(ch) = quu.cholesky() else {
                    break;
                };
                kk = -ch.solve(&qu);
                kf = -ch.solve(&qux);
                let mut changed = false;
                for j in 0..NU {
                    let (lo, hi) = bounds[j];
                    let eps = 1e-6 * half[j];
                    let u = us[k][j];
                    if !held[j]
                        && ((u <= lo + eps && kk[j] < 0.0) || (u >= hi - eps && kk[j] > 0.0))
                    {
                        held[j] = true;
                        changed = true;
                    }
                }
                if !changed {
                    break;
                }
            }
            work.kff[k] = core::array::from_fn(|j| kk[j]);
            work.kfb[k] = core::array::from_fn(|j| core::array::from_fn(|c| kf[(j, c)]));
            // Q_ux^T K = -K^T Q_uu K on the free controls (zero rows elsewhere).
            p = a.transpose() * p * a + qux0.transpose() * kf;
            p = (p + p.transpose()) * 0.5;
            v = a.transpose() * v + qux0.transpose() * kk;
        }
    }

    /// Roll out the LQR correction with step `alpha` from `x0`: controls into
    /// `work.trial`, states into `work.xt`; the end, or `None` when a state is
    /// not finite or (with `check`) leaves the bounds.
    fn forward_lqr(
        &self,
        alpha: Real,
        us: &[[Real; NU]],
        work: &mut RefineWork<NX, NU>,
        check: bool,
    ) -> Option<[Real; NX]> {
        let (robot, prop, half) = (self.robot, self.prop, &self.half);
        let bounds = robot.control_bounds();
        work.trial.clear();
        work.xt.clear();
        let mut x = self.x0;
        work.xt.push(x).ok()?;
        for (k, u) in us.iter().enumerate() {
            let dx = difference::<D, NX, NU>(&work.xs[k], &x);
            let (kk, kf) = (&work.kff[k], &work.kfb[k]);
            let t: [Real; NU] = core::array::from_fn(|j| {
                let dz = alpha * kk[j] + kf[j].iter().zip(&dx).map(|(g, d)| g * d).sum::<Real>();
                (u[j] + dz * half[j]).clamp(bounds[j].0, bounds[j].1)
            });
            let (y, applied) = bounded_step(robot, prop, &x, t);
            x = y;
            if x.iter().any(|v| !v.is_finite()) || (check && !in_bounds(robot, &x)) {
                return None;
            }
            work.trial.push(applied).ok()?;
            work.xt.push(x).ok()?;
        }
        Some(x)
    }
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
    step_jacobians::<D, NX, NU>(x, u, half, |x, u| step(robot, prop, x, u))
}

/// Central-difference Jacobians of any one-step map `step` at (`x`, `u`)
/// with respect to the state and to the controls scaled by `half` (their
/// half-ranges), differences taken by [`difference`] (angles the short
/// way). Public so that a tracker linearising its own step (the firmware's
/// LQR) shares this code with the refinement.
pub fn step_jacobians<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    x: &[Real; NX],
    u: &[Real; NU],
    half: &[Real; NU],
    step: impl Fn(&[Real; NX], &[Real; NU]) -> [Real; NX],
) -> (SMatrix<Real, NX, NX>, SMatrix<Real, NX, NU>) {
    const H: Real = 1e-3;
    let mut a = SMatrix::<Real, NX, NX>::zeros();
    let mut b = SMatrix::<Real, NX, NU>::zeros();
    for i in 0..NX {
        let (mut xp, mut xm) = (*x, *x);
        xp[i] += H;
        xm[i] -= H;
        let d = difference::<D, NX, NU>(&step(&xm, u), &step(&xp, u));
        for r in 0..NX {
            a[(r, i)] = d[r] / (2.0 * H);
        }
    }
    for j in 0..NU {
        let h = H * half[j];
        let (mut up, mut um) = (*u, *u);
        up[j] += h;
        um[j] -= h;
        let d = difference::<D, NX, NU>(&step(x, &um), &step(x, &up));
        for r in 0..NX {
            b[(r, j)] = d[r] / (2.0 * H);
        }
    }
    (a, b)
}

/// Refine a rollout from `xa` toward `xb` in place: afterwards its controls,
/// states, duration and reward (under `steering`'s settings) describe the refined
/// trajectory. Returns whether it changed.
pub fn refine_rollout<D, const NX: usize, const NU: usize, const STEPS: usize>(
    steering: &Steering<D>,
    settings: &RefineSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
    r: &mut Rollout<NX, NU, STEPS>,
    work: &mut RefineWork<NX, NU>,
) -> bool
where
    D: Dynamics<NX, NU>,
{
    if settings.iterations == 0 || settings.validate().is_err() {
        return false;
    }
    let (robot, prop) = (&steering.robot, &steering.prop);
    let mut us: heapless::Vec<[Real; NU], MAX_EDGE_SEGMENTS> = heapless::Vec::new();
    for s in &r.controls {
        for _ in 0..s.steps {
            if us.push(s.u).is_err() {
                return false;
            }
        }
    }
    let before = us.clone();
    let d = refine(steering, settings, xa, xb, &mut us, work);
    if us == before {
        return false;
    }
    // `us` is no longer than the rollout it came from: both fit.
    if merge_steps_into(&us, &mut r.controls).is_none() {
        return false;
    }
    r.states.clear();
    let mut x = *xa;
    for u in &us {
        x = step(robot, prop, &x, u);
        let _ = r.states.push(x);
    }
    r.duration = us.len() as Real * prop.tau;
    r.reward = steering
        .settings
        .reward(distance(robot, xa, xb), d, r.duration);
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edge::{Controls, Segment};
    use crate::robot::Dubins;
    use crate::space::distance;
    use crate::steer::SteerSettings;

    /// Steering of `robot` with the default integration and settings.
    fn steering<D>(robot: D) -> Steering<D> {
        Steering {
            robot,
            prop: Propagator::default(),
            settings: SteerSettings::default(),
        }
    }

    /// The rollout of `segments` (control, steps) from `xa`, unrewarded.
    fn rollout_of<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
        d: &D,
        p: &Propagator,
        xa: [Real; NX],
        segments: &[([Real; NU], u16)],
    ) -> Rollout<NX, NU> {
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

    /// Refine `r` from `xa` toward `xb` under `rs` with fresh scratch memory
    /// and the default steering settings; whether it changed.
    fn refined<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
        d: &D,
        rs: &RefineSettings,
        xa: &[Real; NX],
        xb: &[Real; NX],
        r: &mut Rollout<NX, NU>,
    ) -> bool {
        let mut work = RefineWork::new();
        refine_rollout(&steering(*d), rs, xa, xb, r, &mut work)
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
        let st = steering(d);
        let rs = RefineSettings {
            iterations: 10,
            ..RefineSettings::default()
        };
        let mut work = RefineWork::new();
        assert!(refine_rollout(&st, &rs, &xa, &xb, &mut r, &mut work));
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
        assert!(!refine_rollout(&st, &off, &xa, &xb, &mut r, &mut work));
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
        refine_rollout(&steering(d), &rs, &xa, &xb, &mut r, &mut work);
        let end = *r.states.last().unwrap();
        assert!(distance(&d, &end, &xb) <= 0.05 * distance(&d, &xa, &xb) * 1.01);
        assert!(r.duration < 1.6, "{}", r.duration);
    }

    /// The quadrotor, open-loop unstable about its trajectories: 2 s of
    /// hover thrust from hover, and a goal 0.4 m aside, 0.3 m up and moving
    /// at 0.2 m/s. An open-loop change of the controls is linear only for
    /// tiny steps here; the feedback form lands it within tolerance, in
    /// bounds and inside the thrust limits.
    #[test]
    fn refinement_lands_the_quadrotor() {
        use crate::robot::Quadrotor;
        let q = Quadrotor::default();
        let p = Propagator::default();
        let h = q.hover_thrust();
        let mut xa = [0.0; 12];
        xa[2] = 2.0;
        let mut r = rollout_of(&q, &p, xa, &[([h; 4], 40)]);
        let mut xb = xa;
        xb[0] = 0.4;
        xb[2] = 2.3;
        xb[3] = 0.2;
        let ds = distance(&q, &xa, &xb);
        let rs = RefineSettings {
            iterations: 20,
            tolerance: 0.02,
            shorten: 0,
        };
        assert!(refined(&q, &rs, &xa, &xb, &mut r));
        let end = *r.states.last().unwrap();
        assert!(distance(&q, &end, &xb) <= 0.02 * ds * 1.01, "{end:?}");
        assert!(r.states.iter().all(|x| in_bounds(&q, x)));
        for s in &r.controls {
            for (v, (lo, hi)) in s.u.iter().zip(q.control_bounds()) {
                assert!((lo..=hi).contains(v));
            }
        }
    }

    /// A rollout through the ceiling (hover thrust plus 10 % from 0.3 m
    /// under it) toward a hover goal under the ceiling: refinement brings it
    /// back inside the bounds and then lands it.
    #[test]
    fn refinement_brings_a_rollout_back_inside() {
        use crate::robot::Quadrotor;
        let q = Quadrotor::default();
        let p = Propagator::default();
        let u = [q.hover_thrust() * 1.1; 4];
        let mut xa = [0.0; 12];
        xa[2] = 4.7;
        let mut r = rollout_of(&q, &p, xa, &[(u, 40)]);
        assert!(!r.states.iter().all(|x| in_bounds(&q, x)));
        let mut xb = xa;
        xb[0] = 1.0;
        xb[2] = 4.5;
        let d0 = distance(&q, r.states.last().unwrap(), &xb);
        let ds = distance(&q, &xa, &xb);
        let rs = RefineSettings {
            iterations: 10,
            tolerance: 0.05,
            shorten: 0,
        };
        assert!(refined(&q, &rs, &xa, &xb, &mut r));
        assert!(r.states.iter().all(|x| in_bounds(&q, x)));
        let end = *r.states.last().unwrap();
        assert!(distance(&q, &end, &xb) <= d0);
        assert!(distance(&q, &end, &xb) <= 0.05 * ds * 1.01, "{end:?}");
    }
}
