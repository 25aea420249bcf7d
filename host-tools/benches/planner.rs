//! criterion bench of one S3F-RRT* iteration per robot with the shipped
//! models (`models/ROBOT.s3f`, and the car's planning student
//! `models/dubins-plan.s3f`), on a generated BARN-style problem: the
//! planner is warmed up for 100 iterations, then each measured call is one
//! more iteration of the same run (sample, NearTo, steer, rewire).
//! Iterations per second are the inverse of the reported time. Each robot
//! with the default search, and the paper's (`RrtStarSettings::paper`),
//! both with the policy in fixed point, as `s3f plan` and `s3f bench` steer
//! by default; the default search twice more: its steer calls' rollouts in
//! lockstep (batched forward passes, as the planners steer) and one after
//! the other (`sequential`, a bare `SteerWork`). The two build the same
//! tree, so they time the same iterations. `S3F_BENCH_CPU_TIME=1` measures
//! the thread's CPU time instead of the wall clock (for a shared machine).

#[path = "common/cpu_time.rs"]
mod cpu_time;

use cpu_time::CpuTime;
use criterion::measurement::Measurement;
use criterion::Criterion;
use host_tools::io::problems::{generate, GenSettings};
use host_tools::robot::RobotKind;
use host_tools::run::{with_big_stack, S3F_CAP};
use host_tools::steering;
use s3f_core::edge::Steer;
use s3f_core::planner::{Planner, Problem, RrtStarSettings, SteerRrtStar};
use s3f_core::policy::MlpPolicy;
use s3f_core::robot::{Dubins, Dynamics, Quadrotor, Trailer};
use s3f_core::space::GoalRegion;
use s3f_core::steer::{PolicySteer, SteerSettings, SteerWork};
use s3f_core::Real;
use std::time::Duration;

/// How a steer call rolls out its candidates.
#[derive(Clone, Copy, PartialEq)]
enum Rollouts {
    /// Together, one batched forward pass per step (`SteerScratch`).
    Lockstep,
    /// One after the other (a bare `SteerWork`).
    Sequential,
}

#[allow(clippy::too_many_arguments)]
fn iteration<
    M: Measurement + 'static,
    D: Dynamics<NX, NU> + Default + Send + Sync,
    const NX: usize,
    const NU: usize,
>(
    c: &mut Criterion<M>,
    kind: RobotKind,
    model: &str,
    search: &str,
    base: RrtStarSettings,
    rollouts: Rollouts,
) {
    let path = format!("{}/../models/{model}.s3f", env!("CARGO_MANIFEST_DIR"));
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
    let mut name = format!("s3f-rrt* iteration {model} {search}");
    match rollouts {
        Rollouts::Lockstep => {
            let steer = PolicySteer::new(robot, policy, prop, steer_settings).unwrap();
            measure(c, &name, pr, steer, settings);
        }
        Rollouts::Sequential => {
            name.push_str(" sequential");
            let work = SteerWork::<NX, NU>::new();
            let steer =
                PolicySteer::with_scratch(robot, policy, prop, steer_settings, work).unwrap();
            measure(c, &name, pr, steer, settings);
        }
    }
}

/// Warm a planner steering with `steer` up for 100 iterations, then time
/// one more iteration per call.
fn measure<M, D, S, const NX: usize, const NU: usize>(
    c: &mut Criterion<M>,
    name: &str,
    pr: Problem<'_, D, NX, NU>,
    steer: S,
    settings: RrtStarSettings,
) where
    M: Measurement + 'static,
    D: Dynamics<NX, NU> + Send + Sync,
    S: Steer<NX, NU> + Send,
{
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
    c.bench_function(name, |b| b.iter(|| p.step(1)));
    let s = p.stats();
    eprintln!(
        "{name}: {} iterations, {} nodes, {} steer calls",
        s.iterations,
        s.nodes,
        p.steer_calls()
    );
}

fn benches<M: Measurement + 'static>(c: &mut Criterion<M>) {
    use Rollouts::{Lockstep, Sequential};
    for (search, s, rollouts) in [
        ("default", RrtStarSettings::default(), Lockstep),
        ("default", RrtStarSettings::default(), Sequential),
        ("paper", RrtStarSettings::paper(), Lockstep),
    ] {
        for model in ["dubins", "dubins-plan"] {
            iteration::<M, Dubins, 4, 2>(c, RobotKind::Dubins, model, search, s, rollouts);
        }
        iteration::<M, Trailer, 5, 2>(c, RobotKind::Trailer, "trailer", search, s, rollouts);
        iteration::<M, Quadrotor, 12, 4>(c, RobotKind::Quadrotor, "quadrotor", search, s, rollouts);
    }
}

fn config<M: Measurement + 'static>(c: Criterion<M>) -> Criterion<M> {
    c.sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(8))
        .configure_from_args()
}

fn main() {
    if std::env::var_os("S3F_BENCH_CPU_TIME").is_some_and(|v| v == "1") {
        let mut c = config(Criterion::default().with_measurement(CpuTime));
        benches(&mut c);
        c.final_summary();
    } else {
        let mut c = config(Criterion::default());
        benches(&mut c);
        c.final_summary();
    }
}
