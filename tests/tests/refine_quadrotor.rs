//! Terminal refinement lands the shipped quadrotor policy's near misses:
//! the queries its default steering ends in bounds but more than 0.1 d_s
//! from the goal. (The open-loop Gauss-Newton step refinement used before
//! session 11 moved almost none of them: the quadrotor is open-loop
//! unstable about its trajectories.)

use host_tools::pairs::random_pair;
use host_tools::robot::RobotKind;
use host_tools::steering::{load_models, steer, Options, Work};
use s3f_core::refine::RefineSettings;
use s3f_core::robot::Quadrotor;

#[test]
fn refinement_lands_the_quadrotor_policys_near_misses() {
    let blob: &[u8] = include_bytes!("../../models/quadrotor.s3f");
    let ms = load_models::<Quadrotor, 12, 4>(blob, &[]).unwrap();
    let q = Quadrotor::default();
    let mut work = Work::<12, 4>::boxed();
    let plain = Options::default();
    let refined = Options {
        refine: RefineSettings {
            iterations: 10,
            tolerance: 0.05,
            shorten: 0,
        },
        ..plain
    };
    let (mut misses, mut landed) = (0, 0);
    for i in 0..150 {
        let (a, b) = random_pair(RobotKind::Quadrotor, 9001, i);
        let o = steer(q, &ms, &plain, &mut work, &a, &b).unwrap();
        let ratio = o.df / o.ds;
        if !(o.admissible && ratio > 0.1 && ratio <= 0.3) {
            continue;
        }
        misses += 1;
        let r = steer(q, &ms, &refined, &mut work, &a, &b).unwrap();
        // Never worse, never out of bounds, same duration (no shortening).
        assert!(r.df <= o.df, "pair {i}: {} > {}", r.df, o.df);
        assert!(r.admissible, "pair {i}");
        assert!((r.duration - o.duration).abs() < 1e-6, "pair {i}");
        if r.df <= 0.1 * r.ds {
            landed += 1;
        }
    }
    eprintln!("landed {landed} of {misses}");
    assert!(misses >= 8, "only {misses} near misses in 150 pairs");
    assert!(
        landed * 10 >= misses * 8,
        "refinement landed {landed} of {misses} near misses"
    );
}
