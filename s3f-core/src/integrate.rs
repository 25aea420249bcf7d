//! Propagation: classic RK4 with the control held constant over each step.

use crate::robot::{c, Dynamics, Scalar};
use crate::Real;

/// One RK4 step of length `h` under constant control `u`, in any scalar.
pub fn rk4_step<D, S, const NX: usize, const NU: usize>(
    robot: &D,
    x: &[S; NX],
    u: &[S; NU],
    h: S,
) -> [S; NX]
where
    D: Dynamics<NX, NU>,
    S: Scalar,
{
    let half: S = c(0.5);
    let sixth: S = c(1.0 / 6.0);
    let two: S = c(2.0);
    let k1 = robot.derivative(x, u);
    let k2 = robot.derivative(&axpy(x, half * h, &k1), u);
    let k3 = robot.derivative(&axpy(x, half * h, &k2), u);
    let k4 = robot.derivative(&axpy(x, h, &k3), u);
    let mut out = *x;
    for i in 0..NX {
        out[i] = x[i] + h * sixth * (k1[i] + two * (k2[i] + k3[i]) + k4[i]);
    }
    out
}

#[inline]
fn axpy<S: Scalar, const N: usize>(x: &[S; N], a: S, d: &[S; N]) -> [S; N] {
    let mut out = *x;
    for i in 0..N {
        out[i] = x[i] + a * d[i];
    }
    out
}

/// How the planners integrate: one control step lasts `tau` seconds and is
/// split into `substeps` RK4 steps. Trajectories are bounds-checked at the
/// end of every RK4 sub-step and collision-checked through it, continuously
/// (see [`crate::collision`]).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Propagator {
    /// Duration of one control step in seconds.
    pub tau: Real,
    /// RK4 sub-steps per control step (the collision check sweeps each one).
    pub substeps: u16,
}

impl Default for Propagator {
    /// 0.05 s steps (the step of the OMPL 1.5.2 SST/RRT reference runs) in two RK4
    /// sub-steps: checks every 0.025 s, i.e. every 7.5 cm at 3 m/s.
    fn default() -> Self {
        Self {
            tau: 0.05,
            substeps: 2,
        }
    }
}

impl Propagator {
    /// Refuse a non-positive or non-finite step, or zero sub-steps.
    pub fn validate(&self) -> Result<(), crate::Error> {
        if !(self.tau.is_finite() && self.tau > 0.0) {
            return Err(crate::Error::InvalidSetting("tau"));
        }
        if self.substeps == 0 {
            return Err(crate::Error::InvalidSetting("substeps"));
        }
        Ok(())
    }

    /// Length of one RK4 sub-step.
    pub fn h(&self) -> Real {
        self.tau / self.substeps as Real
    }

    /// Integrate `steps` control steps from `x` without any checks (angles
    /// are left unwrapped).
    pub fn propagate<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
        &self,
        robot: &D,
        x: &[Real; NX],
        u: &[Real; NU],
        steps: u32,
    ) -> [Real; NX] {
        let h = self.h();
        let mut s = *x;
        for _ in 0..steps * self.substeps as u32 {
            s = rk4_step(robot, &s, u, h);
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{Dubins, Quadrotor, Trailer};

    #[test]
    fn dubins_straight_line_at_constant_speed() {
        let p = Propagator::default();
        let x = p.propagate(&Dubins::default(), &[0.0, 0.0, 0.0, 2.0], &[0.0, 0.0], 40);
        // 40 steps of 0.05 s at 2 m/s: 4 m along x.
        assert!((x[0] - 4.0).abs() < 1e-4 && x[1].abs() < 1e-5, "{x:?}");
        assert!(x[2].abs() < 1e-6 && (x[3] - 2.0).abs() < 1e-6);
    }

    #[test]
    fn dubins_circle_at_constant_curvature() {
        // v = 1, k = 1: unit circle centred at (0, 1); a full turn takes 2 pi s.
        let p = Propagator {
            tau: core::f32::consts::PI / 50.0,
            substeps: 4,
        };
        let d = Dubins::default();
        let quarter = p.propagate(&d, &[0.0, 0.0, 0.0, 1.0], &[0.0, 1.0], 25);
        assert!((quarter[0] - 1.0).abs() < 1e-4 && (quarter[1] - 1.0).abs() < 1e-4);
        let full = p.propagate(&d, &[0.0, 0.0, 0.0, 1.0], &[0.0, 1.0], 100);
        assert!(full[0].abs() < 1e-4 && full[1].abs() < 1e-4, "{full:?}");
        assert!((full[2] - 2.0 * core::f32::consts::PI).abs() < 1e-4);
    }

    #[test]
    fn dubins_acceleration_from_rest() {
        // a = 1 for 2 s: v = 2, x = 2.
        let x = Propagator::default().propagate(&Dubins::default(), &[0.0; 4], &[1.0, 0.0], 40);
        assert!((x[0] - 2.0).abs() < 1e-4 && (x[3] - 2.0).abs() < 1e-5);
    }

    #[test]
    fn trailer_straight_keeps_trailer_aligned() {
        let x = Propagator::default().propagate(
            &Trailer::default(),
            &[0.0, 0.0, 0.0, 1.0, 0.0],
            &[0.0, 0.0],
            20,
        );
        assert!((x[0] - 1.0).abs() < 1e-4 && x[4].abs() < 1e-6);
    }

    #[test]
    fn trailer_follows_the_tractor_heading() {
        // Trailer angle relaxes toward the tractor heading: alphadot = v/D sin(theta - alpha).
        let x = Propagator::default().propagate(
            &Trailer::default(),
            &[0.0, 0.0, 0.5, 1.0, 0.0],
            &[0.0, 0.0],
            100,
        );
        // tan(alpha_err/2) decays like exp(-t v / D): after 5 s, about e^-10.
        assert!((x[4] - 0.5).abs() < 1e-3, "{x:?}");
    }

    #[test]
    fn quadrotor_hover_stays_put() {
        let q = Quadrotor::default();
        let h = q.hover_thrust();
        let mut x0 = [0.0; 12];
        x0[2] = 2.0;
        let x = Propagator::default().propagate(&q, &x0, &[h; 4], 200);
        for (i, (a, b)) in x.iter().zip(x0).enumerate() {
            assert!((a - b).abs() < 1e-4, "dim {i}: {a} vs {b}");
        }
    }

    #[test]
    fn quadrotor_differential_thrust_pitches() {
        let q = Quadrotor::default();
        let h = q.hover_thrust();
        let mut x0 = [0.0; 12];
        x0[2] = 2.0;
        let x = Propagator::default().propagate(&q, &x0, &[h + 0.1, h, h - 0.1, h], 4);
        assert!(x[9] > 0.0 && x[6] > 0.0, "t1 > t3 raises pitch rate: {x:?}");
        assert!(x[10].abs() < 1e-6 && x[11].abs() < 1e-6);
    }

    #[test]
    fn works_in_f64_too() {
        let x = rk4_step(
            &Dubins::default(),
            &[0.0f64, 0.0, 0.0, 1.0],
            &[0.0, 0.0],
            0.5,
        );
        assert!((x[0] - 0.5).abs() < 1e-12);
    }
}
