//! The two ways S3F-RRT* keeps its edges grow the same tree: control
//! segments (the host's default) and what regenerates them (the firmware's
//! `RegenPool`: the endpoints of each steering call, steered again when the
//! controls are needed). Over S3F's deterministic fixed-point policy every
//! regenerated edge is the stored one, so the same seed gives the same
//! nodes, rewires and best path, on a real BARN grid from left to right.

use host_tools::io::map::load_map;
use host_tools::steering;
use s3f_core::edge::RegenPool;
use s3f_core::planner::{Planner, Problem, RrtStarSettings, SteerRrtStar};
use s3f_core::policy::MlpPolicy;
use s3f_core::robot::Dubins;
use s3f_core::space::GoalRegion;
use s3f_core::steer::{PolicySteer, SteerSettings};

const BLOB: &[u8] = include_bytes!("../../models/dubins.s3f");

#[test]
fn regenerated_edges_grow_the_same_tree_as_stored_segments() {
    let m = steering::load::<Dubins, 4, 2>(BLOB).unwrap();
    let (prop, st) = (m.header.propagator(), m.header.steer_settings());
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../maps/barn");
    let map = load_map(&dir.join("grid_5.txt")).unwrap();
    let v = map.view();
    // The first and last cells of BARN's reference path for grid 5.
    let (sx, sy) = v.cell_center(0, 23);
    let (gx, gy) = v.cell_center(29, 22);
    let pr = Problem::new(
        Dubins::default(),
        v,
        [sx, sy, 0.0, 0.0],
        GoalRegion::new([gx, gy, 0.0, 0.0]),
        prop,
    )
    .unwrap();
    for (paper, base) in [
        (true, RrtStarSettings::paper()),
        (false, RrtStarSettings::default()),
    ] {
        let settings = RrtStarSettings {
            seed: 1,
            goal_bias: 0.1,
            ..base
        };
        let steer = || {
            PolicySteer::new(
                Dubins::default(),
                MlpPolicy::new(Dubins::default(), &m, true).unwrap(),
                prop,
                st.for_planner(settings.r_error, SteerSettings::PLANNER_STEPS),
            )
            .unwrap()
        };
        let mut segs = Box::new(
            SteerRrtStar::<_, _, 4, 2, 1024, { 1024 * 80 }>::new(pr, steer(), settings).unwrap(),
        );
        let mut regen = Box::new(
            SteerRrtStar::<_, _, 4, 2, 1024, 0, RegenPool<4, 1024>>::new(pr, steer(), settings)
                .unwrap(),
        );
        for _ in 0..30 {
            segs.step(5);
            regen.step(5);
            assert_eq!(segs.stats(), regen.stats());
            assert_eq!(segs.rewired(), regen.rewired());
            assert_eq!(segs.best(), regen.best());
        }
        // The paper's search rewires within these iterations; the default
        // skips the rewires its time bound rules out.
        if paper {
            assert!(regen.rewired() > 0, "rewiring was exercised");
        }
        let best = regen
            .best()
            .expect("grid 5 is solved within 150 iterations");
        pr.verify(best).unwrap();
        let a: Vec<_> = segs.tree().iter().map(|(_, n)| n.state).collect();
        let b: Vec<_> = regen.tree().iter().map(|(_, n)| n.state).collect();
        assert_eq!(a, b);
        assert_eq!(regen.edges().used(), regen.tree().len() - 1);
    }
}
