//! The fixed-point network's inner product on a Cortex-M4's DSP extension:
//! `SMLALD` multiplies two pairs of 16-bit values and adds both products to
//! a 64-bit accumulator in one instruction, so an int16 weight row times
//! the Q12 activations costs about one and a half instructions per
//! product instead of the portable loop's eight or nine (measured on the
//! emulated chip: `docs/firmware.md`).
//!
//! int8 weights (the smallest blobs) take `SXTB16` (two bytes of a word
//! sign-extended into two 16-bit halves) and `SMLAD` (two 16x16 products
//! added to a 32-bit sum): four products in two multiply instructions.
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
    // Eight products a round (four words of weights, four of activations:
    // the loop's own instructions over twice the products), then rounds
    // of four.
    let (mut w8, mut x8) = (w.chunks_exact(16), x.chunks_exact(8));
    for (wq, xq) in (&mut w8).zip(&mut x8) {
        // SAFETY: `wq` holds 16 bytes and `xq` 8 i16 (16 bytes); unaligned
        // word loads are allowed on ARMv7E-M (one LDR each).
        let (w0, w1, w2, w3, x0, x1, x2, x3) = unsafe {
            let (pw, px) = (wq.as_ptr() as *const u32, xq.as_ptr() as *const u32);
            (
                pw.read_unaligned(),
                pw.add(1).read_unaligned(),
                pw.add(2).read_unaligned(),
                pw.add(3).read_unaligned(),
                px.read_unaligned(),
                px.add(1).read_unaligned(),
                px.add(2).read_unaligned(),
                px.add(3).read_unaligned(),
            )
        };
        // SAFETY: register arithmetic only (no memory, no stack, no flags).
        unsafe {
            core::arch::asm!(
                "smlald {lo}, {hi}, {w0}, {x0}",
                "smlald {lo}, {hi}, {w1}, {x1}",
                "smlald {lo}, {hi}, {w2}, {x2}",
                "smlald {lo}, {hi}, {w3}, {x3}",
                lo = inout(reg) lo,
                hi = inout(reg) hi,
                w0 = in(reg) w0,
                x0 = in(reg) x0,
                w1 = in(reg) w1,
                x1 = in(reg) x1,
                w2 = in(reg) w2,
                x2 = in(reg) x2,
                w3 = in(reg) w3,
                x3 = in(reg) x3,
                options(pure, nomem, nostack, preserves_flags),
            );
        }
    }
    let (w, x) = (w8.remainder(), x8.remainder());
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

/// Sum of int8 weights times Q12 activations, in i32 (wrapping, as the
/// portable network's int8 layers sum): over the shorter of the two.
#[inline]
pub fn dot_i8(w: &[u8], x: &[i16]) -> i32 {
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    {
        dot_i8_dsp(w, x)
    }
    #[cfg(not(all(feature = "dsp", target_arch = "arm")))]
    {
        dot_i8_portable(w, x)
    }
}

/// The portable int8 kernel: each product in i32, summed wrapping.
pub fn dot_i8_portable(w: &[u8], x: &[i16]) -> i32 {
    w.iter().zip(x).fold(0i32, |a, (&w, &xi)| {
        a.wrapping_add(w as i8 as i32 * xi as i32)
    })
}

/// What `SXTB16 r, w` computes: bytes 0 and 2 of `w`, sign-extended, as
/// the low and high halves (`SXTB16 r, w, ROR #8`: bytes 1 and 3).
pub fn sxtb16_model(w: u32) -> u32 {
    let lo = w as u8 as i8 as i16 as u16 as u32;
    let hi = (w >> 16) as u8 as i8 as i16 as u16 as u32;
    lo | (hi << 16)
}

/// What `SMLAD acc, a, b, acc` computes: `acc + a.lo * b.lo + a.hi * b.hi`
/// with the halves as signed 16-bit values, in 32 bits (wrapping).
pub fn smlad_model(acc: i32, a: u32, b: u32) -> i32 {
    let lo = |v: u32| v as u16 as i16 as i32;
    let hi = |v: u32| (v >> 16) as u16 as i16 as i32;
    acc.wrapping_add(lo(a).wrapping_mul(lo(b)))
        .wrapping_add(hi(a).wrapping_mul(hi(b)))
}

