//! The motion between checked sub-steps: a footprint that grazes a cell
//! corner between two sub-step states is caught, by the planners' check and
//! by `verify_path`, and the check never calls free a motion that a fine
//! 1 ms integration finds in collision (car, trailer, quadrotor).

use proptest::prelude::*;
use s3f_core::collision::{
    capsule_collides, footprint_collides, propagate_checked, state_valid, sweep_inflation, Blocked,
};
use s3f_core::integrate::{rk4_step, Propagator};
use s3f_core::map::{Grid, MapRef, FULL};
use s3f_core::rng::Rng;
use s3f_core::robot::{Dubins, Dynamics, Footprint, Quadrotor, Trailer};
use s3f_core::space::{in_bounds, normalize, GoalRegion};
use s3f_core::verify::{verify_path, Leg, Path, VerifyError};
use s3f_core::Real;
use std::f64::consts::FRAC_PI_4;

/// The reference's step: 1 ms.
const FINE: f64 = 1e-3;

/// The check the planners made before the continuous one: the footprint at
/// the end of every sub-step only.
fn substep_states_free<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    map: &MapRef<'_>,
    prop: &Propagator,
    x: &[Real; NX],
    u: &[Real; NU],
    steps: u32,
) -> bool {
    let mut s = *x;
    for _ in 0..steps * prop.substeps as u32 {
        s = rk4_step(robot, &s, u, prop.h());
        normalize::<D, NX, NU>(&mut s);
        if !in_bounds(robot, &s) || footprint_collides(map, &robot.footprint(&s)) {
            return false;
        }
    }
    true
}

/// The footprint with its radius grown by `g`.
fn grown(fp: Footprint, g: Real) -> Footprint {
    match fp {
        Footprint::Discs {
            centers,
            count,
            radius,
        } => Footprint::Discs {
            centers,
            count,
            radius: radius + g,
        },
        Footprint::Sphere { center, radius } => Footprint::Sphere {
            center,
            radius: radius + g,
        },
    }
}

/// The 1 ms reference: RK4 in f64 at 1 ms from `x` for `duration` seconds;
/// whether the footprint, grown by `g`, overlaps an obstacle at any 1 ms
/// state (the start included).
fn fine_collides<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    map: &MapRef<'_>,
    x: &[Real; NX],
    u: &[Real; NU],
    duration: f64,
    g: Real,
) -> bool {
    let (mut s, u) = (x.map(f64::from), u.map(f64::from));
    let n = (duration / FINE).round() as usize;
    for i in 0..=n {
        if i > 0 {
            s = rk4_step(robot, &s, &u, FINE);
        }
        let xf = s.map(|v| v as Real);
        if footprint_collides(map, &grown(robot.footprint(&xf), g)) {
            return true;
        }
    }
    false
}

/// The car's sub-step positions for `steps` control steps.
fn substep_positions(
    prop: &Propagator,
    x: &[Real; 4],
    u: &[Real; 2],
    steps: u32,
) -> Vec<[Real; 2]> {
    let mut s = *x;
    let mut out = vec![[s[0], s[1]]];
    for _ in 0..steps * prop.substeps as u32 {
        s = rk4_step(&Dubins::default(), &s, u, prop.h());
        out.push([s[0], s[1]]);
    }
    out
}

/// A 10 x 10 map of 1 m cells with one obstacle, x and y in [0, 1]: its
/// lower-left corner is at the origin.
fn one_block() -> Grid<100> {
    let mut g = Grid::<100>::new(10).unwrap();
    g.set(5, 4, FULL).unwrap();
    g
}

/// Smallest distance from the origin to the car's 1 ms positions.
fn fine_clearance_to_origin(x: &[Real; 4], u: &[Real; 2], duration: f64) -> f64 {
    let (mut s, u) = (x.map(f64::from), u.map(f64::from));
    let mut best = f64::INFINITY;
    for _ in 0..=(duration / FINE).round() as usize {
        best = best.min(s[0].hypot(s[1]));
        s = rk4_step(&Dubins::default(), &s, &u, FINE);
    }
    best
}

