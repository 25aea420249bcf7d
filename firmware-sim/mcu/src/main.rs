//! The s3f firmware for a Cortex-M4F with the budget of an nRF52840 (1 MiB
//! flash, 256 KiB RAM; `memory.x`): boot the flashed fixed-point model of
//! the car (default) or of the trailer (feature `trailer`) (CRC, robot,
//! sizes), plan across a real BARN grid with S3F-RRT*
//! (s3f-core's `SteerRrtStar` steered by `PolicySteer` in fixed point,
//! unrefined, its scratch in a static),
//! execute the plan on an onboard plant model (RK4 of the same dynamics,
//! every step checked against the map) and exit through semihosting with
//! status 0 only after a verified arrival in the goal region. Every failure
//! is a fault code in the log and a failing exit, never a panic.
#![no_std]
#![no_main]

mod fault;
mod measure;
mod speed;

/// The planner and steering types and the budget, shared with the host
/// test that checks them (`firmware-sim/src/memory.rs`).
#[path = "../../src/memory.rs"]
#[allow(dead_code)]
mod memory;

mod barn {
    include!(concat!(env!("OUT_DIR"), "/barn.rs"));
}

use core::panic::PanicInfo;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use defmt_semihosting as _;
use fault::Fault;
use s3f_core::collision::state_valid;
use s3f_core::edge::RegenPool;
use s3f_core::integrate::Propagator;
use s3f_core::map::MapRef;
use s3f_core::model::Model;
use s3f_core::planner::StarMemory;
use s3f_core::planner::{Planner, Problem, RrtStarSettings};
use s3f_core::policy::{load_model, MlpPolicy};
use s3f_core::robot::Dynamics;
use s3f_core::space::GoalRegion;
use s3f_core::steer::SteerWork;
use s3f_core::steer::{PolicySteer, SteerSettings};
use s3f_core::Real;
use static_cell::{ConstStaticCell, StaticCell};

/// A flashed blob: 4-aligned, as the model loader reads it in place.
#[repr(C, align(4))]
struct Aligned<T: ?Sized>(T);

/// The robot flashed: its dynamics, model blob and planner types.
#[cfg(not(feature = "trailer"))]
mod robot {
    pub use super::memory::{CarMemory as Memory, CarPlanner as RobotPlanner};
    pub use s3f_core::robot::Dubins as Robot;
    /// States and controls.
    pub const NX: usize = 4;
    pub const NU: usize = 2;
    /// The stripped fixed-point dubins model (`s3f strip`), in flash.
    pub static BLOB: &super::Aligned<[u8]> =
        &super::Aligned(*include_bytes!("../../../models/dubins-fixed.s3f"));
    /// Iterations spent improving after the first solution.
    pub const REFINE_ITERATIONS: u32 = 100;
    /// The forward pass checked at boot against the host's.
    pub const BOOT_CHECK: Option<(&[i16], [i16; 2])> = Some((
        &super::memory::BOOT_CHECK_INPUT,
        super::memory::BOOT_CHECK_OUTPUT,
    ));
}

/// The robot flashed: its dynamics, model blob and planner types.
#[cfg(feature = "trailer")]
mod robot {
    pub use super::memory::{TrailerMemory as Memory, TrailerPlanner as RobotPlanner};
    pub use s3f_core::robot::Trailer as Robot;
    /// States and controls.
    pub const NX: usize = 5;
    pub const NU: usize = 2;
    /// The stripped fixed-point trailer model (`s3f strip`), in flash.
    pub static BLOB: &super::Aligned<[u8]> =
        &super::Aligned(*include_bytes!("../../../models/trailer-fixed.s3f"));
    /// Iterations spent improving after the first solution.
    pub const REFINE_ITERATIONS: u32 = 20;
    /// No host forward pass is recorded for the trailer's blob.
    pub const BOOT_CHECK: Option<(&[i16], [i16; 2])> = None;
}

use robot::{Memory, Robot, RobotPlanner, BLOB, NU, NX, REFINE_ITERATIONS};

/// Most planner iterations before giving up.
const MAX_ITERATIONS: u32 = 2000;

static MODEL: StaticCell<Model<'static>> = StaticCell::new();
// The large state is initialised at compile time and lent to the planner
// and the steering: nothing of its size is ever built on the stack.
static STEER_WORK: ConstStaticCell<SteerWork<NX, NU>> = ConstStaticCell::new(SteerWork::new());
static MEMORY: ConstStaticCell<Memory> =
    ConstStaticCell::new(StarMemory::with_edges(RegenPool::new()));

