//! Each robot's admissible time bound (`Dynamics::min_time_bound`) never
//! exceeds the NLP's optimal time on the committed references
//! (`models/eval/references/`): what lets S3F-RRT* prune with it.

use host_tools::pairs::random_pair;
use host_tools::references::read_cache;
use host_tools::robot::RobotKind;
use s3f_core::robot::{Dubins, Dynamics, Quadrotor, Slack, Trailer};
use s3f_core::Real;
use std::path::Path;

fn check<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(robot: D, kind: RobotKind) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../models/eval/references")
        .join(format!("{kind}-nlp-seed9001.csv"));
    let refs = read_cache(&path, 9001).unwrap();
    let (mut n, mut ratio_sum, mut worst): (usize, f64, f64) = (0, 0.0, 0.0);
    for r in refs.iter().filter(|r| r.converged()) {
        let (a, b) = random_pair(kind, 9001, r.index);
        let a: Vec<Real> = a.iter().map(|&v| v as Real).collect();
        let b: Vec<Real> = b.iter().map(|&v| v as Real).collect();
        let a = <[Real; NX]>::try_from(&a[..]).unwrap();
        let b = <[Real; NX]>::try_from(&b[..]).unwrap();
        let lb = robot.min_time_bound(&a, &b, Slack::EXACT) as f64;
        assert!(
            lb <= r.tf * (1.0 + 1e-4) + 1e-4,
            "{kind} pair {}: bound {lb} s above the optimum {} s",
            r.index,
            r.tf
        );
        // A goal region is easier to reach than its centre.
        let region = Slack {
            position: 0.3,
            angle: 0.3,
            free_velocity: true,
        };
        assert!(robot.min_time_bound(&a, &b, region) as f64 <= lb + 1e-5);
        n += 1;
        ratio_sum += lb / r.tf;
        worst = worst.max(lb / r.tf);
    }
    assert!(n >= 100, "{kind}: only {n} references");
    let mean = ratio_sum / n as f64;
    eprintln!("{kind}: {n} optima, bound / t_f mean {mean:.3}, largest {worst:.3}");
    // Not vacuous: the bound carries information.
    assert!(mean > 0.2, "{kind}: bound / t_f only {mean:.3} on average");
}

#[test]
fn time_bounds_never_exceed_the_nlp_optimum() {
    check(Dubins::default(), RobotKind::Dubins);
    check(Trailer::default(), RobotKind::Trailer);
    check(Quadrotor::default(), RobotKind::Quadrotor);
}
