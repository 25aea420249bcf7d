//! The quadrotor firmware's mission on the host: the planner, settings,
//! map, blob and plant of `firmware-sim/mcu --features quadrotor` (BARN
//! grid 97 extruded, the middle row from column 2 to column 27 at 1.5 m;
//! the firmware's S3F-RRT* of 1024 nodes with Q11 edge endpoints and
//! 80-step scratch and edge buffers, the chip's 64-step trajectory ring,
//! the int8 `models/quadrotor-fixed.s3f`; 1 cm/s of
//! process noise, 2 % thrust gain error, 1 % thrust noise), so a change
//! that would make the chip's run fail shows in `cargo test` first. The
//! chip runs the same arithmetic (fixed-point policy, software `libm`).

use firmware_sim::boot;
use firmware_sim::memory::{self, QuadrotorOnboard};
use firmware_sim::plant::{Disturbance, Plant, SimPlant};
use firmware_sim::replan::Rebuild;
use firmware_sim::trajectory::QUADROTOR_CHIP_STEPS;
use firmware_sim::{Firmware, FirmwareSettings, MockClock, Phase};
use host_tools::io::map::load_map;
use s3f_core::integrate::Propagator;
use s3f_core::planner::{Planner, Problem, RrtStarSettings};
use s3f_core::robot::{Dynamics, Quadrotor};
use s3f_core::space::GoalRegion;
use s3f_core::steer::SteerSettings;

/// The blob as flashed: a 4-aligned static.
#[repr(C, align(4))]
struct Flash<T: ?Sized>(T);
static BLOB: &Flash<[u8]> = &Flash(*include_bytes!("../../models/quadrotor-fixed.s3f"));

#[test]
fn the_quadrotor_firmwares_mission_arrives() {
    std::thread::Builder::new()
        .stack_size(16 << 20)
        .spawn(fly)
        .unwrap()
        .join()
        .unwrap();
}

fn fly() {
    let prop = Propagator::default();
    let robot = Quadrotor::default();
    let armed = boot::arm(&BLOB.0, robot, prop, true).unwrap();
    let dir = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../maps/barn");
    let map = load_map(&dir.join("grid_97.txt")).unwrap();
    let cell = |c| map.view().cell_center(c, 15);
    let ((sx, sy), (gx, gy)) = (cell(2), cell(27));
    let (start, goal) = (robot.rest_state(sx, sy, 0.0), robot.rest_state(gx, gy, 0.0));
    let problem = Problem::new(robot, map.view(), start, GoalRegion::new(goal), prop).unwrap();
    let rs = |seed| RrtStarSettings {
        seed,
        goal_bias: 0.1,
        ..RrtStarSettings::for_robot::<Quadrotor, 12, 4>()
    };
    let steer = armed
        .model
        .header
        .steer_settings()
        .for_planner(rs(0).r_error, SteerSettings::PLANNER_STEPS);
    let onboard = Box::new(QuadrotorOnboard::new());
    let make = |p, n: u64| memory::planner(&armed, p, steer, rs(n), &onboard);
    let settings = FirmwareSettings {
        iterations_per_step: 1,
        deadline_us: 40_000,
        refine_steps: 20,
        max_plan_ticks: 2000,
        restart_steps: 150,
        margin: 0.2,
        slow: 0.5,
        ..FirmwareSettings::default()
    };
    let noise = Disturbance {
        seed: 1,
        process: 0.01,
        gain: 0.02,
        actuator: 0.01,
        push_probability: 0.0,
        push: 0.0,
    };
    let mut plant = SimPlant::new(robot, prop, map.view(), start, noise).unwrap();
    let clock = MockClock::new(1000);
    let mut fw: Firmware<_, _, 12, 4, QUADROTOR_CHIP_STEPS> =
        Firmware::with_ring(problem, Rebuild::new(make), settings).unwrap();
    let (mut iterations, mut plans) = (0u64, 0);
    while !fw.done() && fw.stats().ticks < 6000 {
        fw.tick(&mut plant, &clock);
        iterations += fw.last_step().iterations as u64;
        if fw.stats().plans != plans {
            plans = fw.stats().plans;
            let s = fw.planner().stats();
            eprintln!(
                "plan {plans}: {} legs; {} iterations, {} nodes, {} steer calls; tick {}",
                fw.plan().map_or(0, |p| p.legs.len()),
                s.iterations,
                s.nodes,
                fw.planner().get().map_or(0, |p| p.steer_calls()),
                fw.stats().ticks
            );
        }
    }
    let s = *fw.stats();
    eprintln!(
        "{:?} after {} ticks, {} planner iterations, {} replans, {} restarts; max tracking error {:.3}, min clearance {:.3}",
        fw.phase(),
        s.ticks,
        iterations,
        s.replans(),
        fw.task_stats().restarts(),
        s.max_tracking_error,
        plant.min_clearance()
    );
    assert_eq!(fw.phase(), Phase::Arrived, "{s:?}");
    assert!(!plant.collided());
    assert!(fw.problem().goal.contains::<Quadrotor, 4>(&plant.state()));
}
