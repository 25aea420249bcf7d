//! A fixed-point-only blob (`s3f strip`) boots in the simulated firmware as
//! the same fixed-point steering as the full blob, and refuses f32.

use firmware_sim::boot::{self, BootError};
use s3f_core::edge::{Controls, Steer};
use s3f_core::integrate::Propagator;
use s3f_core::robot::Quadrotor;

#[test]
fn the_stripped_quadrotor_steers_as_the_full_blob_in_fixed_point() {
    let full: &'static [u8] = include_bytes!("../../models/quadrotor.s3f");
    let (stripped, robot) = host_tools::train::export::fixed_only(full).unwrap();
    assert_eq!(robot, "quadrotor");
    assert!(
        stripped.len() * 2 < full.len(),
        "{} of {} bytes",
        stripped.len(),
        full.len()
    );
    let stripped: &'static [u8] = Box::leak(stripped.into_boxed_slice());
    let q = Quadrotor::default();
    let prop = Propagator::default();
    let (m_full, m_only) = (
        boot::load::<Quadrotor, 12, 4>(full).unwrap(),
        boot::load::<Quadrotor, 12, 4>(stripped).unwrap(),
    );
    let mut a = Box::new(boot::steer(q, &m_full, prop, true).unwrap());
    let mut b = Box::new(boot::steer(q, &m_only, prop, true).unwrap());
    let hover = |x: f32, y: f32, z: f32| {
        let mut s = [0.0f32; 12];
        (s[0], s[1], s[2]) = (x, y, z);
        s
    };
    for (xa, xb) in [
        (hover(0.0, 0.0, 2.0), hover(3.0, 1.0, 2.5)),
        (hover(1.0, -2.0, 1.0), hover(-2.0, 2.0, 3.0)),
    ] {
        let (mut ca, mut cb): (Controls<4>, Controls<4>) = Default::default();
        assert!(a.steer(&xa, &xb, &mut ca));
        assert!(b.steer(&xa, &xb, &mut cb));
        assert_eq!(ca, cb);
    }
    assert_eq!(
        boot::steer(q, &m_only, prop, false).err(),
        Some(BootError::Policy(s3f_core::Error::NoF32Network))
    );
}
