//! The fixed-point network's inner product on a Cortex-M4's DSP extension:
//! `SMLALD` multiplies two pairs of 16-bit values and adds both products to
//! a 64-bit accumulator in one instruction, so an int16 weight row times
//! the Q12 activations costs about one and a half instructions per
//! product instead of the portable loop's eight or nine (measured on the
//! emulated chip: `docs/firmware.md`).
//!
//! Behind the `dsp` feature, on ARM (an ARMv7E-M core: `thumbv7em-*`).
//! Exact: every product and the 64-bit sum are the portable kernel's, so
//! the network's outputs are bit-identical on every target. Inline assembly
//! because `core::arch::arm`'s DSP intrinsics are not stable; the portable
//! kernel ([`dot_i16_portable`]) runs everywhere else, and
//! [`smlald_model`] states the instruction's arithmetic so a host test can
//! check the assembly's algorithm against it.

/// Sum of int16 weights (little-endian bytes, two per weight) times Q12
/// activations, in i64: over the shorter of the two.
#[inline]
pub fn dot_i16(w: &[u8], x: &[i16]) -> i64 {
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    {
        dot_i16_dsp(w, x)
    }
    #[cfg(not(all(feature = "dsp", target_arch = "arm")))]
    {
        dot_i16_portable(w, x)
    }
}

/// The portable kernel: each product widened to i64 and summed.
pub fn dot_i16_portable(w: &[u8], x: &[i16]) -> i64 {
    w.chunks_exact(2)
        .zip(x)
        .map(|(w, &xi)| i16::from_le_bytes([w[0], w[1]]) as i64 * xi as i64)
        .sum()
}

/// What one `SMLALD acc, a, b` computes: `acc + a.lo * b.lo + a.hi * b.hi`
/// with the halves as signed 16-bit values, in 64 bits.
pub fn smlald_model(acc: i64, a: u32, b: u32) -> i64 {
    let lo = |v: u32| v as u16 as i16 as i64;
    let hi = |v: u32| (v >> 16) as u16 as i16 as i64;
    acc.wrapping_add(lo(a) * lo(b)).wrapping_add(hi(a) * hi(b))
}

/// Two little-endian i16 at `b` as one word, low half first (what `LDR`
/// reads on a little-endian core).
#[inline(always)]
fn pair(b: &[u8]) -> u32 {
    u32::from_le_bytes([b[0], b[1], b[2], b[3]])
}

/// Two activations as one word, `x[0]` in the low half.
#[inline(always)]
fn pair_x(x: &[i16]) -> u32 {
    (x[0] as u16 as u32) | ((x[1] as u16 as u32) << 16)
}

/// The algorithm of the DSP kernel with [`smlald_model`] in place of the
/// instruction: rounds of two pairs of products, then the last up to three
/// products portably.
pub fn dot_i16_pairs_model(w: &[u8], x: &[i16]) -> i64 {
    let n = (w.len() / 2).min(x.len());
    let (w, x) = (&w[..2 * n], &x[..n]);
    let mut acc = 0i64;
    let (mut wc, mut xc) = (w.chunks_exact(8), x.chunks_exact(4));
    for (wq, xq) in (&mut wc).zip(&mut xc) {
        acc = smlald_model(acc, pair(wq), pair_x(xq));
        acc = smlald_model(acc, pair(&wq[4..]), pair_x(&xq[2..]));
    }
    acc + dot_i16_portable(wc.remainder(), xc.remainder())
}

#[cfg(all(feature = "dsp", target_arch = "arm"))]
fn dot_i16_dsp(w: &[u8], x: &[i16]) -> i64 {
    let n = (w.len() / 2).min(x.len());
    let (w, x) = (&w[..2 * n], &x[..n]);
    let (mut lo, mut hi) = (0u32, 0u32);
    // Four products a round: two words of weights, two of activations.
    let (mut wc, mut xc) = (w.chunks_exact(8), x.chunks_exact(4));
    for (wq, xq) in (&mut wc).zip(&mut xc) {
        // SAFETY: `wq` holds 8 bytes and `xq` 4 i16 (8 bytes); unaligned
        // word loads are allowed on ARMv7E-M (one LDR each).
        let (w0, w1, x0, x1) = unsafe {
            let (pw, px) = (wq.as_ptr() as *const u32, xq.as_ptr() as *const u32);
            (
                pw.read_unaligned(),
                pw.add(1).read_unaligned(),
                px.read_unaligned(),
                px.add(1).read_unaligned(),
            )
        };
        // SAFETY: register arithmetic only (no memory, no stack, no flags).
        unsafe {
            core::arch::asm!(
                "smlald {lo}, {hi}, {w0}, {x0}",
                "smlald {lo}, {hi}, {w1}, {x1}",
                lo = inout(reg) lo,
                hi = inout(reg) hi,
                w0 = in(reg) w0,
                x0 = in(reg) x0,
                w1 = in(reg) w1,
                x1 = in(reg) x1,
                options(pure, nomem, nostack, preserves_flags),
            );
        }
    }
    let acc = ((hi as u64) << 32 | lo as u64) as i64;
    // The last up to three products.
    acc + dot_i16_portable(wc.remainder(), xc.remainder())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use std::vec::Vec;

    #[test]
    fn the_pairwise_kernel_is_the_portable_one_bit_for_bit() {
        let mut rng = Rng::new(17);
        for n in [0usize, 1, 2, 3, 7, 8, 21, 256, 257, 512] {
            for scale in [0.3f32, 1.0, 8.0] {
                let w: Vec<u8> = (0..n)
                    .flat_map(|_| ((rng.normal() * 12000.0) as i16).to_le_bytes())
                    .collect();
                let x: Vec<i16> = (0..n)
                    .map(|_| (rng.normal() * scale * 4096.0).clamp(-32768.0, 32767.0) as i16)
                    .collect();
                let want = dot_i16_portable(&w, &x);
                assert_eq!(dot_i16_pairs_model(&w, &x), want, "n {n}");
                assert_eq!(dot_i16(&w, &x), want, "n {n}");
            }
        }
        // The extremes: every product at its largest magnitude.
        let w: Vec<u8> = (0..512).flat_map(|_| i16::MIN.to_le_bytes()).collect();
        let x = [i16::MIN; 512];
        assert_eq!(dot_i16_pairs_model(&w, &x), 512 * (1i64 << 30));
        assert_eq!(
            smlald_model(0, 0xffff_8000, 0x7fff_8000),
            (1 << 30) - 0x7fff
        );
    }
}
