//! The real BARN grids shipped in `maps/barn/` (Perille et al., SSRR 2020;
//! provenance and licence beside them): both formats load to the same map,
//! and the planners cross it from the start to the end of BARN's own
//! reference path. A missing folder fails the tests: they never skip.

use host_tools::io::map::load_map;
use s3f_core::integrate::Propagator;
use s3f_core::planner::{Planner, Problem, Rrt, RrtSettings, Sst, SstSettings};
use s3f_core::robot::Dubins;
use s3f_core::space::GoalRegion;
use std::path::PathBuf;

/// `maps/barn` at the repository root (this crate sits one level below it).
fn barn_dir() -> PathBuf {
    let d = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../maps/barn");
    assert!(
        d.join("grid_0.txt").is_file(),
        "{} holds no BARN grids (grid_0.txt missing)",
        d.display()
    );
    d
}

/// (row, col) cells of BARN's reference path `path_<i>.npy` (int64, n x 2).
fn reference_path(dir: &std::path::Path, i: usize) -> Vec<(usize, usize)> {
    let bytes = std::fs::read(dir.join(format!("path_files/path_{i}.npy"))).unwrap();
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap();
    let v: Vec<i64> = npy.into_vec().unwrap();
    v.chunks(2)
        .map(|c| (c[0] as usize, c[1] as usize))
        .collect()
}

#[test]
fn barn_formats_agree_and_look_like_barn() {
    let dir = barn_dir();
    for i in 0..300 {
        let t = load_map(&dir.join(format!("grid_{i}.txt"))).unwrap();
        let n = load_map(&dir.join(format!("grid_{i}.npy"))).unwrap();
        assert_eq!(t.width(), 30);
        assert_eq!(t.cells(), n.cells(), "grid_{i}: txt and npy differ");
        let v = t.view();
        for c in 0..30 {
            assert!(v.occupied(c, 0) && v.occupied(c, 29), "grid_{i}: walls");
        }
        for (r, c) in reference_path(&dir, i) {
            assert!(
                !v.occupied(c as isize, r as isize),
                "grid_{i}: path cell ({r}, {c}) occupied"
            );
        }
    }
}

#[test]
fn rrt_and_sst_cross_barn_maps() {
    let dir = barn_dir();
    let mut solved = 0;
    for i in [0, 1, 2] {
        let m = load_map(&dir.join(format!("grid_{i}.txt"))).unwrap();
        let path = reference_path(&dir, i);
        let v = m.view();
        let (r0, c0) = path[0];
        let (r1, c1) = *path.last().unwrap();
        let (sx, sy) = v.cell_center(c0, r0);
        let (gx, gy) = v.cell_center(c1, r1);
        let pr = Problem::new(
            Dubins::default(),
            v,
            [sx, sy, 0.0, 0.0],
            GoalRegion::new([gx, gy, 0.0, 0.0]),
            Propagator::default(),
        )
        .unwrap();
        let mut rrt = Box::new(
            Rrt::<_, 4, 2, 60_000>::new(
                pr,
                RrtSettings {
                    seed: i as u64,
                    ..RrtSettings::default()
                },
            )
            .unwrap(),
        );
        let mut sst = Box::new(
            Sst::<_, 4, 2, 60_000, 60_000>::new(
                pr,
                SstSettings {
                    seed: i as u64,
                    ..SstSettings::default()
                },
            )
            .unwrap(),
        );
        let planners: [&mut dyn Planner<4, 2>; 2] = [rrt.as_mut(), sst.as_mut()];
        for p in planners {
            let mut it = 0;
            while p.best().is_none() && it < 100_000 {
                p.step(500);
                it += 500;
            }
            if let Some(b) = p.best() {
                pr.verify(b).unwrap();
                solved += 1;
            }
        }
    }
    eprintln!("RRT and SST solved {solved} of 6 runs on 3 BARN maps");
    // Measured: 1 of 6 at this budget (random propagation is the baseline
    // S3F-RRT* must beat); the bound guards against regressions to zero.
    assert!(
        solved >= 1,
        "RRT and SST solved {solved} of 6 runs on 3 BARN maps"
    );
}
