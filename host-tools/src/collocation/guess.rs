//! Initial guesses for the multi-start, and the cheap viability pre-check.

use super::{is_wrapped, Trajectory};
use s3f_core::integrate::rk4_step;
use s3f_core::rng::Rng;
use s3f_core::robot::{DimKind, Dynamics, Frame};
use std::f64::consts::PI;

fn wrap(a: f64) -> f64 {
    a - 2.0 * PI * ((a + PI) / (2.0 * PI)).floor()
}

/// Whether the robot tows a trailer (its extra guess families apply).
pub fn tows_trailer<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>() -> bool {
    car_like::<D, NX, NU>() && trailer::<D, NX, NU>().is_some()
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

/// The goal with circular angles moved next to the start's, plus `winding`
/// turns; a towed trailer's heading `hitch` further turns (the hitch angle
/// unfolding the other way round).
fn goal_winding<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    xa: &[f64; NX],
    xb: &[f64; NX],
    winding: f64,
    hitch: f64,
) -> [f64; NX] {
    let ti = trailer::<D, NX, NU>();
    core::array::from_fn(|i| {
        if is_wrapped(D::KINDS[i]) {
            let extra = if Some(i) == ti { hitch } else { 0.0 };
            xa[i] + wrap(xb[i] - xa[i]) + 2.0 * PI * (winding + extra)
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
    lerp_hitch: bool,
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
            // Either the start's hitch angle held (the trailer jumps onto
            // the goal's at the end), or moved evenly onto the goal's.
            t.x[k][ti] = if lerp_hitch {
                let hitch = xa[2] - xa[ti];
                t.x[k][2] - (hitch + (xb[2] - xb[ti] - hitch) * a)
            } else {
                t.x[k][2] - xa[2] + xa[ti]
            };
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

/// One initial guess: the goal it aims at (circular angles at a chosen
/// winding), the trajectory, and the family it belongs to, for reports.
#[derive(Clone, Debug)]
pub struct Guess<const NX: usize, const NU: usize> {
    pub goal: [f64; NX],
    pub traj: Trajectory<NX, NU>,
    pub family: String,
}

fn named<const NX: usize, const NU: usize>(
    goal: [f64; NX],
    traj: Trajectory<NX, NU>,
    family: String,
) -> Guess<NX, NU> {
    Guess { goal, traj, family }
}

fn winding_name(w: f64) -> &'static str {
    match w as i32 {
        0 => "0",
        1 => "+1",
        -1 => "-1",
        _ => "?",
    }
}

/// A manoeuvre with one cusp: drive `dir` to rest at `via` (position and
/// heading; a trailer straightened behind it), then `-dir` to the goal.
/// Nodes are shared out by each leg's time estimate, so the grid stays
/// uniform.
#[allow(clippy::too_many_arguments)]
fn cusp<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    goal: &[f64; NX],
    via: (f64, f64, f64),
    n: usize,
    dir: f64,
) -> Trajectory<NX, NU> {
    let mut xm = *goal;
    xm[0] = via.0;
    xm[1] = via.1;
    xm[2] = xa[2] + wrap(via.2 - xa[2]);
    xm[3] = 0.0;
    if let Some(ti) = trailer::<D, NX, NU>() {
        // Half of the hitch change on the way to the cusp.
        let (ha, hb) = (xa[2] - xa[ti], goal[2] - goal[ti]);
        xm[ti] = xm[2] - 0.5 * (ha + hb);
    }
    let t1 = time_estimate(robot, xa, &xm);
    let t2 = time_estimate(robot, &xm, goal);
    let tf = t1 + t2;
    let n1 = ((((n - 1) as f64) * t1 / tf).round() as usize).clamp(1, n - 2) + 1;
    let n2 = n - n1 + 1;
    let h = tf / (n - 1) as f64;
    let a = drive(robot, xa, &xm, n1, h * (n1 - 1) as f64, dir, true);
    let b = drive(robot, &xm, goal, n2, h * (n2 - 1) as f64, -dir, true);
    let mut t = a;
    t.x.pop();
    t.u.pop();
    t.x.extend_from_slice(&b.x);
    t.u.extend_from_slice(&b.u);
    t.um.extend_from_slice(&b.um);
    t.tf = tf;
    t
}

/// The default multi-start set: for each goal winding (0, +1, -1 turns;
/// only 0 for the quadrotor) a straight-line guess and, for car-like
/// robots, forward and reverse drives. With `hitch_families` a towed
/// trailer keeps only the nearest winding of those (all three with
/// `every_winding`, as the wide search) and adds the hitch
/// folding either way round
/// (the trailer's heading a turn more or less than the tractor's) and
/// moving evenly between the two hitch angles, driven forward and in
/// reverse, and the one-cusp manoeuvres (forward then reverse and reverse
/// then forward, the cusp a metre ahead of or behind the start or the
/// goal): the homotopy classes the three straight families miss when the
/// trailer starts or ends folded far round.
pub fn structured<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    xb: &[f64; NX],
    n: usize,
    hitch_families: bool,
    every_winding: bool,
) -> Vec<Guess<NX, NU>> {
    let car = car_like::<D, NX, NU>();
    let hitch = car && hitch_families && trailer::<D, NX, NU>().is_some();
    // A whole extra turn of tractor and trailer together never won on
    // uniform trailer pairs in the bounds; the hitch windings below did.
    let windings: &[f64] = if car && (every_winding || !hitch) {
        &[0.0, 1.0, -1.0]
    } else {
        &[0.0]
    };
    let mut out = Vec::new();
    for &w in windings {
        let g = goal_winding::<D, NX, NU>(xa, xb, w, 0.0);
        let tf = time_estimate(robot, xa, &g);
        let wn = winding_name(w);
        out.push(named(
            g,
            linear(robot, xa, &g, n, tf),
            format!("line w{wn}"),
        ));
        if car {
            for (dir, name) in [(1.0, "fwd"), (-1.0, "rev")] {
                let t = drive(robot, xa, &g, n, tf, dir, false);
                out.push(named(g, t, format!("{name} w{wn}")));
            }
        }
    }
    if !hitch {
        return out;
    }
    for h in [0.0, 1.0, -1.0] {
        let g = goal_winding::<D, NX, NU>(xa, xb, 0.0, h);
        let tf = time_estimate(robot, xa, &g);
        let hn = winding_name(h);
        for (dir, name) in [(1.0, "fwd"), (-1.0, "rev")] {
            let t = drive(robot, xa, &g, n, tf, dir, true);
            out.push(named(g, t, format!("{name} w0 h{hn}")));
        }
    }
    for h in [0.0, 1.0, -1.0] {
        let g = goal_winding::<D, NX, NU>(xa, xb, 0.0, h);
        let hn = winding_name(h);
        for (at, p, th) in [("start", xa, xa[2]), ("goal", &g, g[2])] {
            for (dir, name) in [(1.0, "fwd-rev"), (-1.0, "rev-fwd")] {
                // The cusp a metre along the first leg's direction from the
                // start, or a metre before the goal along the last leg's
                // (which runs -dir): on the same side either way.
                let via = (p[0] + dir * th.cos(), p[1] + dir * th.sin(), th);
                let t = cusp(robot, xa, &g, via, n, dir);
                out.push(named(g, t, format!("{name} at {at} h{hn}")));
            }
        }
    }
    out
}

/// Perturbed copies: interior states moved by 5 % of each range, the time
/// stretched by up to 30 %.
fn perturb<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    g: &mut Guess<NX, NU>,
    rng: &mut Rng,
) {
    let sx = super::state_scales(robot);
    let n = g.traj.nodes();
    for x in &mut g.traj.x[1..n - 1] {
        for (xi, si) in x.iter_mut().zip(sx) {
            *xi += 0.05 * si * rng.normal() as f64;
        }
    }
    g.traj.tf *= 1.0 + 0.3 * rng.unit() as f64;
}

