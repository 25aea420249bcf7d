use super::{c, DimKind, Dynamics, Footprint, Scalar, Symmetry};
use crate::Real;
use core::f32::consts::PI;

/// Tractor trailer (paper, "Robot Kinodynamics"): `X = [x, y, theta, v, alpha]`,
/// `U = [a, phi]`, `xdot = v cos theta, ydot = v sin theta,
/// thetadot = (v / L) tan phi, vdot = a, alphadot = (v / D) sin(theta - alpha)`.
///
/// L = 0.25 m, D = 0.5 m; v in [-1, 1] m/s, a in [-1, 1] m/s^2,
/// phi in [atan(-L), atan(L)] (as the supplementary material writes it);
/// theta and alpha on the circle. Footprint: a 0.15 m disc at the tractor and
/// one at the trailer, `(x - D cos alpha, y - D sin alpha)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trailer {
    /// Tractor wheelbase L in metres.
    pub wheelbase: Real,
    /// Hitch length D in metres.
    pub hitch: Real,
    /// Radius of each footprint disc in metres.
    pub radius: Real,
}

impl Default for Trailer {
    fn default() -> Self {
        Self {
            wheelbase: 0.25,
            hitch: 0.5,
            radius: 0.15,
        }
    }
}

impl Dynamics<5, 2> for Trailer {
    const NAME: &'static str = "trailer";
    const STATE_NAMES: [&'static str; 5] = ["x", "y", "theta", "v", "alpha"];
    const CONTROL_NAMES: [&'static str; 2] = ["a", "phi"];
    const KINDS: [DimKind; 5] = [
        DimKind::Position,
        DimKind::Position,
        DimKind::Angle { wrap: true },
        DimKind::Velocity,
        DimKind::Angle { wrap: true },
    ];
    const SYMMETRIES: &'static [Symmetry<5, 2>] = &[
        Symmetry::signs("mirror", [1.0, -1.0, -1.0, 1.0, -1.0], [1.0, -1.0], false),
        Symmetry::signs("reverse", [1.0, 1.0, 1.0, -1.0, 1.0], [1.0, 1.0], true),
        Symmetry::signs(
            "mirror-reverse",
            [1.0, -1.0, -1.0, -1.0, -1.0],
            [1.0, -1.0],
            true,
        ),
    ];

    fn derivative<S: Scalar>(&self, x: &[S; 5], u: &[S; 2]) -> [S; 5] {
        let l: S = c(self.wheelbase as f64);
        let d: S = c(self.hitch as f64);
        let (th, v, al) = (x[2], x[3], x[4]);
        [
            v * th.cos(),
            v * th.sin(),
            v / l * u[1].tan(),
            u[0],
            v / d * (th - al).sin(),
        ]
    }

    fn state_bounds(&self) -> [(Real, Real); 5] {
        [(-5.0, 5.0), (-5.0, 5.0), (-PI, PI), (-1.0, 1.0), (-PI, PI)]
    }

    fn control_bounds(&self) -> [(Real, Real); 2] {
        let p = libm::atanf(self.wheelbase);
        [(-1.0, 1.0), (-p, p)]
    }

    fn footprint(&self, x: &[Real; 5]) -> Footprint {
        let (s, co) = libm::sincosf(x[4]);
        Footprint::Discs {
            centers: [
                [x[0], x[1]],
                [x[0] - self.hitch * co, x[1] - self.hitch * s],
            ],
            count: 2,
            radius: self.radius,
        }
    }

    fn metric_weights(&self) -> [Real; 5] {
        [1.0, 1.0, 0.5, 0.5, 0.5]
    }
}
