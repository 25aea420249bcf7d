use super::bound::{double_integrator_time, Slack};
use super::symmetry::identity;
use super::{c, DimKind, Dynamics, Footprint, Frame, Scalar, Symmetry};
use crate::rng::Rng;
use crate::space::wrap_angle;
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

/// The index of the yaw in the state.
const YAW: usize = 8;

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
    const FRAME: Option<Frame> = Some(Frame::Spatial {
        position: [0, 1, 2],
        velocity: [3, 4, 5],
        yaw: YAW,
        tilt: [6, 7],
        rates: [9, 10, 11],
    });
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

    fn rest_state(&self, x: Real, y: Real, heading: Real) -> [Real; 12] {
        let mut s = [0.0; 12];
        (s[0], s[1], s[2], s[8]) = (x, y, 1.5, heading);
        s
    }

    fn footprint(&self, x: &[Real; 12]) -> Footprint {
        Footprint::Sphere {
            center: [x[0], x[1], x[2]],
            radius: self.radius,
        }
    }

    /// The centre's acceleration is the thrust `S / w` along the body axis
    /// minus gravity, whatever the attitude: at most `|S| / w + g`, with the
    /// collective `S` fixed by the held control.
    fn footprint_accel_bound(&self, _x0: &[Real; 12], _x1: &[Real; 12], u: &[Real; 4]) -> Real {
        (u[0] + u[1] + u[2] + u[3]).abs() / self.mass + self.gravity.abs()
    }

    fn metric_weights(&self) -> [Real; 12] {
        [
            1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.25, 0.25, 0.25,
        ]
    }

    /// The goal with its yaw error from `x` limited to `limit` radians
    /// (the yaw carrot): the yaw `x`'s plus the wrapped error clamped to
    /// ±`limit`, the rest of the goal as it is. The policy's data turns by
    /// at most pi/2 (yaw within pi/4 at each end), so beyond that it is
    /// shown a goal it learned to turn toward, which moves with the robot
    /// and meets the real goal once the error falls within `limit`.
    fn limit_goal(&self, x: &[Real; 12], g: &[Real; 12], limit: Real) -> [Real; 12] {
        let e = wrap_angle(g[YAW] - x[YAW]);
        // Comparisons, not `clamp`: a NaN limit or error leaves the goal
        // as it is instead of panicking.
        let limited = if e > limit {
            limit
        } else if e < -limit {
            -limit
        } else {
            return *g;
        };
        let mut seen = *g;
        seen[YAW] = wrap_angle(x[YAW] + limited);
        seen
    }

    /// Each axis on its own, a double integrator: the thrust tilts the
    /// body axis, so a horizontal acceleration is at most `S_max / w`, and
    /// a vertical one at most `S_max / w - g` up and `g` down (the thrust
    /// never pulls); speeds within the state bounds. Pitch, roll and yaw
    /// turn no faster than their rate bounds. The largest of these.
    fn min_time_bound(&self, a: &[Real; 12], b: &[Real; 12], slack: Slack) -> Real {
        let sb = self.state_bounds();
        let thrust: Real = self.control_bounds().iter().map(|c| c.1).sum();
        let up = thrust / self.mass;
        let accel = [up, up, (up - self.gravity).max(self.gravity)];
        let mut t: Real = 0.0;
        for (i, a_max) in accel.into_iter().enumerate() {
            let d = b[i] - a[i];
            let dir = if d < 0.0 { -1.0 } else { 1.0 };
            let v_max = sb[3 + i].1;
            let v1 = (!slack.free_velocity).then_some(dir * b[3 + i]);
            let ti =
                double_integrator_time(d.abs() - slack.position, dir * a[3 + i], v1, v_max, a_max);
            t = t.max(ti);
        }
        for (i, wraps) in [(6, false), (7, false), (8, true)] {
            let d = b[i] - a[i];
            let d = if wraps {
                crate::space::wrap_angle(d)
            } else {
                d
            };
            t = t.max((d.abs() - slack.angle).max(0.0) / sb[i + 3].1);
        }
        t
    }

    fn hold_control(&self) -> [Real; 4] {
        [self.hover_thrust(); 4]
    }

    /// Stop and level: a cascade of a horizontal velocity loop (decelerate
    /// at up to 3 m/s^2 through roll and pitch set points from the
    /// small-angle inverse of the translational dynamics, tilt within
    /// 0.35 rad), a critically damped attitude loop, a climb-rate loop on
    /// the collective thrust (tilt-compensated), weak yaw-rate damping (yaw
    /// authority is small: b = 0.0245), and the inverse of the motor mixing,
    /// clamped to the thrust bounds.
    ///
    /// Why this backup: the policy flies time-optimal connections at the
    /// 3 m/s bound tilted, where even minimum thrust keeps accelerating and
    /// levelling takes several steps (measured: 402 of 600 rollouts left the
    /// velocity bounds with the one-step projection alone).
    fn recovery(&self, x: &[Real; 12]) -> Option<[Real; 4]> {
        let (w, l, g) = (self.mass, self.arm, self.gravity);
        let (th, ph, ga) = (x[6], x[7], x[8]);
        let (thd, phd, gad) = (x[9], x[10], x[11]);
        // Horizontal deceleration, limited in magnitude.
        let (mut ax, mut ay) = (-2.0 * x[3], -2.0 * x[4]);
        let a = libm::sqrtf(ax * ax + ay * ay);
        if a > 3.0 {
            ax *= 3.0 / a;
            ay *= 3.0 / a;
        }
        let (sga, cga) = libm::sincosf(ga);
        let tilt = 0.35;
        let ph_ref = ((ax * cga + ay * sga) / g).clamp(-tilt, tilt);
        let th_ref = ((ax * sga - ay * cga) / g).clamp(-tilt, tilt);
        // Attitude: critically damped, natural frequency 6 rad/s.
        let (kp, kd) = (36.0, 12.0);
        let thdd = kp * (th_ref - th) - kd * thd;
        let phdd = kp * (ph_ref - ph) - kd * phd;
        let gadd = -2.0 * gad;
        // Collective thrust: climb rate to zero, tilt-compensated.
        let tilt_cos = (libm::cosf(th) * libm::cosf(ph)).max(0.5);
        let zdd = -4.0 * x[5];
        let (lo, hi) = (1.994, 10.095);
        let s = (w * (g + zdd) / tilt_cos).clamp(4.0 * lo, 4.0 * hi);
        // Invert the mixing of `derivative`.
        let j = 2.0 * w * self.body_radius * self.body_radius / 5.0;
        let wl2 = w * l * l;
        let d13 = ((j + 2.0 * wl2) * thdd + 2.0 * wl2 * phd * gad) / l;
        let d24 = ((j + 2.0 * wl2) * phdd - 2.0 * wl2 * thd * gad) / l;
        let yaw = ((j + 4.0 * wl2) * gadd / self.yaw_coeff).clamp(-0.2 * s, 0.2 * s);
        // Pair bases keep the collective; the differentials (torques) are
        // limited to what the bounds leave around them, rather than
        // clamping motors one by one, which would change the collective and
        // with it the climb rate.
        let (b13, b24) = (0.25 * (s + yaw), 0.25 * (s - yaw));
        let room = |b: Real| 2.0 * (hi - b).min(b - lo).max(0.0);
        let (d13, d24) = (
            d13.clamp(-room(b13), room(b13)),
            d24.clamp(-room(b24), room(b24)),
        );
        let u = [
            b13 + 0.5 * d13,
            b24 + 0.5 * d24,
            b13 - 0.5 * d13,
            b24 - 0.5 * d24,
        ];
        Some(u.map(|v| v.clamp(lo, hi)))
    }

    /// Targets near hover: position uniform (height within [0.5, 4.5] m),
    /// horizontal velocity within 0.5 m/s and vertical within 0.3 m/s per
    /// axis, pitch and roll within 0.2 rad, any yaw, rates within 0.2 rad/s
    /// (the region of the training pairs, `pairs::random_state`, with yaw
    /// over the circle: the policy's input is yaw-invariant).
    ///
    /// Why: about 98 % of uniform states over the full bounds cannot be
    /// reached from anywhere within them (counted with an IPOPT collocation: pitch or roll near
    /// pi/2, large rates), so a planner steering toward them grew almost
    /// nothing (S3F-RRT* and SST failed all 25 benchmark problems).
    fn sample_state(&self, rng: &mut Rng) -> [Real; 12] {
        let mut u = |a: Real| rng.uniform(-a, a);
        let (x, y, z) = (u(5.0), u(5.0), 2.5 + u(2.0));
        let (xd, yd, zd) = (u(0.5), u(0.5), u(0.3));
        let (th, ph, ga) = (u(0.2), u(0.2), u(PI));
        let (thd, phd, gad) = (u(0.2), u(0.2), u(0.2));
        [x, y, z, xd, yd, zd, th, ph, ga, thd, phd, gad]
    }

    /// Thrusts around hover: uniform thrusts average 24 N against the 11.8 N
    /// that hovers, so most uniform propagations climb out of the bounds
    /// (81 % of them from hover, measured with OMPL 1.5.2's propagation).
    /// Hover plus a shared N(0, 0.6 N) and a per-motor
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrate::Propagator;
    use crate::space::in_bounds;

    #[test]
    fn the_yaw_carrot_limits_only_the_yaw_error() {
        let q = Quadrotor::default();
        let mut x = [0.0; 12];
        (x[0], x[8], x[11]) = (1.0, 3.0, 0.4);
        let mut g = [0.5; 12];
        // Within the limit (2.9 - 3.0, and across the circle 3.0 + 0.5
        // wraps to -2.78): the goal itself.
        for yaw in [2.9, -2.78] {
            g[8] = yaw;
            assert_eq!(q.limit_goal(&x, &g, 0.6), g);
        }
        // Beyond it, either way round the circle: the yaw moves to within
        // the limit of the robot's, the short way; nothing else changes.
        for (yaw, seen) in [(-1.0, -2.683_185), (1.0, 2.4)] {
            g[8] = yaw;
            let l = q.limit_goal(&x, &g, 0.6);
            assert!((l[8] - seen).abs() < 1e-5, "{yaw}: {}", l[8]);
            let e = wrap_angle(l[8] - x[8]);
            assert!((e.abs() - 0.6).abs() < 1e-5, "{e}");
            assert!((0..12).filter(|&i| i != 8).all(|i| l[i] == g[i]));
        }
        // No limit, or a NaN one: the goal, without a panic.
        for limit in [Real::INFINITY, Real::NAN] {
            assert_eq!(q.limit_goal(&x, &g, limit), g);
        }
    }

    /// Run the recovery controller for `steps` steps of tau; the largest
    /// |value| seen per dimension and the final state.
    fn recover(q: &Quadrotor, x0: [Real; 12], steps: usize) -> ([Real; 12], [Real; 12]) {
        let p = Propagator::default();
        let (mut x, mut peak) = (x0, [0.0 as Real; 12]);
        for _ in 0..steps {
            let u = q.recovery(&x).unwrap();
            assert!(u.iter().all(|&v| (1.994..=10.095).contains(&v)), "{u:?}");
            x = p.propagate(q, &x, &u, 1);
            for (m, v) in peak.iter_mut().zip(&x) {
                *m = m.max(v.abs());
            }
        }
        (x, peak)
    }

    #[test]
    fn recovery_holds_hover_and_stops_within_bounds() {
        let q = Quadrotor::default();
        // At hover it hovers: four equal thrusts of w g / 4.
        let mut hover = [0.0; 12];
        hover[2] = 2.0;
        let u = q.recovery(&hover).unwrap();
        assert!(
            u.iter().all(|&v| (v - q.hover_thrust()).abs() < 1e-4),
            "{u:?}"
        );
        // Cruising at 2.5 m/s level, yawed, climbing and rolling: it levels,
        // stops and holds altitude without leaving the velocity, rate or
        // attitude bounds.
        let x0 = [
            0.0, 0.0, 2.0, 1.5, -2.0, 0.6, 0.05, -0.1, 1.0, 0.3, -0.4, 0.2,
        ];
        let (x, peak) = recover(&q, x0, 80);
        assert!(in_bounds(&q, &x), "{x:?}");
        assert!(
            peak[3] <= 3.0 && peak[4] <= 3.0 && peak[5] <= 1.0,
            "{peak:?}"
        );
        assert!(peak[6] < 0.5 && peak[7] < 0.5, "{peak:?}");
        let speed = libm::sqrtf(x[3] * x[3] + x[4] * x[4] + x[5] * x[5]);
        assert!(
            speed < 0.05 && x[6].abs() < 0.05 && x[7].abs() < 0.05,
            "{x:?}"
        );
    }

    #[test]
    fn recovery_keeps_the_collective_when_torque_saturates() {
        // A large attitude error at hover thrust: the differentials are cut
        // to what the bounds leave, and the collective (hence the climb
        // rate) is kept; clamping motors one by one would add thrust.
        let q = Quadrotor::default();
        let mut x = [0.0; 12];
        (x[2], x[7], x[10]) = (2.0, 0.8, 2.0);
        let u = q.recovery(&x).unwrap();
        let want = q.mass * q.gravity / (libm::cosf(0.8).max(0.5));
        assert!((u.iter().sum::<Real>() - want).abs() < 1e-3, "{u:?}");
        assert!(u.contains(&1.994), "{u:?}");
    }

    #[test]
    fn planner_targets_are_near_hover_and_in_bounds() {
        let q = Quadrotor::default();
        let mut rng = Rng::new(3);
        let mut yaw = (0.0 as Real, 0.0 as Real);
        for _ in 0..2000 {
            let x = q.sample_state(&mut rng);
            assert!(in_bounds(&q, &x), "{x:?}");
            assert!((0.5..=4.5).contains(&x[2]), "{x:?}");
            assert!(x[3].abs() <= 0.5 && x[4].abs() <= 0.5 && x[5].abs() <= 0.3);
            assert!(x[6].abs() <= 0.2 && x[7].abs() <= 0.2);
            assert!(x[9..].iter().all(|r| r.abs() <= 0.2));
            yaw = (yaw.0.min(x[8]), yaw.1.max(x[8]));
        }
        // Any heading.
        assert!(yaw.0 < -3.0 && yaw.1 > 3.0, "{yaw:?}");
    }
}
