//! Closed-loop tracking of a plan: a time-varying LQR about the plan's
//! nominal trajectory.
//!
//! Why a feedback law at all: a verified plan arrives only if the robot
//! follows its controls exactly, and a real plant never does (noise,
//! actuator error, pushes). Why this one: it needs nothing but the robot's
//! [`Dynamics`], so the same law tracks the car, the trailer and the
//! quadrotor. Each step's gain comes from the next `horizon` steps of the
//! nominal: each linearised (one control step, RK4, the planner's
//! propagator, by central differences), then a Riccati pass backwards
//! from the end of that window; the control is the nominal control plus
//! the first gain times the state error, clamped into the control bounds.
//! The planner task computes every step's gain once per plan
//! ([`crate::trajectory`]), each step linearised once; the tick only
//! applies it. The state error is weighted by
//! the planner's metric (so "close" means the same to the tracker and to the
//! planner), controls by their half-ranges.

use nalgebra::{SMatrix, SVector};
use s3f_core::integrate::{rk4_step, Propagator};
use s3f_core::robot::Dynamics;
use s3f_core::space::{difference, normalize};
use s3f_core::steer::refine::step_jacobians;
use s3f_core::{Error, Real};

/// Longest look-ahead of the tracker, in control steps.
pub const MAX_HORIZON: usize = 32;

/// Tracker settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrackSettings {
    /// Control steps of the nominal the Riccati pass looks ahead (1 to
    /// [`MAX_HORIZON`]). Longer sees more of a turn coming; each step costs
    /// `2 (NX + NU)` propagations per tick.
    pub horizon: u16,
    /// Weight of the state error, times the squared metric weights.
    pub state_weight: Real,
    /// Weight of the control correction, per squared half-range.
    pub control_weight: Real,
}

impl Default for TrackSettings {
    /// A 0.75 s look-ahead at the default 0.05 s step; state errors weigh
    /// ten times a full-range control correction.
    fn default() -> Self {
        Self {
            horizon: 15,
            state_weight: 10.0,
            control_weight: 1.0,
        }
    }
}

impl TrackSettings {
    /// Refuse an empty or too long horizon and weights that are not positive.
    pub fn validate(&self) -> Result<(), Error> {
        if self.horizon == 0 || self.horizon as usize > MAX_HORIZON {
            return Err(Error::InvalidSetting("track horizon"));
        }
        if !(self.state_weight.is_finite() && self.state_weight > 0.0) {
            return Err(Error::InvalidSetting("track state_weight"));
        }
        if !(self.control_weight.is_finite() && self.control_weight > 0.0) {
            return Err(Error::InvalidSetting("track control_weight"));
        }
        Ok(())
    }
}

/// The nominal the tracker follows: states `xs[k]` and the controls `us[k]`
/// that take `xs[k]` to `xs[k + 1]`. Caller-owned scratch (about 2 KB for the
/// quadrotor), refilled every tick.
#[derive(Clone, Debug)]
pub struct Reference<const NX: usize, const NU: usize> {
    /// Nominal states, one more than controls.
    pub xs: heapless::Vec<[Real; NX], { MAX_HORIZON + 1 }>,
    /// Nominal controls.
    pub us: heapless::Vec<[Real; NU], MAX_HORIZON>,
}

impl<const NX: usize, const NU: usize> Default for Reference<NX, NU> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const NX: usize, const NU: usize> Reference<NX, NU> {
    /// An empty reference.
    pub const fn new() -> Self {
        Self {
            xs: heapless::Vec::new(),
            us: heapless::Vec::new(),
        }
    }

    /// Start over at `x`.
    pub fn reset(&mut self, x: [Real; NX]) {
        self.xs.clear();
        self.us.clear();
        // Cannot fail: both were just emptied.
        let _ = self.xs.push(x);
    }

    /// Append one step under `u` to `x`; `false` once the horizon is full.
    pub fn push(&mut self, u: [Real; NU], x: [Real; NX]) -> bool {
        if self.us.is_full() || self.xs.is_full() {
            return false;
        }
        let _ = self.us.push(u);
        let _ = self.xs.push(x);
        true
    }

    /// A rest point held for `n` steps: `x` with the hold control.
    pub fn hold(&mut self, x: [Real; NX], u: [Real; NU], n: usize) {
        self.reset(x);
        for _ in 0..n.min(MAX_HORIZON) {
            self.push(u, x);
        }
    }
}

/// One control step exactly as the planners' checked propagation takes it
/// (RK4 sub-steps, circular angles wrapped after each), without the checks:
/// the nominal of a verified path is this map iterated.
pub fn nominal_step<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x: &[Real; NX],
    u: &[Real; NU],
) -> [Real; NX] {
    let h = prop.h();
    let mut s = *x;
    for _ in 0..prop.substeps {
        s = rk4_step(robot, &s, u, h);
        normalize::<D, NX, NU>(&mut s);
    }
    s
}

