//! The s3f firmware for a Cortex-M4F with the budget of an nRF52840 (1 MiB
//! flash, 256 KiB RAM; `memory.x`): boot the flashed fixed-point model of
//! the car (default), the trailer (feature `trailer`) or the quadrotor
//! (feature `quadrotor`) with
//! `firmware_sim::boot::arm` (CRC, robot, sizes, control period), then run
//! the same onboard loop the host tests fly (`firmware_sim::Firmware`,
//! `no_std`, no allocator): plan across a real BARN grid with S3F-RRT*
//! (`firmware_sim::memory::planner`: `PolicySteer` in fixed point,
//! unrefined, its memory in a static), a fixed number of planner
//! iterations per tick with deadline accounting, then track the plan
//! closed loop on an onboard plant model (`firmware_sim::plant::SimPlant`:
//! RK4 of the same dynamics with seeded noise, judged against the map at
//! every sub-step), replanning when the loop decides to. It exits through
//! semihosting with status 0 only after a verified arrival in the goal
//! region. Every failure is a fault code in the log and a failing exit,
//! never a panic.
#![no_std]
#![no_main]

mod fault;
mod measure;
mod speed;

mod barn {
    include!(concat!(env!("OUT_DIR"), "/barn.rs"));
}

use core::panic::PanicInfo;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};
use defmt_semihosting as _;
use fault::Fault;
use firmware_sim::boot::{self, Armed};
use firmware_sim::memory::{self, Onboard};
use firmware_sim::plant::{Disturbance, Plant, SimPlant};
use firmware_sim::replan::{Lent, Rebuild};
use firmware_sim::{Clock, Firmware, FirmwareSettings, Phase};
use s3f_core::integrate::Propagator;
use s3f_core::map::MapRef;
use s3f_core::model::Model;
use s3f_core::planner::{Planner, Problem, RrtStarSettings};
use s3f_core::robot::Dynamics;
use s3f_core::space::GoalRegion;
use s3f_core::steer::SteerSettings;
use s3f_core::Real;
use static_cell::{ConstStaticCell, StaticCell};

/// A flashed blob: 4-aligned, as the model loader reads it in place.
#[repr(C, align(4))]
struct Aligned<T: ?Sized>(T);

#[cfg(all(feature = "trailer", feature = "quadrotor"))]
compile_error!("features `trailer` and `quadrotor` each pick the robot: enable one");

/// The robot flashed: its dynamics and model blob.
#[cfg(not(any(feature = "trailer", feature = "quadrotor")))]
mod robot {
    pub use s3f_core::edge::Exact as Endpoint;
    pub use s3f_core::robot::Dubins as Robot;
    /// States and controls.
    pub const NX: usize = 4;
    pub const NU: usize = 2;
    /// The planning model's stripped fixed-point twin (`s3f strip`), in
    /// flash: the 2 x 64 student plans better than the 2 x 256 teacher and
    /// steers in 22 % of its instructions (models/dubins-plan.md).
    pub static BLOB: &super::Aligned<[u8]> =
        &super::Aligned(*include_bytes!("../../../models/dubins-plan-fixed.s3f"));
    /// Ticks (one planner iteration each) spent improving after the first
    /// solution.
    pub const REFINE_TICKS: u32 = 100;
    /// The forward pass checked at boot against the host's.
    pub const BOOT_CHECK: Option<(&[i16], &[i16])> = Some((
        &firmware_sim::memory::BOOT_CHECK_INPUT,
        &firmware_sim::memory::BOOT_CHECK_OUTPUT,
    ));
    /// The RAM budget of its planning, and its stack's part.
    pub const BUDGET: usize = firmware_sim::memory::BUDGET_2D;
    pub const STACK_RESERVE: usize = firmware_sim::memory::STACK_RESERVE;
    /// The loop's settings for this robot.
    pub fn loop_settings(base: firmware_sim::FirmwareSettings) -> firmware_sim::FirmwareSettings {
        base
    }
}

