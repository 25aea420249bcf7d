//! S3F steering (paper, "Steering Function Formulation"): roll a policy out
//! for `n` steps of `tau` from `x_a` toward `x_b`, then cut the controls at
//! the step that maximises the reward
//!
//! `R(t) = alpha (|x_a - x_b| - |G(t) - x_b|) / |x_a - x_b| - t + (beta if |G(t) - x_b| <= mu)`.
//!
//! Distances are the state metric ([`crate::space::distance`]: weighted,
//! angles the short way round), the paper's "Euclidean distance" made
//! consistent across dimensions of different units. Fixed-capacity buffers
//! only; the policy is a trait (the learned MLP, or anything else).

use crate::integrate::Propagator;
use crate::planner::{Controls, Segment, Steer, MAX_EDGE_SEGMENTS};
use crate::robot::{DimKind, Dynamics};
use crate::space::{difference, distance, in_bounds, normalize};
use crate::{Error, Real};
use nalgebra::{SMatrix, SVector};

/// A feedback policy `pi(x, x_goal) -> u`, held constant for one `tau`.
pub trait Policy<const NX: usize, const NU: usize> {
    /// The control to apply at `x` on the way to `goal`.
    fn control(&mut self, x: &[Real; NX], goal: &[Real; NX]) -> [Real; NU];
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
    /// ([`bounded_step`]); a runtime choice, not stored in a model.
    pub bounded: bool,
}

impl Default for SteerSettings {
    fn default() -> Self {
        Self {
            steps: 200,
            alpha: 10.0,
            beta: 5.0,
            mu: 0.2,
            bounded: true,
        }
    }
}

impl SteerSettings {
    /// The reward R(t) of ending at distance `d` from the goal after `t`
    /// seconds, for a start at distance `ds`.
    pub fn reward(&self, ds: Real, d: Real, t: Real) -> Real {
        self.alpha * (ds - d) / ds - t + if d <= self.mu { self.beta } else { 0.0 }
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
        Ok(())
    }
}

/// A rollout's result: controls up to the chosen end, and where it ends.
#[derive(Clone, Debug, PartialEq)]
pub struct Rollout<const NX: usize, const NU: usize> {
    /// One control per step (consecutive equal controls merged).
    pub controls: Controls<NU>,
    /// States after each kept step (`[0]` is after the first step).
    pub states: heapless::Vec<[Real; NX], MAX_EDGE_SEGMENTS>,
    /// Duration of the kept controls, seconds.
    pub duration: Real,
    /// Reward of the chosen end.
    pub reward: Real,
}

/// Roll `policy` out from `xa` toward `xb` and cut at the best reward.
/// Returns `None` when `xa` already equals `xb` (nothing to steer) or the
/// rollout leaves the finite numbers.
pub fn rollout<D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policy: &mut P,
    settings: &SteerSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
) -> Option<Rollout<NX, NU>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    rollout_valid(robot, prop, policy, settings, xa, xb, &mut |_| true)
}

/// [`rollout`] that stops at the first step whose state `valid` refuses (a
/// planner's collision check) and cuts among the steps before it, so a
/// rollout into an obstacle costs only the steps up to it.
pub fn rollout_valid<D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policy: &mut P,
    settings: &SteerSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
) -> Option<Rollout<NX, NU>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let ds = distance(robot, xa, xb);
    if !(ds.is_finite() && ds > 0.0) {
        return None;
    }
    let mut states: heapless::Vec<[Real; NX], MAX_EDGE_SEGMENTS> = heapless::Vec::new();
    let mut us: heapless::Vec<[Real; NU], MAX_EDGE_SEGMENTS> = heapless::Vec::new();
    let mut x = *xa;
    let (mut best_k, mut best_r) = (0usize, Real::NEG_INFINITY);
    for k in 0..settings.steps as usize {
        let u;
        (x, u) = policy_step(robot, prop, policy, settings.bounded, &x, xb);
        if x.iter().any(|v| !v.is_finite()) {
            return None;
        }
        if !valid(&x) {
            // The trajectory is unusable from here: cut among the steps
            // before (the planner rejects the edge unless that cut still
            // ends near its target).
            break;
        }
        let d = distance(robot, &x, xb);
        let t = (k + 1) as Real * prop.tau;
        let r = settings.reward(ds, d, t);
        states.push(x).ok()?;
        us.push(u).ok()?;
        if r > best_r {
            best_r = r;
            best_k = k + 1;
        }
        // No later step can beat the best: its reward is at most
        // alpha + beta - t' with t' > t. Stopping here changes nothing but
        // the work done (short edges end soon after they arrive).
        if settings.alpha + settings.beta - (t + prop.tau) <= best_r {
            break;
        }
    }
    states.truncate(best_k);
    let mut controls = Controls::new();
    for u in us.iter().take(best_k) {
        match controls.last_mut() {
            Some(s) if s.u == *u && s.steps < u16::MAX => s.steps += 1,
            _ => controls.push(Segment { u: *u, steps: 1 }).ok()?,
        }
    }
    Some(Rollout {
        controls,
        states,
        duration: best_k as Real * prop.tau,
        reward: best_r,
    })
}

