//! The fixed-point network's int16 layers on x86_64 with AVX2, detected at
//! run time (no `target-cpu` flag: the same binary runs on CPUs without
//! it, on the portable kernel), sums, requantisation and tanh alike:
//! - the sums: `vpmaddwd` multiplies sixteen int16 pairs and adds adjacent
//!   products into eight i32 lanes in one instruction, twice SSE2's
//!   `pmaddwd` width (what the portable kernel compiles to), and one
//!   weight load serves every input row of a batch (the lockstep
//!   rollouts' policy and its mirror image);
//! - the first layer (a few inputs, [`Packed`]): its weights interleaved
//!   by input pairs once when the network is built, so that one `vpmaddwd`
//!   of a broadcast input pair gives eight channels' products at once,
//!   instead of one short row per channel;
//! - the requantisation and the tanh table of eight channels at a time
//!   ([`requantise_block`]: `vpmuldq`, the saturations as compares and
//!   blends, one `vpgatherdd` of the table), each lane exactly
//!   [`crate::mlp`]'s scalar `requantise`, which stays the reference and
//!   takes the lanes the vector form cannot do exactly (a sum past i32, a
//!   product past 2^55: never in a sane blob).
//!
//! Exact, so bit-identical to the portable kernel: with activations within
//! [-1, 1] (Q12) and no weight at -32768, a product is at most
//! 32767 * 4096 in magnitude, so eight `vpmaddwd` results (sixteen
//! products a lane) stay below 2^31 before the lanes are widened into i64
//! sums; every sum is the true integer sum whatever the order. The first
//! layer's inputs are any int16: one `vpmaddwd` lane (two products of at
//! most 32767 * 32768) is below 2^31, and each is widened at once.

use core::arch::x86_64::{
    __m256i, _mm256_add_epi32, _mm256_add_epi64, _mm256_and_si256, _mm256_blendv_ps,
    _mm256_castps_si256, _mm256_castsi256_pd, _mm256_castsi256_ps, _mm256_castsi256_si128,
    _mm256_cmpeq_epi64, _mm256_cvtepi32_epi64, _mm256_extracti128_si256, _mm256_i32gather_epi32,
    _mm256_loadu_si256, _mm256_madd_epi16, _mm256_max_epi32, _mm256_min_epi32, _mm256_movemask_pd,
    _mm256_mul_epi32, _mm256_mullo_epi32, _mm256_or_si256, _mm256_packs_epi32,
    _mm256_permute2x128_si256, _mm256_permute4x64_epi64, _mm256_set1_epi32, _mm256_set1_epi64x,
    _mm256_setzero_si256, _mm256_shuffle_ps, _mm256_slli_epi32, _mm256_srai_epi32,
    _mm256_srli_epi32, _mm256_srli_epi64, _mm256_storeu_si256, _mm256_unpackhi_epi64,
    _mm256_unpacklo_epi64, _mm256_xor_si256, _mm_add_epi64, _mm_cvtsi128_si64, _mm_extract_epi64,
    _mm_storeu_si128,
};

use crate::mlp::{requantise, MAX_BATCH, MAX_INPUTS, Q12, TANH_TABLE};

cpufeatures::new!(cpuid_avx2, "avx2");

/// int16 values per 256-bit register.
const LANES: usize = 16;
/// `vpmaddwd` results an i32 lane takes before it is widened: sixteen
/// products of at most 32767 * 4096 stay below 2^31.
const GROUP: usize = 8;
/// Channels requantised at a time: eight i32 lanes.
pub const CHANNELS: usize = 8;
/// Interleaved weights a [`Packed`] first layer holds: 16 KB, a 32-input
/// layer of 256 channels (the robots' are 6, 10 and 18 inputs).
pub const PACK_CAP: usize = 4096;

#[cfg(test)]
std::thread_local! {
    static PORTABLE: core::cell::Cell<bool> = const { core::cell::Cell::new(false) };
}

/// Runs `f` with the AVX2 kernels switched off on this thread (tests: the
/// portable path on a machine that has AVX2).
#[cfg(test)]
pub(crate) fn portable<R>(f: impl FnOnce() -> R) -> R {
    PORTABLE.with(|p| p.set(true));
    let r = f();
    PORTABLE.with(|p| p.set(false));
    r
}

/// Whether this CPU has AVX2 (detected once, then one atomic load).
#[inline]
pub fn avx2() -> bool {
    #[cfg(test)]
    if PORTABLE.with(|p| p.get()) {
        return false;
    }
    cpuid_avx2::get()
}

/// tanh's table as i32 words for one gather a lane: entry `k` holds
/// `TANH_TABLE[k]` in its low half and `TANH_TABLE[k + 1] - TANH_TABLE[k]`
/// in its high half (both fit an i16: the table is within +-4096).
static TANH_PAIRS: [i32; 256] = {
    let mut t = [0i32; 256];
    let mut k = 0;
    while k < 256 {
        let a = TANH_TABLE[k] as i32;
        let d = TANH_TABLE[k + 1] as i32 - a;
        t[k] = ((a as u16 as u32) | ((d as u32) << 16)) as i32;
        k += 1;
    }
    t
};