/// The robot flashed: its dynamics and model blob.
#[cfg(feature = "trailer")]
mod robot {
    pub use s3f_core::edge::Exact as Endpoint;
    pub use s3f_core::robot::Trailer as Robot;
    /// States and controls.
    pub const NX: usize = 5;
    pub const NU: usize = 2;
    /// The stripped fixed-point trailer model (`s3f strip`), in flash.
    pub static BLOB: &super::Aligned<[u8]> =
        &super::Aligned(*include_bytes!("../../../models/trailer-fixed.s3f"));
    /// Ticks (one planner iteration each) spent improving after the first
    /// solution.
    pub const REFINE_TICKS: u32 = 20;
    /// No host forward pass is recorded for the trailer's blob.
    pub const BOOT_CHECK: Option<(&[i16], &[i16])> = None;
    /// The RAM budget of its planning, and its stack's part.
    pub const BUDGET: usize = firmware_sim::memory::BUDGET_2D;
    pub const STACK_RESERVE: usize = firmware_sim::memory::STACK_RESERVE;
    /// The loop's settings for this robot.
    pub fn loop_settings(base: firmware_sim::FirmwareSettings) -> firmware_sim::FirmwareSettings {
        base
    }
}

/// The robot flashed: its dynamics and model blob.
#[cfg(feature = "quadrotor")]
mod robot {
    /// Edges' endpoints in 16 bits a coordinate: 12 states fit 224 KiB.
    pub use s3f_core::edge::Q11 as Endpoint;
    pub use s3f_core::robot::Quadrotor as Robot;
    /// States and controls.
    pub const NX: usize = 12;
    pub const NU: usize = 4;
    /// The stripped fixed-point quadrotor model (int8 weights: `s3f
    /// requantize --bits 8`, then `s3f strip`), in flash.
    pub static BLOB: &super::Aligned<[u8]> =
        &super::Aligned(*include_bytes!("../../../models/quadrotor-fixed.s3f"));
    /// Ticks (one planner iteration each) spent improving after the first
    /// solution.
    pub const REFINE_TICKS: u32 = 20;
    /// The forward pass checked at boot against the host's.
    pub const BOOT_CHECK: Option<(&[i16], &[i16])> = Some((
        &firmware_sim::memory::QUADROTOR_BOOT_CHECK_INPUT,
        &firmware_sim::memory::QUADROTOR_BOOT_CHECK_OUTPUT,
    ));
    /// The RAM budget of its planning, and its stack's part.
    pub const BUDGET: usize = firmware_sim::memory::BUDGET_QUADROTOR;
    pub const STACK_RESERVE: usize = firmware_sim::memory::STACK_RESERVE_QUADROTOR;
    /// The loop's settings for this robot: the host missions' (its recovery
    /// law needs room to stop out of a banked turn: a wider margin, and it
    /// stops where the plan is near hover when it can).
    pub fn loop_settings(base: firmware_sim::FirmwareSettings) -> firmware_sim::FirmwareSettings {
        firmware_sim::FirmwareSettings {
            restart_ticks: 150,
            margin: 0.2,
            slow: 0.5,
            ..base
        }
    }
}

use robot::{Endpoint, Robot, BLOB, NU, NX, REFINE_TICKS};

/// Ticks the robot may wait for a plan (one planner iteration per tick).
const MAX_PLAN_TICKS: u32 = 2000;

/// Ticks the mission may take in all.
const MAX_TICKS: u32 = 6000;

/// The clock rate the loop's deadline is accounted at: instructions
/// (under QEMU's `-icount`) at 64 MHz, one instruction per cycle.
const MHZ: u64 = 64;

static ARMED: StaticCell<Armed<Robot>> = StaticCell::new();
// The large state is initialised at compile time and lent to each planner
// the loop builds and to the steering: nothing of its size is ever built
// on the stack.
static ONBOARD: ConstStaticCell<Onboard<NX, NU, Endpoint<NX>>> =
    ConstStaticCell::new(Onboard::new());

/// The chip's time for the loop's deadline accounting: SysTick ticks as
/// instructions (`measure::calibrate`), at [`MHZ`].
struct ChipClock {
    /// Instructions per 1000 SysTick ticks.
    ipt: u64,
}

impl Clock for ChipClock {
    fn now_us(&self) -> u64 {
        measure::now() * self.ipt / 1000 / MHZ
    }
}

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

