use firmware_sim::boot;
use host_tools::io::map::load_map;
use host_tools::io::problems::{generate, GenSettings};
use host_tools::robot::RobotKind;
use host_tools::run::{planner_steer, with_big_stack};
use s3f_core::integrate::Propagator;
use s3f_core::map::MapRef;
use s3f_core::planner::{Planner, Problem, RrtStarSettings, Sst, SstSettings, SteerRrtStar};
use s3f_core::robot::{Dubins, Dynamics, Quadrotor, Trailer};
use s3f_core::space::GoalRegion;

#[repr(C, align(4))]
struct Flash<T: ?Sized>(T);
static QUAD: &Flash<[u8]> = &Flash(*include_bytes!("../../models/quadrotor.s3f"));

fn cpu() -> f64 {
    let s = std::fs::read_to_string("/proc/thread-self/stat").unwrap();
    let f: Vec<&str> = s.rsplit(')').next().unwrap().split_whitespace().collect();
    (f[11].parse::<f64>().unwrap() + f[12].parse::<f64>().unwrap()) / 100.0
}

fn sst<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    name: &str,
    pr: Problem<'_, D, NX, NU>,
) {
    for seed in 0..3 {
        let mut p = Box::new(
            Sst::<_, NX, NU, 20000, 20000>::new(
                pr,
                SstSettings {
                    seed,
                    ..SstSettings::default()
                },
            )
            .unwrap(),
        );
        let t = cpu();
        let mut it = 0;
        while p.best().is_none() && it < 60_000 {
            p.step(100);
            it += 100;
        }
        eprintln!(
            "{name} sst seed {seed}: {} after {it} it, {:.2} s cpu, cost {:?}",
            p.best().is_some(),
            cpu() - t,
            p.best_cost()
        );
    }
}

fn quad(name: &str, map: MapRef<'_>, start: [f32; 12], goal: [f32; 12]) {
    let prop = Propagator::default();
    let q = Quadrotor {
        radius: 0.25,
        ..Quadrotor::default()
    };
    let armed = boot::arm(&QUAD.0, q, prop, true).unwrap();
    let pr = Problem::new(q, map, start, GoalRegion::new(goal), prop).unwrap();
    for seed in 0..3 {
        let rs = RrtStarSettings {
            seed,
            goal_bias: 0.2,
            max_near: 4,
            ..RrtStarSettings::default()
        };
        let st = planner_steer(armed.model.header.steer_settings(), rs.r_error, 80);
        let mut p = Box::new(
            SteerRrtStar::<_, _, 12, 4, 512, { 512 * 48 }>::new(pr, armed.steer_with(st), rs)
                .unwrap(),
        );
        let t = cpu();
        let mut it = 0;
        while p.best().is_none() && it < 300 {
            p.step(5);
            it += 5;
        }
        eprintln!(
            "{name} seed {seed}: {} after {it} it, {:.2} s cpu, nodes {}, cost {:?}",
            p.best().is_some(),
            cpu() - t,
            p.stats().nodes,
            p.best_cost()
        );
    }
}

#[test]
fn probe_all() {
    with_big_stack(|| {
        let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../maps/barn");
        for i in [74usize, 97, 5, 18, 25] {
            let m = load_map(&dir.join(format!("grid_{i}.txt"))).unwrap();
            let v = m.view();
            for (c0, c1) in [(2usize, 16usize), (14, 28)] {
                let (sx, sy) = v.cell_center(c0, 15);
                let (gx, gy) = v.cell_center(c1, 15);
                let d = Dubins { radius: 0.25 };
                if let Ok(pr) = Problem::new(
                    d,
                    v,
                    [sx, sy, 0.0, 0.0],
                    GoalRegion::new([gx, gy, 0.0, 0.0]),
                    Propagator::default(),
                ) {
                    sst(&format!("barn {i} {c0}-{c1} dubins"), pr);
                }
                let t = Trailer {
                    radius: 0.25,
                    ..Trailer::default()
                };
                if let Ok(pr) = Problem::new(
                    t,
                    v,
                    [sx, sy, 0.0, 0.0, 0.0],
                    GoalRegion::new([gx, gy, 0.0, 0.0, 0.0]),
                    Propagator::default(),
                ) {
                    sst(&format!("barn {i} {c0}-{c1} trailer"), pr);
                }
                let mut qs = [0.0f32; 12];
                (qs[0], qs[1], qs[2]) = (sx, sy, 1.5);
                let mut qg = qs;
                (qg[0], qg[1]) = (gx, gy);
                if Problem::new(
                    Quadrotor {
                        radius: 0.25,
                        ..Quadrotor::default()
                    },
                    v,
                    qs,
                    GoalRegion::new(qg),
                    Propagator::default(),
                )
                .is_ok()
                {
                    quad(&format!("barn {i} {c0}-{c1} quad"), v, qs, qg);
                }
            }
        }
    });
}
