//! criterion bench of one S3F-RRT* iteration per robot with the shipped
//! models (`models/ROBOT.s3f`), on a generated BARN-style problem: the
//! planner is warmed up for 100 iterations, then each measured call is one
//! more iteration of the same run (sample, NearTo, steer, rewire).
//! Iterations per second are the inverse of the reported time. Each robot
//! twice: the default search, and the paper's (`RrtStarSettings::paper`),
//! both with the policy in fixed point, as `s3f plan` and `s3f bench` steer
//! by default.

use criterion::{criterion_group, criterion_main, Criterion};
use host_tools::io::problems::{generate, GenSettings};
use host_tools::robot::RobotKind;
use host_tools::run::{with_big_stack, S3F_CAP};
use host_tools::steering;
use s3f_core::planner::{Planner, Problem, RrtStarSettings, SteerRrtStar};
use s3f_core::policy::MlpPolicy;
use s3f_core::robot::{Dubins, Dynamics, Quadrotor, Trailer};
use s3f_core::space::GoalRegion;
use s3f_core::steer::{PolicySteer, SteerSettings};
use s3f_core::Real;
use std::time::Duration;

fn iteration<D: Dynamics<NX, NU> + Default + Send + Sync, const NX: usize, const NU: usize>(
    c: &mut Criterion,
    kind: RobotKind,
    search: &str,
    base: RrtStarSettings,
) {
    let path = format!("{}/../models/{}.s3f", env!("CARGO_MANIFEST_DIR"), D::NAME);
    let Ok(bytes) = std::fs::read(&path) else {
        eprintln!("no {path}: skipped");
        return;
    };
    let m = steering::load::<D, NX, NU>(&bytes).unwrap();
    let gen = GenSettings {
        count: 1,
        maps: 1,
        seed: 4242,
        ..GenSettings::default()
    };
    let (maps, probs) = generate(kind, &gen).unwrap();
    let g = &probs[0];
    let start = <[Real; NX]>::try_from(&g.start[..]).unwrap();
    let goal = <[Real; NX]>::try_from(&g.goal[..]).unwrap();
    let robot = D::default();
    let prop = m.header.propagator();
    let pr = Problem::new(robot, maps[0].view(), start, GoalRegion::new(goal), prop).unwrap();
    let steer_settings = m
        .header
        .steer_settings()
        .for_planner(base.r_error, SteerSettings::PLANNER_STEPS);
    // As `s3f plan` sets it: one steer call's longest edge.
    let horizon = steer_settings.steps as Real * prop.tau;
    let settings = RrtStarSettings {
        seed: 1,
        goal_bias: 0.1,
        steer_horizon: base.steer_horizon.min(horizon),
        ..base
    };
    let policy = MlpPolicy::new(robot, &m, true).unwrap();
    let steer = PolicySteer::new(robot, policy, prop, steer_settings).unwrap();
    // Built and warmed on a large stack (the planner is built in place
    // before it is boxed); one iteration needs little.
    let mut p = with_big_stack(|| {
        let mut p = Box::new(
            SteerRrtStar::<_, _, NX, NU, S3F_CAP, { S3F_CAP * 48 }>::new(pr, steer, settings)
                .unwrap(),
        );
        p.step(100);
        p
    });
    c.bench_function(&format!("s3f-rrt* iteration {} {search}", D::NAME), |b| {
        b.iter(|| p.step(1))
    });
    let s = p.stats();
    eprintln!(
        "{} {search}: {} iterations, {} nodes, {} steer calls",
        D::NAME,
        s.iterations,
        s.nodes,
        p.steer_calls()
    );
}

fn benches(c: &mut Criterion) {
    for (search, s) in [
        ("default", RrtStarSettings::default()),
        ("paper", RrtStarSettings::paper()),
    ] {
        iteration::<Dubins, 4, 2>(c, RobotKind::Dubins, search, s);
        iteration::<Trailer, 5, 2>(c, RobotKind::Trailer, search, s);
        iteration::<Quadrotor, 12, 4>(c, RobotKind::Quadrotor, search, s);
    }
}

criterion_group! {
    name = planner;
    config = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(8));
    targets = benches
}
criterion_main!(planner);
