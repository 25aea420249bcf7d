//! The firmware refuses to arm on a bad blob, with every kind of
//! [`BootError`] and never a panic: truncated, not a blob, another format
//! version, corrupted, another robot's, a fixed-point-only blob asked for
//! f32, and a model of another control period. The shipped blobs arm.

use firmware_sim::boot::{self, BootError};
use s3f_core::integrate::Propagator;
use s3f_core::model::ModelError;
use s3f_core::robot::{Dubins, Quadrotor, Trailer};

/// The blob as flashed: a 4-aligned static.
#[repr(C, align(4))]
struct Flash<T: ?Sized>(T);
static DUBINS: &Flash<[u8]> = &Flash(*include_bytes!("../../models/dubins.s3f"));
static TRAILER: &Flash<[u8]> = &Flash(*include_bytes!("../../models/trailer.s3f"));
static QUADROTOR: &Flash<[u8]> = &Flash(*include_bytes!("../../models/quadrotor.s3f"));

/// A modified copy of a blob, as flash that lives forever (leaked; the
/// host's allocator aligns it as flash would be).
fn flashed(blob: &[u8], edit: impl FnOnce(&mut Vec<u8>)) -> &'static [u8] {
    let mut copy = blob.to_vec();
    edit(&mut copy);
    Box::leak(copy.into_boxed_slice())
}

#[test]
fn the_shipped_blobs_arm() {
    let p = Propagator::default();
    assert!(boot::arm(&DUBINS.0, Dubins::default(), p, true).is_ok());
    assert!(boot::arm(&DUBINS.0, Dubins::default(), p, false).is_ok());
    assert!(boot::arm(&TRAILER.0, Trailer::default(), p, true).is_ok());
    assert!(boot::arm(&QUADROTOR.0, Quadrotor::default(), p, true).is_ok());
}

#[test]
fn a_bad_blob_refuses_to_arm() {
    let p = Propagator::default();
    let car = Dubins::default();
    let blob = &DUBINS.0;
    let refused = |flash: &'static [u8]| boot::arm(flash, car, p, true).err();
    // Cut short: in the prefix, and in the body.
    assert_eq!(
        refused(flashed(blob, |b| b.truncate(10))),
        Some(BootError::Model(ModelError::Truncated))
    );
    assert_eq!(
        refused(flashed(blob, |b| b.truncate(b.len() / 2))),
        Some(BootError::Model(ModelError::Truncated))
    );
    // Not a model blob at all.
    assert_eq!(
        refused(flashed(blob, |b| b[0] ^= 0xff)),
        Some(BootError::Model(ModelError::BadMagic))
    );
    // Another format version (outside the checksum).
    let v = u16::from_le_bytes([blob[4], blob[5]]) + 1;
    assert_eq!(
        refused(flashed(blob, |b| b[4..6].copy_from_slice(&v.to_le_bytes()))),
        Some(BootError::Model(ModelError::UnsupportedVersion(v)))
    );
    // One bit flipped in the weights.
    assert_eq!(
        refused(flashed(blob, |b| {
            let n = b.len();
            b[n - 10] ^= 1;
        })),
        Some(BootError::Model(ModelError::Corrupted))
    );
    // Another robot's blob.
    assert_eq!(
        boot::arm(&TRAILER.0, car, p, true).err(),
        Some(BootError::Model(ModelError::WrongRobot))
    );
    assert_eq!(
        boot::arm(&DUBINS.0, Trailer::default(), p, true).err(),
        Some(BootError::Model(ModelError::WrongRobot))
    );
    // A fixed-point-only blob (`s3f strip`) arms in fixed point, not in f32.
    let (stripped, _) = host_tools::train::export::fixed_only(blob).unwrap();
    let stripped = flashed(&stripped, |_| {});
    assert!(boot::arm(stripped, car, p, true).is_ok());
    assert_eq!(
        boot::arm(stripped, car, p, false).err(),
        Some(BootError::Policy(s3f_core::Error::NoF32Network))
    );
    // Trained at another control period than the loop ticks at.
    let other = Propagator {
        tau: 0.1,
        substeps: 2,
    };
    assert_eq!(
        boot::arm(&DUBINS.0, car, other, true).err(),
        Some(BootError::WrongTau)
    );
}
