//! The fixed-point network's int16 sums on x86_64 with AVX2, detected at
//! run time (no `target-cpu` flag: the same binary runs on CPUs without
//! it, on the portable kernel). `vpmaddwd` multiplies sixteen int16 pairs
//! and adds adjacent products into eight i32 lanes in one instruction,
//! twice SSE2's `pmaddwd` width (what the portable kernel compiles to), and
//! one weight load serves every input row of a batch (the lockstep
//! rollouts' policy and its mirror image).
//!
//! Exact, so bit-identical to the portable kernel: with activations within
//! [-1, 1] (Q12) and no weight at -32768, a product is at most
//! 32767 * 4096 in magnitude, so eight `vpmaddwd` results (sixteen
//! products a lane) stay below 2^31 before the lanes are widened into i64
//! sums; every sum is the true integer sum whatever the order.

use core::arch::x86_64::{
    __m256i, _mm256_add_epi32, _mm256_add_epi64, _mm256_castsi256_si128, _mm256_cvtepi32_epi64,
    _mm256_extracti128_si256, _mm256_loadu_si256, _mm256_madd_epi16, _mm256_setzero_si256,
    _mm_add_epi64, _mm_cvtsi128_si64, _mm_extract_epi64,
};

cpufeatures::new!(cpuid_avx2, "avx2");

/// int16 values per 256-bit register.
const LANES: usize = 16;
/// `vpmaddwd` results an i32 lane takes before it is widened: sixteen
/// products of at most 32767 * 4096 stay below 2^31.
const GROUP: usize = 8;

/// Whether this CPU has AVX2 (detected once, then one atomic load).
#[inline]
pub fn avx2() -> bool {
    cpuid_avx2::get()
}

/// Every weight row of a layer (`w`: `n_out` rows of `n_in` int16 weights,
/// little-endian) times every activation row of `xs`, as exact i64 sums
/// handed to `f(o, r, sum)` (output channel `o`, input row `r`), when this
/// CPU has AVX2; `false` (and no call) without it. One call a layer, not
/// one a channel: the rows are walked two weight rows at a time, each
/// activation load serving both and each weight load every input of a
/// pair. Too few weights or an activation row shorter than `n_in` also
/// answer `false`. For the sums to be exact the caller guarantees every
/// activation within [-1, 1] (`|x| <= 4096`) and no weight at -32768 (see
/// the module's note on exactness).
#[inline]
pub fn layer_sums<F: FnMut(usize, usize, i64)>(
    w: &[u8],
    n_in: usize,
    n_out: usize,
    xs: &[&[i16]],
    f: F,
) -> bool {
    if !avx2()
        || w.len() < n_in.saturating_mul(n_out).saturating_mul(2)
        || xs.iter().any(|x| x.len() < n_in)
    {
        return false;
    }
    // SAFETY: AVX2 is present (checked above), and every weight row and
    // activation row holds `n_in` values.
    unsafe { layer_sums_avx2(w, n_in, n_out, xs, f) };
    true
}

#[target_feature(enable = "avx2")]
unsafe fn layer_sums_avx2<F: FnMut(usize, usize, i64)>(
    w: &[u8],
    n_in: usize,
    n_out: usize,
    xs: &[&[i16]],
    mut f: F,
) {
    let row = 2 * n_in;
    let mut r = 0;
    while r < xs.len() {
        let pair = xs.len() - r >= 2;
        let mut o = 0;
        while o < n_out {
            let two = n_out - o >= 2;
            // SAFETY (both calls): rows o (and o + 1) of `w` and the
            // activation rows r (and r + 1) hold `n_in` values each.
            let p = unsafe { w.as_ptr().add(o * row) };
            if pair {
                let x = [xs[r].as_ptr(), xs[r + 1].as_ptr()];
                if two {
                    let s = unsafe { tile::<2, 2>([p, p.add(row)], x, n_in) };
                    f(o, r, s[0][0]);
                    f(o, r + 1, s[0][1]);
                    f(o + 1, r, s[1][0]);
                    f(o + 1, r + 1, s[1][1]);
                } else {
                    let s = unsafe { tile::<1, 2>([p], x, n_in) };
                    f(o, r, s[0][0]);
                    f(o, r + 1, s[0][1]);
                }
            } else {
                let x = [xs[r].as_ptr()];
                if two {
                    let s = unsafe { tile::<2, 1>([p, p.add(row)], x, n_in) };
                    f(o, r, s[0][0]);
                    f(o + 1, r, s[1][0]);
                } else {
                    let s = unsafe { tile::<1, 1>([p], x, n_in) };
                    f(o, r, s[0][0]);
                }
            }
            o += if two { 2 } else { 1 };
        }
        r += if pair { 2 } else { 1 };
    }
}

