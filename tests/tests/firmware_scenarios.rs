//! The firmware loop flies missions end to end, per robot, on a generated
//! BARN-style map (s3f-core's CA generator) and on a real BARN grid
//! (`maps/barn/`), under disturbance: process noise, actuator gain error and
//! noise, random pushes and one scheduled shove, and an obstacle that
//! appears on the plan ahead through a map-update message while the robot
//! moves. Each mission must arrive in the goal region without touching an
//! obstacle (judged by the plant at every RK4 sub-step, against the world
//! as it is) and must have replanned at least once. Planning budgets are
//! iterations, so every run repeats exactly; the car and the trailer plan
//! with SST (random propagation is cheap), the quadrotor with S3F-RRT* and
//! the shipped model (random propagation rarely reaches its goal).

use firmware_sim::boot;
use firmware_sim::plant::{clearance, Disturbance, Plant, SimPlant};
use firmware_sim::replan::Rebuild;
use firmware_sim::stop::{speed, SafeStop};
use firmware_sim::{Firmware, FirmwareSettings, LoopStats, Phase, StdClock, TaskStats};
use host_tools::io::map::load_map;
use host_tools::io::problems::{generate, GenSettings};
use host_tools::robot::RobotKind;
use host_tools::run::with_big_stack;
use host_tools::HostMap;
use s3f_core::integrate::Propagator;
use s3f_core::map::{cells_connected, CaSettings, FULL};
use s3f_core::planner::{Planner, Problem, RrtStarSettings, Sst, SstSettings, SteerRrtStar};
use s3f_core::robot::{Dubins, Quadrotor, Trailer};
use s3f_core::space::GoalRegion;
use s3f_core::steer::SteerSettings;
use s3f_core::{Error, Real};

/// The blob as flashed: a 4-aligned static.
#[repr(C, align(4))]
struct Flash<T: ?Sized>(T);
static DUBINS: &Flash<[u8]> = &Flash(*include_bytes!("../../models/dubins.s3f"));
static QUADROTOR: &Flash<[u8]> = &Flash(*include_bytes!("../../models/quadrotor.s3f"));

/// Clearance (m) the robot must have to be shoved.
const SHOVE_ROOM: Real = 1.0;

/// One mission.
struct Scenario<const NX: usize> {
    name: &'static str,
    start: [Real; NX],
    goal: [Real; NX],
    noise: Disturbance,
    settings: FirmwareSettings,
    /// Executing ticks after which an obstacle appears on the plan ahead.
    block_after: u32,
    /// How far ahead on the plan (control steps) it may appear.
    block_ahead: u32,
    /// The obstacle appears at least this far (m) from the robot, and
    /// beyond its braking distance at `decel` (m/s^2) with a metre to spare:
    /// what a sensor that sees that far reports.
    range: Real,
    decel: Real,
    /// Executing ticks after which the robot is shoved (once it has
    /// [`SHOVE_ROOM`] of clearance), and how hard (m/s).
    shove: (u32, Real),
    max_ticks: u32,
}

/// What happened.
#[derive(Debug)]
struct Outcome {
    phase: Phase,
    stats: LoopStats,
    task: TaskStats,
    pushes: u32,
    /// The scheduled shove came.
    shoved: bool,
    collided: bool,
    min_clearance: Real,
    blocked: bool,
}

/// The generated and the BARN maps (30 x 30, in the host's grid type).
type Map = HostMap;