#[entry]
fn main() -> ! {
    measure::paint_stack();
    if let Some(p) = cortex_m::Peripherals::take() {
        measure::start(p.SYST);
    }
    match run() {
        Ok(()) => {
            hprintln!("s3f-mcu: ARRIVED (exit 0)");
            defmt::info!("arrived");
            exit(true)
        }
        Err(f) => {
            hprintln!("s3f-mcu: FAULT {} ({:?})", f.code(), f);
            defmt::error!("fault {=u8}: {}", f.code(), f);
            exit(false)
        }
    }
}

/// The rollout settings S3F-RRT* steers with: the model's, at most 80
/// steps per call, the reward's bonus inside 0.9 `r_error` (the planner
/// keeps an edge only if it ends within `r_error` of its target); the same
/// as the host's `s3f plan --planner s3f-rrt*`.
fn planner_steer(model: SteerSettings, r_error: Real) -> SteerSettings {
    SteerSettings {
        steps: model.steps.min(80),
        mu: 0.9 * r_error,
        beta: model.beta.max(10.0),
        ..model
    }
}

fn run() -> Result<(), Fault> {
    let ipt = measure::calibrate();
    hprintln!(
        "s3f-mcu: nRF52840 budget (1 MiB flash, 256 KiB RAM); {} instructions per 1000 SysTick ticks (meaningful under -icount shift=0)",
        ipt
    );
    // Boot: the blob's CRC, robot and sizes.
    let model = MODEL.init(load_model::<Robot, NX, NU>(&BLOB.0).map_err(Fault::Model)?);
    let prop = Propagator::default();
    if model.header.propagator() != prop {
        return Err(Fault::WrongTau);
    }
    boot_check(model)?;
    let robot = Robot::default();
    let policy = MlpPolicy::new(robot, model, true).map_err(Fault::Policy)?;
    let settings = RrtStarSettings {
        seed: 1,
        goal_bias: 0.1,
        ..RrtStarSettings::default()
    };
    let steer_settings = planner_steer(model.header.steer_settings(), settings.r_error);
    let mut steer =
        PolicySteer::with_scratch(robot, policy, prop, steer_settings, STEER_WORK.take())
            .map_err(Fault::Policy)?;
    hprintln!(
        "boot: {} model, {} bytes, widths {:?}, int{} weights",
        Robot::NAME,
        BLOB.0.len(),
        model.header.widths.as_slice(),
        model.header.q_bits
    );

    // The problem: BARN grid, left edge to right edge.
    let map = MapRef::new(barn::WIDTH, &barn::CELLS).map_err(Fault::Problem)?;
    let cell = |(r, c): (usize, usize)| map.cell_center(c, r);
    let (sx, sy) = cell(barn::START_CELL);
    let (gx, gy) = cell(barn::GOAL_CELL);
    let problem = Problem::new(
        robot,
        map,
        robot.rest_state(sx, sy, 0.0),
        GoalRegion::new(robot.rest_state(gx, gy, 0.0)),
        prop,
    )
    .map_err(Fault::Problem)?;
    hprintln!(
        "problem: BARN grid {} ({} obstacle cells), ({:.2}, {:.2}) -> ({:.2}, {:.2})",
        barn::GRID_INDEX,
        map.obstacle_count(),
        sx,
        sy,
        gx,
        gy
    );

    // Speed: a forward pass, steering calls of the full 80 steps (targets
    // beyond reach), the transcendentals.
    let fwd = speed::forward_pass(ipt, &model.mlp_q);
    hprintln!("speed: forward pass {} instructions", fwd);
    let start = problem.start;
    let targets: [[Real; NX]; 5] =
        core::array::from_fn(|i| robot.rest_state(start[0] + 6.0, start[1] - 2.0 + i as Real, 0.0));
    let mut ctl = s3f_core::edge::Controls::new();
    let (per_call, steps) = speed::steer_calls(ipt, &mut steer, &start, &targets, &mut ctl);
    hprintln!(
        "speed: steer call {} instructions ({} control steps returned on average; policy and its mirror image, 80 steps each)",
        per_call,
        steps
    );
    speed::transcendentals(ipt);

    let mut planner = RobotPlanner::with_memory(problem, steer, settings, MEMORY.take())
        .map_err(Fault::Problem)?;
    let table = memory::MemoryTable::of::<Robot, NX, NU>(memory::BUDGET_2D);
    hprintln!(
        "memory: planner memory {} B (tree {}, edges {}, index {}, paths {}, edge buffers {}), planner {} B, steering scratch {} B; stack so far {} B",
        table.memory,
        table.tree,
        table.edges,
        table.index,
        table.paths,
        table.edge_buffers,
        table.planner,
        table.steering_scratch,
        measure::stack_high_water()
    );
    let t0 = measure::now();
    let mut first = None;
    let mut it = 0;
    while it < MAX_ITERATIONS {
        planner.step(1);
        it += 1;
        if first.is_none() && planner.best().is_some() {
            first = Some(it);
        }
        if first.is_some_and(|f| it >= f + REFINE_ITERATIONS) {
            break;
        }
    }
    let instructions = (measure::now() - t0) * ipt / 1000;
    let stats = planner.stats();
    hprintln!(
        "plan: {} iterations, {} nodes, {} steer calls, {} rewired, first solution at iteration {:?}",
        stats.iterations,
        stats.nodes,
        planner.steer_calls(),
        planner.rewired(),
        first
    );
    hprintln!(
        "speed: planning {} instructions, {} per iteration, {} per steer call (with edge checks and regeneration)",
        instructions,
        instructions / stats.iterations.max(1),
        instructions / planner.steer_calls().max(1)
    );
    let path = planner.best().ok_or(Fault::NoPlan)?;
    let cost = problem.verify(path).map_err(Fault::Problem)?;
    hprintln!("plan: verified, {} legs, {:.2} s", path.legs.len(), cost);

    // Execute on the onboard plant: one control step per tick.
    let mut x = problem.start;
    let mut steps = 0u32;
    for leg in path.legs.iter() {
        for _ in 0..leg.steps {
            x = prop.propagate(&robot, &x, &leg.u, 1);
            s3f_core::space::normalize::<Robot, NX, NU>(&mut x);
            steps += 1;
            if !state_valid(&robot, &map, &x) {
                return Err(Fault::Unsafe { step: steps });
            }
        }
    }
    if !problem.goal.contains::<Robot, NU>(&x) {
        return Err(Fault::MissedGoal);
    }
    hprintln!(
        "execute: {} steps ({:.2} s), ended at {:?} inside the goal region",
        steps,
        steps as Real * prop.tau,
        x
    );
    let stack = measure::stack_high_water();
    hprintln!(
        "memory: stack high-water {} B (reserve {} B, room {} B)",
        stack,
        memory::STACK_RESERVE,
        measure::stack_room()
    );
    if stack > memory::STACK_RESERVE {
        return Err(Fault::Stack { bytes: stack });
    }
    Ok(())
}

