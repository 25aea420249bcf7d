//! Sine and cosine in single precision for the f32 paths (the planners',
//! the steering's and the firmware's propagation, the policy's input
//! encoding).
//!
//! Why not `libm`: its `sinf` and `cosf` reduce the argument and evaluate
//! their polynomials in double precision, which a Cortex-M4F's
//! single-precision FPU does in software (about 1 230 instructions a call
//! on the emulated chip). Why not `micromath`: its approximations (30
//! instructions) are off by up to 0.002, which moves a trajectory far
//! enough from the robot's dynamics that the continuous collision check
//! called free a motion the exact dynamics collides in
//! (`tests/sweep.rs`, the trailer, 2026-12-22). This is Cephes' `sinf`
//! and `cosf` in f32 throughout: the argument reduced by multiples of pi/4
//! in three parts (Cody and Waite), then minimax polynomials of degree 7
//! and 8 on [-pi/4, pi/4]; within 2e-7 of the exact values for |a| up to
//! 8192 (the tests), 46 instructions for both on the emulated chip.

/// 4 / pi.
const FOPI: f32 = 1.273_239_5;
/// pi / 4 in three parts, each exact in f32 with the next's bits beyond.
const DP1: f32 = 0.785_156_25;
const DP2: f32 = 2.418_756_5e-4;
const DP3: f32 = 3.774_895e-8;

/// `(sin a, cos a)` in single precision (see the module's notes). NaN and
/// infinities give NaN; arguments beyond 8192 lose accuracy, never panic.
#[inline]
pub fn sin_cos(a: f32) -> (f32, f32) {
    let x = a.abs();
    // The octant, rounded up to even: x = j pi/4 + r, |r| <= pi/4.
    // (Saturating for an infinite argument, whose result is NaN anyway.)
    let j = (FOPI * x) as u32;
    let j = j.wrapping_add(j & 1);
    let y = j as f32;
    let r = ((x - y * DP1) - y * DP2) - y * DP3;
    let z = r * r;
    let s = ((-1.951_529_6e-4 * z + 8.332_161e-3) * z - 1.666_665_5e-1) * z * r + r;
    let c = ((2.443_315_7e-5 * z - 1.388_731_6e-3) * z + 4.166_664_6e-2) * z * z - 0.5 * z + 1.0;
    // Quarter turns: x = q pi/2 + r.
    let (sin, cos) = match (j >> 1) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    };
    (if a < 0.0 { -sin } else { sin }, cos)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn within_2e_7_of_the_exact_values() {
        let mut worst = 0.0f64;
        for i in -400_000..=400_000 {
            let a = i as f32 * 2.0e-4;
            let (s, c) = sin_cos(a);
            let (es, ec) = (a as f64).sin_cos();
            worst = worst.max((s as f64 - es).abs()).max((c as f64 - ec).abs());
        }
        for i in 0..10_000 {
            let a = 8192.0 * (i as f32 / 10_000.0) - 4096.0;
            let (s, c) = sin_cos(a);
            let (es, ec) = (a as f64).sin_cos();
            worst = worst.max((s as f64 - es).abs()).max((c as f64 - ec).abs());
        }
        assert!(worst < 2e-7, "worst error {worst:e}");
    }

    #[test]
    fn exact_where_it_matters_and_nan_stays_nan() {
        assert_eq!(sin_cos(0.0), (0.0, 1.0));
        let (s, c) = sin_cos(-0.0);
        assert_eq!((s, c), (0.0, 1.0));
        assert!(sin_cos(f32::NAN).0.is_nan() && sin_cos(f32::NAN).1.is_nan());
        assert!(sin_cos(f32::INFINITY).0.is_nan());
    }
}
