use super::symmetry::identity;
use super::{c, DimKind, Dynamics, Footprint, Scalar, Symmetry};
use crate::rng::Rng;
use crate::Real;
use core::f32::consts::{FRAC_PI_2, PI};

/// Quadrotor (paper, "Robot Kinodynamics"):
/// `X = [x, y, z, xd, yd, zd, theta, phi, gamma, thetad, phid, gammad]`
/// (pitch, roll, yaw and their rates), `U = [t1, t2, t3, t4]` motor thrusts.
///
/// With `S = t1 + t2 + t3 + t4` and `J = 2 w r^2 / 5`:
/// ```text
/// xdd = (cos th sin ph cos ga + sin th sin ga) S / w
/// ydd = (cos th sin ph sin ga - sin th cos ga) S / w
/// zdd = (cos th cos ph) S / w - g
/// thdd = (L (t1 - t3) - 2 w L^2 phd gad) / (J + 2 w L^2)
/// phdd = (L (t2 - t4) + 2 w L^2 thd gad) / (J + 2 w L^2)
/// gadd = b (t1 - t2 + t3 - t4) / (J + 4 w L^2)
/// ```
/// **Deviation from the paper:** its z equation omits gravity, but its thrust
/// bounds, [1.994, 10.095] N per motor, only make sense with it (hover needs
/// w g / 4 = 2.943 N per motor), so `- g` is included here.
///
/// w = 1.2 kg, L = 0.3 m, r = 0.1 m, b = 0.0245, g = 9.81 m/s^2. Bounds as in
/// the supplementary material: x, y in [-5, 5], z in [0, 5] m; xd, yd in
/// [-3, 3], zd in [-1, 1] m/s; pitch and roll in [-pi/2, pi/2], yaw on the
/// circle; pitch and roll rates in [-pi, pi], yaw rate in [-pi/2, pi/2] rad/s.
/// Footprint: a sphere of 0.15 m at (x, y, z).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Quadrotor {
    /// Mass w in kg (the paper calls it weight).
    pub mass: Real,
    /// Arm length L in metres.
    pub arm: Real,
    /// Radius r of the central sphere for the inertia, in metres.
    pub body_radius: Real,
    /// Yaw torque coefficient b.
    pub yaw_coeff: Real,
    /// Gravitational acceleration g in m/s^2.
    pub gravity: Real,
    /// Footprint sphere radius in metres.
    pub radius: Real,
}

impl Default for Quadrotor {
    fn default() -> Self {
        Self {
            mass: 1.2,
            arm: 0.3,
            body_radius: 0.1,
            yaw_coeff: 0.0245,
            gravity: 9.81,
            radius: 0.15,
        }
    }
}

impl Quadrotor {
    /// Thrust per motor that holds hover: `w g / 4`.
    pub fn hover_thrust(&self) -> Real {
        self.mass * self.gravity / 4.0
    }
}

/// Yaw plus half a turn.
const HALF_TURN: [Real; 12] = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, PI, 0.0, 0.0, 0.0];

impl Dynamics<12, 4> for Quadrotor {
    const NAME: &'static str = "quadrotor";
    const STATE_NAMES: [&'static str; 12] = [
        "x", "y", "z", "xd", "yd", "zd", "theta", "phi", "gamma", "thetad", "phid", "gammad",
    ];
    const CONTROL_NAMES: [&'static str; 4] = ["t1", "t2", "t3", "t4"];
    const KINDS: [DimKind; 12] = [
        DimKind::Position,
        DimKind::Position,
        DimKind::Position,
        DimKind::Velocity,
        DimKind::Velocity,
        DimKind::Velocity,
        DimKind::Angle { wrap: false },
        DimKind::Angle { wrap: false },
        DimKind::Angle { wrap: true },
        DimKind::Rate,
        DimKind::Rate,
        DimKind::Rate,
    ];
    const SYMMETRIES: &'static [Symmetry<12, 4>] = &[
        Symmetry {
            name: "half-turn",
            state_src: identity(),
            state_sign: [
                1.0, 1.0, 1.0, 1.0, 1.0, 1.0, -1.0, -1.0, 1.0, -1.0, -1.0, 1.0,
            ],
            state_offset: HALF_TURN,
            control_src: [2, 3, 0, 1],
            control_sign: [1.0; 4],
            reverses_time: false,
        },
        Symmetry::signs(
            "reverse",
            [
                1.0, 1.0, 1.0, -1.0, -1.0, -1.0, 1.0, 1.0, 1.0, -1.0, -1.0, -1.0,
            ],
            [1.0; 4],
            true,
        ),
        Symmetry {
            name: "half-turn-reverse",
            state_src: identity(),
            state_sign: [
                1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0, -1.0, 1.0, 1.0, 1.0, -1.0,
            ],
            state_offset: HALF_TURN,
            control_src: [2, 3, 0, 1],
            control_sign: [1.0; 4],
            reverses_time: true,
        },
    ];

