use super::bound::{ground_time, Slack};
use super::{c, sin_cos, DimKind, Dynamics, Footprint, Frame, Scalar, Symmetry};
use crate::rng::Rng;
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
    const FRAME: Option<Frame> = Some(Frame::Planar {
        position: [0, 1],
        heading: 2,
        speed: 3,
        trailer: Some(4),
    });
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
        let (s, co) = sin_cos(th);
        [
            v * co,
            v * s,
            v / l * u[1].tan(),
            u[0],
            v / d * sin_cos(th - al).0,
        ]
    }

    fn state_bounds(&self) -> [(Real, Real); 5] {
        [(-5.0, 5.0), (-5.0, 5.0), (-PI, PI), (-1.0, 1.0), (-PI, PI)]
    }

    fn control_bounds(&self) -> [(Real, Real); 2] {
        let p = libm::atanf(self.wheelbase);
        [(-1.0, 1.0), (-p, p)]
    }

    fn rest_state(&self, x: Real, y: Real, heading: Real) -> [Real; 5] {
        [x, y, heading, 0.0, heading]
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

    /// With `b = theta - alpha`, the tractor's centre accelerates by `a` along
    /// its heading and `v^2 tan(phi) / L` across it. The trailer's centre
    /// moves at `v cos b` along `alpha` (the hitch term cancels the sideways
    /// part), so its acceleration is `a cos b - v sin b * db/dt` along `alpha`,
    /// with `db/dt = v tan(phi) / L - v sin(b) / D`, and `v^2 cos b sin b / D`
    /// across it: at most `|a| + v^2 (|tan phi| / L + 1 / D)` and `v^2 / (2 D)`.
    /// `v` is linear in time, so its largest magnitude is at an end.
    fn footprint_accel_bound(&self, x0: &[Real; 5], x1: &[Real; 5], u: &[Real; 2]) -> Real {
        let v = x0[3].abs().max(x1[3].abs());
        let turn = libm::tanf(u[1]).abs() / self.wheelbase;
        let hypot = |a: Real, b: Real| libm::sqrtf(a * a + b * b);
        let tractor = hypot(u[0], v * v * turn);
        let trailer = hypot(
            u[0].abs() + v * v * (turn + 1.0 / self.hitch),
            v * v / (2.0 * self.hitch),
        );
        tractor.max(trailer)
    }

    fn metric_weights(&self) -> [Real; 5] {
        [1.0, 1.0, 0.5, 0.5, 0.5]
    }

    /// The path is at least the straight line, the tractor's heading change
    /// at its least turning radius (`|theta'| <= |v| tan(phi_max) / L`) and
    /// the trailer's at the hitch length (`|alpha'| <= |v| / D`), driven
    /// with `|v| <= 1` m/s and `|a| <= 1` m/s^2.
    fn min_time_bound(&self, a: &[Real; 5], b: &[Real; 5], slack: Slack) -> Real {
        let v_max = self.state_bounds()[3].1;
        let [(_, a_max), (_, phi_max)] = self.control_bounds();
        let r_min = self.wheelbase / libm::tanf(phi_max);
        let dist = libm::hypotf(b[0] - a[0], b[1] - a[1]);
        let wrap = crate::space::wrap_angle;
        let turns = [(wrap(b[2] - a[2]), r_min), (wrap(b[4] - a[4]), self.hitch)];
        ground_time(dist, &turns, a[3], b[3], v_max, a_max, slack)
    }

    /// Targets with the trailer within a quarter turn of the tractor's
    /// heading (position, heading and speed uniform).
    ///
    /// Why: uniform states put the hitch anywhere on the circle, mostly
    /// jackknifed; the trailer's heading only follows the tractor's at
    /// `v sin(theta - alpha) / D`, so such targets take long manoeuvres and
    /// a planner's steers toward them rarely end near them (S3F-RRT* kept
    /// about 14 % of its iterations on the benchmark problems).
    fn sample_state(&self, rng: &mut Rng) -> [Real; 5] {
        let th = rng.uniform(-PI, PI);
        let al = crate::space::wrap_angle(th + rng.uniform(-0.25 * PI, 0.25 * PI));
        let (x, y) = (rng.uniform(-5.0, 5.0), rng.uniform(-5.0, 5.0));
        [x, y, th, rng.uniform(-1.0, 1.0), al]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::space::{in_bounds, wrap_angle};

    #[test]
    fn planner_targets_keep_the_hitch_within_a_quarter_turn() {
        let t = Trailer::default();
        let mut rng = Rng::new(4);
        let (mut hmin, mut hmax) = (0.0 as Real, 0.0 as Real);
        for _ in 0..2000 {
            let x = t.sample_state(&mut rng);
            assert!(in_bounds(&t, &x) && x[4] < PI, "{x:?}");
            let h = wrap_angle(x[2] - x[4]);
            assert!(h.abs() <= 0.25 * PI + 1e-5, "{x:?}");
            (hmin, hmax) = (hmin.min(h), hmax.max(h));
        }
        assert!(hmin < -0.7 && hmax > 0.7, "{hmin} {hmax}");
    }
}