/// The tracking control at `x` for `reference`: its first control plus the
/// LQR correction of the error `x - xs[0]`, clamped into the control
/// bounds. Without a step in the reference, or when the Riccati pass breaks
/// down (non-finite numbers), the first control (or the robot's hold
/// control) unchanged.
pub fn lqr_control<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    settings: &TrackSettings,
    reference: &Reference<NX, NU>,
    x: &[Real; NX],
) -> [Real; NU] {
    let (Some(x0), Some(u0)) = (reference.xs.first(), reference.us.first()) else {
        return robot.hold_control();
    };
    match lqr_gain(robot, prop, settings, reference) {
        Some(gain) => apply_gain(robot, &gain, x0, u0, x),
        None => *u0,
    }
}

/// The LQR gain of the reference's first step (on controls scaled by their
/// half-ranges): the Riccati pass backwards from the reference's end.
/// `None` without a step, or when the pass breaks down. A step equal to
/// the one after it reuses its linearisation (the same numbers: a hold's
/// reference, one rest point repeated, costs one linearisation instead of
/// `horizon`).
pub fn lqr_gain<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    settings: &TrackSettings,
    reference: &Reference<NX, NU>,
) -> Option<Gain<NX, NU>> {
    let (xs, us) = (&reference.xs, &reference.us);
    let n = us.len().min(xs.len().saturating_sub(1));
    if n == 0 {
        return None;
    }
    let w = Weights::of(robot, settings);
    let mut p = w.q;
    let mut k0 = SMatrix::<Real, NU, NX>::zeros();
    let mut last: Option<(usize, Linear<NX, NU>)> = None;
    for k in (0..n).rev() {
        let lin = match last {
            Some((j, lin)) if xs[j] == xs[k] && us[j] == us[k] => lin,
            _ => linearise(robot, prop, &xs[k], &us[k]),
        };
        last = Some((k, lin));
        k0 = w.step(&mut p, &lin)?;
    }
    k0.iter().all(|v| v.is_finite()).then_some(k0)
}

/// The gain of holding rest point `at` with control `u` over `horizon`
/// steps: [`lqr_gain`] of that hold's reference, from one linearisation.
pub fn hold_gain<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    settings: &TrackSettings,
    at: &[Real; NX],
    u: &[Real; NU],
) -> Option<Gain<NX, NU>> {
    let lin = linearise(robot, prop, at, u);
    window_gain(robot, settings, (0..settings.horizon).map(|_| &lin))
}

/// The gain of the first of a window of linearised steps, given from the
/// window's end backwards: the Riccati pass of [`lqr_gain`] over steps
/// linearised beforehand (the planner task linearises each step of a plan
/// once and passes every window of `horizon` steps through this).
pub fn window_gain<'l, D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    settings: &TrackSettings,
    backwards: impl Iterator<Item = &'l Linear<NX, NU>>,
) -> Option<Gain<NX, NU>> {
    let w = Weights::of(robot, settings);
    let mut p = w.q;
    let mut k0 = None;
    for lin in backwards {
        k0 = Some(w.step(&mut p, lin)?);
    }
    k0.filter(|k| k.iter().all(|v| v.is_finite()))
}

/// One control step linearised: the Jacobians of the nominal step with
/// respect to the state and to the controls scaled by their half-ranges.
pub type Linear<const NX: usize, const NU: usize> = (SMatrix<Real, NX, NX>, SMatrix<Real, NX, NU>);

/// A zero linearisation (`const`, for scratch in a static).
pub const fn zero_linear<const NX: usize, const NU: usize>() -> Linear<NX, NU> {
    (
        SMatrix::from_array_storage(nalgebra::ArrayStorage([[0.0; NX]; NX])),
        SMatrix::from_array_storage(nalgebra::ArrayStorage([[0.0; NX]; NU])),
    )
}

/// The central-difference Jacobians of one nominal step at `x` under `u`
/// (controls scaled by their half-ranges).
pub fn linearise<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x: &[Real; NX],
    u: &[Real; NU],
) -> Linear<NX, NU> {
    jacobians(robot, prop, x, u, &half_ranges(robot))
}

/// The tracking cost's weights.
struct Weights<const NX: usize, const NU: usize> {
    q: SMatrix<Real, NX, NX>,
    r: SMatrix<Real, NU, NU>,
}

impl<const NX: usize, const NU: usize> Weights<NX, NU> {
    fn of<D: Dynamics<NX, NU>>(robot: &D, settings: &TrackSettings) -> Self {
        let w = robot.metric_weights();
        let q = SMatrix::<Real, NX, NX>::from_fn(|i, j| {
            if i == j {
                settings.state_weight * w[i] * w[i]
            } else {
                0.0
            }
        });
        let r = SMatrix::<Real, NU, NU>::identity() * settings.control_weight;
        Self { q, r }
    }

