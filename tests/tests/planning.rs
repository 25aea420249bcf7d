//! Seeded planning fixtures: every planner on an empty map and on a
//! generated BARN-style map, for each robot, with exact success counts:
//! the budgets are iterations (`step(500)` until a solution or the budget),
//! not wall time, and s3f-core reads no clock, so every run gives the same
//! counts (checked across runs and thread counts). A count that moves is a
//! change of behaviour to look at, not noise.

use host_tools::io::problems::{generate, GenSettings};
use host_tools::robot::RobotKind;
use host_tools::HostMap;
use s3f_core::integrate::Propagator;
use s3f_core::map::Grid;
use s3f_core::planner::{Planner, Problem, Rrt, RrtSettings, Sst, SstSettings};
use s3f_core::robot::{Dubins, Dynamics, Quadrotor, Trailer};
use s3f_core::space::GoalRegion;
use s3f_core::Real;

const CAP: usize = 20_000;
const SEEDS: u64 = 5;

/// Solve with `make(seed)` for each seed; count verified solutions.
fn successes<D: Dynamics<NX, NU>, P: Planner<NX, NU>, const NX: usize, const NU: usize>(
    pr: &Problem<'_, D, NX, NU>,
    max_iter: u32,
    mut make: impl FnMut(u64) -> Box<P>,
) -> usize {
    (0..SEEDS)
        .filter(|&seed| {
            let mut boxed = make(seed);
            let p = boxed.as_mut();
            let mut it = 0;
            while p.best().is_none() && it < max_iter {
                p.step(500);
                it += 500;
            }
            match p.best() {
                Some(b) => {
                    pr.verify(b).expect("a reported solution must verify");
                    true
                }
                None => false,
            }
        })
        .count()
}

fn both<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    pr: &Problem<'_, D, NX, NU>,
    max_iter: u32,
) -> (usize, usize) {
    let rrt = successes(pr, max_iter, |seed| {
        Box::new(
            Rrt::<D, NX, NU, CAP>::new(
                *pr,
                RrtSettings {
                    seed,
                    ..RrtSettings::default()
                },
            )
            .unwrap(),
        )
    });
    let sst = successes(pr, max_iter, |seed| {
        Box::new(
            Sst::<D, NX, NU, CAP, CAP>::new(
                *pr,
                SstSettings {
                    seed,
                    ..SstSettings::default()
                },
            )
            .unwrap(),
        )
    });
    (rrt, sst)
}

fn empty() -> Grid<900> {
    Grid::new(30).unwrap()
}

#[test]
fn empty_map_dubins() {
    let g = empty();
    let pr = Problem::new(
        Dubins::default(),
        g.view(),
        [-1.0, 0.0, 0.0, 0.0],
        GoalRegion::new([1.0, 0.0, 0.0, 0.0]),
        Propagator::default(),
    )
    .unwrap();
    let (rrt, sst) = both(&pr, 30_000);
    assert_eq!((rrt, sst), (4, 4), "solved of 5: (rrt, sst)");
}

#[test]
fn empty_map_trailer() {
    let g = empty();
    let pr = Problem::new(
        Trailer::default(),
        g.view(),
        [-1.0, 0.0, 0.0, 0.0, 0.0],
        GoalRegion::new([1.0, 0.0, 0.0, 0.0, 0.0]),
        Propagator::default(),
    )
    .unwrap();
    let (rrt, sst) = both(&pr, 30_000);
    assert_eq!((rrt, sst), (5, 5), "solved of 5: (rrt, sst)");
}

fn hover(x: Real, y: Real, z: Real) -> [Real; 12] {
    let mut s = [0.0; 12];
    s[0] = x;
    s[1] = y;
    s[2] = z;
    s
}