/// `O` weight rows (`w`, pointers to `n` little-endian int16 values) times
/// `I` activation rows (`x`, `n` values each): the exact i64 sums,
/// `[row][input]`.
///
/// # Safety
/// AVX2 present; every pointer valid for `n` values.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn tile<const O: usize, const I: usize>(
    w: [*const u8; O],
    x: [*const i16; I],
    n: usize,
) -> [[i64; I]; O] {
    let blocks = n / LANES;
    let zero = _mm256_setzero_si256();
    let mut wide = [[zero; I]; O];
    let mut b = 0;
    while b < blocks {
        let end = if blocks - b > GROUP {
            b + GROUP
        } else {
            blocks
        };
        let mut acc = [[zero; I]; O];
        while b < end {
            // SAFETY: block `b` ends at LANES * (b + 1) <= n values.
            let xv: [__m256i; I] = core::array::from_fn(|i| unsafe {
                _mm256_loadu_si256(x[i].add(LANES * b).cast::<__m256i>())
            });
            for k in 0..O {
                let wv = unsafe { _mm256_loadu_si256(w[k].add(2 * LANES * b).cast::<__m256i>()) };
                for i in 0..I {
                    acc[k][i] = _mm256_add_epi32(acc[k][i], _mm256_madd_epi16(wv, xv[i]));
                }
            }
            b += 1;
        }
        for k in 0..O {
            for i in 0..I {
                let lo = _mm256_cvtepi32_epi64(_mm256_castsi256_si128(acc[k][i]));
                let hi = _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(acc[k][i]));
                wide[k][i] = _mm256_add_epi64(wide[k][i], _mm256_add_epi64(lo, hi));
            }
        }
    }
    let mut out = [[0i64; I]; O];
    for k in 0..O {
        for i in 0..I {
            let v = wide[k][i];
            let s = _mm_add_epi64(_mm256_castsi256_si128(v), _mm256_extracti128_si256::<1>(v));
            let mut total = _mm_cvtsi128_si64(s) + _mm_extract_epi64::<1>(s);
            for j in blocks * LANES..n {
                // SAFETY: j < n values.
                let (wj, xj) = unsafe {
                    let p = w[k].add(2 * j);
                    (i16::from_le_bytes([*p, *p.add(1)]), *x[i].add(j))
                };
                total += wj as i64 * xj as i64;
            }
            out[k][i] = total;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use std::vec::Vec;

    fn i64_sum(w: &[u8], x: &[i16]) -> i64 {
        w.chunks_exact(2)
            .zip(x)
            .map(|(w, &x)| i16::from_le_bytes([w[0], w[1]]) as i64 * x as i64)
            .sum()
    }

    /// The AVX2 sums are the i64 sums exactly, for one to five input rows
    /// (pairs and a single one) and odd and even channel counts, at the
    /// extremes of the range (every product +-32767 * 4096, one sign: the
    /// i32 lanes' worst case), for lengths with and without tails and
    /// groups of eight blocks; every (channel, row) exactly once.
    #[test]
    fn avx2_sums_are_the_i64_sums_bit_for_bit() {
        if !avx2() {
            return;
        }
        let mut rng = Rng::new(29);
        for n in [1usize, 15, 16, 17, 127, 128, 129, 255, 256, 300, 512] {
            for case in 0..6 {
                let n_out = 3 + case % 2;
                let w: Vec<u8> = (0..n * n_out)
                    .flat_map(|_| {
                        let v = match case {
                            0 => i16::MAX,
                            1 => -i16::MAX,
                            _ => (rng.normal() * 12000.0).clamp(-32767.0, 32767.0) as i16,
                        };
                        v.to_le_bytes()
                    })
                    .collect();
                let rows: Vec<Vec<i16>> = (0..5)
                    .map(|r| {
                        (0..n)
                            .map(|_| match (case, r % 2) {
                                (0 | 1, 0) => 4096,
                                (0 | 1, _) => -4096,
                                _ => (rng.normal() * 3000.0).clamp(-4096.0, 4096.0) as i16,
                            })
                            .collect()
                    })
                    .collect();
                for m in 1..=5 {
                    let xs: Vec<&[i16]> = rows[..m].iter().map(|r| &r[..]).collect();
                    let mut got = vec![None; n_out * m];
                    assert!(layer_sums(&w, n, n_out, &xs, |o, r, s| {
                        assert!(got[o * m + r].replace(s).is_none());
                    }));
                    for o in 0..n_out {
                        for (r, x) in xs.iter().enumerate() {
                            let want = i64_sum(&w[2 * n * o..2 * n * (o + 1)], x);
                            assert_eq!(got[o * m + r], Some(want), "n {n} case {case} rows {m}");
                        }
                    }
                }
            }
        }
        // Too few weights or too short a row: refused, nothing called.
        let x = [0i16; 16];
        assert!(!layer_sums(&[0u8; 62], 16, 2, &[&x], |_, _, _| panic!()));
        assert!(!layer_sums(
            &[0u8; 64],
            16,
            2,
            &[&x[..15]],
            |_, _, _| panic!()
        ));
    }
}
