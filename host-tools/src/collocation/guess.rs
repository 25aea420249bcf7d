//! Initial guesses for the multi-start, and the cheap viability pre-check.

use super::{is_wrapped, Trajectory};
use s3f_core::integrate::rk4_step;
use s3f_core::rng::Rng;
use s3f_core::robot::{DimKind, Dynamics, Frame};
use std::f64::consts::PI;

fn wrap(a: f64) -> f64 {
    a - 2.0 * PI * ((a + PI) / (2.0 * PI)).floor()
}

/// Car-like robots (dubins, trailer): a planar frame with the heading at 2
/// and the speed at 3, controls (acceleration, steering).
fn car_like<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>() -> bool {
    matches!(
        D::FRAME,
        Some(Frame::Planar {
            heading: 2,
            speed: 3,
            ..
        })
    ) && NU == 2
        && is_wrapped(D::KINDS[2])
        && D::KINDS[3] == DimKind::Velocity
}

/// The index of a towed trailer's heading, if the robot tows one.
fn trailer<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>() -> Option<usize> {
    match D::FRAME {
        Some(Frame::Planar { trailer, .. }) => trailer,
        _ => None,
    }
}

/// The goal with circular angles moved next to the start's, plus `winding` turns.
fn goal_winding<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    xa: &[f64; NX],
    xb: &[f64; NX],
    winding: f64,
) -> [f64; NX] {
    core::array::from_fn(|i| {
        if is_wrapped(D::KINDS[i]) {
            xa[i] + wrap(xb[i] - xa[i]) + 2.0 * PI * winding
        } else {
            xb[i]
        }
    })
}

/// A rough minimum-time estimate for the time variable's guess.
fn time_estimate<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    xb: &[f64; NX],
) -> f64 {
    let b = robot.state_bounds();
    if car_like::<D, NX, NU>() {
        let d = (xb[0] - xa[0]).hypot(xb[1] - xa[1]);
        let vmax = b[3].1 as f64;
        let t = if d < vmax * vmax {
            2.0 * d.sqrt()
        } else {
            d / vmax + vmax
        };
        1.2 * t + 0.5 * (xb[2] - xa[2]).abs() + 1.0
    } else {
        let dh = (xb[0] - xa[0]).hypot(xb[1] - xa[1]);
        let dz = (xb[2] - xa[2]).abs();
        // Yaw turns at about 0.2 rad/s^2 while hovering.
        let dyaw = (xb[8] - xa[8]).abs();
        2.0 * (dh / 2.0).sqrt() + dh / 3.0 + dz + 2.0 * (dyaw / 0.2).sqrt() + 1.0
    }
}

/// Straight-line interpolation of every state, hold controls.
fn linear<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    xb: &[f64; NX],
    n: usize,
    tf: f64,
) -> Trajectory<NX, NU> {
    let hold = robot.hold_control().map(|v| v as f64);
    Trajectory {
        x: (0..n)
            .map(|k| {
                let a = k as f64 / (n - 1) as f64;
                core::array::from_fn(|i| xa[i] * (1.0 - a) + xb[i] * a)
            })
            .collect(),
        u: vec![hold; n],
        um: vec![hold; n - 1],
        tf,
    }
}

/// A car-like path along the straight line, driven forward (`dir = 1`) or
/// in reverse (`dir = -1`), with a half-sine speed profile and the heading
/// turning onto the line in the first third and off it in the last.
fn drive<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    xb: &[f64; NX],
    n: usize,
    tf: f64,
    dir: f64,
) -> Trajectory<NX, NU> {
    let b = robot.state_bounds();
    let cb = robot.control_bounds();
    let vmax = b[3].1 as f64;
    let (dx, dy) = (xb[0] - xa[0], xb[1] - xa[1]);
    let d = dx.hypot(dy);
    let mut psi = dy.atan2(dx);
    if dir < 0.0 {
        psi += PI;
    }
    let psi = xa[2] + wrap(psi - xa[2]);
    let vpk = (PI / 2.0 * d / tf).min(vmax) * dir;
    let heading = |a: f64| {
        if a < 1.0 / 3.0 {
            xa[2] + (psi - xa[2]) * a * 3.0
        } else if a > 2.0 / 3.0 {
            psi + (xb[2] - psi) * (a - 2.0 / 3.0) * 3.0
        } else {
            psi
        }
    };
    let mut t = linear(robot, xa, xb, n, tf);
    for k in 0..n {
        let a = k as f64 / (n - 1) as f64;
        t.x[k][2] = heading(a);
        t.x[k][3] = vpk * (PI * a).sin();
        if let Some(ti) = trailer::<D, NX, NU>() {
            t.x[k][ti] = t.x[k][2] - xa[2] + xa[ti];
        }
    }
    let h = tf / (n - 1) as f64;
    for k in 0..n {
        let a = k as f64 / (n - 1) as f64;
        let acc = vpk * PI / tf * (PI * a).cos();
        let k1 = (k + 1).min(n - 1);
        let k0 = k.saturating_sub(1);
        let rate = (t.x[k1][2] - t.x[k0][2]) / (h * (k1 - k0) as f64);
        let v = t.x[k][3];
        let steer = if v.abs() > 0.1 { rate / v } else { 0.0 };
        // The trailer steers through tan(phi) L; a small-angle guess is enough.
        let steer = if trailer::<D, NX, NU>().is_some() {
            (steer * 0.25).atan()
        } else {
            steer
        };
        t.u[k] = [
            acc.clamp(cb[0].0 as f64, cb[0].1 as f64),
            steer.clamp(cb[1].0 as f64, cb[1].1 as f64),
        ]
        .as_slice()
        .try_into()
        .unwrap_or(t.u[k]);
    }
    for k in 0..n - 1 {
        t.um[k] = core::array::from_fn(|i| 0.5 * (t.u[k][i] + t.u[k + 1][i]));
    }
    t
}