/// Two motions of the car past a block's corner, each starting 4.5
/// sub-steps before its nearest approach, so that the corner sits midway
/// between two checked states: the sub-step states clear it, the 1 ms
/// motion grazes it, and the check (and `verify_path`) refuses it.
#[test]
fn a_corner_grazed_between_substeps_is_refused() {
    let (g, d, p) = (one_block(), Dubins::default(), Propagator::default());
    let m = g.view();
    let r = d.radius as f64;
    let ds = 3.0 * p.h() as f64; // 7.5 cm per sub-step at 3 m/s
    let sub = 4.5;
    let steps = 4;
    let duration = steps as f64 * p.tau as f64;

    // 1. Straight at 3 m/s heading -45 degrees, passing the corner 2 mm
    //    inside the radius: the sub-step discs clear it, the motion does not.
    let pass = r - 0.002;
    let q = [-pass * FRAC_PI_4.cos(), -pass * FRAC_PI_4.sin()];
    let dir = [FRAC_PI_4.cos(), -FRAC_PI_4.sin()];
    let x = [
        (q[0] - sub * ds * dir[0]) as Real,
        (q[1] - sub * ds * dir[1]) as Real,
        -FRAC_PI_4 as Real,
        3.0,
    ];
    let u = [0.0, 0.0];
    assert!(state_valid(&d, &m, &x));
    assert!(
        substep_states_free(&d, &m, &p, &x, &u, steps),
        "old check passes"
    );
    assert!(fine_collides(&d, &m, &x, &u, duration, 0.0), "1 ms grazes");
    let depth = r - fine_clearance_to_origin(&x, &u, duration);
    assert!((depth - 0.002).abs() < 1e-4, "graze {depth}");
    assert_eq!(
        propagate_checked(&d, &m, &p, &x, &u, steps),
        Err(Blocked::Collision(2))
    );

    // 2. Full left turn (radius 1 m) at 3 m/s, the corner outside the circle
    //    0.3 mm inside the radius: the sub-step discs and even the chords'
    //    capsules clear it (the arc bulges 0.7 mm past its chord); only the
    //    bound on that bulge catches it.
    let pass = r - 0.0003;
    let centre = [
        -(1.0 + pass) * FRAC_PI_4.cos(),
        -(1.0 + pass) * FRAC_PI_4.sin(),
    ];
    let a0 = FRAC_PI_4 - sub * ds; // arc angle of the start (unit radius)
    let x = [
        (centre[0] + a0.cos()) as Real,
        (centre[1] + a0.sin()) as Real,
        (a0 + 2.0 * FRAC_PI_4) as Real,
        3.0,
    ];
    let u = [0.0, 1.0];
    assert!(state_valid(&d, &m, &x));
    assert!(
        substep_states_free(&d, &m, &p, &x, &u, steps),
        "old check passes"
    );
    let pts = substep_positions(&p, &x, &u, steps);
    assert!(
        pts.windows(2)
            .all(|w| !capsule_collides(&m, w[0], w[1], d.radius)),
        "the chords alone clear the corner"
    );
    assert!(fine_collides(&d, &m, &x, &u, duration, 0.0), "1 ms grazes");
    let depth = r - fine_clearance_to_origin(&x, &u, duration);
    assert!((depth - 0.0003).abs() < 2e-5, "graze {depth}");
    assert_eq!(
        propagate_checked(&d, &m, &p, &x, &u, steps),
        Err(Blocked::Collision(2))
    );

    // verify_path refuses the same motion as a solution.
    let mut end = p.propagate(&d, &x, &u, steps);
    normalize::<Dubins, 4, 2>(&mut end);
    let mut path: Path<4, 2, 4> = Path::new(x, p.tau);
    path.legs
        .push(Leg {
            u,
            steps: steps as u16,
            end,
        })
        .unwrap();
    assert_eq!(
        verify_path(&d, &m, &p, &GoalRegion::new(end), &path),
        Err(VerifyError::Collision { leg: 0, step: 2 })
    );
    // Moved 1 mm farther out, the turn is free again.
    let x_out = [
        x[0] - 0.001 * FRAC_PI_4.cos() as Real,
        x[1] - 0.001 * FRAC_PI_4.sin() as Real,
        x[2],
        x[3],
    ];
    assert!(!fine_collides(&d, &m, &x_out, &u, duration, 0.0));
    assert!(propagate_checked(&d, &m, &p, &x_out, &u, steps).is_ok());
}

/// A BARN-sized (30 x 30) random map: each cell an obstacle with
/// probability `fill`, of a random height when `heights` (quadrotor).
fn random_map(rng: &mut Rng, fill: Real, heights: bool) -> Grid<900> {
    let mut g = Grid::<900>::new(30).unwrap();
    for row in 0..30 {
        for col in 0..30 {
            if rng.unit() < fill {
                let v = if heights && rng.unit() < 0.8 {
                    1 + rng.below(9) as u8
                } else {
                    FULL
                };
                g.set(col, row, v).unwrap();
            }
        }
    }
    g
}

/// The largest sweep inflation over the first `n` sub-steps of an edge.
fn widest_inflation<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    p: &Propagator,
    x: &[Real; NX],
    u: &[Real; NU],
    n: u32,
) -> Real {
    let (mut s, mut widest) = (*x, 0.0 as Real);
    for _ in 0..n {
        let next = rk4_step(robot, &s, u, p.h());
        widest = widest.max(sweep_inflation(
            robot.footprint_accel_bound(&s, &next, u),
            p.h(),
        ));
        s = next;
    }
    widest
}