    fn derivative<S: Scalar>(&self, x: &[S; 12], u: &[S; 4]) -> [S; 12] {
        let w: S = c(self.mass as f64);
        let l: S = c(self.arm as f64);
        let r: S = c(self.body_radius as f64);
        let b: S = c(self.yaw_coeff as f64);
        let g: S = c(self.gravity as f64);
        let two: S = c(2.0);
        let four: S = c(4.0);
        let five: S = c(5.0);
        let (th, ph, ga) = (x[6], x[7], x[8]);
        let (thd, phd, gad) = (x[9], x[10], x[11]);
        let s = u[0] + u[1] + u[2] + u[3];
        let (sth, cth) = (th.sin(), th.cos());
        let (sph, cph) = (ph.sin(), ph.cos());
        let (sga, cga) = (ga.sin(), ga.cos());
        let j = two * w * r * r / five;
        let wl2 = w * l * l;
        [
            x[3],
            x[4],
            x[5],
            (cth * sph * cga + sth * sga) * s / w,
            (cth * sph * sga - sth * cga) * s / w,
            cth * cph * s / w - g,
            thd,
            phd,
            gad,
            (l * (u[0] - u[2]) - two * wl2 * phd * gad) / (j + two * wl2),
            (l * (u[1] - u[3]) + two * wl2 * thd * gad) / (j + two * wl2),
            b * (u[0] - u[1] + u[2] - u[3]) / (j + four * wl2),
        ]
    }

    fn state_bounds(&self) -> [(Real, Real); 12] {
        [
            (-5.0, 5.0),
            (-5.0, 5.0),
            (0.0, 5.0),
            (-3.0, 3.0),
            (-3.0, 3.0),
            (-1.0, 1.0),
            (-FRAC_PI_2, FRAC_PI_2),
            (-FRAC_PI_2, FRAC_PI_2),
            (-PI, PI),
            (-PI, PI),
            (-PI, PI),
            (-FRAC_PI_2, FRAC_PI_2),
        ]
    }

    fn control_bounds(&self) -> [(Real, Real); 4] {
        [(1.994, 10.095); 4]
    }

    fn footprint(&self, x: &[Real; 12]) -> Footprint {
        Footprint::Sphere {
            center: [x[0], x[1], x[2]],
            radius: self.radius,
        }
    }

    fn metric_weights(&self) -> [Real; 12] {
        [
            1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.25, 0.25, 0.25,
        ]
    }

    fn hold_control(&self) -> [Real; 4] {
        [self.hover_thrust(); 4]
    }

    /// Thrusts around hover: uniform thrusts average 24 N against the 11.8 N
    /// that hovers, so most uniform propagations climb out of the bounds
    /// (FINDINGS.md). Hover plus a shared N(0, 0.6 N) and a per-motor
    /// N(0, 0.15 N) term, clamped to the bounds.
    fn sample_control(&self, rng: &mut Rng) -> [Real; 4] {
        let h = self.hover_thrust();
        let shared = 0.6 * rng.normal();
        let mut u = [0.0; 4];
        for ui in &mut u {
            *ui = (h + shared + 0.15 * rng.normal()).clamp(1.994, 10.095);
        }
        u
    }
}
