//! criterion benches of the planning core: one propagation step per robot,
//! one trajectory collision check, the cost per edge check of the
//! continuous check beside checking the sub-step states only, and planner
//! iterations per robot.

use criterion::{criterion_group, criterion_main, BatchSize, Criterion, Throughput};
use host_tools::io::problems::{generate, GenSettings};
use host_tools::robot::RobotKind;
use host_tools::HostMap;
use s3f_core::collision::{footprint_collides, propagate_checked, state_valid, Blocked};
use s3f_core::integrate::{rk4_step, Propagator};
use s3f_core::map::MapRef;
use s3f_core::planner::{Planner, Problem, Rrt, RrtSettings, Sst, SstSettings};
use s3f_core::rng::Rng;
use s3f_core::robot::{Dubins, Dynamics, Quadrotor, Trailer};
use s3f_core::space::{in_bounds, normalize, GoalRegion};
use s3f_core::Real;
use std::hint::black_box;

fn problem(robot: RobotKind) -> (HostMap, Vec<Real>, Vec<Real>) {
    let s = GenSettings {
        count: 1,
        maps: 1,
        seed: 4,
        ..GenSettings::default()
    };
    let (mut maps, probs) = generate(robot, &s).unwrap();
    let g = probs.into_iter().next().unwrap();
    (maps.remove(0), g.start, g.goal)
}

fn propagation(c: &mut Criterion) {
    let p = Propagator::default();
    let mut g = c.benchmark_group("propagate_one_step");
    g.bench_function("dubins", |b| {
        b.iter(|| {
            p.propagate(
                &Dubins::default(),
                black_box(&[0.0, 0.0, 0.3, 1.0]),
                black_box(&[0.5, 0.2]),
                1,
            )
        })
    });
    g.bench_function("trailer", |b| {
        b.iter(|| {
            p.propagate(
                &Trailer::default(),
                black_box(&[0.0, 0.0, 0.3, 1.0, 0.1]),
                black_box(&[0.5, 0.1]),
                1,
            )
        })
    });
    let q = Quadrotor::default();
    let mut x = [0.0; 12];
    x[2] = 2.0;
    g.bench_function("quadrotor", |b| {
        b.iter(|| p.propagate(&q, black_box(&x), black_box(&[3.0, 2.9, 3.0, 2.9]), 1))
    });
    g.finish();
}

fn collision(c: &mut Criterion) {
    let (map, a, _) = problem(RobotKind::Trailer);
    let p = Propagator::default();
    let x: [Real; 5] = a.try_into().unwrap();
    // Ten control steps (0.5 s, 20 checked sub-steps) of a gentle turn.
    c.bench_function("trajectory_check_trailer_10_steps", |b| {
        b.iter(|| {
            propagate_checked(
                &Trailer::default(),
                &map.view(),
                &p,
                black_box(&x),
                black_box(&[0.8, 0.1]),
                10,
            )
        })
    });
}

/// The check before the continuous one, for comparison: the footprint at
/// the end of every sub-step only.
fn substep_states_checked<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    map: &MapRef<'_>,
    prop: &Propagator,
    x: &[Real; NX],
    u: &[Real; NU],
    steps: u32,
) -> Result<[Real; NX], Blocked> {
    let mut s = *x;
    for step in 0..steps {
        for _ in 0..prop.substeps {
            s = rk4_step(robot, &s, u, prop.h());
            normalize::<D, NX, NU>(&mut s);
            if !in_bounds(robot, &s) {
                return Err(Blocked::OutOfBounds(step));
            }
            if footprint_collides(map, &robot.footprint(&s)) {
                return Err(Blocked::Collision(step));
            }
        }
    }
    Ok(s)
}

/// Edges as RRT and SST draw them: a valid state from the robot's planner
/// sampling, one of its random controls, 1 to 10 steps.
type Edge<const NX: usize, const NU: usize> = ([Real; NX], [Real; NU], u32);

/// 256 seeded edges on a map; how many of them each check passes.
fn edge_checks<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    c: &mut Criterion,
    robot: D,
    kind: RobotKind,
) {
    let (map, _, _) = problem(kind);
    let (m, p) = (map.view(), Propagator::default());
    let mut rng = Rng::new(11);
    let mut edges: Vec<Edge<NX, NU>> = Vec::new();
    while edges.len() < 256 {
        let x = robot.sample_state(&mut rng);
        if state_valid(&robot, &m, &x) {
            edges.push((
                x,
                robot.sample_control(&mut rng),
                rng.range_inclusive(1, 10),
            ));
        }
    }
    let old = edges
        .iter()
        .filter(|(x, u, n)| substep_states_checked(&robot, &m, &p, x, u, *n).is_ok())
        .count();
    let new = edges
        .iter()
        .filter(|(x, u, n)| propagate_checked(&robot, &m, &p, x, u, *n).is_ok())
        .count();
    eprintln!("edge_check/{kind}: {old} of 256 edges pass the sub-step states, {new} the continuous check");
    let mut g = c.benchmark_group(format!("edge_check/{kind}"));
    g.throughput(Throughput::Elements(edges.len() as u64));
    g.bench_function("substep_states", |b| {
        b.iter(|| {
            for (x, u, n) in &edges {
                black_box(substep_states_checked(&robot, &m, &p, x, u, *n)).ok();
            }
        })
    });
    g.bench_function("continuous", |b| {
        b.iter(|| {
            for (x, u, n) in &edges {
                black_box(propagate_checked(&robot, &m, &p, x, u, *n)).ok();
            }
        })
    });
    g.finish();
}

fn edges(c: &mut Criterion) {
    edge_checks(c, Dubins::default(), RobotKind::Dubins);
    edge_checks(c, Trailer::default(), RobotKind::Trailer);
    edge_checks(c, Quadrotor::default(), RobotKind::Quadrotor);
}

fn iterations<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    c: &mut Criterion,
    robot: D,
    kind: RobotKind,
) {
    let (map, a, b) = problem(kind);
    let pr = Problem::new(
        robot,
        map.view(),
        a.try_into().unwrap(),
        GoalRegion::new(b.try_into().unwrap()),
        Propagator::default(),
    )
    .unwrap();
    let mut g = c.benchmark_group(format!("planner_1000_iterations/{kind}"));
    g.throughput(Throughput::Elements(1000));
    g.sample_size(20);
    g.bench_function("rrt", |bch| {
        bch.iter_batched_ref(
            || Box::new(Rrt::<D, NX, NU, 20_000>::new(pr, RrtSettings::default()).unwrap()),
            |p| p.step(1000),
            BatchSize::LargeInput,
        )
    });
    g.bench_function("sst", |bch| {
        bch.iter_batched_ref(
            || Box::new(Sst::<D, NX, NU, 20_000, 20_000>::new(pr, SstSettings::default()).unwrap()),
            |p| p.step(1000),
            BatchSize::LargeInput,
        )
    });
    g.finish();
}

fn planners(c: &mut Criterion) {
    iterations(c, Dubins::default(), RobotKind::Dubins);
    iterations(c, Trailer::default(), RobotKind::Trailer);
    iterations(c, Quadrotor::default(), RobotKind::Quadrotor);
}

criterion_group!(benches, propagation, collision, edges, planners);
criterion_main!(benches);
