//! Square root, floor and rounding in single precision: exactly `libm`'s
//! results, bit for bit, in a few instructions on a Cortex-M4F.
//!
//! Why: on every target but x86 and aarch64, `libm`'s `sqrtf`, `floorf`
//! and `roundf` are integer algorithms, although the M4F's FPU has a
//! correctly rounded square root (`VSQRT.F32`) and a conversion to integer
//! toward zero (`VCVT`); a steering step takes several of each (the metric's
//! square root, angle wrapping, the inputs' rounding to Q12). IEEE 754
//! square roots are correctly rounded, so `VSQRT.F32` returns `sqrtf`'s
//! value; [`floor`] and [`round`] are exact for every input (the tests
//! compare them with `libm` on edge cases and random bit patterns).

/// `libm::sqrtf(x)`: `VSQRT.F32` on an ARM core with a hardware FPU.
#[inline]
pub fn sqrt(x: f32) -> f32 {
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    {
        let y: u32;
        // SAFETY: FPU register arithmetic only; `s15` is saved and restored
        // around it (the `sreg` operand class needs a target feature rustc
        // does not report for thumbv7em-none-eabihf, so the value passes
        // through a core register).
        unsafe {
            core::arch::asm!(
                "vpush {{s15}}",
                "vmov s15, {x}",
                "vsqrt.f32 s15, s15",
                "vmov {y}, s15",
                "vpop {{s15}}",
                x = in(reg) x.to_bits(),
                y = lateout(reg) y,
                options(pure, nomem, preserves_flags),
            );
        }
        f32::from_bits(y)
    }
    #[cfg(not(all(target_arch = "arm", target_abi = "eabihf")))]
    {
        libm::sqrtf(x)
    }
}

/// Magnitudes from which every f32 is an integer (2^23).
const INTEGRAL: f32 = 8_388_608.0;

/// `libm::floorf(x)`: below 2^23 in magnitude through a conversion to
/// integer toward zero (exact there), else (integers, infinities, NaN)
/// `libm`'s.
#[inline]
pub fn floor(x: f32) -> f32 {
    if x.abs() < INTEGRAL {
        let t = (x as i32) as f32;
        if t > x {
            t - 1.0
        } else if t == x {
            // An integer, and -0.0 keeps its sign.
            x
        } else {
            t
        }
    } else {
        libm::floorf(x)
    }
}

/// `libm::roundf(x)` (halves away from zero): as [`floor`], the fraction
/// `x - trunc(x)` being exact below 2^23.
#[inline]
pub fn round(x: f32) -> f32 {
    if x.abs() < INTEGRAL {
        let t = (x as i32) as f32;
        let f = x - t;
        if f >= 0.5 {
            t + 1.0
        } else if f <= -0.5 {
            t - 1.0
        } else {
            // Zero keeps the sign of x (roundf(-0.3) is -0.0).
            if t == 0.0 {
                f32::from_bits(x.to_bits() & 0x8000_0000)
            } else {
                t
            }
        }
    } else {
        libm::roundf(x)
    }
}

/// `libm::roundf(x) as i32` for |x| below 2^23 (a Q12 conversion's
/// range): the integer without the float's sign of zero.
#[inline]
pub fn round_to_i32(x: f32) -> i32 {
    if x.abs() < INTEGRAL {
        let t = x as i32;
        let f = x - t as f32;
        t + (f >= 0.5) as i32 - (f <= -0.5) as i32
    } else {
        libm::roundf(x) as i32
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn same(a: f32, b: f32) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    /// Values where rounding and conversion go wrong if anything does:
    /// around integers and halves, signed zeros, the 2^23 and 2^24
    /// boundaries, subnormals, infinities, NaN.
    fn edges() -> impl Iterator<Item = f32> {
        let mut v = std::vec![
            0.0f32,
            -0.0,
            f32::MIN_POSITIVE,
            -f32::MIN_POSITIVE,
            1e-45,
            -1e-45,
            f32::MAX,
            f32::MIN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            INTEGRAL,
            -INTEGRAL,
            2.0 * INTEGRAL,
            -2.0 * INTEGRAL,
        ];
        for k in -300i32..=300 {
            for base in [
                k as f32,
                k as f32 + 0.5,
                k as f32 * 4096.0,
                k as f32 * 65_536.0,
            ] {
                let b = base.to_bits();
                for d in 0..4u32 {
                    v.push(f32::from_bits(b.wrapping_add(d)));
                    v.push(f32::from_bits(b.wrapping_sub(d)));
                }
            }
        }
        for b in [INTEGRAL, -INTEGRAL, 0.5, -0.5, 1.0, -1.0] {
            for d in 0..64u32 {
                v.push(f32::from_bits(b.to_bits().wrapping_add(d)));
                v.push(f32::from_bits(b.to_bits().wrapping_sub(d)));
            }
        }
        v.into_iter()
    }

    fn random(n: usize) -> impl Iterator<Item = f32> {
        let mut rng = Rng::new(41);
        // Random bit patterns (every exponent), then random values of the
        // magnitudes the steering meets.
        (0..n).map(move |i| {
            if i % 2 == 0 {
                f32::from_bits(rng.next_u32())
            } else {
                rng.uniform(-40_000.0, 40_000.0)
            }
        })
    }

    #[test]
    fn floor_and_round_are_libm_bit_for_bit() {
        for x in edges().chain(random(2_000_000)) {
            assert!(same(floor(x), libm::floorf(x)), "floor {x:e}");
            assert!(same(round(x), libm::roundf(x)), "round {x:e}");
            if x.abs() < INTEGRAL {
                assert_eq!(round_to_i32(x), libm::roundf(x) as i32, "{x:e}");
            }
        }
    }

    #[test]
    fn sqrt_is_libm_bit_for_bit() {
        for x in edges().chain(random(200_000)) {
            assert!(same(sqrt(x), libm::sqrtf(x)), "sqrt {x:e}");
        }
    }
}