fn run() -> Result<(), Fault> {
    let ipt = measure::calibrate();
    hprintln!(
        "s3f-mcu: nRF52840 budget (1 MiB flash, 256 KiB RAM); {} instructions per 1000 SysTick ticks (meaningful under -icount shift=0)",
        ipt
    );
    // Boot: the blob's CRC, robot, sizes and control period, the policy
    // and its steering settings; then the kernel.
    let prop = Propagator::default();
    let robot = Robot::default();
    let armed: &'static Armed<Robot> = ARMED.init(boot::arm(&BLOB.0, robot, prop, true)?);
    let model = &armed.model;
    boot_check(model)?;
    let onboard: &'static Onboard<NX, NU, Endpoint<NX>> = ONBOARD.take();
    let settings = |seed| RrtStarSettings {
        seed,
        goal_bias: 0.1,
        ..RrtStarSettings::default()
    };
    let steer_settings = model
        .header
        .steer_settings()
        .for_planner(settings(0).r_error, SteerSettings::PLANNER_STEPS);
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
    // beyond reach), the transcendentals. The steering borrows the
    // onboard scratch and gives it back before the loop starts.
    let fwd = speed::forward_pass(ipt, &model.mlp_q);
    hprintln!("speed: forward pass {} instructions", fwd);
    {
        let scratch = Lent::new(&onboard.steer).map_err(Fault::Policy)?;
        let mut steer = armed
            .steer_in::<_, NX, NU, { memory::STEPS }>(steer_settings, scratch)
            .map_err(Fault::Policy)?;
        let start = problem.start;
        let targets: [[Real; NX]; 5] = core::array::from_fn(|i| {
            robot.rest_state(start[0] + 6.0, start[1] - 2.0 + i as Real, 0.0)
        });
        let mut ctl = s3f_core::edge::Controls::new();
        let (per_call, steps) = speed::steer_calls(ipt, &mut steer, &start, &targets, &mut ctl);
        hprintln!(
            "speed: steer call {} instructions ({} control steps returned on average; policy and its mirror image, 80 steps each)",
            per_call,
            steps
        );
    }
    speed::transcendentals(ipt);

    let table =
        memory::MemoryTable::of::<Robot, Endpoint<NX>, NX, NU>(robot::BUDGET, robot::STACK_RESERVE);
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

    // The loop: the planner is built by the loop itself for every problem
    // (the first, and each replan's from where the robot stopped), seeded
    // by the build's number, in the onboard memory.
    let make = |p: Problem<'static, Robot, NX, NU>, n: u64| {
        memory::planner(armed, p, steer_settings, settings(n), onboard)
    };
    let loop_settings = robot::loop_settings(FirmwareSettings {
        iterations_per_tick: 1,
        deadline_us: 40_000,
        refine_ticks: REFINE_TICKS,
        max_plan_ticks: MAX_PLAN_TICKS,
        ..FirmwareSettings::default()
    });
    let mut fw =
        Firmware::new(problem, Rebuild::new(make), loop_settings).map_err(Fault::Problem)?;
    // The onboard plant model: the robot's dynamics with seeded process
    // noise and actuator error, for the tracker to correct.
    let noise = Disturbance {
        seed: 1,
        process: 0.01,
        gain: 0.02,
        actuator: 0.01,
        push_probability: 0.0,
        push: 0.0,
    };
    let mut plant =
        SimPlant::new(robot, prop, map, problem.start, noise).map_err(Fault::Problem)?;
    let clock = ChipClock { ipt };
    let (mut planner_us, mut planning_iterations) = (0u64, 0u64);
    let mut plans = 0;
    // Steer calls of the planners built so far (a replan builds another,
    // whose count starts again), and of the current one.
    let (mut steer_calls_before, mut steer_calls_now) = (0u64, 0u64);
    // The ticks that only track (no planner work): their count, total and
    // worst work.
    let (mut tracking_ticks, mut tracking_us, mut tracking_worst) = (0u64, 0u64, 0u64);
    while !fw.done() && fw.stats().ticks < MAX_TICKS {
        let r = fw.tick(&mut plant, &clock);
        planner_us += r.planner_us;
        planning_iterations += r.iterations as u64;
        let calls = fw.planner().get().map_or(0, |p| p.steer_calls());
        if calls < steer_calls_now {
            steer_calls_before += steer_calls_now;
        }
        steer_calls_now = calls;
        if r.phase == Phase::Executing && r.iterations == 0 {
            tracking_ticks += 1;
            tracking_us += r.work_us;
            tracking_worst = tracking_worst.max(r.work_us);
        }
        if let Some(cause) = r.replan {
            hprintln!("loop: tick {}: replan ({:?})", fw.stats().ticks, cause);
        }
        if fw.stats().plans != plans {
            plans = fw.stats().plans;
            let path = fw.plan().ok_or(Fault::NoPlan)?;
            // The plan against the robot's own footprint and the map.
            let cost = fw.problem().verify(path).map_err(Fault::Problem)?;
            let s = fw.planner().stats();
            hprintln!(
                "plan {}: verified, {} legs, {:.2} s; {} iterations, {} nodes; moving at tick {}",
                plans,
                path.legs.len(),
                cost,
                s.iterations,
                s.nodes,
                fw.stats().ticks
            );
        }
    }
    let s = *fw.stats();
    let steer_calls = steer_calls_before + steer_calls_now;
    let instructions = planner_us * MHZ;
    hprintln!(
        "loop: {:?} after {} ticks ({:.2} s); {} plans, {} replans (tracking {}, map {}, goal {}), {} restarts; {} overruns of the {} us deadline, worst tick {} us at {} MHz",
        fw.phase(),
        s.ticks,
        s.ticks as Real * prop.tau,
        s.plans,
        s.replans(),
        s.replans_tracking,
        s.replans_map,
        s.replans_goal,
        s.restarts(),
        s.overruns,
        loop_settings.deadline_us,
        s.worst_work_us,
        MHZ
    );
    hprintln!(
        "speed: planning {} instructions, {} per iteration, {} per steer call (with edge checks and regeneration)",
        instructions,
        instructions / planning_iterations.max(1),
        instructions / steer_calls.max(1)
    );
    hprintln!(
        "speed: tracking tick (LQR over {} steps, no planner) {} instructions on average, {} at worst, over {} ticks",
        loop_settings.track.horizon,
        tracking_us * MHZ / tracking_ticks.max(1),
        tracking_worst * MHZ,
        tracking_ticks
    );
    match fw.phase() {
        Phase::Arrived => {}
        Phase::Failed(firmware_sim::Fault::Unsafe) => return Err(Fault::Unsafe { tick: s.ticks }),
        Phase::Failed(f) => return Err(Fault::from(f)),
        _ => return Err(Fault::Unfinished),
    }
    let x = plant.state();
    if plant.collided() {
        return Err(Fault::Unsafe { tick: s.ticks });
    }
    if !problem.goal.contains::<Robot, NU>(&x) {
        return Err(Fault::MissedGoal);
    }
    hprintln!(
        "execute: closed loop, max tracking error {:.3}, min clearance {:.3} m, ended at {:?} inside the goal region",
        s.max_tracking_error,
        plant.min_clearance(),
        x
    );
    let stack = measure::stack_high_water();
    hprintln!(
        "memory: stack high-water {} B (reserve {} B, room {} B)",
        stack,
        robot::STACK_RESERVE,
        measure::stack_room()
    );
    if stack > robot::STACK_RESERVE {
        return Err(Fault::Stack { bytes: stack });
    }
    Ok(())
}