/// One policy step from `x` toward `goal`: the policy's control (NaN to the
/// lower bound, clamped into the bounds) held for one `tau`, angles wrapped;
/// with `bounded`, through [`bounded_step`]. Returns the new state and the
/// control applied.
pub fn policy_step<D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policy: &mut P,
    bounded: bool,
    x: &[Real; NX],
    goal: &[Real; NX],
) -> ([Real; NX], [Real; NU])
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let mut u = policy.control(x, goal);
    for (ui, (lo, hi)) in u.iter_mut().zip(robot.control_bounds()) {
        *ui = if ui.is_nan() { lo } else { ui.clamp(lo, hi) };
    }
    if bounded {
        return bounded_step(robot, prop, x, u);
    }
    let mut y = prop.propagate(robot, x, &u, 1);
    normalize::<D, NX, NU>(&mut y);
    (y, u)
}

/// One step from `x` under `u`; when it would leave the state bounds, under
/// the control nearest `u` (controls scaled by their half-ranges) that puts
/// the violated dimensions back on their bounds, to first order, within the
/// control bounds (three Gauss-Newton corrections at most). Returns the new
/// state (angles wrapped) and the control applied.
///
/// Why: time-optimal connections ride the speed bounds, and a learned policy
/// overshoots them slightly (measured before this existed: 97 % of trailer
/// rollouts exceeded 1 m/s, by up to 0.9 %; quadrotor climbs reached 1.28 m/s
/// against 1 m/s), which makes the trajectory inadmissible and a planner's
/// bounds check cuts the edge there. Dimensions the controls reach only
/// through the state (positions, attitude) cannot be held within one step;
/// their violation is left for the caller's check.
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
    let (mut u, mut y) = (u, step(&u));
    if in_bounds(robot, &y) {
        return (y, u);
    }
    let (sb, cb) = (robot.state_bounds(), robot.control_bounds());
    let half: [Real; NU] = core::array::from_fn(|j| 0.5 * (cb[j].1 - cb[j].0));
    let w = robot.metric_weights();
    for _ in 0..3 {
        // Violated dimensions go back on their bounds; the others stay where
        // the policy's control sent them, as far as they can (weighted least
        // squares on the next state's change, in the state metric).
        let mut gap = SVector::<Real, NX>::zeros();
        let mut q = SVector::<Real, NX>::zeros();
        let mut any = false;
        for i in 0..NX {
            let (lo, hi) = sb[i];
            q[i] = w[i] * w[i];
            // Only velocities and rates: the controls move them within one
            // step; a position or angle past its bound cannot be pulled back
            // in a step (asking would throw the controls around).
            if !matches!(D::KINDS[i], DimKind::Velocity | DimKind::Rate) || !y[i].is_finite() {
                continue;
            }
            let margin = 1e-4 * (hi - lo);
            if y[i] > hi {
                gap[i] = hi - margin - y[i];
            } else if y[i] < lo {
                gap[i] = lo + margin - y[i];
            } else {
                continue;
            }
            q[i] = 1e4;
            any = true;
        }
        if !any {
            break;
        }
        let mut jac = SMatrix::<Real, NX, NU>::zeros();
        for j in 0..NU {
            let mut up = u;
            let h = 1e-3
                * half[j]
                * if u[j] + 1e-3 * half[j] > cb[j].1 {
                    -1.0
                } else {
                    1.0
                };
            up[j] += h;
            let yp = step(&up);
            let d = difference::<D, NX, NU>(&y, &yp);
            for i in 0..NX {
                jac[(i, j)] = d[i] / h * half[j];
            }
        }
        // Normal equations in double precision: a climb's collective thrust
        // dominates them by four orders of magnitude, beyond f32.
        let jac: SMatrix<f64, NX, NU> = jac.cast();
        let qj = SMatrix::<f64, NX, NX>::from_diagonal(&q.cast()) * jac;
        let (normal, rhs) = (jac.transpose() * qj, qj.transpose() * gap.cast::<f64>());
        let ridge = 1e-9 * normal.trace().max(1e-12);
        // Controls at a bound that the correction pushes further out stay
        // there (a small active set: at most NU passes).
        let mut held = [false; NU];
        let mut dz = SVector::<f64, NU>::zeros();
        for _ in 0..NU {
            let (mut m, mut r) = (normal, rhs);
            for j in 0..NU {
                if held[j] {
                    m.row_mut(j).fill(0.0);
                    m.column_mut(j).fill(0.0);
                    m[(j, j)] = 1.0;
                    r[j] = 0.0;
                }
                m[(j, j)] += ridge;
            }
            let Some(ch) = m.cholesky() else {
                break;
            };
            dz = ch.solve(&r);

            let mut changed = false;
            for j in 0..NU {
                let at_lo = u[j] <= cb[j].0 && dz[j] < 0.0;
                let at_hi = u[j] >= cb[j].1 && dz[j] > 0.0;
                if !held[j] && (at_lo || at_hi) {
                    held[j] = true;
                    changed = true;
                }
            }
            if !changed {
                break;
            }
        }
        for j in 0..NU {
            u[j] = (u[j] + dz[j] as Real * half[j]).clamp(cb[j].0, cb[j].1);
        }
        y = step(&u);
        if in_bounds(robot, &y) {
            break;
        }
    }
    (y, u)
}