/// A whole int16 hidden layer on AVX2: every weight row (`w`: `n_out` rows
/// of `n_in` little-endian int16 weights; `mult`, `bias`: the channels'
/// little-endian i32 words) times every activation row of `xs`,
/// requantised and activated into `y` (rows of `n_out`), each output
/// `requantise` of its exact sum. `false`, with `y` untouched, without
/// AVX2 or when a slice is too short. The rows are walked two at a time,
/// eight channels at a time (two tiles of four weight rows): each weight
/// load serves both rows, each activation load four channels (a single
/// row: eight). For the sums to be exact the caller guarantees every
/// activation within [-1, 1] (`|x| <= 4096`) and no weight at -32768 (see
/// the module's note); `whole_rows` when [`lanes_fit`] holds for `w`, so
/// that the i32 lanes are widened once a row instead of every eight blocks.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn layer(
    w: &[u8],
    n_in: usize,
    n_out: usize,
    mult: &[u8],
    bias: &[u8],
    xs: &[&[i16]],
    y: &mut [i16],
    tanh: bool,
    whole_rows: bool,
) -> bool {
    if !avx2()
        || w.len() < n_in.saturating_mul(n_out).saturating_mul(2)
        || mult.len() < 4 * n_out
        || bias.len() < 4 * n_out
        || y.len() < xs.len().saturating_mul(n_out)
        || xs.iter().any(|x| x.len() < n_in)
    {
        return false;
    }
    // SAFETY: AVX2 is present (checked above), every weight row and
    // activation row holds `n_in` values, `mult` and `bias` `n_out` words
    // and `y` a row of `n_out` outputs per activation row.
    unsafe { layer_avx2(w, n_in, n_out, mult, bias, xs, y, tanh, whole_rows) };
    true
}

#[target_feature(enable = "avx2")]
#[allow(clippy::too_many_arguments)]
unsafe fn layer_avx2(
    w: &[u8],
    n_in: usize,
    n_out: usize,
    mult: &[u8],
    bias: &[u8],
    xs: &[&[i16]],
    y: &mut [i16],
    tanh: bool,
    whole_rows: bool,
) {
    let row = 2 * n_in;
    let full = n_out / CHANNELS * CHANNELS;
    let group = if whole_rows { usize::MAX } else { GROUP };
    let mut r = 0;
    while r < xs.len() {
        let pair = xs.len() - r >= 2;
        let mut o = 0;
        // SAFETY (every block below): rows o.. of `w` (below `n_out`) and
        // the activation rows r (and r + 1) hold `n_in` values each; the
        // requantised outputs go to row r's (r + 1's) channels o..o + 8,
        // within `n_out`, as do the words read from `mult` and `bias`.
        while o < full {
            let p = unsafe { w.as_ptr().add(o * row) };
            let w4 = |k: usize| unsafe { [0, 1, 2, 3].map(|j| p.add((4 * k + j) * row)) };
            let (m, b) = unsafe { (mult.as_ptr().add(4 * o), bias.as_ptr().add(4 * o)) };
            if pair {
                let x = [xs[r].as_ptr(), xs[r + 1].as_ptr()];
                let [[lo0], [lo1]] = unsafe { tile_q::<1, 2>([w4(0)], x, n_in, group) };
                let [[hi0], [hi1]] = unsafe { tile_q::<1, 2>([w4(1)], x, n_in, group) };
                for (i, (lo, hi)) in [(lo0, hi0), (lo1, hi1)].into_iter().enumerate() {
                    unsafe {
                        let out = y.as_mut_ptr().add((r + i) * n_out + o);
                        requantise8(lo, hi, m, b, tanh, out);
                    }
                }
            } else {
                let x = [xs[r].as_ptr()];
                // One row: all eight channels in one tile (eight
                // accumulators), each activation load serving eight.
                let [[lo, hi]] = unsafe { tile_q::<2, 1>([w4(0), w4(1)], x, n_in, group) };
                unsafe { requantise8(lo, hi, m, b, tanh, y.as_mut_ptr().add(r * n_out + o)) };
            }
            o += CHANNELS;
        }
        // The last channels (fewer than eight) one at a time.
        while o < n_out {
            let p = unsafe { w.as_ptr().add(o * row) };
            let (m, b) = (word(mult, o), word(bias, o));
            if pair {
                let x = [xs[r].as_ptr(), xs[r + 1].as_ptr()];
                let s = unsafe { tile::<1, 2>([p], x, n_in) };
                y[r * n_out + o] = requantise(s[0][0], m, b, tanh);
                y[(r + 1) * n_out + o] = requantise(s[0][1], m, b, tanh);
            } else {
                let s = unsafe { tile::<1, 1>([p], [xs[r].as_ptr()], n_in) };
                y[r * n_out + o] = requantise(s[0][0], m, b, tanh);
            }
            o += 1;
        }
        r += if pair { 2 } else { 1 };
    }
}

/// Word `k` of little-endian i32 words `b` (0 past the end).
#[inline(always)]
fn word(b: &[u8], k: usize) -> i32 {
    match b.get(4 * k..4 * k + 4) {
        Some(&[a, b, c, d]) => i32::from_le_bytes([a, b, c, d]),
        _ => 0,
    }
}

/// Whether each i32 lane of [`layer`]'s sums stays below 2^31 over whole
/// rows of `w` (`n_in` little-endian int16 weights a row) for any
/// activations within [-1, 1]: the weights a lane takes (positions `2l`
/// and `2l + 1` of every block of sixteen) sum to less than 2^31 / 4096 in
/// magnitude. Wrapping i32 adds are exact modulo 2^32, so a lane whose
/// true total is within i32 ends exact whatever its partial sums did. The
/// exporter scales each row to a largest weight of 32767, and a trained
/// row's weights are mostly far smaller: the shipped hidden layers fit.
pub fn lanes_fit(w: &[u8], n_in: usize) -> bool {
    if n_in == 0 {
        return true;
    }
    let (q, _) = w.as_chunks::<2>();
    let full = n_in / LANES * LANES;
    q.chunks_exact(n_in).all(|row| {
        let mut lane = [0u64; LANES / 2];
        for (j, b) in row[..full].iter().enumerate() {
            lane[(j % LANES) / 2] += i16::from_le_bytes(*b).unsigned_abs() as u64;
        }
        lane.iter().all(|&l| l * (Q12 as u64) < 1 << 31)
    })
}