/// The multi-start set of [`super::Settings`]: with `starts == 0`,
/// [`structured`] plus `noisy` perturbed copies of its first members; with
/// `starts = K`, a wide search of K guesses: every structured family with
/// the trailer's extra ones (as many as fit), the rest random (a random
/// winding, hitch winding, direction and, half the time, a cusp anywhere
/// in the position bounds; perturbed).
pub fn guesses<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    xa: &[f64; NX],
    xb: &[f64; NX],
    n: usize,
    s: &super::Settings,
) -> Vec<Guess<NX, NU>> {
    let mut rng = Rng::new(s.seed ^ 0x9e37_79b9);
    if s.starts == 0 {
        let mut out = structured(robot, xa, xb, n, s.hitch_families, false);
        let base = out.len();
        for j in 0..s.noisy_guesses {
            let mut g = out[j % base].clone();
            perturb(robot, &mut g, &mut rng);
            g.family = format!("noisy {}", g.family);
            out.push(g);
        }
        return out;
    }
    let mut out = structured(robot, xa, xb, n, true, true);
    out.truncate(s.starts);
    let car = car_like::<D, NX, NU>();
    let b = robot.state_bounds();
    while out.len() < s.starts {
        let mut pick = |k: u32| rng.below(k) as f64;
        let (w, h) = if car {
            (pick(3) - 1.0, pick(3) - 1.0)
        } else {
            (0.0, 0.0)
        };
        let g = goal_winding::<D, NX, NU>(xa, xb, w, h);
        let tf = time_estimate(robot, xa, &g);
        let shape = if car { pick(4) as u32 } else { 0 };
        let dir = if pick(2) == 0.0 { 1.0 } else { -1.0 };
        let traj = match shape {
            0 => linear(robot, xa, &g, n, tf),
            1 => drive(robot, xa, &g, n, tf, dir, true),
            _ => {
                let mut u = |lo: f32, hi: f32| rng.uniform(lo, hi) as f64;
                let via = (
                    u(b[0].0, b[0].1),
                    u(b[1].0, b[1].1),
                    u(-PI as f32, PI as f32),
                );
                cusp(robot, xa, &g, via, n, dir)
            }
        };
        let mut guess = named(
            g,
            traj,
            format!("random w{} h{}", winding_name(w), winding_name(h)),
        );
        perturb(robot, &mut guess, &mut rng);
        out.push(guess);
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