/// The DSP kernel against the portable one on the chip: every row of the
/// model's 256 x 256 layer times a fixed activation vector, and a forward
/// pass whose outputs the host computed (`memory::BOOT_CHECK_OUTPUT`).
fn boot_check(model: &Model<'_>) -> Result<(), Fault> {
    use s3f_core::mlp::{DenseQ, WeightBits};
    use s3f_core::mlp_dsp::{dot_i16, dot_i16_portable};
    let w = &model.header.widths;
    let (n0, n1) = (w[0] as usize, w[1] as usize);
    let first = DenseQ::byte_len(n0, n1, WeightBits::I16);
    let rows = model
        .header
        .q_weights
        .get(first..first + 2 * n1 * n1)
        .ok_or(Fault::Kernel)?;
    let x: [i16; 256] = core::array::from_fn(|i| ((i as i32 * 613) % 8191 - 4095) as i16);
    let x = x.get(..n1).ok_or(Fault::Kernel)?;
    for row in rows.chunks_exact(2 * n1) {
        if dot_i16(row, x) != dot_i16_portable(row, x) {
            return Err(Fault::Kernel);
        }
    }
    hprintln!("boot: DSP kernel = portable kernel on {} rows", n1);
    if let Some((input, want)) = robot::BOOT_CHECK {
        let mut y = [0i16; 2];
        model.mlp_q.forward(input, &mut y).map_err(Fault::Policy)?;
        if y != want {
            return Err(Fault::Kernel);
        }
        hprintln!("boot: forward pass {:?} as on the host", y);
    }
    Ok(())
}

fn exit(ok: bool) -> ! {
    debug::exit(if ok {
        debug::EXIT_SUCCESS
    } else {
        debug::EXIT_FAILURE
    });
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(info: &PanicInfo) -> ! {
    hprintln!("s3f-mcu: PANIC {}", info);
    defmt::error!("panic");
    exit(false)
}
