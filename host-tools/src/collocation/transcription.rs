//! Hermite–Simpson transcription: defects, their exact Jacobians, and the
//! "as transcribed" re-integration used by the feasibility check.

use num_dual::Dual64;
use s3f_core::integrate::rk4_step;
use s3f_core::robot::{c, Dynamics, Scalar};

/// A discretised trajectory: `n` nodes of states and controls, a midpoint
/// control per interval, and the final time.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory<const NX: usize, const NU: usize> {
    /// States at the nodes.
    pub x: Vec<[f64; NX]>,
    /// Controls at the nodes.
    pub u: Vec<[f64; NU]>,
    /// Controls at the interval midpoints (`n - 1` of them).
    pub um: Vec<[f64; NU]>,
    /// Final time, seconds.
    pub tf: f64,
}

impl<const NX: usize, const NU: usize> Trajectory<NX, NU> {
    /// Number of nodes.
    pub fn nodes(&self) -> usize {
        self.x.len()
    }

    /// Node times.
    pub fn times(&self) -> Vec<f64> {
        let n = self.nodes();
        (0..n)
            .map(|k| self.tf * k as f64 / (n - 1) as f64)
            .collect()
    }

    /// Control at time `t`: the quadratic through the node, midpoint and
    /// next node controls of the interval (Hermite–Simpson's control model).
    pub fn control_at(&self, t: f64) -> [f64; NU] {
        let n = self.nodes();
        let h = self.tf / (n - 1) as f64;
        let s = (t / h).clamp(0.0, (n - 1) as f64);
        let k = (s.floor() as usize).min(n - 2);
        let tau = s - k as f64;
        let (a, m, b) = (&self.u[k], &self.um[k], &self.u[k + 1]);
        let mut out = [0.0; NU];
        for i in 0..NU {
            // Lagrange basis on {0, 1/2, 1}.
            out[i] = a[i] * 2.0 * (tau - 0.5) * (tau - 1.0) - m[i] * 4.0 * tau * (tau - 1.0)
                + b[i] * 2.0 * tau * (tau - 0.5);
        }
        out
    }

    /// Resample onto `n` nodes (linear interpolation of states and controls):
    /// a warm start for a finer or coarser solve.
    pub fn resample(&self, n: usize) -> Self {
        let old = self.nodes();
        let lerp = |v: &[[f64; NX]], s: f64| -> [f64; NX] {
            let k = (s.floor() as usize).min(old - 2);
            let a = s - k as f64;
            let mut o = [0.0; NX];
            for i in 0..NX {
                o[i] = v[k][i] * (1.0 - a) + v[k + 1][i] * a;
            }
            o
        };
        let x = (0..n)
            .map(|j| lerp(&self.x, j as f64 * (old - 1) as f64 / (n - 1) as f64))
            .collect();
        let h = self.tf / (n - 1) as f64;
        let u = (0..n).map(|j| self.control_at(j as f64 * h)).collect();
        let um = (0..n - 1)
            .map(|j| self.control_at((j as f64 + 0.5) * h))
            .collect();
        Self {
            x,
            u,
            um,
            tf: self.tf,
        }
    }
}

/// Local variables of one interval, in Jacobian column order:
/// `x_k, x_{k+1}, u_k, u_{k+1}, um_k, tf`.
pub fn local_len(nx: usize, nu: usize) -> usize {
    2 * nx + 3 * nu + 1
}

/// The compressed Hermite–Simpson defect of one interval of length `h`:
/// `x_{k+1} - x_k - h/6 (f_k + 4 f_m + f_{k+1})` with the midpoint state
/// `x_m = (x_k + x_{k+1}) / 2 + h/8 (f_k - f_{k+1})`. Generic over the
/// scalar so the same code gives values (f64) and derivatives (duals).
pub fn defect<D: Dynamics<NX, NU>, S: Scalar, const NX: usize, const NU: usize>(
    robot: &D,
    v: &[S],
    intervals: usize,
) -> [S; NX] {
    let arr_x = |o: usize| -> [S; NX] { core::array::from_fn(|i| v[o + i]) };
    let arr_u = |o: usize| -> [S; NU] { core::array::from_fn(|i| v[o + i]) };
    let xk = arr_x(0);
    let xk1 = arr_x(NX);
    let uk = arr_u(2 * NX);
    let uk1 = arr_u(2 * NX + NU);
    let um = arr_u(2 * NX + 2 * NU);
    let tf = v[2 * NX + 3 * NU];
    let h = tf / c::<S>(intervals as f64);
    let fk = robot.derivative(&xk, &uk);
    let fk1 = robot.derivative(&xk1, &uk1);
    let half: S = c(0.5);
    let eighth: S = c(0.125);
    let sixth: S = c(1.0 / 6.0);
    let four: S = c(4.0);
    let xm: [S; NX] =
        core::array::from_fn(|i| half * (xk[i] + xk1[i]) + eighth * h * (fk[i] - fk1[i]));
    let fm = robot.derivative(&xm, &um);
    core::array::from_fn(|i| xk1[i] - xk[i] - sixth * h * (fk[i] + four * fm[i] + fk1[i]))
}

