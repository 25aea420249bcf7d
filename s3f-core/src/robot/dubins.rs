use super::bound::{ground_time, Slack};
use super::{sin_cos, DimKind, Dynamics, Footprint, Frame, Scalar, Symmetry};
use crate::Real;
use core::f32::consts::PI;

/// Dubins car with acceleration (paper, "Robot Kinodynamics"):
/// `X = [x, y, theta, v]`, `U = [a, k]`,
/// `xdot = v cos theta, ydot = v sin theta, thetadot = v k, vdot = a`.
///
/// Bounds (supplementary material): x, y in [-5, 5] m, theta on the circle,
/// v in [-3, 3] m/s, a in [-1, 1] m/s^2, k in [-1, 1] 1/m (1 m minimum
/// turning radius). Footprint: a disc of 0.15 m at (x, y).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dubins {
    /// Footprint disc radius in metres.
    pub radius: Real,
}

impl Default for Dubins {
    fn default() -> Self {
        Self { radius: 0.15 }
    }
}

impl Dynamics<4, 2> for Dubins {
    const NAME: &'static str = "dubins";
    const STATE_NAMES: [&'static str; 4] = ["x", "y", "theta", "v"];
    const CONTROL_NAMES: [&'static str; 2] = ["a", "k"];
    const KINDS: [DimKind; 4] = [
        DimKind::Position,
        DimKind::Position,
        DimKind::Angle { wrap: true },
        DimKind::Velocity,
    ];
    const FRAME: Option<Frame> = Some(Frame::Planar {
        position: [0, 1],
        heading: 2,
        speed: 3,
        trailer: None,
    });
    const SYMMETRIES: &'static [Symmetry<4, 2>] = &[
        Symmetry::signs("mirror", [1.0, -1.0, -1.0, 1.0], [1.0, -1.0], false),
        Symmetry::signs("reverse", [1.0, 1.0, 1.0, -1.0], [1.0, 1.0], true),
        Symmetry::signs("mirror-reverse", [1.0, -1.0, -1.0, -1.0], [1.0, -1.0], true),
    ];

    fn derivative<S: Scalar>(&self, x: &[S; 4], u: &[S; 2]) -> [S; 4] {
        let (th, v) = (x[2], x[3]);
        let (s, c) = sin_cos(th);
        [v * c, v * s, v * u[1], u[0]]
    }

    fn state_bounds(&self) -> [(Real, Real); 4] {
        [(-5.0, 5.0), (-5.0, 5.0), (-PI, PI), (-3.0, 3.0)]
    }

    fn control_bounds(&self) -> [(Real, Real); 2] {
        [(-1.0, 1.0), (-1.0, 1.0)]
    }

    fn rest_state(&self, x: Real, y: Real, heading: Real) -> [Real; 4] {
        [x, y, heading, 0.0]
    }

    fn footprint(&self, x: &[Real; 4]) -> Footprint {
        Footprint::Discs {
            centers: [[x[0], x[1]], [0.0, 0.0]],
            count: 1,
            radius: self.radius,
        }
    }

    /// The centre moves at `v` along the heading and turns at `v k`, so its
    /// acceleration is `a` along the heading and `v^2 k` across it (exactly
    /// `sqrt(a^2 + v^4 k^2)`); `v` is linear in time under constant `a`, so
    /// its largest magnitude over the sub-step is at one of the ends.
    fn footprint_accel_bound(&self, x0: &[Real; 4], x1: &[Real; 4], u: &[Real; 2]) -> Real {
        let v = x0[3].abs().max(x1[3].abs());
        let turn = v * v * u[1];
        crate::float::sqrt(u[0] * u[0] + turn * turn)
    }

    fn metric_weights(&self) -> [Real; 4] {
        [1.0, 1.0, 0.5, 0.5]
    }

    /// The path is at least the straight line and at least the heading
    /// change at the least turning radius (`|theta'| = |v k| <= |v| k_max`),
    /// driven with `|v| <= 3` m/s and `|a| <= 1` m/s^2.
    fn min_time_bound(&self, a: &[Real; 4], b: &[Real; 4], slack: Slack) -> Real {
        let v_max = self.state_bounds()[3].1;
        let [(_, a_max), (_, k_max)] = self.control_bounds();
        // In single precision (libm's `hypotf` sums in double precision,
        // software on a Cortex-M4F: 452 instructions against 10).
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let dist = crate::float::sqrt(dx * dx + dy * dy);
        let turn = crate::space::wrap_angle(b[2] - a[2]);
        ground_time(
            dist,
            &[(turn, 1.0 / k_max)],
            a[3],
            b[3],
            v_max,
            a_max,
            slack,
        )
    }
}