/// Move the start (by under half a cell) and add an obstacle cell so that
/// a cell corner sits about one radius from a random point of the motion:
/// `depth` inside it (negative: outside). The corner's cell lies on the far
/// side. `None` when that cell falls outside the grid.
fn place_corner<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    g: &mut Grid<900>,
    rng: &mut Rng,
    x: &mut [Real; NX],
    u: &[Real; NU],
    duration: f64,
    depth: Real,
) -> Option<()> {
    let (mut s, u64) = (x.map(f64::from), u.map(f64::from));
    let n = (duration / FINE).round() as u32;
    for _ in 0..rng.below(n + 1) {
        s = rk4_step(robot, &s, &u64, FINE);
    }
    let (c, r) = match robot.footprint(&s.map(|v| v as Real)) {
        Footprint::Discs {
            centers,
            count,
            radius,
        } => (centers[rng.below(count as u32) as usize], radius),
        Footprint::Sphere { center, radius } => ([center[0], center[1]], radius),
    };
    let (sn, cs) = libm::sincosf(rng.uniform(-core::f32::consts::PI, core::f32::consts::PI));
    let target = [c[0] + (r - depth) * cs, c[1] + (r - depth) * sn];
    let size = 10.0 / 30.0;
    let k = target.map(|v| ((v + 5.0) / size).round());
    let corner = k.map(|v| v * size - 5.0);
    x[0] += corner[0] - target[0];
    x[1] += corner[1] - target[1];
    // The cell on the far side of the corner from the motion.
    let col = k[0] as isize - (cs < 0.0) as isize;
    let row = 30 - k[1] as isize - (sn > 0.0) as isize;
    if !(0..30).contains(&col) || !(0..30).contains(&row) {
        return None;
    }
    g.set(col as usize, row as usize, FULL).ok()
}

/// One random edge on a random map: a start from the robot's planner
/// sampling, a random control held 1 to 20 steps of `tau_ms` in
/// `substeps` sub-steps (longer sub-steps than the planners' 25 ms make
/// grazes between them common). With `near`, a sparser map and a cell
/// corner placed within a few inflations of the motion (see
/// [`place_corner`]), where a check that ignored the motion's bulge would
/// be wrong. Checks both ways:
/// - whatever the check passed (every step before the one it stopped at)
///   is free at 1 ms;
/// - where it reports a collision, the 1 ms motion does come within twice
///   the largest inflation (plus 0.1 mm) of an obstacle: refusals cost
///   little free space.
fn edge_agrees_with_fine<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    seed: u64,
    fill: Real,
    heights: bool,
    (tau_ms, substeps): (u16, u16),
    near: bool,
) -> Result<(), TestCaseError> {
    let p = Propagator {
        tau: tau_ms as Real / 1000.0,
        substeps,
    };
    let tau = tau_ms as f64 / 1000.0;
    let mut rng = Rng::new(seed);
    let mut g = random_map(&mut rng, if near { 0.2 * fill } else { fill }, heights);
    let mut x = robot.sample_state(&mut rng);
    let u = robot.sample_control(&mut rng);
    let steps = 1 + rng.below(20);
    if near {
        let widest = widest_inflation(&robot, &p, &x, &u, steps * substeps as u32);
        // From the whole inflation down to a thousandth of it, mostly inside.
        let mag = widest * libm::powf(10.0, -3.0 * rng.unit());
        let depth = if rng.unit() < 0.7 { mag } else { -mag };
        let duration = steps as f64 * tau;
        if place_corner(&robot, &mut g, &mut rng, &mut x, &u, duration, depth).is_none() {
            return Ok(());
        }
    }
    let m = g.view();
    if !state_valid(&robot, &m, &x) {
        return Ok(());
    }
    let out = propagate_checked(&robot, &m, &p, &x, &u, steps);
    let passed = match out {
        Ok(_) => steps,
        Err(Blocked::Collision(k) | Blocked::OutOfBounds(k)) => k,
    };
    prop_assert!(
        !fine_collides(&robot, &m, &x, &u, passed as f64 * tau, 0.0),
        "called free through step {passed} of {steps}, but 1 ms collides"
    );
    if let Err(Blocked::Collision(k)) = out {
        let widest = widest_inflation(&robot, &p, &x, &u, (k + 1) * substeps as u32);
        prop_assert!(
            fine_collides(
                &robot,
                &m,
                &x,
                &u,
                (k + 1) as f64 * tau,
                2.0 * widest + 1e-4
            ),
            "refused at step {k}, but 1 ms keeps more than {widest} m clear"
        );
    }
    Ok(())
}

/// Control steps of 25 to 100 ms in one or two sub-steps: up to 0.1 s per
/// sub-step, within which RK4's own end-state error stays under the
/// sweep's margin.
fn propagators() -> impl Strategy<Value = (u16, u16)> {
    (25u16..=100, 1u16..=2)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(1000))]

    #[test]
    fn car_never_free_when_fine_collides(
        seed in any::<u64>(), fill in 0.02f32..0.3, p in propagators(), near in any::<bool>()
    ) {
        edge_agrees_with_fine(Dubins::default(), seed, fill, false, p, near)?;
    }

    #[test]
    fn trailer_never_free_when_fine_collides(
        seed in any::<u64>(), fill in 0.02f32..0.3, p in propagators(), near in any::<bool>()
    ) {
        edge_agrees_with_fine(Trailer::default(), seed, fill, false, p, near)?;
    }

    #[test]
    fn quadrotor_never_free_when_fine_collides(
        seed in any::<u64>(), fill in 0.02f32..0.3, p in propagators(), near in any::<bool>()
    ) {
        edge_agrees_with_fine(Quadrotor::default(), seed, fill, true, p, near)?;
    }
}
