//! Terminal refinement lands the shipped quadrotor policy's near misses
//! (the queries its default steering ends in bounds but more than 0.1 d_s
//! from the goal) and brings most of its rollouts that leave the state
//! bounds back inside. (The open-loop Gauss-Newton step that earlier
//! versions of refinement took moved almost none of them: the quadrotor is
//! open-loop unstable about its trajectories.)

use host_tools::pairs::random_pair;
use host_tools::robot::RobotKind;
use host_tools::steering::{load_models, steer, Options, Work};
use s3f_core::robot::Quadrotor;
use s3f_core::steer::refine::RefineSettings;

#[test]
fn refinement_lands_the_quadrotor_policys_misses_and_brings_it_inside() {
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
    let (mut outside, mut inside) = (0, 0);
    for i in 0..150 {
        let (a, b) = random_pair(RobotKind::Quadrotor, 9001, i);
        let o = steer(q, &ms, &plain, &mut work, &a, &b).unwrap();
        let ratio = o.df / o.ds;
        if !o.admissible {
            outside += 1;
            let r = steer(q, &ms, &refined, &mut work, &a, &b).unwrap();
            if r.admissible {
                // Brought inside: and no farther from the goal than the
                // tolerance or the rollout's end.
                assert!(r.df <= o.df.max(0.05 * o.ds) * 1.001, "pair {i}");
                inside += 1;
            } else {
                assert_eq!(r.df, o.df, "pair {i}: changed but still outside");
            }
            continue;
        }
        if !(ratio > 0.1 && ratio <= 0.3) {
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
    eprintln!("landed {landed} of {misses}; brought {inside} of {outside} inside");
    assert!(outside >= 8, "only {outside} rollouts outside the bounds");
    assert!(
        inside * 2 >= outside,
        "refinement brought {inside} of {outside} rollouts inside"
    );
    assert!(misses >= 8, "only {misses} near misses in 150 pairs");
    assert!(
        landed * 10 >= misses * 8,
        "refinement landed {landed} of {misses} near misses"
    );
}