/// `Q` quads of four weight rows (`w`, pointers to `n` little-endian int16
/// values) times `I` activation rows (`x`, `n` values each): per row and
/// quad, the four exact i64 sums in one register, in channel order. The
/// i32 lanes are widened every `group` blocks.
///
/// # Safety
/// AVX2 present; every pointer valid for `n` values.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn tile_q<const Q: usize, const I: usize>(
    w: [[*const u8; 4]; Q],
    x: [*const i16; I],
    n: usize,
    group: usize,
) -> [[__m256i; Q]; I] {
    let blocks = n / LANES;
    let zero = _mm256_setzero_si256();
    let mut wide = [[zero; Q]; I];
    let mut b = 0;
    while b < blocks {
        let end = if blocks - b > group {
            b + group
        } else {
            blocks
        };
        let mut acc = [[[zero; I]; 4]; Q];
        while b < end {
            // SAFETY: block `b` ends at LANES * (b + 1) <= n values.
            let xv: [__m256i; I] = core::array::from_fn(|i| unsafe {
                _mm256_loadu_si256(x[i].add(LANES * b).cast::<__m256i>())
            });
            for q in 0..Q {
                for k in 0..4 {
                    let wv =
                        unsafe { _mm256_loadu_si256(w[q][k].add(2 * LANES * b).cast::<__m256i>()) };
                    for i in 0..I {
                        acc[q][k][i] = _mm256_add_epi32(acc[q][k][i], _mm256_madd_epi16(wv, xv[i]));
                    }
                }
            }
            b += 1;
        }
        for q in 0..Q {
            for i in 0..I {
                let a = &acc[q];
                let s = sum4(a[0][i], a[1][i], a[2][i], a[3][i]);
                wide[i][q] = _mm256_add_epi64(wide[i][q], s);
            }
        }
    }
    if blocks * LANES < n {
        // The last products (fewer than sixteen a row) one by one.
        for q in 0..Q {
            let mut t = [[0i64; 4]; I];
            for j in blocks * LANES..n {
                for k in 0..4 {
                    // SAFETY: j < n values.
                    let wj = unsafe {
                        let p = w[q][k].add(2 * j);
                        i16::from_le_bytes([*p, *p.add(1)]) as i64
                    };
                    for i in 0..I {
                        t[i][k] += wj * unsafe { *x[i].add(j) } as i64;
                    }
                }
            }
            for i in 0..I {
                // SAFETY: `t[i]` is four i64s.
                let v = unsafe { _mm256_loadu_si256(t[i].as_ptr().cast::<__m256i>()) };
                wide[i][q] = _mm256_add_epi64(wide[i][q], v);
            }
        }
    }
    wide
}

/// The totals of four registers of eight i32 lanes, as four i64 lanes in
/// their order (each lane widened before it is added: exact).
#[target_feature(enable = "avx2")]
#[inline]
fn sum4(a: __m256i, b: __m256i, c: __m256i, d: __m256i) -> __m256i {
    let widen = |v: __m256i| {
        _mm256_add_epi64(
            _mm256_cvtepi32_epi64(_mm256_castsi256_si128(v)),
            _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(v)),
        )
    };
    let (a, b, c, d) = (widen(a), widen(b), widen(c), widen(d));
    // [a0 + a1, b0 + b1 | a2 + a3, b2 + b3] and the same of c and d.
    let ab = _mm256_add_epi64(_mm256_unpacklo_epi64(a, b), _mm256_unpackhi_epi64(a, b));
    let cd = _mm256_add_epi64(_mm256_unpacklo_epi64(c, d), _mm256_unpackhi_epi64(c, d));
    _mm256_add_epi64(
        _mm256_permute2x128_si256::<0x20>(ab, cd),
        _mm256_permute2x128_si256::<0x31>(ab, cd),
    )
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

