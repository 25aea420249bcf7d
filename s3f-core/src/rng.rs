//! Seedable, deterministic random numbers for no_std.
//!
//! A thin layer over `rand_xoshiro`'s Xoshiro128++ (32-bit words, cheap on a
//! Cortex-M4) adding the few draws the planners need: uniform reals, bounded
//! integers and normal deviates. Same seed, same sequence, on every target.

use crate::Real;
use rand_core::{Rng as _, SeedableRng};
use rand_xoshiro::Xoshiro128PlusPlus;

/// The planners' random source.
#[derive(Clone, Debug)]
pub struct Rng {
    inner: Xoshiro128PlusPlus,
    spare_normal: Option<Real>,
}

impl Rng {
    /// A generator whose whole sequence is fixed by `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            inner: Xoshiro128PlusPlus::seed_from_u64(seed),
            spare_normal: None,
        }
    }

    /// The next raw 32-bit word.
    pub fn next_u32(&mut self) -> u32 {
        self.inner.next_u32()
    }

    /// Uniform in `[0, 1)`, using the top 24 bits so every value is exact in f32.
    pub fn unit(&mut self) -> Real {
        (self.next_u32() >> 8) as Real * (1.0 / 16_777_216.0)
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: Real, hi: Real) -> Real {
        lo + (hi - lo) * self.unit()
    }

    /// Uniform integer in `[0, n)`; `n = 0` gives 0. Lemire's multiply-shift
    /// (the bias is below 2^-32 * n, irrelevant for planning).
    pub fn below(&mut self, n: u32) -> u32 {
        ((self.next_u32() as u64 * n as u64) >> 32) as u32
    }

    /// Uniform integer in `[lo, hi]` (inclusive); `hi < lo` gives `lo`.
    pub fn range_inclusive(&mut self, lo: u32, hi: u32) -> u32 {
        if hi <= lo {
            lo
        } else {
            lo + self.below(hi - lo + 1)
        }
    }

    /// A standard normal deviate (Box–Muller, the second value kept for the next call).
    pub fn normal(&mut self) -> Real {
        if let Some(z) = self.spare_normal.take() {
            return z;
        }
        // u1 in (0, 1]: never ln(0).
        let u1 = 1.0 - self.unit();
        let u2 = self.unit();
        let r = libm::sqrtf(-2.0 * libm::logf(u1));
        let (s, c) = libm::sincosf(2.0 * core::f32::consts::PI * u2);
        self.spare_normal = Some(r * s);
        r * c
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_for_a_seed() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        for _ in 0..100 {
            assert_eq!(a.next_u32(), b.next_u32());
        }
        assert_ne!(Rng::new(1).next_u32(), Rng::new(2).next_u32());
    }

    #[test]
    fn ranges_hold() {
        let mut r = Rng::new(3);
        let mut mean = 0.0f64;
        let mut var = 0.0f64;
        for _ in 0..20000 {
            let u = r.uniform(-2.0, 3.0);
            assert!((-2.0..3.0).contains(&u));
            let k = r.range_inclusive(1, 10);
            assert!((1..=10).contains(&k));
            let z = r.normal() as f64;
            mean += z;
            var += z * z;
        }
        mean /= 20000.0;
        var = var / 20000.0 - mean * mean;
        assert!(mean.abs() < 0.05, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
    }
}
