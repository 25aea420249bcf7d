//! Blobs whose checksum is valid but whose header is not: each is a boot
//! fault naming what is wrong, never a model that boots and then steers
//! with a NaN step or an empty rollout.

use firmware_sim::boot::{self, BootError};
use s3f_core::integrate::Propagator;
use s3f_core::model::{encode, ModelError, ModelHeader};
use s3f_core::robot::Dubins;

/// A change to a header.
type Edit = fn(&mut ModelHeader<'_>);

static DUBINS: &[u8] = include_bytes!("../../models/dubins.s3f");

/// The shipped dubins blob with its header changed by `f`, resealed (a
/// valid checksum) and leaked, as flash lives forever.
fn flashed(f: impl FnOnce(&mut ModelHeader<'_>)) -> &'static [u8] {
    let model = boot::load::<Dubins, 4, 2>(DUBINS).unwrap();
    let mut h = model.header.clone();
    f(&mut h);
    let mut buf = vec![0u8; DUBINS.len() + 64];
    let n = encode(&h, &mut buf).unwrap();
    buf.truncate(n);
    Box::leak(buf.into_boxed_slice())
}

#[test]
fn a_sealed_blob_with_a_bad_header_does_not_boot() {
    use ModelError::*;
    let cases: [(Edit, ModelError); 8] = [
        (|h| h.tau = f32::NAN, InvalidTau),
        (|h| h.tau = -0.05, InvalidTau),
        (|h| h.substeps = 0, InvalidSubsteps),
        (|h| h.steps = 0, InvalidSteering("steps")),
        (|h| h.steps = u16::MAX, InvalidSteering("steps")),
        (|h| h.mu = f32::NAN, InvalidSteering("mu")),
        (|h| h.input_scale[0] = -1.0, InvalidNormalisation(0)),
        (|h| h.widths[1] = u16::MAX, Malformed),
    ];
    for (f, want) in cases {
        let got = boot::load::<Dubins, 4, 2>(flashed(f)).err();
        assert_eq!(got, Some(BootError::Model(want)));
    }
    assert!(boot::load::<Dubins, 4, 2>(flashed(|_| ())).is_ok());
}

#[test]
fn the_loop_refuses_a_model_of_another_control_period() {
    let model = boot::load::<Dubins, 4, 2>(DUBINS).unwrap();
    let prop = model.header.propagator();
    assert!(boot::load_for::<Dubins, 4, 2>(DUBINS, prop).is_ok());
    for other in [
        Propagator { tau: 0.1, ..prop },
        Propagator {
            substeps: prop.substeps + 1,
            ..prop
        },
    ] {
        assert_eq!(
            boot::load_for::<Dubins, 4, 2>(DUBINS, other).err(),
            Some(BootError::WrongTau)
        );
    }
    // A model trained at another (valid) period than the loop's.
    let slow = flashed(|h| h.tau = 0.1);
    assert_eq!(
        boot::load_for::<Dubins, 4, 2>(slow, prop).err(),
        Some(BootError::WrongTau)
    );
}
