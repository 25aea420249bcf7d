//! The training losses and their gradients with respect to the network's
//! outputs.
//!
//! State supervision (the paper's equation): for a sample (G*(t), goal,
//! G*(t + tau)), `L = |W (F(G*(t), u) - G*(t + tau))|^2 / tau^2` with
//! `u = squash(pi(G*(t), goal))`, `F` the RK4 propagation for tau (the
//! planners' integrator, sub-steps included), `W` the state metric's weights
//! and angle differences taken the short way round. Dividing by tau^2 only
//! puts the loss in velocity-like units. `dF/du` is exact: forward-mode dual
//! numbers through the same generic dynamics code, one pass per control.
//!
//! Control supervision (the ablation): `L = |(u - u_avg) / half_range|^2`.
//! `Both` adds the two, the control term scaled by a weight.
//!
//! Bound penalty (not in the paper, `--bound-weight`): `wb |W (F - clamp(F))|^2
//! / tau^2` over the velocities and rates, where `clamp` is onto the state
//! bounds: a push past a speed bound costs more than missing the target by
//! as much, since a rollout cannot undo it (the optima ride those bounds).

use num_dual::Dual64;
use s3f_core::integrate::rk4_step;
use s3f_core::robot::{DimKind, Dynamics};

/// What the policy is supervised by.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Supervise {
    /// The state one step later (S3F).
    State,
    /// The tau-averaged optimal control (the paper's negative result).
    Control,
    /// State supervision plus a weighted control term.
    Both,
}

impl Supervise {
    /// Name in files.
    pub fn name(self) -> &'static str {
        match self {
            Supervise::State => "state",
            Supervise::Control => "control",
            Supervise::Both => "both",
        }
    }

    /// Weights of the (state, control) terms, given the control weight of
    /// `Both`.
    pub fn weights(self, control_weight: f64) -> (f64, f64) {
        match self {
            Supervise::State => (1.0, 0.0),
            Supervise::Control => (0.0, 1.0),
            Supervise::Both => (1.0, control_weight),
        }
    }
}

/// Network output to control: `lo + (hi - lo) (tanh(y) + 1) / 2`, and its
/// derivative.
pub fn squash(y: f64, (lo, hi): (f32, f32)) -> (f64, f64) {
    let t = y.tanh();
    let half = (hi - lo) as f64 / 2.0;
    (lo as f64 + half * (t + 1.0), half * (1.0 - t * t))
}

/// F(x, u): `substeps` RK4 steps over `tau`, and dF/du (column k is the
/// derivative with respect to u_k), exact.
#[allow(clippy::needless_range_loop)] // one dual pass per column k
pub fn propagate_jacobian<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    x: &[f64; NX],
    u: &[f64; NU],
    tau: f64,
    substeps: usize,
) -> ([f64; NX], [[f64; NU]; NX]) {
    let h = Dual64::new(tau / substeps as f64, 0.0);
    let mut value = [0.0; NX];
    let mut jac = [[0.0; NU]; NX];
    for k in 0..NU {
        let mut xs: [Dual64; NX] = core::array::from_fn(|i| Dual64::new(x[i], 0.0));
        let us: [Dual64; NU] =
            core::array::from_fn(|j| Dual64::new(u[j], if j == k { 1.0 } else { 0.0 }));
        for _ in 0..substeps {
            xs = rk4_step(robot, &xs, &us, h);
        }
        for i in 0..NX {
            value[i] = xs[i].re;
            jac[i][k] = xs[i].eps;
        }
    }
    (value, jac)
}

fn angle_diff(d: f64) -> f64 {
    use std::f64::consts::PI;
    (d + PI).rem_euclid(2.0 * PI) - PI
}

/// What the loss of every sample shares: the robot, the weights of the state
/// and control terms ([`Supervise::weights`]) and of the bound penalty, and
/// the integration (`tau` in `substeps` RK4 steps).
pub struct Loss<'r, D> {
    /// The robot.
    pub robot: &'r D,
    /// Weights of the state and the control terms.
    pub weights: (f64, f64),
    /// Weight of the bound penalty (0: none).
    pub bound_weight: f64,
    /// The policy step, seconds.
    pub tau: f64,
    /// RK4 steps per policy step.
    pub substeps: usize,
}