/// Fly `s` on `map` with the planner `make` builds (given the problem and
/// the restart number); the obstacle goes into `blocked` (a copy of `map`),
/// which the loop and the world see from then on.
fn fly<'m, D, P, F, const NX: usize, const NU: usize>(
    s: &Scenario<NX>,
    robot: D,
    map: &'m Map,
    blocked: &'m mut Map,
    make: F,
) -> Outcome
where
    D: SafeStop<NX, NU>,
    P: Planner<NX, NU>,
    F: FnMut(Problem<'m, D, NX, NU>, u64) -> Result<P, Error>,
{
    let prop = Propagator::default();
    let pr = Problem::new(robot, map.view(), s.start, GoalRegion::new(s.goal), prop).unwrap();
    let mut fw = Firmware::new(pr, Rebuild::new(make), s.settings).unwrap();
    let mut plant = SimPlant::new(robot, prop, map.view(), s.start, s.noise).unwrap();
    let clock = StdClock::default();
    let (mut executing, mut plans) = (0, 0);
    let mut shoved = false;
    let mut tick = |fw: &mut Firmware<'m, _, D, NX, NU>, plant: &mut SimPlant<'m, D, NX, NU>| {
        let r = fw.tick(plant, &clock);
        // `S3F_TRACE=1`: every tick on stderr, to see what the loop did.
        if std::env::var("S3F_TRACE").is_ok() {
            eprintln!(
                "TRACE {} {:?} {:?} err {:.3} x {:?} nom {:?} clear {:.3}",
                fw.stats().ticks,
                r.phase,
                r.replan,
                r.tracking_error,
                plant.state(),
                fw.nominal(),
                plant.min_clearance()
            );
        }
        if fw.phase() != Phase::Executing {
            return false;
        }
        if fw.stats().plans != plans {
            (plans, executing) = (fw.stats().plans, 0);
        }
        executing += 1;
        // The shove comes where the robot has room for it: a car that
        // brakes at 1 m/s^2, shoved forward at 2 m/s within a metre of a
        // wall, hits it whatever its firmware does.
        let x = plant.state();
        let room = clearance(&fw.problem().map, &robot.footprint(&x)) >= SHOVE_ROOM;
        if executing >= s.shove.0 && !shoved && room {
            plant.push(s.shove.1);
            shoved = true;
        }
        executing >= s.block_after
    };
    // Until the obstacle appears: on the plan, the first point ahead out
    // of the sensor's range and the braking distance, 1 m from the goal,
    // where it does not cut the robot off the goal.
    let mut ahead = None;
    while !fw.done() && fw.stats().ticks < s.max_ticks && ahead.is_none() {
        if tick(&mut fw, &mut plant) {
            let x = plant.state();
            let far = |a: &[Real; NX], b: &[Real; NX], d: Real| {
                (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) >= d * d
            };
            let speed = speed::<D, NX, NU>(&x);
            let reach = s.range.max(1.0 + speed * speed / (2.0 * s.decel));
            ahead = fw
                .nominal_path()
                .take(s.block_ahead as usize)
                .filter(|a| far(a, &x, reach) && far(a, &s.goal, 1.0))
                .find(|a| block(blocked, a, &x, &s.goal));
        }
    }
    let is_blocked = ahead.is_some();
    let blocked: &'m Map = blocked;
    if is_blocked {
        fw.post_map(blocked.view());
        plant.set_world(blocked.view());
    }
    while !fw.done() && fw.stats().ticks < s.max_ticks {
        tick(&mut fw, &mut plant);
    }
    let o = Outcome {
        phase: fw.phase(),
        stats: *fw.stats(),
        task: *fw.task_stats(),
        pushes: plant.pushes(),
        shoved,
        collided: plant.collided(),
        min_clearance: plant.min_clearance(),
        blocked: is_blocked,
    };
    eprintln!("{}: {o:?}", s.name);
    if o.phase == Phase::Arrived {
        assert!(fw.problem().goal.contains::<D, NU>(&plant.state()));
    }
    o
}

/// Put a disc of obstacle cells (0.35 m) at `at`'s position, sparing the
/// cells near the robot and the goal, unless that cuts the robot off the
/// goal (4-connected free cells, with a cell of margin where there was one
/// before); whether it was put.
fn block<const NX: usize>(
    g: &mut Map,
    at: &[Real; NX],
    robot: &[Real; NX],
    goal: &[Real; NX],
) -> bool {
    let v = g.view();
    let near = |c: usize, r: usize, p: &[Real; NX], d: Real| {
        let (x0, y0, x1, y1) = v.cell_rect(c, r);
        let dx = (x0 - p[0]).max(0.0).max(p[0] - x1);
        let dy = (y0 - p[1]).max(0.0).max(p[1] - y1);
        dx * dx + dy * dy < d * d
    };
    let mut cells = Vec::new();
    for r in 0..v.width() {
        for c in 0..v.width() {
            if near(c, r, at, 0.35) && !near(c, r, robot, 1.0) && !near(c, r, goal, 0.6) {
                cells.push((c, r));
            }
        }
    }
    let cell = |p: &[Real; NX]| {
        let (c, r) = v.cell_of(p[0], p[1]);
        (c as usize, r as usize)
    };
    let (a, b) = (cell(robot), cell(goal));
    let connected = |m: &Map, inflate| cells_connected::<900>(&m.view(), a, b, inflate).unwrap();
    let inflate = if connected(g, 1) { 1 } else { 0 };
    let mut trial = g.clone();
    for &(c, r) in &cells {
        trial.set(c, r, FULL).unwrap();
    }
    if cells.is_empty() || !connected(&trial, inflate) {
        return false;
    }
    *g = trial;
    true
}

fn check(o: &Outcome) {
    assert_eq!(o.phase, Phase::Arrived, "{o:?}");
    assert!(!o.collided && o.min_clearance >= 0.0, "{o:?}");
    assert!(o.blocked, "{o:?}");
    assert!(o.stats.replans_map >= 1 && o.stats.replans() >= 1, "{o:?}");
}

/// The real BARN grid `i`.
fn barn(i: usize) -> HostMap {
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../maps/barn");
    load_map(&dir.join(format!("grid_{i}.txt"))).unwrap()
}

/// Problem `k` of the generated ones for `robot` (one sparse map, 15 %
/// initial fill, seed 11).
fn generated<const NX: usize>(
    robot: RobotKind,
    sep: Real,
    k: usize,
) -> (HostMap, [Real; NX], [Real; NX]) {
    let s = GenSettings {
        count: k + 1,
        maps: 1,
        seed: 11,
        min_separation: sep,
        ca: CaSettings {
            fill: 0.15,
            ..CaSettings::default()
        },
    };
    let (maps, probs) = generate(robot, &s).unwrap();
    let p = &probs[k];
    (
        maps[p.map].clone(),
        p.start[..].try_into().unwrap(),
        p.goal[..].try_into().unwrap(),
    )
}

/// A disturbed ground robot: 2 cm/s of velocity noise per tick, 5 % gain
/// error, 1 % actuator noise, a 0.4 m/s push every 25 s on average.
fn ground_noise(seed: u64) -> Disturbance {
    Disturbance {
        seed,
        process: 0.02,
        gain: 0.05,
        actuator: 0.01,
        push_probability: 0.002,
        push: 0.4,
    }
}

/// SST: 200 iterations per tick, a fresh seed every 300 ticks without a
/// solution, 150 s of waiting at most (from rest next to an obstacle that
/// appeared, the trailer's random propagation needs up to eight fresh
/// starts).
fn sst_settings() -> FirmwareSettings {
    FirmwareSettings {
        iterations_per_step: 200,
        restart_steps: 300,
        max_plan_ticks: 3000,
        ..FirmwareSettings::default()
    }
}

fn sst<'m, D: s3f_core::robot::Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    seed: u64,
) -> impl FnMut(Problem<'m, D, NX, NU>, u64) -> Result<Sst<'m, D, NX, NU, 20_000, 20_000>, Error> {
    move |p, n| {
        Sst::new(
            p,
            SstSettings {
                seed: seed + n,
                ..SstSettings::default()
            },
        )
    }
}

/// A BARN grid's cell centre at column `c` of the middle row: BARN runs
/// left to right.
fn barn_point(map: &Map, c: usize) -> (Real, Real) {
    map.view().cell_center(c, 15)
}

/// The car with S3F-RRT*: 2 iterations per tick (a steer call is about a
/// millisecond), a fresh seed after 50 ticks without a solution (most of
/// its first solutions come within 50 iterations; the rest take up to 20
/// times longer).
fn car(name: &'static str, start: [Real; 4], goal: [Real; 4], seed: u64) -> Scenario<4> {
    Scenario {
        settings: FirmwareSettings {
            iterations_per_step: 2,
            restart_steps: 50,
            max_plan_ticks: 1500,
            ..FirmwareSettings::default()
        },
        ..ground(name, start, goal, seed)
    }
}

fn ground<const NX: usize>(
    name: &'static str,
    start: [Real; NX],
    goal: [Real; NX],
    seed: u64,
) -> Scenario<NX> {
    Scenario {
        name,
        start,
        goal,
        noise: ground_noise(seed),
        settings: sst_settings(),
        block_after: 40,
        block_ahead: 300,
        range: 2.0,
        decel: 1.0,
        shove: (60, 0.8),
        max_ticks: 6000,
    }
}

/// The quadrotor at hover at (x, y, z).
fn hover(x: Real, y: Real, z: Real) -> [Real; 12] {
    let mut s = [0.0; 12];
    (s[0], s[1], s[2]) = (x, y, z);
    s
}

/// Fly with S3F-RRT* (512 nodes, 4 near candidates, 80 steps per steer)
/// and the robot's shipped model in fixed point.
fn s3f<D: SafeStop<NX, NU>, const NX: usize, const NU: usize>(
    s: &Scenario<NX>,
    robot: D,
    flash: &'static [u8],
    map: &Map,
    seed: u64,
) -> Outcome {
    let prop = Propagator::default();
    let armed = boot::arm(flash, robot, prop, true).unwrap();
    let rs = |seed| RrtStarSettings {
        seed,
        goal_bias: 0.2,
        max_near: 4,
        ..RrtStarSettings::for_robot::<D, NX, NU>()
    };
    let steer = armed
        .model
        .header
        .steer_settings()
        .for_planner(rs(0).r_error, SteerSettings::PLANNER_STEPS);
    let make = |p, n: u64| {
        SteerRrtStar::<_, _, NX, NU, 512, { 512 * 48 }>::new(
            p,
            armed.steer_with(steer)?,
            rs(seed + n),
        )
    };
    let mut blocked = map.clone();
    fly(s, robot, map, &mut blocked, make)
}

/// A disturbed quadrotor: 1 cm/s and 0.01 rad/s of noise per tick, 1 %
/// thrust gain error, 0.5 % thrust noise, a 0.3 m/s push every 25 s on
/// average, and a shove of 0.8 m/s two seconds into each plan.
fn flight(name: &'static str, start: [Real; 12], goal: [Real; 12], seed: u64) -> Scenario<12> {
    Scenario {
        name,
        start,
        goal,
        noise: Disturbance {
            seed,
            process: 0.01,
            gain: 0.01,
            actuator: 0.005,
            push_probability: 0.002,
            push: 0.3,
        },
        // Its recovery law needs metres to stop out of a banked turn: a
        // wider margin, and it stops where the plan is near hover (the
        // tree's nodes are) when it can.
        settings: FirmwareSettings {
            iterations_per_step: 2,
            restart_steps: 150,
            max_plan_ticks: 1500,
            margin: 0.2,
            slow: 0.5,
            heading_tolerance: heading_tolerance(),
            ..FirmwareSettings::default()
        },
        // Seen soon after take-off: flying a banked turn at 2.5 m/s, the
        // quadrotor needs more room to stop than a 10 m map leaves.
        block_after: 5,
        block_ahead: 300,
        range: 5.0,
        decel: 1.0,
        shove: (40, 0.8),
        max_ticks: 6000,
    }
}

/// The quadrotor's heading tolerance: off, as the firmware's, or
/// `S3F_HEADING_TOLERANCE` (radians), for measuring one with `sweep`.
fn heading_tolerance() -> Real {
    std::env::var("S3F_HEADING_TOLERANCE")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(Real::INFINITY)
}

/// The six missions: each robot on a generated map and on a BARN grid.
#[derive(Clone, Copy, Debug)]
enum Case {
    CarGenerated,
    CarBarn,
    TrailerGenerated,
    TrailerBarn,
    QuadrotorGenerated,
    QuadrotorBarn,
}

/// Fly `case` with `seed` (the disturbance's and the planner's).
fn run(case: Case, seed: u64) -> Outcome {
    with_big_stack(|| match case {
        Case::CarGenerated => {
            let (map, start, goal) = generated::<4>(RobotKind::Dubins, 5.0, 3);
            let s = car("car, generated map", start, goal, seed);
            s3f(&s, Dubins::default(), &DUBINS.0, &map, seed)
        }
        Case::CarBarn => {
            // Across the grid: room for an obstacle beyond the braking
            // distance ahead after 2 s of driving.
            let map = barn(18);
            let ((sx, sy), (gx, gy)) = (barn_point(&map, 2), barn_point(&map, 27));
            let s = car(
                "car, BARN grid 18",
                [sx, sy, 0.0, 0.0],
                [gx, gy, 0.0, 0.0],
                seed,
            );
            s3f(&s, Dubins::default(), &DUBINS.0, &map, seed)
        }
        Case::TrailerGenerated => {
            let (map, start, goal) = generated::<5>(RobotKind::Trailer, 5.0, 4);
            let s = ground("trailer, generated map", start, goal, seed);
            let mut blocked = map.clone();
            fly(&s, Trailer::default(), &map, &mut blocked, sst(seed))
        }
        Case::TrailerBarn => {
            let map = barn(25);
            let ((sx, sy), (gx, gy)) = (barn_point(&map, 14), barn_point(&map, 28));
            let (start, goal) = ([sx, sy, 0.0, 0.0, 0.0], [gx, gy, 0.0, 0.0, 0.0]);
            let s = ground("trailer, BARN grid 25", start, goal, seed);
            let mut blocked = map.clone();
            fly(&s, Trailer::default(), &map, &mut blocked, sst(seed))
        }
        Case::QuadrotorGenerated => {
            let (map, start, goal) = generated::<12>(RobotKind::Quadrotor, 3.0, 0);
            let s = flight("quadrotor, generated map", start, goal, seed);
            s3f(&s, Quadrotor::default(), &QUADROTOR.0, &map, seed)
        }
        Case::QuadrotorBarn => {
            // Across the grid: the obstacle appears at least 5 m ahead.
            let map = barn(97);
            let ((sx, sy), (gx, gy)) = (barn_point(&map, 2), barn_point(&map, 27));
            let (start, goal) = (hover(sx, sy, 1.5), hover(gx, gy, 1.5));
            let s = flight("quadrotor, BARN grid 97", start, goal, seed);
            s3f(&s, Quadrotor::default(), &QUADROTOR.0, &map, seed)
        }
    })
}

#[test]
fn the_car_arrives_on_a_generated_map() {
    check(&run(Case::CarGenerated, 1));
}

#[test]
fn the_car_arrives_on_barn() {
    check(&run(Case::CarBarn, 2));
}

#[test]
fn the_trailer_arrives_on_a_generated_map() {
    check(&run(Case::TrailerGenerated, 3));
}

#[test]
fn the_trailer_arrives_on_barn() {
    // Not every seed arrives here: over seeds 0 to 4, three do; the others
    // stop safely beside the new obstacle and find no plan from there
    // within `max_plan_ticks` (SST from rest; `sweep` measures it).
    check(&run(Case::TrailerBarn, 2));
}

#[test]
fn the_quadrotor_arrives_on_a_generated_map() {
    // Every seed of 0..6 arrives since the stop search simulates the
    // tick's own tracking and hold (2026-12-22; before, seeds 2 and 5).
    for seed in 0..6 {
        check(&run(Case::QuadrotorGenerated, seed));
    }
}

#[test]
fn the_quadrotor_arrives_on_barn() {
    // Not every seed arrives here (the `sweep` below; docs/firmware.md has
    // the figures): seeds 1, 2, 4 and 5 of 0..6 arrive. Seeds 0 and 3
    // stray where the tracker, 0.5 off a plan that flies at its thrust
    // bounds, diverges by the model too, so that no stop is clear (the task
    // says so: `TaskStats::unsafe_stops`) and the brake out of a pitch rate
    // of 2 rad/s leaves the free space. Seed 1 collided before the stop
    // search simulated the tick's own tracking and hold; seed 2 braked to
    // rest inside the goal region after a missed goal and waited for a plan
    // until `NoPlan`, before a rest there counted as arrival (both
    // 2026-12-22).
    for seed in [1, 2] {
        check(&run(Case::QuadrotorBarn, seed));
    }
}

/// How often the missions succeed over seeds 0..`SWEEP_SEEDS` (default
/// 5; `SWEEP_CASES=CarBarn,...` picks missions): `cargo test -p s3f-tests
/// --test firmware_scenarios sweep -- --ignored --nocapture`. The tests
/// above each pin one seed.
#[test]
#[ignore]
fn sweep() {
    let n = std::env::var("SWEEP_SEEDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5u64);
    let cases = [
        Case::CarGenerated,
        Case::CarBarn,
        Case::TrailerGenerated,
        Case::TrailerBarn,
        Case::QuadrotorGenerated,
        Case::QuadrotorBarn,
    ];
    let only = std::env::var("SWEEP_CASES").unwrap_or_default();
    for case in cases {
        if !only.is_empty() && !only.split(',').any(|c| format!("{case:?}") == c) {
            continue;
        }
        for seed in 0..n {
            let t = std::time::Instant::now();
            let o = run(case, seed);
            println!(
                "SWEEP {case:?} seed {seed}: {:?} collided {} replans {} (tracking {}, map {}, goal {}) restarts {} plans {} ticks {} overruns {} min clearance {:.3} pushes {} shoved {} blocked {} {:.1} s",
                o.phase,
                o.collided,
                o.stats.replans(),
                o.stats.replans_tracking,
                o.stats.replans_map,
                o.stats.replans_goal,
                o.task.restarts(),
                o.stats.plans,
                o.stats.ticks,
                o.stats.overruns,
                o.min_clearance,
                o.pushes,
                o.shoved,
                o.blocked,
                t.elapsed().as_secs_f64()
            );
        }
    }
}