#[test]
fn empty_map_quadrotor_climb() {
    // Random propagation rarely reaches a 12-D goal region (OMPL 1.5.2's
    // SST solved 2 of 25 BARN-style quadrotor problems in 30 s):
    // a 1 m climb from hover to hover is what the baselines can do.
    let g = empty();
    let pr = Problem::new(
        Quadrotor::default(),
        g.view(),
        hover(0.0, 0.0, 1.0),
        GoalRegion::new(hover(0.0, 0.0, 2.0)),
        Propagator::default(),
    )
    .unwrap();
    let (rrt, sst) = both(&pr, 30_000);
    assert_eq!((rrt, sst), (1, 3), "solved of 5: (rrt, sst)");
}

/// The first generated problem of a robot (start and goal at least
/// `min_sep` metres apart) with its generated map.
fn generated(robot: RobotKind, min_sep: Real) -> (HostMap, Vec<Real>, Vec<Real>) {
    let s = GenSettings {
        count: 1,
        maps: 1,
        seed: 11,
        min_separation: min_sep,
        ..GenSettings::default()
    };
    let (mut maps, probs) = generate(robot, &s).unwrap();
    let g = probs.into_iter().next().unwrap();
    (maps.remove(0), g.start, g.goal)
}

#[test]
fn generated_map_dubins() {
    let (m, a, b) = generated(RobotKind::Dubins, 5.0);
    let pr = Problem::new(
        Dubins::default(),
        m.view(),
        a.try_into().unwrap(),
        GoalRegion::new(b.try_into().unwrap()),
        Propagator::default(),
    )
    .unwrap();
    let (rrt, sst) = both(&pr, 60_000);
    assert_eq!((rrt, sst), (5, 2), "solved of 5: (rrt, sst)");
}

#[test]
fn generated_map_trailer() {
    // Turning a trailer around at 1 m/s with a 1 m turning radius is beyond
    // random propagation at this budget (OMPL 1.5.2's RRT and SST fail 68-84 % in
    // 10 s), so the fixture is a 2.5 m drive along the start heading
    // on a generated map: the first generated start with 2.5 m of free,
    // straight road ahead.
    let gs = GenSettings {
        count: 20,
        maps: 1,
        seed: 11,
        ..GenSettings::default()
    };
    let (maps, probs) = generate(RobotKind::Trailer, &gs).unwrap();
    let m = &maps[0];
    let t = Trailer::default();
    let ahead = |s: &[Real; 5], d: Real| {
        let mut g = *s;
        g[0] += d * s[2].cos();
        g[1] += d * s[2].sin();
        g
    };
    let start: [Real; 5] = probs
        .iter()
        .map(|p| <[Real; 5]>::try_from(p.start.clone()).unwrap())
        .find(|s| {
            (0..=25).all(|k| {
                s3f_core::collision::state_valid(&t, &m.view(), &ahead(s, 0.1 * k as Real))
            })
        })
        .expect("no start with free road ahead");
    let goal = ahead(&start, 2.5);
    let pr = Problem::new(
        t,
        m.view(),
        start,
        GoalRegion::new(goal),
        Propagator::default(),
    )
    .unwrap();
    let (rrt, sst) = both(&pr, 60_000);
    assert_eq!((rrt, sst), (5, 4), "solved of 5: (rrt, sst)");
}

#[test]
fn generated_map_quadrotor_climb() {
    let (m, a, _) = generated(RobotKind::Quadrotor, 5.0);
    let mut b = a.clone();
    b[2] = if a[2] < 3.0 { a[2] + 1.0 } else { a[2] - 1.0 };
    let pr = Problem::new(
        Quadrotor::default(),
        m.view(),
        a.try_into().unwrap(),
        GoalRegion::new(b.try_into().unwrap()),
        Propagator::default(),
    )
    .unwrap();
    let (rrt, sst) = both(&pr, 30_000);
    // Exact for these seeds and budgets (no clock in the planners); a change
    // of the planners' checks (the continuous collision check) moves them.
    assert_eq!((rrt, sst), (1, 2), "solved of 5: (rrt, sst)");
}