impl<D> Loss<'_, D> {
    /// Loss of the sample (`x`, its `target` one step later, the average
    /// optimal control `u_avg`) at outputs `y`; its gradient with respect to
    /// `y` into `dy`.
    pub fn sample<const NX: usize, const NU: usize>(
        &self,
        y: &[f32],
        x: &[f64; NX],
        target: &[f64; NX],
        u_avg: &[f64; NU],
        dy: &mut [f32],
    ) -> f64
    where
        D: Dynamics<NX, NU>,
    {
        let Loss {
            robot,
            weights: (ws, wc),
            bound_weight: wb,
            tau,
            substeps,
        } = *self;
        let b = robot.control_bounds();
        let mut u = [0.0; NU];
        let mut du = [0.0; NU];
        for k in 0..NU {
            (u[k], du[k]) = squash(y[k] as f64, b[k]);
        }
        let mut loss = 0.0;
        let mut g = [0.0; NU];
        if ws != 0.0 || wb != 0.0 {
            let (f, jac) = propagate_jacobian(robot, x, &u, tau, substeps);
            let w = robot.metric_weights();
            let sb = robot.state_bounds();
            for i in 0..NX {
                let wi = w[i] as f64 / tau;
                let mut d = f[i] - target[i];
                if D::KINDS[i] == (DimKind::Angle { wrap: true }) {
                    d = angle_diff(d);
                }
                // The excess over the bounds (velocities and rates only).
                let e = if matches!(D::KINDS[i], DimKind::Velocity | DimKind::Rate) {
                    f[i] - f[i].clamp(sb[i].0 as f64, sb[i].1 as f64)
                } else {
                    0.0
                };
                let (r, rb) = (wi * d, wi * e);
                loss += ws * r * r + wb * rb * rb;
                for k in 0..NU {
                    g[k] += (ws * 2.0 * r + wb * 2.0 * rb) * wi * jac[i][k];
                }
            }
        }
        if wc != 0.0 {
            for k in 0..NU {
                let half = (b[k].1 - b[k].0) as f64 / 2.0;
                let r = (u[k] - u_avg[k]) / half;
                loss += wc * r * r;
                g[k] += wc * 2.0 * r / half;
            }
        }
        for k in 0..NU {
            dy[k] = (g[k] * du[k]) as f32;
        }
        loss
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use s3f_core::robot::{Dubins, Quadrotor, Trailer};

    fn check<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
        robot: D,
        x: [f64; NX],
        u: [f64; NU],
    ) {
        let (f, jac) = propagate_jacobian(&robot, &x, &u, 0.05, 2);
        let (f2, _) = propagate_jacobian(&robot, &x, &u, 0.05, 2);
        assert_eq!(f, f2);
        for k in 0..NU {
            let eps = 1e-6;
            let (mut a, mut b) = (u, u);
            a[k] += eps;
            b[k] -= eps;
            let (fa, _) = propagate_jacobian(&robot, &x, &a, 0.05, 2);
            let (fb, _) = propagate_jacobian(&robot, &x, &b, 0.05, 2);
            for i in 0..NX {
                let fd = (fa[i] - fb[i]) / (2.0 * eps);
                assert!(
                    (fd - jac[i][k]).abs() < 1e-6 * (1.0 + fd.abs()),
                    "{} dF{i}/du{k}: {fd} vs {}",
                    D::NAME,
                    jac[i][k]
                );
            }
        }
    }

    #[test]
    fn control_jacobian_matches_finite_differences() {
        check(Dubins::default(), [0.3, -1.0, 0.7, 1.5], [0.4, -0.2]);
        check(Trailer::default(), [0.3, -1.0, 0.7, -0.5, 0.2], [-0.4, 0.3]);
        let q = Quadrotor::default();
        let mut x = [0.0; 12];
        for (i, v) in x.iter_mut().enumerate() {
            *v = 0.05 * i as f64 - 0.2;
        }
        x[2] = 2.0;
        check(q, x, [3.0, 3.5, 2.5, 3.2]);
    }

    /// The loss of `robot` with term weights `weights` and bound weight
    /// `wb`, for steps of 0.05 s in two RK4 steps.
    fn loss(robot: &Dubins, weights: (f64, f64), wb: f64) -> Loss<'_, Dubins> {
        Loss {
            robot,
            weights,
            bound_weight: wb,
            tau: 0.05,
            substeps: 2,
        }
    }

    #[test]
    fn output_gradients_match_finite_differences() {
        let d = Dubins::default();
        let target = [0.06, 0.01, 0.33, 1.02];
        let ua = [0.5, -0.3];
        // The second case starts just under the speed bound (3 m/s) and
        // accelerates past it, so the bound penalty is active.
        for (x, y, wb) in [
            ([0.0, 0.0, 0.3, 1.0], [0.2f32, -0.4], 0.0),
            ([0.0, 0.0, 0.3, 2.99], [1.0f32, -0.4], 5.0),
        ] {
            for sup in [Supervise::State, Supervise::Control, Supervise::Both] {
                let sup = sup.weights(0.3);
                let l = loss(&d, sup, wb);
                let mut dy = [0.0f32; 2];
                l.sample(&y, &x, &target, &ua, &mut dy);
                for k in 0..2 {
                    let eps = 1e-3;
                    let (mut a, mut b) = (y, y);
                    a[k] += eps;
                    b[k] -= eps;
                    let mut s = [0.0f32; 2];
                    let la = l.sample(&a, &x, &target, &ua, &mut s);
                    let lb = l.sample(&b, &x, &target, &ua, &mut s);
                    let fd = (la - lb) / (2.0 * eps as f64);
                    assert!(
                        (fd - dy[k] as f64).abs() < 1e-3 * (1.0 + fd.abs()),
                        "{sup:?} wb {wb} {k}: {fd} vs {}",
                        dy[k]
                    );
                }
            }
        }
        // The penalty is zero inside the bounds and positive past them.
        let mut dy = [0.0f32; 2];
        let (x, y) = ([0.0, 0.0, 0.3, 2.99], [1.0f32, -0.4]);
        let with = loss(&d, (1.0, 0.0), 5.0).sample(&y, &x, &target, &ua, &mut dy);
        let without = loss(&d, (1.0, 0.0), 0.0).sample(&y, &x, &target, &ua, &mut dy);
        assert!(with > without);
        let x = [0.0, 0.0, 0.3, 1.0];
        let with = loss(&d, (1.0, 0.0), 5.0).sample(&y, &x, &target, &ua, &mut dy);
        let without = loss(&d, (1.0, 0.0), 0.0).sample(&y, &x, &target, &ua, &mut dy);
        assert_eq!(with, without);
    }
}
