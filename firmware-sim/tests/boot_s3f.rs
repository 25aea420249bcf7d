//! Boot the shipped dubins model from "flash", then run the firmware loop
//! with S3F-RRT* steering in fixed point (an MCU without an FPU): plan in
//! the slack, drive the plant to the goal. Bad blobs are boot faults.

use firmware_sim::boot::{self, BootError};
use firmware_sim::{Firmware, FirmwareSettings, MockClock, Phase};
use s3f_core::integrate::Propagator;
use s3f_core::map::Grid;
use s3f_core::model::ModelError;
use s3f_core::planner::{Problem, RrtStarSettings, SteerRrtStar};
use s3f_core::robot::{Dubins, Trailer};
use s3f_core::space::GoalRegion;

/// The blob as flashed: a 4-aligned static.
#[repr(C, align(4))]
struct Flash<T: ?Sized>(T);
static DUBINS: &Flash<[u8]> = &Flash(*include_bytes!("../../models/dubins.s3f"));

#[test]
fn boots_the_shipped_model_and_drives_to_the_goal() {
    let model = boot::load::<Dubins, 4, 2>(&DUBINS.0).expect("shipped model boots");
    let prop = Propagator::default();
    let steer = boot::steer(Dubins::default(), &model, prop, true).unwrap();
    let g = Grid::<900>::new(30).unwrap();
    let pr = Problem::new(
        Dubins::default(),
        g.view(),
        [-2.0, -1.0, 0.0, 0.0],
        GoalRegion::new([1.5, 1.0, 0.5, 0.0]),
        prop,
    )
    .unwrap();
    let settings = RrtStarSettings {
        seed: 3,
        goal_bias: 0.2,
        ..RrtStarSettings::default()
    };
    let mut planner =
        Box::new(SteerRrtStar::<_, _, 4, 2, 512, { 512 * 48 }>::new(pr, steer, settings).unwrap());
    let fs = FirmwareSettings {
        batch: 1,
        ..FirmwareSettings::default()
    };
    let mut fw = Firmware::new(pr, planner.as_mut(), fs);
    // Each S3F-RRT* iteration costs 5 ms of a 50 ms tick.
    let clock = MockClock::new(5000);
    while !matches!(fw.phase(), Phase::Arrived | Phase::Failed(_)) && fw.ticks() < 3000 {
        fw.tick(&clock);
    }
    assert_eq!(fw.phase(), Phase::Arrived, "after {} ticks", fw.ticks());
    assert!(pr.goal.contains::<Dubins, 2>(fw.plant()));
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