/// The multi-start set: for each goal winding (0, +1, -1 turns; only 0 for
/// the quadrotor) a straight-line guess and, for car-like robots, forward
/// and reverse drives; plus `noisy` perturbed copies of the first ones.
pub fn guesses<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    xb: &[f64; NX],
    n: usize,
    noisy: usize,
    seed: u64,
) -> Vec<([f64; NX], Trajectory<NX, NU>)> {
    let car = car_like::<D, NX, NU>();
    let windings: &[f64] = if car { &[0.0, 1.0, -1.0] } else { &[0.0] };
    let mut out = Vec::new();
    for &w in windings {
        let g = goal_winding::<D, NX, NU>(xa, xb, w);
        let tf = time_estimate(robot, xa, &g);
        out.push((g, linear(robot, xa, &g, n, tf)));
        if car {
            out.push((g, drive(robot, xa, &g, n, tf, 1.0)));
            out.push((g, drive(robot, xa, &g, n, tf, -1.0)));
        }
    }
    let mut rng = Rng::new(seed ^ 0x9e37_79b9);
    let sx = super::state_scales(robot);
    let base = out.len();
    for j in 0..noisy {
        let (g, mut t) = out[j % base].clone();
        for x in &mut t.x[1..n - 1] {
            for (xi, si) in x.iter_mut().zip(sx) {
                *xi += 0.05 * si * rng.normal() as f64;
            }
        }
        t.tf *= 1.0 + 0.3 * rng.unit() as f64;
        out.push((g, t));
    }
    out
}

/// Can a car-like state brake to rest inside the position bounds (forward
/// in time from the start, backward from the goal) with full deceleration
/// and the steering hard left, straight or hard right? If none of the three
/// stays inside, the pair is reported infeasible. A necessary-condition
/// heuristic (an independent IPOPT collocation finds about 12 % of uniform
/// random dubins pairs infeasible; this check flags 6 % of 200); other
/// robots are not pre-checked.
pub fn not_viable<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    xb: &[f64; NX],
) -> Option<String> {
    if !car_like::<D, NX, NU>() {
        return None;
    }
    let b = robot.state_bounds();
    let cb = robot.control_bounds();
    let inside = |x: &[f64; NX]| (0..2).all(|i| x[i] >= b[i].0 as f64 && x[i] <= b[i].1 as f64);
    let can_stop = |x0: &[f64; NX], backward: bool| -> bool {
        [cb[1].0 as f64, 0.0, cb[1].1 as f64].iter().any(|&steer| {
            let mut x = *x0;
            for _ in 0..2000 {
                if x[3].abs() < 1e-3 {
                    return inside(&x);
                }
                if !inside(&x) {
                    return false;
                }
                // Forward: a opposes v. Backward in time: a has v's sign.
                let a = if backward {
                    x[3].signum()
                } else {
                    -x[3].signum()
                } * cb[0].1 as f64;
                let mut u = [0.0; NU];
                u[0] = a;
                u[1] = steer;
                let h = if backward { -0.01 } else { 0.01 };
                x = rk4_step(robot, &x, &u, h);
            }
            inside(&x)
        })
    };
    if !can_stop(xa, false) {
        return Some("the start cannot brake to rest inside the bounds".into());
    }
    if !can_stop(xb, true) {
        return Some("the goal cannot be reached from rest inside the bounds".into());
    }
    None
}
