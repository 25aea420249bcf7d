//! S3F-RRT* with the shipped dubins model behind the shared planner
//! interface: seeded runs on an empty map and on a generated BARN-style
//! map, iteration budgets (deterministic), every solution verified.

use host_tools::io::problems::{generate, GenSettings};
use host_tools::robot::RobotKind;
use host_tools::steering;
use s3f_core::integrate::Propagator;
use s3f_core::map::Grid;
use s3f_core::planner::{Planner, Problem, RrtStarSettings, SteerRrtStar};
use s3f_core::policy::MlpPolicy;
use s3f_core::robot::Dubins;
use s3f_core::space::GoalRegion;
use s3f_core::steer::{PolicySteer, SteerSettings};

const BLOB: &[u8] = include_bytes!("../../models/dubins.s3f");

fn solved(pr: &Problem<'_, Dubins, 4, 2>, seed: u64, max_iter: u32, fixed: bool) -> Option<f32> {
    let m = steering::load::<Dubins, 4, 2>(BLOB).unwrap();
    let (prop, st) = (m.header.propagator(), m.header.steer_settings());
    assert_eq!(prop, pr.prop);
    let settings = RrtStarSettings {
        seed,
        goal_bias: 0.1,
        ..RrtStarSettings::default()
    };
    let steer = PolicySteer::new(
        Dubins::default(),
        MlpPolicy::new(Dubins::default(), &m, fixed).unwrap(),
        prop,
        st.for_planner(settings.r_error, SteerSettings::PLANNER_STEPS),
    )
    .unwrap();
    let mut p = Box::new(
        SteerRrtStar::<_, _, 4, 2, 4096, { 4096 * 48 }>::new(*pr, steer, settings).unwrap(),
    );
    let mut it = 0;
    while p.best().is_none() && it < max_iter {
        p.step(10);
        it += 10;
    }
    p.best()
        .map(|b| pr.verify(b).expect("a reported solution must verify"))
}

#[test]
fn empty_map_dubins_in_both_arithmetics() {
    let g = Grid::<900>::new(30).unwrap();
    let pr = Problem::new(
        Dubins::default(),
        g.view(),
        [-3.0, -1.0, 0.0, 0.0],
        GoalRegion::new([2.5, 1.5, 1.0, 0.0]),
        Propagator::default(),
    )
    .unwrap();
    // Exact: the planner has no clock and the budget is in iterations.
    for fixed in [false, true] {
        let n = (0..4).filter_map(|s| solved(&pr, s, 200, fixed)).count();
        assert_eq!(n, 4, "fixed point {fixed}: {n}/4 solved");
    }
}

#[test]
fn generated_map_dubins() {
    let s = GenSettings {
        count: 1,
        maps: 1,
        seed: 11,
        min_separation: 5.0,
        ..GenSettings::default()
    };
    let (maps, probs) = generate(RobotKind::Dubins, &s).unwrap();
    let g = &probs[0];
    let pr = Problem::new(
        Dubins::default(),
        maps[0].view(),
        [g.start[0], g.start[1], g.start[2], g.start[3]],
        GoalRegion::new([g.goal[0], g.goal[1], g.goal[2], g.goal[3]]),
        Propagator::default(),
    )
    .unwrap();
    let n = (0..4).filter_map(|s| solved(&pr, s, 6000, false)).count();
    assert_eq!(n, 4, "{n}/4 solved");
}