/// Eight channels' outputs from their exact sums (`lo`: channels 0..4,
/// `hi`: 4..8, i64 lanes), multipliers and biases (`mult`, `bias`: eight
/// little-endian i32 words each), written to `out` (eight i16): each lane
/// `requantise`'s result, bit for bit. The vector form takes every lane
/// whose sum fits an i32 and whose product `sum * mult` fits 56 bits (so
/// that `product >> 24` is an i32 without saturating); the others (none in
/// a sane blob) are computed by `requantise` itself.
///
/// # Safety
/// AVX2 present; `mult` and `bias` valid for 32 bytes, `out` for eight i16.
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn requantise8(
    lo: __m256i,
    hi: __m256i,
    mult: *const u8,
    bias: *const u8,
    tanh: bool,
    out: *mut i16,
) {
    // SAFETY: the caller's 32 bytes each.
    let (m, bv) = unsafe {
        (
            _mm256_loadu_si256(mult.cast::<__m256i>()),
            _mm256_loadu_si256(bias.cast::<__m256i>()),
        )
    };
    // Signed 32 x 32 -> 64 products of each sum's low word (the sum when
    // it fits an i32) and its channel's multiplier.
    let mlo = _mm256_cvtepi32_epi64(_mm256_castsi256_si128(m));
    let mhi = _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(m));
    let (plo, phi) = (_mm256_mul_epi32(lo, mlo), _mm256_mul_epi32(hi, mhi));
    // Lanes the vector form does exactly: the sum within [-2^31, 2^31)
    // and the product within [-2^55, 2^55), i.e. (v + 2^(k-1)) >> k == 0.
    let zero = _mm256_setzero_si256();
    let (c31, c55) = (_mm256_set1_epi64x(1 << 31), _mm256_set1_epi64x(1 << 55));
    let exact = |s: __m256i, p: __m256i| {
        let out = _mm256_or_si256(
            _mm256_srli_epi64::<32>(_mm256_add_epi64(s, c31)),
            _mm256_srli_epi64::<56>(_mm256_add_epi64(p, c55)),
        );
        _mm256_movemask_pd(_mm256_castsi256_pd(_mm256_cmpeq_epi64(out, zero))) as u32
    };
    let good = exact(lo, plo) | exact(hi, phi) << 4;
    // `product >> 24`'s low words (arithmetic and logical shifts agree on
    // bits 24..56), gathered into eight i32 lanes in channel order.
    let (zlo, zhi) = (_mm256_srli_epi64::<24>(plo), _mm256_srli_epi64::<24>(phi));
    let z = _mm256_castps_si256(_mm256_shuffle_ps::<0b10_00_10_00>(
        _mm256_castsi256_ps(zlo),
        _mm256_castsi256_ps(zhi),
    ));
    let z = _mm256_permute4x64_epi64::<0b11_01_10_00>(z);
    // `z.saturating_add(bias)`: where the sum overflowed (its sign differs
    // from both operands'), the end of the range on z's side.
    let s = _mm256_add_epi32(z, bv);
    let over = _mm256_and_si256(_mm256_xor_si256(z, s), _mm256_xor_si256(bv, s));
    let sat = _mm256_xor_si256(_mm256_srai_epi32::<31>(z), _mm256_set1_epi32(i32::MAX));
    let s = _mm256_castps_si256(_mm256_blendv_ps(
        _mm256_castsi256_ps(s),
        _mm256_castsi256_ps(sat),
        _mm256_castsi256_ps(over),
    ));
    let v = if tanh {
        // `tanh_q12`: clamped to [-4, 4), the table entry and the next's
        // difference in one gather, linear interpolation over 128 steps.
        let zc = _mm256_min_epi32(
            _mm256_max_epi32(s, _mm256_set1_epi32(-4 * Q12)),
            _mm256_set1_epi32(4 * Q12 - 1),
        );
        let t = _mm256_add_epi32(zc, _mm256_set1_epi32(4 * Q12));
        let k = _mm256_srli_epi32::<7>(t);
        let frac = _mm256_and_si256(t, _mm256_set1_epi32(127));
        // SAFETY: k = t >> 7 <= (8 * 4096 - 1) >> 7 = 255, within the table.
        let g = unsafe { _mm256_i32gather_epi32::<4>(TANH_PAIRS.as_ptr(), k) };
        let a = _mm256_srai_epi32::<16>(_mm256_slli_epi32::<16>(g));
        let d = _mm256_srai_epi32::<16>(g);
        _mm256_add_epi32(a, _mm256_srai_epi32::<7>(_mm256_mullo_epi32(d, frac)))
    } else {
        _mm256_min_epi32(
            _mm256_max_epi32(s, _mm256_set1_epi32(i16::MIN as i32)),
            _mm256_set1_epi32(i16::MAX as i32),
        )
    };
    // Eight i16 (every value already within range): the pack works within
    // each 128-bit half, the permute joins the halves' first words.
    let p = _mm256_permute4x64_epi64::<0b00_00_10_00>(_mm256_packs_epi32(v, v));
    // SAFETY: the caller's eight i16.
    unsafe { _mm_storeu_si128(out.cast(), _mm256_castsi256_si128(p)) };
    if good != 0xff {
        let mut acc = [0i64; CHANNELS];
        // SAFETY: `acc` is eight i64s; the words read are the caller's.
        unsafe {
            _mm256_storeu_si256(acc.as_mut_ptr().cast(), lo);
            _mm256_storeu_si256(acc.as_mut_ptr().add(4).cast(), hi);
        }
        for (j, &a) in acc.iter().enumerate() {
            if good & (1 << j) == 0 {
                // SAFETY: lane j's words and output are the caller's.
                unsafe {
                    let (m, b) = (mult.add(4 * j), bias.add(4 * j));
                    let word =
                        |p: *const u8| i32::from_le_bytes([*p, *p.add(1), *p.add(2), *p.add(3)]);
                    *out.add(j) = requantise(a, word(m), word(b), tanh);
                }
            }
        }
    }
}

/// `requantise` of every channel of a block (`acc`: exact sums, `mult`,
/// `bias`: little-endian words, `y`: outputs, over the shortest), eight at
/// a time on AVX2; `false`, with `y` untouched, without AVX2.
pub fn requantise_block(
    acc: &[i64],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    tanh: bool,
) -> bool {
    if !avx2() {
        return false;
    }
    let n = acc.len().min(mult.len()).min(bias.len()).min(y.len());
    let full = n / CHANNELS * CHANNELS;
    let mut k = 0;
    while k < full {
        // SAFETY: AVX2 is present; channels k..k + 8 are within every slice.
        unsafe {
            let lo = _mm256_loadu_si256(acc.as_ptr().add(k).cast());
            let hi = _mm256_loadu_si256(acc.as_ptr().add(k + 4).cast());
            let (m, b) = (mult.as_ptr().add(k).cast(), bias.as_ptr().add(k).cast());
            requantise8(lo, hi, m, b, tanh, y.as_mut_ptr().add(k));
        }
        k += CHANNELS;
    }
    for k in full..n {
        y[k] = requantise(
            acc[k],
            i32::from_le_bytes(mult[k]),
            i32::from_le_bytes(bias[k]),
            tanh,
        );
    }
    true
}

