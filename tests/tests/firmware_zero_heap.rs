//! No heap after boot: with a counting global allocator (this test
//! binary's own), the firmware loop plans with the firmware's S3F-RRT*
//! (`firmware_sim::memory::planner`: 1024 nodes, edges kept as what
//! regenerates them, memory lent from one `Onboard`) and the shipped
//! dubins model in fixed point, steers, tracks, is shoved off its plan,
//! sees an obstacle appear on it, stops and replans, and arrives, without
//! a single allocation on its thread once booted.

use firmware_sim::boot;
use firmware_sim::memory::{self, Onboard};
use firmware_sim::plant::{Disturbance, Plant, SimPlant};
use firmware_sim::replan::Rebuild;
use firmware_sim::{Firmware, FirmwareSettings, MockClock, Phase};
use s3f_core::integrate::Propagator;
use s3f_core::map::{Grid, FULL};
use s3f_core::planner::{Problem, RrtStarSettings};
use s3f_core::robot::Dubins;
use s3f_core::space::GoalRegion;
use s3f_core::steer::SteerSettings;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// Counts allocations made on a thread while its flag is up.
struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

thread_local! {
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}

fn note() {
    if COUNTING.with(Cell::get) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The blob as flashed: a 4-aligned static.
#[repr(C, align(4))]
struct Flash<T: ?Sized>(T);
static DUBINS: &Flash<[u8]> = &Flash(*include_bytes!("../../models/dubins.s3f"));

#[test]
fn the_loop_allocates_nothing_after_boot() {
    // A thread with room for the onboard memory, built before it is boxed.
    std::thread::Builder::new()
        .stack_size(16 << 20)
        .spawn(fly)
        .unwrap()
        .join()
        .unwrap();
}

fn fly() {
    // Boot: everything the loop uses exists before the count starts.
    let prop = Propagator::default();
    let car = Dubins::default();
    let armed = boot::arm(&DUBINS.0, car, prop, true).unwrap();
    let map = Grid::<900>::new(30).unwrap();
    let mut blocked = map.clone();
    let pr = Problem::new(
        car,
        map.view(),
        [-3.0, -1.0, 0.0, 0.0],
        GoalRegion::new([2.5, 1.0, 0.0, 0.0]),
        prop,
    )
    .unwrap();
    let rs = |seed| RrtStarSettings {
        seed,
        goal_bias: 0.2,
        max_near: 4,
        ..RrtStarSettings::default()
    };
    let steer = armed
        .model
        .header
        .steer_settings()
        .for_planner(rs(0).r_error, SteerSettings::PLANNER_STEPS);
    // The planner's memory, as the firmware's static.
    let onboard = Box::new(Onboard::<4, 2>::new());
    let make = |p, n: u64| memory::planner(&armed, p, steer, rs(n), &onboard);
    // The chip's ratio: one S3F-RRT* iteration (30.7 M instructions on the
    // Cortex-M4F) per ten 50 ms ticks of a 64 MHz chip (3.2 M each).
    let settings = FirmwareSettings {
        iterations_per_step: 1,
        planner_period: 10,
        max_plan_ticks: 20_000,
        ..FirmwareSettings::default()
    };
    let noise = Disturbance {
        seed: 4,
        process: 0.02,
        gain: 0.05,
        actuator: 0.01,
        push_probability: 0.0,
        push: 0.0,
    };
    let mut plant = SimPlant::new(car, prop, map.view(), pr.start, noise).unwrap();
    let clock = MockClock::new(1000);
    let mut fw = Firmware::new(pr, Rebuild::new(make), settings).unwrap();

    COUNTING.with(|c| c.set(true));
    // Shoved 1.5 m/s a second into the first plan.
    let mut executing = 0;
    while !fw.done() && fw.stats().ticks < 40_000 && fw.stats().replans() == 0 {
        fw.tick(&mut plant, &clock);
        if fw.phase() == Phase::Executing {
            executing += 1;
            if executing == 20 {
                plant.push(1.5);
            }
        }
    }
    // Then, on the next plan, an obstacle 2 m ahead on it.
    let plans = fw.stats().plans;
    while !fw.done()
        && fw.stats().ticks < 80_000
        && (fw.phase() != Phase::Executing || fw.stats().plans == plans)
    {
        fw.tick(&mut plant, &clock);
    }
    let ahead = fw.nominal_path().take(399).find(|a| {
        let x = plant.state();
        (a[0] - x[0]).powi(2) + (a[1] - x[1]).powi(2) > 4.0
    });
    let mut placed = false;
    if let Some(a) = ahead {
        let v = blocked.view();
        let (c, r) = v.cell_of(a[0], a[1]);
        if (0..30).contains(&c) && (0..30).contains(&r) {
            blocked.set(c as usize, r as usize, FULL).unwrap();
            placed = true;
        }
    }
    let blocked = &blocked;
    fw.post_map(blocked.view());
    plant.set_world(blocked.view());
    while !fw.done() && fw.stats().ticks < 120_000 {
        fw.tick(&mut plant, &clock);
    }
    COUNTING.with(|c| c.set(false));

    let s = *fw.stats();
    let allocations = ALLOCATIONS.load(Ordering::Relaxed);
    eprintln!(
        "{:?} {s:?}, {} steer calls, {allocations} allocations",
        fw.phase(),
        fw.planner().get().map_or(0, |p| p.steer_calls())
    );
    assert_eq!(allocations, 0, "the loop allocated after boot");
    // It did plan, steer and replan (both ways), and arrived.
    assert_eq!(fw.phase(), Phase::Arrived, "{s:?}");
    assert!(placed && !plant.collided());
    assert!(
        fw.task_stats().iterations > 0 && fw.planner().get().map_or(0, |p| p.steer_calls()) > 0
    );
    assert!(s.replans_tracking >= 1 && s.replans_map >= 1, "{s:?}");
}