/// Defect and its exact Jacobian (row-major `NX x local_len`) by forward-mode
/// dual numbers, one pass per local variable.
pub fn defect_jacobian<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    v: &[f64],
    intervals: usize,
) -> ([f64; NX], Vec<f64>) {
    let l = v.len();
    let value = defect::<D, f64, NX, NU>(robot, v, intervals);
    let mut jac = vec![0.0; NX * l];
    let mut dv: Vec<Dual64> = v.iter().map(|&x| Dual64::new(x, 0.0)).collect();
    for j in 0..l {
        dv[j].eps = 1.0;
        let d = defect::<D, Dual64, NX, NU>(robot, &dv, intervals);
        for i in 0..NX {
            jac[i * l + j] = d[i].eps;
        }
        dv[j].eps = 0.0;
    }
    (value, jac)
}

/// Gather interval `k`'s local variables from a trajectory.
pub fn gather<const NX: usize, const NU: usize>(t: &Trajectory<NX, NU>, k: usize) -> Vec<f64> {
    let mut v = Vec::with_capacity(local_len(NX, NU));
    v.extend_from_slice(&t.x[k]);
    v.extend_from_slice(&t.x[k + 1]);
    v.extend_from_slice(&t.u[k]);
    v.extend_from_slice(&t.u[k + 1]);
    v.extend_from_slice(&t.um[k]);
    v.push(t.tf);
    v
}

/// Every defect component of every interval.
fn defects<'t, D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &'t D,
    t: &'t Trajectory<NX, NU>,
) -> impl Iterator<Item = f64> + 't {
    let n = t.nodes() - 1;
    (0..n).flat_map(move |k| defect::<D, f64, NX, NU>(robot, &gather(t, k), n))
}

/// Largest absolute defect over all intervals.
pub fn max_defect<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    t: &Trajectory<NX, NU>,
) -> f64 {
    defects(robot, t).fold(0.0, |m, d| m.max(d.abs()))
}

/// Sum of absolute defects (the penalty's nonlinear counterpart).
pub fn l1_defect<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    t: &Trajectory<NX, NU>,
) -> f64 {
    defects(robot, t).map(f64::abs).sum()
}

/// Integrate the transcribed controls (quadratic per interval) with RK4,
/// `sub` steps per interval, from the first node; returns the visited states.
pub fn reintegrate<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    t: &Trajectory<NX, NU>,
    sub: usize,
) -> Vec<[f64; NX]> {
    let n = t.nodes() - 1;
    let h = t.tf / (n * sub) as f64;
    let mut x = t.x[0];
    let mut out = vec![x];
    for j in 0..n * sub {
        // RK4 with the control sampled at the step's midpoint: second-order
        // accurate for the smooth quadratic control of each interval.
        let u = t.control_at((j as f64 + 0.5) * h);
        x = rk4_step(robot, &x, &u, h);
        out.push(x);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use s3f_core::robot::{Dubins, Quadrotor, Trailer};

    fn check_fd<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(robot: D, v: Vec<f64>) {
        let n = 7;
        let (_, jac) = defect_jacobian(&robot, &v, n);
        let l = v.len();
        for j in 0..l {
            let eps = 1e-6;
            let mut a = v.clone();
            let mut b = v.clone();
            a[j] += eps;
            b[j] -= eps;
            let da = defect::<D, f64, NX, NU>(&robot, &a, n);
            let db = defect::<D, f64, NX, NU>(&robot, &b, n);
            for i in 0..NX {
                let fd = (da[i] - db[i]) / (2.0 * eps);
                let ex = jac[i * l + j];
                assert!(
                    (fd - ex).abs() <= 1e-6 * (1.0 + ex.abs()),
                    "d{i}/dv{j}: fd {fd} vs exact {ex}"
                );
            }
        }
    }

    #[test]
    fn jacobians_match_finite_differences() {
        check_fd(
            Dubins::default(),
            vec![
                0.1, 0.2, 0.3, 1.0, 0.4, 0.3, 0.5, 1.2, 0.3, -0.2, 0.5, 0.1, -0.4, 0.6, 2.5,
            ],
        );
        check_fd(
            Trailer::default(),
            vec![
                0.1, 0.2, 0.3, 0.7, 0.2, 0.4, 0.3, 0.5, 0.8, 0.25, 0.3, -0.1, 0.5, 0.1, -0.2, 0.05,
                3.0,
            ],
        );
        let mut v: Vec<f64> = (0..24).map(|i| 0.05 * (i as f64) - 0.3).collect();
        v.extend([
            3.0, 2.9, 3.1, 2.8, 2.95, 3.05, 2.9, 3.0, 3.2, 2.7, 3.0, 2.9, 1.5,
        ]);
        check_fd(Quadrotor::default(), v);
    }

    #[test]
    fn exact_trajectory_has_tiny_defects() {
        // Constant acceleration from rest: the HS defect is exact for quadratics.
        let d = Dubins::default();
        let n = 11;
        let tf = 2.0;
        let x: Vec<[f64; 4]> = (0..n)
            .map(|k| {
                let t = tf * k as f64 / (n - 1) as f64;
                [0.5 * t * t, 0.0, 0.0, t]
            })
            .collect();
        let t = Trajectory {
            x,
            u: vec![[1.0, 0.0]; n],
            um: vec![[1.0, 0.0]; n - 1],
            tf,
        };
        assert!(max_defect(&d, &t) < 1e-12);
        let r = reintegrate(&d, &t, 4);
        assert!((r.last().unwrap()[0] - 2.0).abs() < 1e-9);
    }
}