/// A first layer's int16 weights interleaved by input pairs, made once
/// when the network is built: word `p * stride + o` holds channel `o`'s
/// weights of inputs `2p` (low half) and `2p + 1` (high half; 0 past an
/// odd input count), the channels padded with zero weights to a multiple
/// of eight. One `vpmaddwd` of a broadcast input pair then gives eight
/// channels' two products each; the network's inputs need not be within
/// [-1, 1]. Empty (the portable kernel runs) without AVX2, for int8
/// weights, a -32768 weight, or a layer past [`PACK_CAP`].
#[derive(Clone)]
pub struct Packed {
    w: [i32; PACK_CAP],
    /// Per input, the largest weight magnitude over the channels: a row's
    /// `sum_k wmax[k] |x_k|` bounds every channel's partial sums.
    wmax: [i32; MAX_INPUTS],
    n_in: usize,
    n_out: usize,
    /// Words per input pair: `n_out` rounded up to eight (0: empty).
    stride: usize,
}

impl core::fmt::Debug for Packed {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Packed")
            .field("n_in", &self.n_in)
            .field("n_out", &self.n_out)
            .field("packed", &(self.stride > 0))
            .finish()
    }
}

impl Packed {
    /// The layer `w` (`n_out` rows of `n_in` little-endian int16 weights)
    /// interleaved, or an empty one where it does not apply (see
    /// [`Packed`]).
    pub fn new(w: &[u8], n_in: usize, n_out: usize) -> Self {
        let mut p = Self {
            w: [0; PACK_CAP],
            wmax: [0; MAX_INPUTS],
            n_in,
            n_out,
            stride: 0,
        };
        let pairs = n_in.div_ceil(2);
        let stride = n_out.div_ceil(CHANNELS) * CHANNELS;
        let fits = n_in > 0
            && n_in <= MAX_INPUTS
            && pairs * stride <= PACK_CAP
            && w.len() == 2 * n_in * n_out;
        if !avx2() || !fits {
            return p;
        }
        let (q, _) = w.as_chunks::<2>();
        if q.iter().any(|b| i16::from_le_bytes(*b) == i16::MIN) {
            return p;
        }
        for (o, row) in q.chunks_exact(n_in).enumerate() {
            for (k, b) in row.iter().enumerate() {
                let w = i16::from_le_bytes(*b);
                p.wmax[k] = p.wmax[k].max(w.unsigned_abs() as i32);
                let v = w as u16 as u32;
                let word = &mut p.w[k / 2 * stride + o];
                *word = (*word as u32 | v << (16 * (k % 2))) as i32;
            }
        }
        p.stride = stride;
        p
    }

    /// Whether the layer was interleaved (and [`Packed::apply`] can run).
    pub fn is_packed(&self) -> bool {
        self.stride > 0
    }

    /// The layer over activation rows `xs` (any int16 values; at most
    /// [`MAX_BATCH`] rows) into `y` (rows of `n_out`), requantised with
    /// `mult` and `bias` (the channels' little-endian i32 words) and
    /// activated: each output `requantise` of its exact sum. `false`,
    /// with `y` untouched, when the layer is not packed, without AVX2, or
    /// when a slice is too short.
    pub fn apply(
        &self,
        mult: &[u8],
        bias: &[u8],
        xs: &[&[i16]],
        y: &mut [i16],
        tanh: bool,
    ) -> bool {
        let (n_in, n_out) = (self.n_in, self.n_out);
        if self.stride == 0
            || !avx2()
            || xs.len() > MAX_BATCH
            || mult.len() < 4 * n_out
            || bias.len() < 4 * n_out
            || y.len() < xs.len() * n_out
            || xs.iter().any(|x| x.len() < n_in)
        {
            return false;
        }
        // SAFETY: AVX2 is present, the slices' lengths are checked above.
        unsafe { self.apply_avx2(mult, bias, xs, y, tanh) };
        true
    }

    #[target_feature(enable = "avx2")]
    unsafe fn apply_avx2(
        &self,
        mult: &[u8],
        bias: &[u8],
        xs: &[&[i16]],
        y: &mut [i16],
        tanh: bool,
    ) {
        let (n_in, n_out) = (self.n_in, self.n_out);
        let pairs = n_in.div_ceil(2);
        // Each row's inputs by pairs, as the words `vpmaddwd` multiplies.
        let mut xp = [[0i32; MAX_INPUTS / 2]; MAX_BATCH];
        // Whether a row's sums stay within i32 all along: every channel's
        // partial sum is at most sum_k wmax[k] |x_k| in magnitude, so
        // below 2^31 the i32 lanes add exactly and are widened once.
        let mut narrow = [false; MAX_BATCH];
        for ((row, x), fits) in xp.iter_mut().zip(xs).zip(&mut narrow) {
            for (p, v) in row.iter_mut().enumerate().take(pairs) {
                let a = x[2 * p] as u16 as u32;
                let b = x.get(2 * p + 1).map_or(0, |&v| v as u16 as u32);
                *v = (a | b << 16) as i32;
            }
            let bound: i64 = x[..n_in]
                .iter()
                .zip(&self.wmax)
                .map(|(&v, &w)| w as i64 * (v as i64).abs())
                .sum();
            *fits = bound < 1 << 31;
        }
        let mut r = 0;
        while r < xs.len() {
            let rows = if xs.len() - r >= 2 { 2 } else { 1 };
            let mut o = 0;
            while o < n_out {
                // SAFETY: AVX2 is present; `o` is below `n_out`.
                let s = unsafe {
                    match (rows == 2, narrow[r] && (rows == 1 || narrow[r + 1])) {
                        (true, true) => self.sums_i32::<2>([&xp[r], &xp[r + 1]], pairs, o),
                        (true, false) => self.sums::<2>([&xp[r], &xp[r + 1]], pairs, o),
                        (false, true) => {
                            let [s] = self.sums_i32::<1>([&xp[r]], pairs, o);
                            [s, s]
                        }
                        (false, false) => {
                            let [s] = self.sums::<1>([&xp[r]], pairs, o);
                            [s, s]
                        }
                    }
                };
                for (i, [lo, hi]) in s.into_iter().enumerate().take(rows) {
                    let at = (r + i) * n_out + o;
                    if o + CHANNELS <= n_out {
                        // SAFETY: channels o..o + 8 of `mult`, `bias` and
                        // row r + i of `y`, all within `n_out`.
                        unsafe {
                            let (m, b) = (mult.as_ptr().add(4 * o), bias.as_ptr().add(4 * o));
                            requantise8(lo, hi, m, b, tanh, y.as_mut_ptr().add(at));
                        }
                    } else {
                        let mut acc = [0i64; CHANNELS];
                        // SAFETY: `acc` is eight i64s.
                        unsafe {
                            _mm256_storeu_si256(acc.as_mut_ptr().cast(), lo);
                            _mm256_storeu_si256(acc.as_mut_ptr().add(4).cast(), hi);
                        }
                        for (j, &a) in acc.iter().enumerate().take(n_out - o) {
                            y[at + j] = requantise(a, word(mult, o + j), word(bias, o + j), tanh);
                        }
                    }
                }
                o += CHANNELS;
            }
            r += rows;
        }
    }