/// A [`Steer`] from a policy: S3F's steering function for the RRT*.
pub struct PolicySteer<D, P> {
    /// The robot.
    pub robot: D,
    /// The policy.
    pub policy: P,
    /// Integration (must be the planner's).
    pub prop: Propagator,
    /// Rollout settings.
    pub settings: SteerSettings,
}

impl<D: Dynamics<NX, NU>, P: Policy<NX, NU>, const NX: usize, const NU: usize> Steer<NX, NU>
    for PolicySteer<D, P>
{
    fn steer(&mut self, from: &[Real; NX], to: &[Real; NX], out: &mut Controls<NU>) -> bool {
        self.steer_valid(from, to, out, &mut |_| true)
    }

    fn steer_valid(
        &mut self,
        from: &[Real; NX],
        to: &[Real; NX],
        out: &mut Controls<NU>,
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    ) -> bool {
        match rollout_valid(
            &self.robot,
            &self.prop,
            &mut self.policy,
            &self.settings,
            from,
            to,
            valid,
        ) {
            Some(r) if !r.controls.is_empty() => {
                *out = r.controls;
                true
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Dubins;

    /// Along the x axis: full throttle until braking distance, then brake.
    struct BangBang;
    impl Policy<4, 2> for BangBang {
        fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
            let d = g[0] - x[0];
            let v = x[3];
            let a = if d > v * v / 2.0 + 0.05 * v.abs() {
                1.0
            } else {
                -1.0
            };
            [
                if d.abs() < 0.02 && v.abs() < 0.05 {
                    0.0
                } else {
                    a
                },
                0.0,
            ]
        }
    }

    #[test]
    fn rollout_stops_at_the_goal() {
        let d = Dubins::default();
        let p = Propagator::default();
        let r = rollout(
            &d,
            &p,
            &mut BangBang,
            &SteerSettings::default(),
            &[0.0; 4],
            &[4.0, 0.0, 0.0, 0.0],
        )
        .unwrap();
        // Bang-bang rest to rest over 4 m takes 4 s; the reward cuts the
        // rollout (10 s long) near there instead of running on.
        assert!((r.duration - 4.0).abs() < 0.3, "{}", r.duration);
        let end = r.states.last().unwrap();
        assert!(distance(&d, end, &[4.0, 0.0, 0.0, 0.0]) < 0.2, "{end:?}");
        assert_eq!(
            r.controls.iter().map(|s| s.steps as usize).sum::<usize>(),
            r.states.len()
        );
        // Replaying the controls lands on the recorded end state.
        let mut x = [0.0; 4];
        for s in &r.controls {
            x = p.propagate(&d, &x, &s.u, s.steps as u32);
        }
        assert!(distance(&d, &x, end) < 1e-4);
    }

    #[test]
    fn bounded_step_holds_speed_bounds() {
        use crate::robot::{Quadrotor, Trailer};
        let p = Propagator::default();
        // Trailer at 0.99 m/s, full throttle and some steering: the speed
        // stops at its bound; the steering moves only a little (it keeps
        // the heading where the policy's control would have put it).
        let t = Trailer::default();
        let x = [0.0, 0.0, 0.3, 0.99, 0.2];
        let (y, u) = bounded_step(&t, &p, &x, [1.0, 0.15]);
        assert!(in_bounds(&t, &y) && y[3] > 0.995, "{y:?}");
        assert!(u[0] < 0.3 && (u[1] - 0.15).abs() < 0.05, "{u:?}");
        // A step that stays inside is not touched.
        let (y2, u2) = bounded_step(&t, &p, &x, [-1.0, 0.15]);
        assert_eq!(u2, [-1.0, 0.15]);
        assert_eq!(y2, {
            let mut y = p.propagate(&t, &x, &[-1.0, 0.15], 1);
            normalize::<Trailer, 5, 2>(&mut y);
            y
        });
        // Quadrotor climbing at 0.99 m/s on full thrust: the climb rate stops
        // at 1 m/s and, the thrusts being equal, no torque appears.
        let q = Quadrotor::default();
        let mut x = [0.0; 12];
        x[2] = 2.0;
        x[5] = 0.99;
        let (y, u) = bounded_step(&q, &p, &x, [10.0; 4]);
        assert!(in_bounds(&q, &y) && y[5] > 0.99, "{y:?}");
        assert!(
            u.iter().all(|&v| (v - u[0]).abs() < 1e-3 && v < 10.0),
            "{u:?}"
        );
        assert!(y[9].abs() < 1e-4 && y[10].abs() < 1e-4 && y[11].abs() < 1e-4);
        // Three motors already at their minimum (an aggressive turn while
        // climbing, met in a rollout): only the fourth can give, and does.
        let x = [
            1.68, -3.22, 1.45, 2.27, 0.38, 0.9998, 0.015, 0.344, 0.303, -0.157, -1.49, -0.313,
        ];
        let lo = q.control_bounds()[0].0;
        let (y, u) = bounded_step(&q, &p, &x, [lo, lo, lo, 7.04]);
        assert!(in_bounds(&q, &y), "{y:?}");
        assert!(u[..3].iter().all(|&v| v == lo) && u[3] < 7.04, "{u:?}");
    }

    #[test]
    fn degenerate_queries_and_settings() {
        let d = Dubins::default();
        let p = Propagator::default();
        assert!(rollout(
            &d,
            &p,
            &mut BangBang,
            &SteerSettings::default(),
            &[1.0; 4],
            &[1.0; 4]
        )
        .is_none());
        let bad = SteerSettings {
            steps: 0,
            ..SteerSettings::default()
        };
        assert!(bad.validate().is_err());
        let bad = SteerSettings {
            mu: f32::NAN,
            ..SteerSettings::default()
        };
        assert!(bad.validate().is_err());
    }
}
