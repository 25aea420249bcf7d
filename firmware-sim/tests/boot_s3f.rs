//! Boot the shipped dubins model from "flash", then run the firmware loop
//! with S3F-RRT* steering in fixed point (an MCU without an FPU): plan in
//! the slack, drive the plant to the goal. Bad blobs are boot faults.

use firmware_sim::boot::{self, BootError};
use firmware_sim::plant::{Disturbance, Plant, SimPlant};
use firmware_sim::replan::Rebuild;
use firmware_sim::{Firmware, FirmwareSettings, MockClock, Phase};
use s3f_core::edge::Controls;
use s3f_core::integrate::Propagator;
use s3f_core::map::Grid;
use s3f_core::model::ModelError;
use s3f_core::planner::{Problem, RrtStarSettings, SteerRrtStar};
use s3f_core::robot::{Dubins, Trailer};
use s3f_core::space::GoalRegion;
use s3f_core::steer::SteerSettings;

/// The blob as flashed: a 4-aligned static.
#[repr(C, align(4))]
struct Flash<T: ?Sized>(T);
static DUBINS: &Flash<[u8]> = &Flash(*include_bytes!("../../models/dubins.s3f"));
static TRAILER: &Flash<[u8]> = &Flash(*include_bytes!("../../models/trailer.s3f"));
static TRAILER_2: &Flash<[u8]> = &Flash(*include_bytes!("../../models/ensemble/trailer-2.s3f"));
static TRAILER_3: &Flash<[u8]> = &Flash(*include_bytes!("../../models/ensemble/trailer-3.s3f"));

/// The shipped trailer model boots with its two ensemble members, in fixed
/// point: on every query the kept reward R(t) is at least the model's
/// alone; a member of another control period is a boot fault (another
/// robot's blob already fails `boot::load`).
#[test]
fn boots_an_ensemble_and_steers_no_worse_than_its_model() {
    use s3f_core::edge::Steer;
    use s3f_core::space::distance;
    let t = Trailer::default();
    let model = boot::load::<Trailer, 5, 2>(&TRAILER.0).unwrap();
    let others = [
        boot::load::<Trailer, 5, 2>(&TRAILER_2.0).unwrap(),
        boot::load::<Trailer, 5, 2>(&TRAILER_3.0).unwrap(),
    ];
    let prop = Propagator::default();
    let mut one = Box::new(boot::steer(t, &model, prop, true).unwrap());
    let mut all = Box::new(boot::steer_ensemble(t, &model, &others, prop, true).unwrap());
    let st = model.header.steer_settings();
    let reward = |xa: &[f32; 5], xb: &[f32; 5], c: &Controls<2>| {
        let (mut x, mut steps) = (*xa, 0u32);
        for s in c {
            x = prop.propagate(&t, &x, &s.u, s.steps as u32);
            steps += s.steps as u32;
        }
        let ds = distance(&t, xa, xb);
        st.reward(ds, distance(&t, &x, xb), steps as f32 * prop.tau)
    };
    let queries = [
        ([0.0f32, 0.0, 0.0, 0.0, 0.0], [3.0f32, 1.0, 0.5, 0.0, 0.4]),
        ([1.0, -2.0, 1.5, 0.5, 1.5], [-2.0, 1.0, -1.0, 0.0, -1.0]),
        ([0.0, 0.0, 3.0, 0.0, 3.0], [0.5, 4.0, 0.0, 0.0, 0.0]),
    ];
    for (xa, xb) in &queries {
        let (mut c1, mut c3): (Controls<2>, Controls<2>) = Default::default();
        assert!(one.steer(xa, xb, &mut c1) && all.steer(xa, xb, &mut c3));
        assert!(reward(xa, xb, &c3) >= reward(xa, xb, &c1) - 1e-3);
    }
    let other = Propagator {
        tau: 0.1,
        substeps: 2,
    };
    assert_eq!(
        boot::steer_ensemble(t, &model, &others, other, true).err(),
        Some(BootError::WrongTau)
    );
}

#[test]
fn boots_the_shipped_model_and_drives_to_the_goal() {
    let prop = Propagator::default();
    let armed = boot::arm(&DUBINS.0, Dubins::default(), prop, true).expect("shipped model arms");
    let g = Grid::<900>::new(30).unwrap();
    let pr = Problem::new(
        Dubins::default(),
        g.view(),
        [-2.0, -1.0, 0.0, 0.0],
        GoalRegion::new([1.5, 1.0, 0.5, 0.0]),
        prop,
    )
    .unwrap();
    let settings = |seed| RrtStarSettings {
        seed,
        goal_bias: 0.2,
        max_near: 4,
        ..RrtStarSettings::default()
    };
    // Rollouts of at most 80 steps (4 s) inside the planner.
    let steer = SteerSettings {
        steps: 80,
        ..armed.model.header.steer_settings()
    };
    let make = |p, n: u64| {
        SteerRrtStar::<_, _, 4, 2, 512, { 512 * 48 }>::new(
            p,
            armed.steer_with(steer)?,
            settings(3 + n),
        )
    };
    let fs = FirmwareSettings {
        iterations_per_step: 1,
        restart_steps: 100,
        ..FirmwareSettings::default()
    };
    let mut fw = Firmware::new(pr, Rebuild::new(make), fs).unwrap();
    let mut plant =
        SimPlant::new(pr.robot, prop, g.view(), pr.start, Disturbance::default()).unwrap();
    // Each S3F-RRT* iteration costs 5 ms of a 50 ms tick.
    let clock = MockClock::new(5000);
    while !fw.done() && fw.stats().ticks < 3000 {
        fw.tick(&mut plant, &clock);
    }
    assert_eq!(fw.phase(), Phase::Arrived, "{:?}", fw.stats());
    assert!(pr.goal.contains::<Dubins, 2>(&plant.state()));
    assert!(!plant.collided());
}

#[test]
fn bad_blobs_are_boot_faults() {
    static TRUNCATED: &Flash<[u8; 64]> = &Flash([0x53; 64]);
    assert_eq!(
        boot::load::<Dubins, 4, 2>(&TRUNCATED.0).err(),
        Some(BootError::Model(ModelError::BadMagic))
    );
    // The dubins blob is refused by a trailer.
    assert_eq!(
        boot::load::<Trailer, 5, 2>(&DUBINS.0).err(),
        Some(BootError::Model(ModelError::WrongRobot))
    );
    // A corrupted copy (leaked: flash lives forever).
    let mut copy = DUBINS.0.to_vec();
    let n = copy.len();
    copy[n - 10] ^= 1;
    let copy: &'static [u8] = Box::leak(copy.into_boxed_slice());
    assert_eq!(
        boot::load::<Dubins, 4, 2>(copy).err(),
        Some(BootError::Model(ModelError::Corrupted))
    );
    let model = boot::load::<Dubins, 4, 2>(&DUBINS.0).unwrap();
    let other = Propagator {
        tau: 0.1,
        substeps: 2,
    };
    assert!(matches!(
        boot::steer(Dubins::default(), &model, other, false),
        Err(BootError::WrongTau)
    ));
}