    /// One Riccati step backwards through `lin`: the cost-to-go `p` of the
    /// step after it becomes this step's; the step's gain.
    fn step(&self, p: &mut SMatrix<Real, NX, NX>, lin: &Linear<NX, NU>) -> Option<Gain<NX, NU>> {
        let (a, b) = lin;
        let pb = *p * b;
        let s = self.r + b.transpose() * pb;
        let gain = s.cholesky()?.solve(&(pb.transpose() * a));
        let next = self.q + a.transpose() * *p * (a - b * gain);
        *p = (next + next.transpose()) * 0.5;
        Some(gain)
    }
}

/// A feedback gain on the state error, in controls scaled by their
/// half-ranges.
pub type Gain<const NX: usize, const NU: usize> = SMatrix<Real, NU, NX>;

/// `u0` corrected by `gain` for the error `x - x0`, clamped into the
/// control bounds.
pub fn apply_gain<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    gain: &Gain<NX, NU>,
    x0: &[Real; NX],
    u0: &[Real; NU],
    x: &[Real; NX],
) -> [Real; NU] {
    let bounds = robot.control_bounds();
    let half = half_ranges(robot);
    let dx = SVector::<Real, NX>::from(difference::<D, NX, NU>(x0, x));
    let dz = gain * dx;
    core::array::from_fn(|j| (u0[j] - dz[j] * half[j]).clamp(bounds[j].0, bounds[j].1))
}

fn half_ranges<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(robot: &D) -> [Real; NU] {
    let b = robot.control_bounds();
    core::array::from_fn(|j| 0.5 * (b[j].1 - b[j].0))
}

/// Central-difference Jacobians of one nominal step with respect to the
/// state and to the controls scaled by their half-ranges (the refinement's
/// [`step_jacobians`] over the nominal step).
fn jacobians<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x: &[Real; NX],
    u: &[Real; NU],
    half: &[Real; NU],
) -> (SMatrix<Real, NX, NX>, SMatrix<Real, NX, NU>) {
    step_jacobians::<D, NX, NU>(x, u, half, |x, u| nominal_step(robot, prop, x, u))
}

#[cfg(test)]
mod tests {
    use super::*;
    use s3f_core::robot::{Dubins, Quadrotor};
    use s3f_core::space::distance;

    /// Drive `robot` from `x0` under the tracker along the open-loop
    /// trajectory of `us` from `start`; the largest and the final error.
    fn track<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
        robot: &D,
        start: [Real; NX],
        x0: [Real; NX],
        us: &[[Real; NU]],
    ) -> (Real, Real) {
        let prop = Propagator::default();
        let settings = TrackSettings::default();
        let mut nominal = heapless::Vec::<[Real; NX], 512>::new();
        let mut s = start;
        nominal.push(s).unwrap();
        for u in us {
            s = nominal_step(robot, &prop, &s, u);
            nominal.push(s).unwrap();
        }
        let mut reference = Reference::new();
        let (mut x, mut worst) = (x0, 0.0 as Real);
        for k in 0..us.len() {
            reference.reset(nominal[k]);
            for j in k..(k + settings.horizon as usize) {
                let (u, y) = match us.get(j) {
                    Some(u) => (*u, nominal[j + 1]),
                    None => (robot.hold_control(), nominal[us.len()]),
                };
                reference.push(u, y);
            }
            let u = lqr_control(robot, &prop, &settings, &reference, &x);
            x = nominal_step(robot, &prop, &x, &u);
            worst = worst.max(distance(robot, &x, &nominal[k + 1]));
        }
        (worst, distance(robot, &x, &nominal[us.len()]))
    }

    #[test]
    fn the_car_converges_onto_a_curve_from_an_offset_start() {
        let d = Dubins::default();
        let mut us = [[0.0 as Real; 2]; 120];
        for (k, u) in us.iter_mut().enumerate() {
            *u = if k < 30 { [1.0, 0.5] } else { [0.0, 0.5] };
        }
        let start = [0.0, 0.0, 0.0, 0.0];
        // 20 cm to the side and 0.2 rad off: open loop, the offset stays.
        let (worst, end) = track(&d, start, [0.0, 0.2, 0.2, 0.0], &us);
        assert!(worst < 0.5, "{worst}");
        assert!(end < 0.05, "{end}");
    }

    #[test]
    fn the_quadrotor_holds_hover_against_an_offset() {
        let q = Quadrotor::default();
        let us = [q.hold_control(); 160];
        let mut start = [0.0 as Real; 12];
        start[2] = 2.0;
        let mut x0 = start;
        // Half a metre off, drifting and tilted.
        (x0[0], x0[3], x0[7]) = (0.5, 0.3, 0.1);
        let (_, end) = track(&q, start, x0, &us);
        assert!(end < 0.05, "{end}");
    }
}
