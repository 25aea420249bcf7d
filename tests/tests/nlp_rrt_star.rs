//! NLP-RRT* behind the shared planner interface: the collocation solver
//! steers s3f-core's RRT*, and its solutions verify like any planner's.

use host_tools::nlp_steer::NlpSteer;
use s3f_core::integrate::Propagator;
use s3f_core::map::Grid;
use s3f_core::planner::{Planner, Problem, RrtStarSettings, SteerRrtStar};
use s3f_core::robot::Dubins;
use s3f_core::space::GoalRegion;

#[test]
fn nlp_rrt_star_connects_and_verifies() {
    let g = Grid::<900>::new(30).unwrap();
    let pr = Problem::new(
        Dubins::default(),
        g.view(),
        [-2.0, 0.0, 0.0, 0.0],
        GoalRegion::new([1.5, 1.0, 0.5, 0.0]),
        Propagator::default(),
    )
    .unwrap();
    let steer = NlpSteer::new(
        Dubins::default(),
        NlpSteer::<Dubins>::fast_settings(),
        pr.prop.tau,
    );
    let settings = RrtStarSettings {
        goal_bias: 0.5,
        seed: 2,
        ..RrtStarSettings::default()
    };
    let mut p = Box::new(SteerRrtStar::<_, _, 4, 2, 256, 8192>::new(pr, steer, settings).unwrap());
    let mut it = 0;
    while p.best().is_none() && it < 10 {
        p.step(1);
        it += 1;
    }
    let best = p.best().expect("NLP steering connects an empty-map pair");
    let cost = pr.verify(best).unwrap();
    // The rest-to-rest optimum is about 3.9 s; steering is time-quantised
    // to 0.05 s steps and ends within r_error of its target.
    assert!(cost > 3.0 && cost < 6.0, "{cost}");
    assert!(p.steering().calls > 0);
}