    /// [`Packed::sums`] for rows whose partial sums stay within i32 (see
    /// `narrow` in [`Packed::apply_avx2`]): the `vpmaddwd` results added
    /// in i32 lanes, widened once.
    ///
    /// # Safety
    /// AVX2 present; the layer packed and `o` below its `n_out`.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn sums_i32<const R: usize>(
        &self,
        xp: [&[i32; MAX_INPUTS / 2]; R],
        pairs: usize,
        o: usize,
    ) -> [[__m256i; 2]; R] {
        let mut acc = [_mm256_setzero_si256(); R];
        for p in 0..pairs.min(MAX_INPUTS / 2) {
            // SAFETY: word p * stride + o + 8 <= pairs * stride <= PACK_CAP.
            let wv = unsafe { _mm256_loadu_si256(self.w.as_ptr().add(p * self.stride + o).cast()) };
            for (a, x) in acc.iter_mut().zip(xp) {
                *a = _mm256_add_epi32(*a, _mm256_madd_epi16(wv, _mm256_set1_epi32(x[p])));
            }
        }
        acc.map(|a| {
            [
                _mm256_cvtepi32_epi64(_mm256_castsi256_si128(a)),
                _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(a)),
            ]
        })
    }

    /// Channels `o..o + 8`'s exact sums over `R` rows of input pairs `xp`
    /// (`pairs` words each): per row, channels 0..4 and 4..8 as i64 lanes.
    ///
    /// # Safety
    /// AVX2 present; the layer packed and `o` below its `n_out`.
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn sums<const R: usize>(
        &self,
        xp: [&[i32; MAX_INPUTS / 2]; R],
        pairs: usize,
        o: usize,
    ) -> [[__m256i; 2]; R] {
        let zero = _mm256_setzero_si256();
        let mut s = [[zero; 2]; R];
        for p in 0..pairs.min(MAX_INPUTS / 2) {
            // SAFETY: word p * stride + o + 8 <= pairs * stride <= PACK_CAP.
            let wv = unsafe { _mm256_loadu_si256(self.w.as_ptr().add(p * self.stride + o).cast()) };
            for (s, x) in s.iter_mut().zip(xp) {
                let m = _mm256_madd_epi16(wv, _mm256_set1_epi32(x[p]));
                let lo = _mm256_cvtepi32_epi64(_mm256_castsi256_si128(m));
                let hi = _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(m));
                s[0] = _mm256_add_epi64(s[0], lo);
                s[1] = _mm256_add_epi64(s[1], hi);
            }
        }
        s
    }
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

    /// Random int16 weights (`case` 0 and 1: all +-32767, the i32 lanes'
    /// worst case), multipliers and biases from tame to extreme (sums and
    /// products past the vector form's range: the scalar lanes).
    fn random_layer(
        rng: &mut Rng,
        n_in: usize,
        n_out: usize,
        case: usize,
    ) -> (Vec<u8>, Vec<u8>, Vec<u8>) {
        let w: Vec<u8> = (0..n_in * n_out)
            .flat_map(|_| {
                let v = match case {
                    0 => i16::MAX,
                    1 => -i16::MAX,
                    _ => (rng.normal() * 12000.0).clamp(-32767.0, 32767.0) as i16,
                };
                v.to_le_bytes()
            })
            .collect();
        let mult: Vec<u8> = (0..n_out)
            .flat_map(|k| {
                let m = match (case + k) % 5 {
                    0 => i32::MAX,
                    1 => (rng.normal() * 2.0e9) as i32,
                    2 => (rng.normal() * 3.0e6) as i32,
                    _ => (rng.normal() * 3000.0) as i32,
                };
                m.to_le_bytes()
            })
            .collect();
        let bias: Vec<u8> = (0..n_out)
            .flat_map(|k| {
                let b = match (case + 2 * k) % 7 {
                    0 => i32::MAX,
                    1 => i32::MIN,
                    _ => (rng.normal() * 20000.0) as i32,
                };
                b.to_le_bytes()
            })
            .collect();
        (w, mult, bias)
    }

    fn scalar_layer(
        w: &[u8],
        mult: &[u8],
        bias: &[u8],
        n_in: usize,
        n_out: usize,
        x: &[i16],
        tanh: bool,
    ) -> Vec<i16> {
        (0..n_out)
            .map(|o| {
                let s = i64_sum(&w[2 * n_in * o..2 * n_in * (o + 1)], x);
                requantise(s, word(mult, o), word(bias, o), tanh)
            })
            .collect()
    }

    /// Each row of `got` (rows of `n_out`) is [`scalar_layer`] of its input
    /// row, bit for bit.
    fn assert_rows_are_scalar(
        got: &[i16],
        xs: &[&[i16]],
        (w, mult, bias, n_in, n_out): (&[u8], &[u8], &[u8], usize, usize),
        tanh: bool,
        what: &str,
    ) {
        for (r, x) in xs.iter().enumerate() {
            let want = scalar_layer(w, mult, bias, n_in, n_out, x, tanh);
            assert_eq!(&got[r * n_out..(r + 1) * n_out], &want[..], "{what}");
        }
    }

    /// The AVX2 hidden layer is the scalar sums and `requantise`, lane by
    /// lane: one to five input rows (pairs and a single one), channel
    /// counts with and without a tail of fewer than eight, input lengths
    /// with and without tails and groups of eight blocks, at the extremes
    /// of the range and with multipliers and biases that saturate.
    #[test]
    fn avx2_layers_are_the_scalar_layers_bit_for_bit() {
        if !avx2() {
            return;
        }
        let mut rng = Rng::new(29);
        // Layers widened once a row and every eight blocks, both tried.
        let mut fits = [0; 2];
        for n in [1usize, 2, 15, 16, 17, 127, 128, 129, 255, 256, 300, 512] {
            for case in 0..6 {
                let n_out = [3, 8, 13, 16, 2, 37][case];
                let (w, mult, bias) = random_layer(&mut rng, n, n_out, case);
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
                for tanh in [true, false] {
                    for m in 1..=5 {
                        let xs: Vec<&[i16]> = rows[..m].iter().map(|r| &r[..]).collect();
                        let mut got = vec![0i16; n_out * m];
                        let whole = lanes_fit(&w, n);
                        fits[whole as usize] += 1;
                        assert!(layer(
                            &w, n, n_out, &mult, &bias, &xs, &mut got, tanh, whole
                        ));
                        let layer = (&w[..], &mult[..], &bias[..], n, n_out);
                        assert_rows_are_scalar(
                            &got,
                            &xs,
                            layer,
                            tanh,
                            &format!("n {n} case {case} rows {m}"),
                        );
                    }
                }
            }
        }
        assert!(fits[0] > 20 && fits[1] > 20, "{fits:?}");
        // Too few weights or too short a row: refused, nothing written.
        let x = [0i16; 16];
        let (mut y, m) = ([7i16; 2], [0u8; 8]);
        assert!(!layer(
            &[0u8; 62],
            16,
            2,
            &m,
            &m,
            &[&x],
            &mut y,
            true,
            false
        ));
        assert!(!layer(
            &[0u8; 64],
            16,
            2,
            &m,
            &m,
            &[&x[..15]],
            &mut y,
            true,
            false
        ));
        assert!(!layer(
            &[0u8; 64],
            16,
            2,
            &m[..7],
            &m,
            &[&x],
            &mut y,
            true,
            false
        ));
        assert_eq!(y, [7; 2]);
    }

    /// `lanes_fit` at its bound: a lane's weights summing to 2^19 - 1 in
    /// magnitude fit (4096 times it is below 2^31), 2^19 do not; the tail
    /// past the last block of sixteen is not a lane's.
    #[test]
    fn lanes_fit_at_its_bound() {
        let row = |n: usize, v: &dyn Fn(usize) -> i16| -> Vec<u8> {
            (0..n).flat_map(|j| v(j).to_le_bytes()).collect()
        };
        // 32 blocks: lane 0 takes positions 0 and 1 of each, 64 weights.
        let n = 32 * LANES;
        let at = |total: i32| {
            move |j: usize| {
                if j % LANES >= 2 {
                    return 0;
                }
                let k = (j / LANES * 2 + j % 2) as i32;
                // 64 weights summing to `total` in magnitude, signs mixed.
                let base = total / 64;
                let v = base + i32::from(k < total % 64);
                (if k % 3 == 0 { -v } else { v }) as i16
            }
        };
        assert!(lanes_fit(&row(n, &at((1 << 19) - 1)), n));
        assert!(!lanes_fit(&row(n, &at(1 << 19)), n));
        // Every weight at 32767 over 256 inputs: 32 a lane, past 2^19.
        assert!(!lanes_fit(&row(256, &|_| i16::MAX), 256));
        assert!(lanes_fit(&row(128, &|_| i16::MAX), 128));
        // A tail of fifteen is summed in i64, not in the lanes.
        assert!(lanes_fit(&row(15, &|_| i16::MAX), 15));
        assert!(lanes_fit(&[], 0));
    }

    /// The packed first layer is the scalar sums and `requantise`, lane by
    /// lane, for any int16 inputs: odd and even input counts, channel
    /// counts with a partial last eight, every batch size, extreme weights,
    /// inputs and multipliers (the slow lanes).
    #[test]
    fn packed_first_layers_are_the_scalar_layers_bit_for_bit() {
        if !avx2() {
            return;
        }
        let mut rng = Rng::new(31);
        let mut narrow = [0; 2];
        for n_in in [1usize, 2, 3, 6, 7, 10, 12, 18, 33, 64] {
            for case in 0..6 {
                let n_out: usize = [256, 8, 13, 64, 2, 37][case];
                if n_in.div_ceil(2) * n_out.div_ceil(8) * 8 > PACK_CAP {
                    continue;
                }
                let (w, mult, bias) = random_layer(&mut rng, n_in, n_out, case);
                let p = Packed::new(&w, n_in, n_out);
                assert!(p.is_packed(), "{n_in} x {n_out}");
                let rows: Vec<Vec<i16>> = (0..MAX_BATCH)
                    .map(|r| {
                        (0..n_in)
                            .map(|_| match (case, r % 3) {
                                (0 | 1, 0) => i16::MAX,
                                (0 | 1, 1) => i16::MIN,
                                // Small inputs: sums within i32 (the i32 lanes).
                                (_, 2) => (rng.normal() * 300.0).clamp(-32768.0, 32767.0) as i16,
                                _ => (rng.normal() * 12000.0).clamp(-32768.0, 32767.0) as i16,
                            })
                            .collect()
                    })
                    .collect();
                // Rows of either kind: partial sums provably within i32 or not.
                for x in &rows {
                    let bound: i64 = x
                        .iter()
                        .enumerate()
                        .map(|(k, &v)| {
                            let wk = (0..n_out)
                                .map(|o| {
                                    let b = &w[2 * (o * n_in + k)..];
                                    i16::from_le_bytes([b[0], b[1]]).unsigned_abs() as i64
                                })
                                .max()
                                .unwrap_or(0);
                            wk * (v as i64).abs()
                        })
                        .sum();
                    narrow[(bound < 1 << 31) as usize] += 1;
                }
                for tanh in [true, false] {
                    for m in 1..=MAX_BATCH {
                        let xs: Vec<&[i16]> = rows[..m].iter().map(|r| &r[..]).collect();
                        let mut got = vec![0i16; n_out * m];
                        assert!(p.apply(&mult, &bias, &xs, &mut got, tanh));
                        let layer = (&w[..], &mult[..], &bias[..], n_in, n_out);
                        assert_rows_are_scalar(
                            &got,
                            &xs,
                            layer,
                            tanh,
                            &format!("{n_in} x {n_out} rows {m}"),
                        );
                    }
                }
            }
        }
        assert!(narrow[0] > 20 && narrow[1] > 20, "{narrow:?}");
        // Not packed: a -32768 weight, a layer past the capacity, no AVX2.
        let mut w = vec![0u8; 2 * 4 * 8];
        w[6..8].copy_from_slice(&i16::MIN.to_le_bytes());
        assert!(!Packed::new(&w, 4, 8).is_packed());
        assert!(!Packed::new(&vec![0u8; 2 * 64 * 512], 64, 512).is_packed());
        assert!(!portable(|| Packed::new(&[0u8; 64], 4, 8)).is_packed());
        let p = Packed::new(&[0u8; 64], 4, 8);
        assert!(portable(|| !p.apply(
            &[0; 32],
            &[0; 32],
            &[&[0; 4]],
            &mut [0; 8],
            true
        )));
        assert!(!p.apply(&[0; 32], &[0; 32], &[&[0; 3]], &mut [0; 8], true));
    }

    /// Eight lanes at a time and the tail are `requantise`, bit for bit,
    /// over sums, multipliers and biases across (and past) the vector
    /// form's range, and the saturations of its bias add.
    #[test]
    fn the_vector_requantisation_is_requantise_bit_for_bit() {
        if !avx2() {
            return;
        }
        let mut cases = crate::mlp::tests::requantise_cases(37, 40000);
        for acc in [
            0,
            1,
            -1,
            i32::MAX as i64,
            i32::MIN as i64,
            i32::MAX as i64 + 1,
            i32::MIN as i64 - 1,
            i64::MAX,
            i64::MIN,
        ] {
            for mult in [0, 1, -1, i32::MAX, i32::MIN, 1 << 24, 1 << 23] {
                for bias in [
                    0,
                    i32::MAX,
                    i32::MIN,
                    -16384,
                    16383,
                    i32::MAX - 5,
                    i32::MIN + 5,
                ] {
                    cases.push((acc, mult, bias));
                }
            }
        }
        // z = product >> 24 at 2^31 - 1 and -2^31 exactly, plus a bias.
        for bias in [0, 1, -1, i32::MAX, i32::MIN] {
            cases.push((i32::MAX as i64, 1 << 24, bias));
            cases.push((i32::MIN as i64, 1 << 24, bias));
            cases.push((i32::MIN as i64, 1 << 24 | 1, bias));
            cases.push((-(1i64 << 31), -(1 << 24), bias));
        }
        let acc: Vec<i64> = cases.iter().map(|c| c.0).collect();
        let mult: Vec<[u8; 4]> = cases.iter().map(|c| c.1.to_le_bytes()).collect();
        let bias: Vec<[u8; 4]> = cases.iter().map(|c| c.2.to_le_bytes()).collect();
        for tanh in [true, false] {
            let want: Vec<i16> = cases
                .iter()
                .map(|&(a, m, b)| requantise(a, m, b, tanh))
                .collect();
            for skip in [0, 3] {
                let mut got = vec![0i16; cases.len() - skip];
                assert!(requantise_block(
                    &acc[skip..],
                    &mult[skip..],
                    &bias[skip..],
                    &mut got,
                    tanh
                ));
                assert_eq!(got, want[skip..], "tanh {tanh} skip {skip}");
            }
        }
        assert!(!portable(|| requantise_block(
            &acc,
            &mult,
            &bias,
            &mut [0; 8],
            true
        )));
    }
}