/// The DSP kernel against the portable one on the chip, for the blob's
/// weight width (int16 or int8): every row of the model's second (hidden
/// to hidden) layer times a fixed activation vector, and a forward pass
/// whose outputs the host computed (`memory::BOOT_CHECK_OUTPUT`).
fn boot_check(model: &Model<'_>) -> Result<(), Fault> {
    use s3f_core::mlp::{DenseQ, WeightBits};
    use s3f_core::mlp_dsp::{dot_i16, dot_i16_portable, dot_i8, dot_i8_portable};
    let w = &model.header.widths;
    let (n0, n1) = (w[0] as usize, w[1] as usize);
    let bits = WeightBits::from_bits(model.header.q_bits).ok_or(Fault::Kernel)?;
    let first = DenseQ::byte_len(n0, n1, bits);
    let row_bytes = bits.bytes() * n1;
    let rows = model
        .header
        .q_weights
        .get(first..first + row_bytes * n1)
        .ok_or(Fault::Kernel)?;
    let x: [i16; 256] = core::array::from_fn(|i| ((i as i32 * 613) % 8191 - 4095) as i16);
    let x = x.get(..n1).ok_or(Fault::Kernel)?;
    for row in rows.chunks_exact(row_bytes) {
        let same = match bits {
            WeightBits::I16 => dot_i16(row, x) == dot_i16_portable(row, x),
            WeightBits::I8 => dot_i8(row, x) == dot_i8_portable(row, x),
        };
        if !same {
            return Err(Fault::Kernel);
        }
    }
    hprintln!(
        "boot: DSP kernel = portable kernel on {} rows (int{})",
        n1,
        bits.bits()
    );
    if let Some((input, want)) = robot::BOOT_CHECK {
        let mut y = [0i16; 8];
        let y = y.get_mut(..want.len()).ok_or(Fault::Kernel)?;
        model.mlp_q.forward(input, y).map_err(Fault::Policy)?;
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
