//! What a firmware does with s3f-core, run on the host: take the model blob
//! from flash, steer once in fixed point (an MCU without an FPU), then grow
//! an S3F-RRT* over a small map in bounded steps, as a control loop would in
//! its slack. Nothing allocates: here everything lives on the stack, on a
//! microcontroller it would be placed statically.

use s3f_core::edge::{Controls, Steer};
use s3f_core::map::{Grid, FULL};
use s3f_core::model::ModelError;
use s3f_core::planner::{Planner, Problem, RrtStarSettings, SteerRrtStar};
use s3f_core::policy::{load_model, MlpPolicy};
use s3f_core::robot::Dubins;
use s3f_core::space::{distance, GoalRegion};
use s3f_core::steer::PolicySteer;
use s3f_core::Error;

/// The blob as flashed: 4-aligned, so its f32 section is read in place.
#[repr(C, align(4))]
struct Flash<T: ?Sized>(T);
static MODEL: &Flash<[u8]> = &Flash(*include_bytes!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../models/dubins.s3f"
)));

/// What stops the firmware: a bad blob, or input s3f-core refused (shown
/// through `Debug` when `main` returns it).
#[derive(Debug)]
#[allow(dead_code)]
enum Fault {
    Model(ModelError),
    Core(Error),
}

fn main() -> Result<(), Fault> {
    let robot = Dubins::default();
    let model = load_model::<Dubins, 4, 2>(&MODEL.0).map_err(Fault::Model)?;
    let (prop, settings) = (model.header.propagator(), model.header.steer_settings());
    let policy = MlpPolicy::new(robot, &model, true).map_err(Fault::Core)?;
    let mut steer = PolicySteer::new(robot, policy, prop, settings).map_err(Fault::Core)?;

    // One steer call: controls from the start toward the goal, replayed.
    let (start, goal) = ([-3.0, -2.0, 0.0, 0.0], [2.5, 2.0, 0.5, 0.0]);
    let mut controls: Controls<2> = Controls::new();
    if steer.steer(&start, &goal, &mut controls) {
        let mut x = start;
        for s in &controls {
            x = prop.propagate(&robot, &x, &s.u, s.steps as u32);
        }
        let miss = distance(&robot, &x, &goal);
        println!(
            "steered in {} segments, ends {miss:.3} from the goal",
            controls.len()
        );
    }

    // A 30 x 30 map with a block in the middle, and S3F-RRT* around it.
    let mut grid = Grid::<900>::new(30).map_err(Fault::Core)?;
    for (col, row) in (13..17).flat_map(|c| (11..19).map(move |r| (c, r))) {
        grid.set(col, row, FULL).map_err(Fault::Core)?;
    }
    let problem = Problem::new(robot, grid.view(), start, GoalRegion::new(goal), prop)
        .map_err(Fault::Core)?;
    let rrt = RrtStarSettings {
        seed: 1,
        goal_bias: 0.2,
        ..RrtStarSettings::default()
    };
    let mut planner = SteerRrtStar::<_, _, 4, 2, 256, { 256 * 48 }>::new(problem, steer, rrt)
        .map_err(Fault::Core)?;
    // A control loop's slack: a few iterations per tick, until a plan.
    for _ in 0..40 {
        planner.step(5);
        if planner.best().is_some() {
            break;
        }
    }
    let stats = planner.stats();
    match planner.best_cost() {
        Some(cost) => println!("plan of {cost:.2} s, {} nodes", stats.nodes),
        None => println!("no plan yet after {} iterations", stats.iterations),
    }
    Ok(())
}

/// `cargo test` runs the example too.
#[test]
fn embeds() {
    main().unwrap();
}