/// The algorithm of the int8 DSP kernel with the models in place of the
/// instructions: four products a round (weights 0 and 2, then 1 and 3,
/// against the activations packed to match), then the last up to three
/// portably.
pub fn dot_i8_quads_model(w: &[u8], x: &[i16]) -> i32 {
    let n = w.len().min(x.len());
    let (w, x) = (&w[..n], &x[..n]);
    let mut acc = 0i32;
    let (mut wc, mut xc) = (w.chunks_exact(4), x.chunks_exact(4));
    for (wq, xq) in (&mut wc).zip(&mut xc) {
        let word = u32::from_le_bytes([wq[0], wq[1], wq[2], wq[3]]);
        let (even, odd) = (sxtb16_model(word), sxtb16_model(word.rotate_right(8)));
        let (x02, x13) = (pair_x(&[xq[0], xq[2]]), pair_x(&[xq[1], xq[3]]));
        acc = smlad_model(acc, even, x02);
        acc = smlad_model(acc, odd, x13);
    }
    acc.wrapping_add(dot_i8_portable(wc.remainder(), xc.remainder()))
}

#[cfg(all(feature = "dsp", target_arch = "arm"))]
fn dot_i8_dsp(w: &[u8], x: &[i16]) -> i32 {
    let n = w.len().min(x.len());
    let (w, x) = (&w[..n], &x[..n]);
    let mut acc = 0i32;
    let (mut wc, mut xc) = (w.chunks_exact(4), x.chunks_exact(4));
    for (wq, xq) in (&mut wc).zip(&mut xc) {
        // SAFETY: `wq` holds 4 bytes and `xq` 4 i16 (8 bytes); unaligned
        // word loads are allowed on ARMv7E-M (one LDR each).
        let (wv, x01, x23) = unsafe {
            let px = xq.as_ptr() as *const u32;
            (
                (wq.as_ptr() as *const u32).read_unaligned(),
                px.read_unaligned(),
                px.add(1).read_unaligned(),
            )
        };
        // SAFETY: register arithmetic only (no memory, no stack; SMLAD
        // sets only the Q flag, which nothing here reads).
        unsafe {
            core::arch::asm!(
                "sxtb16 {e}, {w}",
                "sxtb16 {o}, {w}, ror #8",
                "pkhbt {a}, {x01}, {x23}, lsl #16",
                "pkhtb {b}, {x23}, {x01}, asr #16",
                "smlad {acc}, {e}, {a}, {acc}",
                "smlad {acc}, {o}, {b}, {acc}",
                acc = inout(reg) acc,
                w = in(reg) wv,
                x01 = in(reg) x01,
                x23 = in(reg) x23,
                e = out(reg) _,
                o = out(reg) _,
                a = out(reg) _,
                b = out(reg) _,
                options(pure, nomem, nostack),
            );
        }
    }
    acc.wrapping_add(dot_i8_portable(wc.remainder(), xc.remainder()))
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

    #[test]
    fn the_int8_kernel_is_the_portable_one_bit_for_bit() {
        let mut rng = Rng::new(19);
        for n in [0usize, 1, 3, 4, 5, 8, 18, 64, 255, 256, 512] {
            for scale in [0.3f32, 1.0, 8.0] {
                let w: Vec<u8> = (0..n)
                    .map(|_| (rng.normal() * 60.0).clamp(-128.0, 127.0) as i8 as u8)
                    .collect();
                let x: Vec<i16> = (0..n)
                    .map(|_| (rng.normal() * scale * 4096.0).clamp(-32768.0, 32767.0) as i16)
                    .collect();
                let want = dot_i8_portable(&w, &x);
                assert_eq!(dot_i8_quads_model(&w, &x), want, "n {n}");
                assert_eq!(dot_i8(&w, &x), want, "n {n}");
            }
        }
        // The extremes, and a sum that wraps the same way in both.
        let w = [0x80u8; 512];
        let x = [i16::MIN; 512];
        assert_eq!(dot_i8_quads_model(&w, &x), dot_i8_portable(&w, &x));
        assert_eq!(sxtb16_model(0x80ff_7f01), 0xffff_0001);
        assert_eq!(
            smlad_model(i32::MAX, 0x0001_0001, 0x0001_0001),
            i32::MIN + 1
        );
    }
}
