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

/// `a * b` in i64: one `SMULL` on the DSP path (where LLVM, knowing an
/// i64 operand fits i32, multiplies in 64 x 32 bits: four instructions).
#[inline(always)]
pub fn mul_i32(a: i32, b: i32) -> i64 {
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    {
        let (lo, hi): (u32, u32);
        // SAFETY: register arithmetic only (no memory, no stack, no flags).
        unsafe {
            core::arch::asm!(
                "smull {lo}, {hi}, {a}, {b}",
                lo = lateout(reg) lo,
                hi = lateout(reg) hi,
                a = in(reg) a,
                b = in(reg) b,
                options(pure, nomem, nostack, preserves_flags),
            );
        }
        ((hi as u64) << 32 | lo as u64) as i64
    }
    #[cfg(not(all(feature = "dsp", target_arch = "arm")))]
    {
        a as i64 * b as i64
    }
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

/// Two int16 weight rows (`w0`, `w1`) times the same activations `x` (over
/// the shortest of the three), by the algorithm of the DSP [`rows_i16`]'s
/// loop with [`smlald_model`] in place of the instruction: rounds of eight
/// products a row (four words of activations, each multiplied with both
/// rows' words), then one of four, one of two, and the last product.
pub fn dot2_i16_pairs_model(w0: &[u8], w1: &[u8], x: &[i16]) -> [i64; 2] {
    let n = (w0.len() / 2).min(w1.len() / 2).min(x.len());
    let (w0, w1, x) = (&w0[..2 * n], &w1[..2 * n], &x[..n]);
    let mut acc = [0i64; 2];
    let mut at = 0;
    for len in [8usize, 4, 2] {
        while n - at >= len {
            for k in (at..at + len).step_by(2) {
                let xw = pair_x(&x[k..]);
                acc[0] = smlald_model(acc[0], pair(&w0[2 * k..]), xw);
                acc[1] = smlald_model(acc[1], pair(&w1[2 * k..]), xw);
            }
            at += len;
            if len < 8 {
                break;
            }
        }
    }
    [
        acc[0] + dot_i16_portable(&w0[2 * at..], &x[at..]),
        acc[1] + dot_i16_portable(&w1[2 * at..], &x[at..]),
    ]
}

/// The sums of consecutive int16 weight rows of `n_in` weights each (`w`,
/// little-endian, row-major) times the same activations `x`, one per entry
/// of `acc` (as many rows as `acc` holds and `w` has). On the DSP path the
/// rows go by pairs in one assembly loop: each activation word loaded once
/// for both rows, no call or set-up per row. Each sum is exactly
/// [`dot_i16_portable`]'s.
#[inline]
pub fn rows_i16(w: &[u8], n_in: usize, x: &[i16], acc: &mut [i64]) {
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    {
        rows_i16_dsp(w, n_in, x, acc)
    }
    #[cfg(not(all(feature = "dsp", target_arch = "arm")))]
    {
        rows_i16_portable(w, n_in, x, acc)
    }
}

/// The portable [`rows_i16`]: row by row.
/// Entries of `acc` past the rows `w` holds are 0.
pub fn rows_i16_portable(w: &[u8], n_in: usize, x: &[i16], acc: &mut [i64]) {
    let row_bytes = 2 * n_in;
    for (o, a) in acc.iter_mut().enumerate() {
        *a = match w.get(o * row_bytes..(o + 1) * row_bytes) {
            Some(row) if n_in > 0 => dot_i16_portable(row, x),
            _ => 0,
        };
    }
}

/// The algorithm of the DSP [`rows_i16`] with the models in place of the
/// instructions: pairs of rows by [`dot2_i16_pairs_model`], an odd last row
/// by [`dot_i16_pairs_model`].
pub fn rows_i16_pairs_model(w: &[u8], n_in: usize, x: &[i16], acc: &mut [i64]) {
    let row_bytes = 2 * n_in;
    let rows = if n_in == 0 {
        0
    } else {
        acc.len().min(w.len() / row_bytes)
    };
    for (k, a) in acc.chunks_mut(2).enumerate() {
        let row = |o: usize| w.get(o * row_bytes..(o + 1) * row_bytes);
        match (row(2 * k), row(2 * k + 1), a.len()) {
            (Some(r0), Some(r1), 2) if 2 * k + 1 < rows => {
                a.copy_from_slice(&dot2_i16_pairs_model(r0, r1, x))
            }
            (Some(r0), _, _) if 2 * k < rows => {
                a[0] = dot_i16_pairs_model(r0, x);
                a[1..].fill(0);
            }
            _ => a.fill(0),
        }
    }
}

#[cfg(all(feature = "dsp", target_arch = "arm"))]
fn rows_i16_dsp(w: &[u8], n_in: usize, x: &[i16], acc: &mut [i64]) {
    let row_bytes = 2 * n_in;
    let rows = if n_in == 0 {
        0
    } else {
        acc.len().min(w.len() / row_bytes)
    };
    let pairs = rows / 2;
    if n_in == 0 || n_in > x.len() || x.as_ptr() as usize & 3 != 0 || pairs == 0 {
        // Nothing to pair, or activations whose LDRDs would fault (not on
        // a word; the forward pass's are): row by row.
        for (o, a) in acc.iter_mut().enumerate() {
            *a = match w.get(o * row_bytes..(o + 1) * row_bytes) {
                Some(row) if n_in > 0 => dot_i16_dsp(row, x),
                _ => 0,
            };
        }
        return;
    }
    // What the loop reads between pairs (every register is taken inside).
    #[repr(C)]
    struct Ctx {
        x: *const i16,
        rounds: usize,
        four: usize,
        two: usize,
        one: usize,
        out: *mut i64,
        row_bytes: usize,
        pairs: usize,
    }
    let mut ctx = Ctx {
        x: x.as_ptr(),
        rounds: n_in / 8,
        four: n_in & 4,
        two: n_in & 2,
        one: n_in & 1,
        out: acc.as_mut_ptr(),
        row_bytes,
        pairs,
    };
    let p0 = w.as_ptr();
    // SAFETY: for each of `pairs` pairs of rows (2 * pairs <= rows, so
    // within `w`: `rows * row_bytes` bytes), reads both rows' `row_bytes`
    // bytes once (LDR, LDRSH: any address on ARMv7E-M) and the `n_in`
    // activations of `x` (within it: checked above; its LDRDs start on a
    // word, checked above, and stay on one: 8 bytes each), then writes two
    // i64 to `out` (within `acc`: 2 * pairs <= acc.len()). `ctx` is a live
    // local the block reads and writes; no stack, the flags clobbered.
    unsafe {
        core::arch::asm!(
            "6:",
            "ldr {px}, [{ctx}, #0]",
            "ldr {n}, [{ctx}, #4]",
            "movs {l0}, #0",
            "movs {h0}, #0",
            "movs {l1}, #0",
            "movs {h1}, #0",
            "cmp {n}, #0",
            "beq 3f",
            // Eight products a row a round.
            "2:",
            "ldrd {xa}, {xb}, [{px}], #8",
            "ldr {w}, [{p0}], #4",
            "smlald {l0}, {h0}, {w}, {xa}",
            "ldr {w}, [{p0}], #4",
            "smlald {l0}, {h0}, {w}, {xb}",
            "ldr {w}, [{p1}], #4",
            "smlald {l1}, {h1}, {w}, {xa}",
            "ldr {w}, [{p1}], #4",
            "smlald {l1}, {h1}, {w}, {xb}",
            "ldrd {xa}, {xb}, [{px}], #8",
            "ldr {w}, [{p0}], #4",
            "smlald {l0}, {h0}, {w}, {xa}",
            "ldr {w}, [{p0}], #4",
            "smlald {l0}, {h0}, {w}, {xb}",
            "ldr {w}, [{p1}], #4",
            "smlald {l1}, {h1}, {w}, {xa}",
            "ldr {w}, [{p1}], #4",
            "smlald {l1}, {h1}, {w}, {xb}",
            "subs {n}, {n}, #1",
            "bne 2b",
            // Then four, two and one.
            "3:",
            "ldr {n}, [{ctx}, #8]",
            "cmp {n}, #0",
            "beq 4f",
            "ldrd {xa}, {xb}, [{px}], #8",
            "ldr {w}, [{p0}], #4",
            "smlald {l0}, {h0}, {w}, {xa}",
            "ldr {w}, [{p0}], #4",
            "smlald {l0}, {h0}, {w}, {xb}",
            "ldr {w}, [{p1}], #4",
            "smlald {l1}, {h1}, {w}, {xa}",
            "ldr {w}, [{p1}], #4",
            "smlald {l1}, {h1}, {w}, {xb}",
            "4:",
            "ldr {n}, [{ctx}, #12]",
            "cmp {n}, #0",
            "beq 5f",
            "ldr {xa}, [{px}], #4",
            "ldr {w}, [{p0}], #4",
            "smlald {l0}, {h0}, {w}, {xa}",
            "ldr {w}, [{p1}], #4",
            "smlald {l1}, {h1}, {w}, {xa}",
            "5:",
            "ldr {n}, [{ctx}, #16]",
            "cmp {n}, #0",
            "beq 7f",
            "ldrsh {xa}, [{px}]",
            "ldrsh {w}, [{p0}], #2",
            "smlalbb {l0}, {h0}, {w}, {xa}",
            "ldrsh {w}, [{p1}], #2",
            "smlalbb {l1}, {h1}, {w}, {xa}",
            // Both sums out; the next pair starts where the second row ended.
            "7:",
            "ldr {n}, [{ctx}, #20]",
            "strd {l0}, {h0}, [{n}], #8",
            "strd {l1}, {h1}, [{n}], #8",
            "str {n}, [{ctx}, #20]",
            "mov {p0}, {p1}",
            "ldr {n}, [{ctx}, #24]",
            "add {p1}, {p1}, {n}",
            "ldr {n}, [{ctx}, #28]",
            "subs {n}, {n}, #1",
            "str {n}, [{ctx}, #28]",
            "bne 6b",
            ctx = in(reg) &mut ctx as *mut Ctx,
            p0 = inout(reg) p0 => _,
            p1 = inout(reg) p0.wrapping_add(row_bytes) => _,
            px = out(reg) _,
            n = out(reg) _,
            l0 = out(reg) _,
            h0 = out(reg) _,
            l1 = out(reg) _,
            h1 = out(reg) _,
            xa = out(reg) _,
            xb = out(reg) _,
            w = out(reg) _,
            options(nostack),
        );
    }
    // An odd row count: the last row alone.
    if rows % 2 == 1 {
        if let (Some(a), Some(row)) = (
            acc.get_mut(rows - 1),
            w.get((rows - 1) * row_bytes..rows * row_bytes),
        ) {
            *a = dot_i16_dsp(row, x);
        }
    }
    // Rows `acc` has but `w` has not: none (as the portable kernel).
    for a in acc.iter_mut().skip(rows) {
        *a = 0;
    }
}

/// A whole int16 layer, its outputs straight from its weights (`w`, rows
/// of `n_in` little-endian weights), activations `x`, per-channel
/// multipliers and biases (little-endian words) into `y` (one per row,
/// as many rows as `y`, `mult`, `bias` and `w` hold), tanh by `table` when
/// `tanh`, else clamped to i16: [`crate::mlp::requantise`] of each row's
/// sum, bit for bit, **provided** every row's sum fits i32 and every
/// sum times its multiplier fits 55 bits (the caller proves both from
/// bounds on the weights and the activations: `DenseQ`'s `x_limit`). Then
/// the sums need no 64-bit accumulator (`SMLAD` sums in 32 bits, exact
/// modulo 2^32, so exact for a sum that fits) and the requantisation
/// none of its range checks. On the DSP path rows by pairs in one
/// assembly loop, each pair's two outputs requantised in registers (no
/// sums stored, no call per block); [`layer_i16_i32_model`] states the
/// algorithm for the host tests.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn layer_i16_i32(
    w: &[u8],
    n_in: usize,
    x: &[i16],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    tanh: bool,
    table: &[i16; 257],
) {
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    {
        layer_i16_i32_dsp(w, n_in, x, mult, bias, y, tanh, table)
    }
    #[cfg(not(all(feature = "dsp", target_arch = "arm")))]
    {
        layer_i16_i32_model(w, n_in, x, mult, bias, y, tanh, table)
    }
}

/// The algorithm of the DSP [`layer_i16_i32`] in Rust, step for step: a
/// row's sum in wrapping i32, its product with the multiplier in i64, the
/// low word of that shifted right by 24, the bias added saturating, then
/// tanh (clamped to [-4, 4) in Q12, the table interpolated) or the clamp
/// to i16.
#[allow(clippy::too_many_arguments)]
pub fn layer_i16_i32_model(
    w: &[u8],
    n_in: usize,
    x: &[i16],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    tanh: bool,
    table: &[i16; 257],
) {
    if n_in == 0 || x.len() < n_in {
        return;
    }
    let rows = w.chunks_exact(2 * n_in).zip(mult).zip(bias);
    for (yo, ((row, m), b)) in y.iter_mut().zip(rows) {
        let acc = row.chunks_exact(2).zip(x).fold(0i32, |a, (w, &xi)| {
            a.wrapping_add((i16::from_le_bytes([w[0], w[1]]) as i32).wrapping_mul(xi as i32))
        });
        let p = acc as i64 * i32::from_le_bytes(*m) as i64;
        let z = (p >> 24) as i32;
        let z = z.saturating_add(i32::from_le_bytes(*b));
        *yo = if tanh {
            let z = z.clamp(-16384, 16383);
            let at = ((z + 16384) >> 7) as usize;
            let (a, b) = (table[at] as i32, table[at + 1] as i32);
            (a + (((b - a) * (z & 127)) >> 7)) as i16
        } else {
            z.clamp(i16::MIN as i32, i16::MAX as i32) as i16
        };
    }
}

#[cfg(all(feature = "dsp", target_arch = "arm"))]
#[allow(clippy::too_many_arguments)]
fn layer_i16_i32_dsp(
    w: &[u8],
    n_in: usize,
    x: &[i16],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    tanh: bool,
    table: &[i16; 257],
) {
    let row_bytes = 2 * n_in;
    let rows = if n_in == 0 {
        0
    } else {
        y.len()
            .min(mult.len())
            .min(bias.len())
            .min(w.len() / row_bytes)
    };
    let pairs = rows / 2;
    if n_in == 6 && tanh && x.len() >= 6 && rows > 0 {
        // Six inputs (the car's encoding) into tanh: the activations in
        // three registers, a row at a time.
        // The caller proved the bound; -32768 alone fails the kernel's own
        // check (its limit is at most 32767): then the same arithmetic in
        // Rust.
        if !layer6_tanh_dsp(w, x, mult, bias, &mut y[..rows], table, u32::MAX) {
            layer_i16_i32_model(w, n_in, x, mult, bias, y, tanh, table);
        }
        return;
    }
    if n_in == 0 || n_in > x.len() || x.as_ptr() as usize & 3 != 0 || pairs == 0 {
        // Nothing to pair, or activations whose LDRDs would fault (not on
        // a word; the forward pass's are): the same arithmetic in Rust.
        layer_i16_i32_model(w, n_in, x, mult, bias, y, tanh, table);
        return;
    }
    if n_in.is_multiple_of(8) && rows >= 4 {
        // Whole rounds of eight products: four rows at a time, the rest
        // by pairs (and alone).
        let done = layer_quads_dsp(w, n_in, x, mult, bias, &mut y[..rows], tanh, table);
        if done < rows {
            let (w, m, b) = (&w[done * row_bytes..], &mult[done..], &bias[done..]);
            layer_i16_i32_dsp(w, n_in, x, m, b, &mut y[done..rows], tanh, table);
        }
        return;
    }
    // What the loop reads between pairs (every register is taken inside).
    #[repr(C)]
    struct Ctx {
        x: *const i16,
        rounds: usize,
        four: usize,
        two: usize,
        one: usize,
        bias_offset: usize,
        table: *const i16,
        row_bytes: usize,
        pairs: usize,
        tanh: usize,
    }
    let mut ctx = Ctx {
        x: x.as_ptr(),
        rounds: n_in / 8,
        four: n_in & 4,
        two: n_in & 2,
        one: n_in & 1,
        // The biases' distance from the multipliers, in bytes (two slices
        // of one blob or not: wrapping arithmetic, added back per pair).
        bias_offset: (bias.as_ptr() as usize).wrapping_sub(mult.as_ptr() as usize),
        table: table.as_ptr(),
        row_bytes,
        pairs,
        tanh: tanh as usize,
    };
    let p0 = w.as_ptr();
    // SAFETY: for each of `pairs` pairs of rows (2 * pairs <= rows, so
    // within `w`: `rows * row_bytes` bytes), reads both rows' `row_bytes`
    // bytes once (LDR, LDRSH: any address on ARMv7E-M) and the `n_in`
    // activations of `x` (within it: checked above; its LDRDs start on a
    // word, checked above, and stay on one: 8 bytes each), two words each
    // of `mult` and `bias` (LDR: any address; 2 * pairs <= their lengths),
    // one word of `table` at an index `at` <= 255 (z clamped to [-16384,
    // 16383] by SSAT before `at` = (z + 16384) >> 7: within its 257
    // entries), then writes two i16 to `out` (within `y`: 2 * pairs <=
    // y.len()). `ctx` is a live local the block reads and writes; no
    // stack, the flags clobbered.
    unsafe {
        core::arch::asm!(
            "6:",
            "ldr {px}, [{ctx}, #0]",
            "ldr {n}, [{ctx}, #4]",
            "movs {a0}, #0",
            "movs {a1}, #0",
            "cmp {n}, #0",
            "beq 3f",
            // Eight products a row a round, summed in 32 bits.
            "2:",
            "ldrd {xa}, {xb}, [{px}], #8",
            "ldr {w}, [{p0}], #4",
            "smlad {a0}, {w}, {xa}, {a0}",
            "ldr {w}, [{p0}], #4",
            "smlad {a0}, {w}, {xb}, {a0}",
            "ldr {w}, [{p1}], #4",
            "smlad {a1}, {w}, {xa}, {a1}",
            "ldr {w}, [{p1}], #4",
            "smlad {a1}, {w}, {xb}, {a1}",
            "ldrd {xa}, {xb}, [{px}], #8",
            "ldr {w}, [{p0}], #4",
            "smlad {a0}, {w}, {xa}, {a0}",
            "ldr {w}, [{p0}], #4",
            "smlad {a0}, {w}, {xb}, {a0}",
            "ldr {w}, [{p1}], #4",
            "smlad {a1}, {w}, {xa}, {a1}",
            "ldr {w}, [{p1}], #4",
            "smlad {a1}, {w}, {xb}, {a1}",
            "subs {n}, {n}, #1",
            "bne 2b",
            // Then four, two and one.
            "3:",
            "ldr {n}, [{ctx}, #8]",
            "cmp {n}, #0",
            "beq 4f",
            "ldrd {xa}, {xb}, [{px}], #8",
            "ldr {w}, [{p0}], #4",
            "smlad {a0}, {w}, {xa}, {a0}",
            "ldr {w}, [{p0}], #4",
            "smlad {a0}, {w}, {xb}, {a0}",
            "ldr {w}, [{p1}], #4",
            "smlad {a1}, {w}, {xa}, {a1}",
            "ldr {w}, [{p1}], #4",
            "smlad {a1}, {w}, {xb}, {a1}",
            "4:",
            "ldr {n}, [{ctx}, #12]",
            "cmp {n}, #0",
            "beq 5f",
            "ldr {xa}, [{px}], #4",
            "ldr {w}, [{p0}], #4",
            "smlad {a0}, {w}, {xa}, {a0}",
            "ldr {w}, [{p1}], #4",
            "smlad {a1}, {w}, {xa}, {a1}",
            "5:",
            "ldr {n}, [{ctx}, #16]",
            "cmp {n}, #0",
            "beq 7f",
            "ldrsh {xa}, [{px}]",
            "ldrsh {w}, [{p0}], #2",
            "smlabb {a0}, {w}, {xa}, {a0}",
            "ldrsh {w}, [{p1}], #2",
            "smlabb {a1}, {w}, {xa}, {a1}",
            // Both sums scaled: the low word of (sum * mult) >> 24 (it
            // fits: the caller's bound), the bias added saturating.
            "7:",
            "ldr {n}, [{ctx}, #20]",
            "add {n}, {n}, {pm}",
            "ldr {xa}, [{pm}], #4",
            "ldr {xb}, [{pm}], #4",
            "smull {a0}, {w}, {a0}, {xa}",
            "lsr {a0}, {a0}, #24",
            "orr {a0}, {a0}, {w}, lsl #8",
            "smull {a1}, {w}, {a1}, {xb}",
            "lsr {a1}, {a1}, #24",
            "orr {a1}, {a1}, {w}, lsl #8",
            "ldr {xa}, [{n}]",
            "ldr {xb}, [{n}, #4]",
            "qadd {a0}, {a0}, {xa}",
            "qadd {a1}, {a1}, {xb}",
            "ldr {n}, [{ctx}, #36]",
            "cmp {n}, #0",
            "beq 8f",
            // tanh: clamp to [-4, 4) in Q12, the two table entries in one
            // word, interpolate; both channels.
            "ldr {n}, [{ctx}, #24]",
            "ssat {a0}, #15, {a0}",
            "add {xa}, {a0}, #16384",
            "lsr {xa}, {xa}, #7",
            "ldr {w}, [{n}, {xa}, lsl #1]",
            "and {a0}, {a0}, #127",
            "sxth {xa}, {w}",
            "asr {w}, {w}, #16",
            "sub {w}, {w}, {xa}",
            "mul {w}, {w}, {a0}",
            "add {a0}, {xa}, {w}, asr #7",
            "ssat {a1}, #15, {a1}",
            "add {xa}, {a1}, #16384",
            "lsr {xa}, {xa}, #7",
            "ldr {w}, [{n}, {xa}, lsl #1]",
            "and {a1}, {a1}, #127",
            "sxth {xa}, {w}",
            "asr {w}, {w}, #16",
            "sub {w}, {w}, {xa}",
            "mul {w}, {w}, {a1}",
            "add {a1}, {xa}, {w}, asr #7",
            "b 9f",
            // Linear: clamped to i16.
            "8:",
            "ssat {a0}, #16, {a0}",
            "ssat {a1}, #16, {a1}",
            // Both outputs out; the next pair starts where the second row
            // ended.
            "9:",
            "strh {a0}, [{py}], #2",
            "strh {a1}, [{py}], #2",
            "mov {p0}, {p1}",
            "ldr {n}, [{ctx}, #28]",
            "add {p1}, {p1}, {n}",
            "ldr {n}, [{ctx}, #32]",
            "subs {n}, {n}, #1",
            "str {n}, [{ctx}, #32]",
            "bne 6b",
            ctx = in(reg) &mut ctx as *mut Ctx,
            p0 = inout(reg) p0 => _,
            p1 = inout(reg) p0.wrapping_add(row_bytes) => _,
            pm = inout(reg) mult.as_ptr() => _,
            py = inout(reg) y.as_mut_ptr() => _,
            px = out(reg) _,
            n = out(reg) _,
            a0 = out(reg) _,
            a1 = out(reg) _,
            xa = out(reg) _,
            xb = out(reg) _,
            w = out(reg) _,
            options(nostack),
        );
    }
    // An odd row count: the last row alone, the same arithmetic.
    if rows % 2 == 1 {
        let k = rows - 1;
        if let (Some(row), Some(m), Some(b), Some(yo)) = (
            w.get(k * row_bytes..rows * row_bytes),
            mult.get(k..rows),
            bias.get(k..rows),
            y.get_mut(k..rows),
        ) {
            layer_i16_i32_model(row, n_in, x, m, b, yo, tanh, table);
        }
    }
}

/// The first `4 * (y.len() / 4)` rows of [`layer_i16_i32`] (returned) for
/// a layer of a multiple of eight inputs (at least eight; `x` on a word),
/// four rows at a time: each pair of activation words (one `LDRD`)
/// serves four rows, 36 instructions per 32 products against 40 by pairs
/// of rows, and the per-row work (set-up, requantisation, stores, the
/// next rows) is shared by four. The caller checks the inputs' count and
/// alignment and bounds `y` by the rows `w`, `mult` and `bias` hold.
#[cfg(all(feature = "dsp", target_arch = "arm"))]
#[allow(clippy::too_many_arguments)]
fn layer_quads_dsp(
    w: &[u8],
    n_in: usize,
    x: &[i16],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    tanh: bool,
    table: &[i16; 257],
) -> usize {
    let quads = y.len() / 4;
    let row_bytes = 2 * n_in;
    let ok = n_in >= 8
        && n_in.is_multiple_of(8)
        && x.len() >= n_in
        && x.as_ptr() as usize & 3 == 0
        && w.len() >= 4 * quads * row_bytes
        && mult.len() >= 4 * quads
        && bias.len() >= 4 * quads;
    if quads == 0 || !ok {
        return 0;
    }
    // What the loop reads between quads (every register is taken inside).
    #[repr(C)]
    struct Ctx {
        x: *const i16,
        rounds: usize,
        mult: *const [u8; 4],
        bias: *const [u8; 4],
        out: *mut i16,
        table: *const i16,
        quads: usize,
        tanh: usize,
    }
    let mut ctx = Ctx {
        x: x.as_ptr(),
        rounds: n_in / 8,
        mult: mult.as_ptr(),
        bias: bias.as_ptr(),
        out: y.as_mut_ptr(),
        table: table.as_ptr(),
        quads,
        tanh: tanh as usize,
    };
    let p0 = w.as_ptr();
    // SAFETY: for each of `quads` groups of four rows (within `w`:
    // `4 * quads * row_bytes` bytes, checked above), reads each row's
    // `row_bytes` bytes once (LDR: any address on ARMv7E-M; rows 1 and 3
    // at `rb` past rows 0 and 2) and the `n_in` activations of `x` (LDRD
    // from a word, 8 bytes each, `n_in / 8` rounds of two), four words
    // each of `mult` and `bias` (LDR), one word of `table` at an index <=
    // 255 per tanh (z clamped to [-16384, 16383] by SSAT first), and writes
    // four i16 to `out` (within `y`: 4 * quads <= y.len()). `ctx` is a
    // live local the block reads and writes; no stack, the flags
    // clobbered.
    unsafe {
        core::arch::asm!(
            "6:",
            "ldr {px}, [{ctx}, #0]",
            "ldr {n}, [{ctx}, #4]",
            "movs {a0}, #0",
            "movs {a1}, #0",
            "movs {a2}, #0",
            "movs {a3}, #0",
            // Eight products a row a round, four rows, summed in 32 bits.
            "2:",
            "ldrd {xa}, {xb}, [{px}], #8",
            "ldr {w}, [{p0}, {rb}]",
            "smlad {a1}, {w}, {xa}, {a1}",
            "ldr {w}, [{p2}, {rb}]",
            "smlad {a3}, {w}, {xa}, {a3}",
            "ldr {w}, [{p0}], #4",
            "smlad {a0}, {w}, {xa}, {a0}",
            "ldr {w}, [{p2}], #4",
            "smlad {a2}, {w}, {xa}, {a2}",
            "ldr {w}, [{p0}, {rb}]",
            "smlad {a1}, {w}, {xb}, {a1}",
            "ldr {w}, [{p2}, {rb}]",
            "smlad {a3}, {w}, {xb}, {a3}",
            "ldr {w}, [{p0}], #4",
            "smlad {a0}, {w}, {xb}, {a0}",
            "ldr {w}, [{p2}], #4",
            "smlad {a2}, {w}, {xb}, {a2}",
            "ldrd {xa}, {xb}, [{px}], #8",
            "ldr {w}, [{p0}, {rb}]",
            "smlad {a1}, {w}, {xa}, {a1}",
            "ldr {w}, [{p2}, {rb}]",
            "smlad {a3}, {w}, {xa}, {a3}",
            "ldr {w}, [{p0}], #4",
            "smlad {a0}, {w}, {xa}, {a0}",
            "ldr {w}, [{p2}], #4",
            "smlad {a2}, {w}, {xa}, {a2}",
            "ldr {w}, [{p0}, {rb}]",
            "smlad {a1}, {w}, {xb}, {a1}",
            "ldr {w}, [{p2}, {rb}]",
            "smlad {a3}, {w}, {xb}, {a3}",
            "ldr {w}, [{p0}], #4",
            "smlad {a0}, {w}, {xb}, {a0}",
            "ldr {w}, [{p2}], #4",
            "smlad {a2}, {w}, {xb}, {a2}",
            "subs {n}, {n}, #1",
            "bne 2b",
            // The four sums scaled (the low word of (sum * mult) >> 24:
            // it fits, the caller's bound), the biases added saturating.
            "ldr {px}, [{ctx}, #8]",
            "ldr {xa}, [{px}], #4",
            "smull {a0}, {w}, {a0}, {xa}",
            "lsr {a0}, {a0}, #24",
            "orr {a0}, {a0}, {w}, lsl #8",
            "ldr {xa}, [{px}], #4",
            "smull {a1}, {w}, {a1}, {xa}",
            "lsr {a1}, {a1}, #24",
            "orr {a1}, {a1}, {w}, lsl #8",
            "ldr {xa}, [{px}], #4",
            "smull {a2}, {w}, {a2}, {xa}",
            "lsr {a2}, {a2}, #24",
            "orr {a2}, {a2}, {w}, lsl #8",
            "ldr {xa}, [{px}], #4",
            "smull {a3}, {w}, {a3}, {xa}",
            "lsr {a3}, {a3}, #24",
            "orr {a3}, {a3}, {w}, lsl #8",
            "str {px}, [{ctx}, #8]",
            "ldr {px}, [{ctx}, #12]",
            "ldr {xa}, [{px}], #4",
            "qadd {a0}, {a0}, {xa}",
            "ldr {xa}, [{px}], #4",
            "qadd {a1}, {a1}, {xa}",
            "ldr {xa}, [{px}], #4",
            "qadd {a2}, {a2}, {xa}",
            "ldr {xa}, [{px}], #4",
            "qadd {a3}, {a3}, {xa}",
            "str {px}, [{ctx}, #12]",
            "ldr {n}, [{ctx}, #28]",
            "cmp {n}, #0",
            "beq 8f",
            // tanh: clamp to [-4, 4) in Q12, the two table entries in one
            // word, interpolate; four channels.
            "ldr {n}, [{ctx}, #20]",
            "ssat {a0}, #15, {a0}",
            "add {xa}, {a0}, #16384",
            "lsr {xa}, {xa}, #7",
            "ldr {w}, [{n}, {xa}, lsl #1]",
            "and {a0}, {a0}, #127",
            "sxth {xa}, {w}",
            "asr {w}, {w}, #16",
            "sub {w}, {w}, {xa}",
            "mul {w}, {w}, {a0}",
            "add {a0}, {xa}, {w}, asr #7",
            "ssat {a1}, #15, {a1}",
            "add {xa}, {a1}, #16384",
            "lsr {xa}, {xa}, #7",
            "ldr {w}, [{n}, {xa}, lsl #1]",
            "and {a1}, {a1}, #127",
            "sxth {xa}, {w}",
            "asr {w}, {w}, #16",
            "sub {w}, {w}, {xa}",
            "mul {w}, {w}, {a1}",
            "add {a1}, {xa}, {w}, asr #7",
            "ssat {a2}, #15, {a2}",
            "add {xa}, {a2}, #16384",
            "lsr {xa}, {xa}, #7",
            "ldr {w}, [{n}, {xa}, lsl #1]",
            "and {a2}, {a2}, #127",
            "sxth {xa}, {w}",
            "asr {w}, {w}, #16",
            "sub {w}, {w}, {xa}",
            "mul {w}, {w}, {a2}",
            "add {a2}, {xa}, {w}, asr #7",
            "ssat {a3}, #15, {a3}",
            "add {xa}, {a3}, #16384",
            "lsr {xa}, {xa}, #7",
            "ldr {w}, [{n}, {xa}, lsl #1]",
            "and {a3}, {a3}, #127",
            "sxth {xa}, {w}",
            "asr {w}, {w}, #16",
            "sub {w}, {w}, {xa}",
            "mul {w}, {w}, {a3}",
            "add {a3}, {xa}, {w}, asr #7",
            "b 9f",
            // Linear: clamped to i16.
            "8:",
            "ssat {a0}, #16, {a0}",
            "ssat {a1}, #16, {a1}",
            "ssat {a2}, #16, {a2}",
            "ssat {a3}, #16, {a3}",
            // The four outputs out; the next four rows start a row past
            // where row 2 ended (row 3's end).
            "9:",
            "ldr {px}, [{ctx}, #16]",
            "strh {a0}, [{px}], #2",
            "strh {a1}, [{px}], #2",
            "strh {a2}, [{px}], #2",
            "strh {a3}, [{px}], #2",
            "str {px}, [{ctx}, #16]",
            "add {p0}, {p2}, {rb}",
            "add {p2}, {p0}, {rb}, lsl #1",
            "ldr {n}, [{ctx}, #24]",
            "subs {n}, {n}, #1",
            "str {n}, [{ctx}, #24]",
            "bne 6b",
            ctx = in(reg) &mut ctx as *mut Ctx,
            rb = in(reg) row_bytes,
            p0 = inout(reg) p0 => _,
            p2 = inout(reg) p0.wrapping_add(2 * row_bytes) => _,
            px = out(reg) _,
            n = out(reg) _,
            a0 = out(reg) _,
            a1 = out(reg) _,
            a2 = out(reg) _,
            a3 = out(reg) _,
            xa = out(reg) _,
            xb = out(reg) _,
            w = out(reg) _,
            options(nostack),
        );
    }
    4 * quads
}

/// [`layer_i16_i32`] of a tanh layer of six inputs whose activations are
/// all within `limit` in magnitude (at most 32767 is checked: beyond, as
/// 32767), one output per entry of `y` (the caller bounds it by the rows
/// `w`, `mult` and `bias` hold); `false`, with `y` untouched, when an
/// activation is past it. The check is three pairs of `SADD16` and
/// `UQSUB16` (a half `v` within `[-L, L]` is `v + L` within `[0, 2L]` as an
/// unsigned half), then the three activation words stay in registers, and
/// each row is three word loads of weights and three `SMLAD`s, then the
/// requantisation and tanh of [`layer_i16_i32`]'s loop (27 instructions a
/// channel against about 37 by pairs of rows, whose tails and set-up
/// dominate six products).
#[cfg(all(feature = "dsp", target_arch = "arm"))]
fn layer6_tanh_dsp(
    w: &[u8],
    x: &[i16],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    table: &[i16; 257],
    limit: u32,
) -> bool {
    let rows = y.len();
    if rows == 0 || x.len() < 6 || w.len() < 12 * rows || mult.len() < rows || bias.len() < rows {
        return false;
    }
    let l = limit.min(i16::MAX as u32);
    let halves = l | (l << 16);
    let left: usize;
    // SAFETY: reads the six activations of `x` (three unaligned word LDRs:
    // any address on ARMv7E-M), then for each of `rows` rows its 12 bytes
    // of `w` (three LDRs; `12 * rows <= w.len()`), one word each of
    // `mult` and `bias` and one word of `table` at an index <= 255 (z
    // clamped to [-16384, 16383] by SSAT before `at` = (z + 16384) >> 7),
    // and writes one i16 of `y`: all within the slices (checked above).
    // Registers and flags otherwise; no stack.
    unsafe {
        core::arch::asm!(
            "ldr {x0}, [{px}]",
            "ldr {x1}, [{px}, #4]",
            "ldr {x2}, [{px}, #8]",
            // Every half within [-L, L] (L in both halves of `a` until the
            // loop's first product): v + L within [0, 2L] unsigned.
            "uadd16 {px}, {a}, {a}",
            "sadd16 {t}, {x0}, {a}",
            "uqsub16 {t}, {t}, {px}",
            "sadd16 {w}, {x1}, {a}",
            "uqsub16 {w}, {w}, {px}",
            "orr {t}, {t}, {w}",
            "sadd16 {w}, {x2}, {a}",
            "uqsub16 {w}, {w}, {px}",
            "orrs {t}, {t}, {w}",
            "bne 3f",
            "2:",
            "ldr {w}, [{p}], #4",
            "smuad {a}, {w}, {x0}",
            "ldr {w}, [{p}], #4",
            "smlad {a}, {w}, {x1}, {a}",
            "ldr {w}, [{p}], #4",
            "smlad {a}, {w}, {x2}, {a}",
            "ldr {t}, [{pm}], #4",
            "smull {a}, {w}, {a}, {t}",
            "lsr {a}, {a}, #24",
            "orr {a}, {a}, {w}, lsl #8",
            "ldr {t}, [{pb}], #4",
            "qadd {a}, {a}, {t}",
            "ssat {a}, #15, {a}",
            "add {t}, {a}, #16384",
            "lsr {t}, {t}, #7",
            "ldr {w}, [{tbl}, {t}, lsl #1]",
            "and {a}, {a}, #127",
            "sxth {t}, {w}",
            "asr {w}, {w}, #16",
            "sub {w}, {w}, {t}",
            "mul {w}, {w}, {a}",
            "add {a}, {t}, {w}, asr #7",
            "strh {a}, [{py}], #2",
            "subs {n}, {n}, #1",
            "bne 2b",
            "3:",
            px = inout(reg) x.as_ptr() => _,
            p = inout(reg) w.as_ptr() => _,
            pm = inout(reg) mult.as_ptr() => _,
            pb = inout(reg) bias.as_ptr() => _,
            py = inout(reg) y.as_mut_ptr() => _,
            tbl = in(reg) table.as_ptr(),
            n = inout(reg) rows => left,
            x0 = out(reg) _,
            x1 = out(reg) _,
            x2 = out(reg) _,
            a = inout(reg) halves => _,
            w = out(reg) _,
            t = out(reg) _,
            options(nostack),
        );
    }
    // All rows done, or none (an activation past the limit).
    left == 0
}

/// [`layer_i16_i32`] of a tanh layer of six inputs (the car's first),
/// provided its activations are all within `limit` in magnitude (the
/// layer's bound, `DenseQ`'s `x_limit`), which it checks itself: `false`,
/// with `y` untouched, when one is past it (then
/// [`layer6_tanh_i64`]). On the DSP path the check is six instructions of
/// the kernel's loop's prologue, not a scan in Rust.
pub fn layer6_tanh_within(
    w: &[u8],
    x: &[i16],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    table: &[i16; 257],
    limit: u32,
) -> bool {
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    {
        layer6_tanh_dsp(w, x, mult, bias, y, table, limit)
    }
    #[cfg(not(all(feature = "dsp", target_arch = "arm")))]
    {
        let l = limit.min(i16::MAX as u32);
        let Some(x) = x
            .get(..6)
            .filter(|x| x.iter().all(|v| v.unsigned_abs() as u32 <= l))
        else {
            return false;
        };
        layer_i16_i32_model(w, 6, x, mult, bias, y, true, table);
        true
    }
}

/// A tanh layer of six inputs for any activations: each row's sum in 64
/// bits, requantised and activated as [`crate::mlp::requantise`] does, up
/// to the first row whose sum is past i32 or whose scaled sum is past
/// i32 after the shift (returns how many rows it wrote; the caller does
/// that one the exact slow way and goes on), one output per entry of `y`
/// (bounded by the rows `w`, `mult` and `bias` hold). On the DSP path one
/// assembly loop with the activations in registers (34 instructions a
/// channel); where [`layer_i16_i32`]'s bound does not hold (the car's
/// first layer beyond 13 708 in Q12), in place of the pairs of rows and
/// their stored sums.
pub fn layer6_tanh_i64(
    w: &[u8],
    x: &[i16],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    table: &[i16; 257],
) -> usize {
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    {
        layer6_tanh_i64_dsp(w, x, mult, bias, y, table)
    }
    #[cfg(not(all(feature = "dsp", target_arch = "arm")))]
    {
        layer6_tanh_i64_model(w, x, mult, bias, y, table)
    }
}

/// The algorithm of the DSP [`layer6_tanh_i64`] in Rust, step for step.
pub fn layer6_tanh_i64_model(
    w: &[u8],
    x: &[i16],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    table: &[i16; 257],
) -> usize {
    let Some(x) = x.get(..6) else {
        return 0;
    };
    let rows = w.chunks_exact(12).zip(mult).zip(bias);
    let mut done = 0;
    for (yo, ((row, m), b)) in y.iter_mut().zip(rows) {
        let acc = dot_i16_pairs_model(row, x);
        let Ok(a) = i32::try_from(acc) else {
            return done;
        };
        let p = a as i64 * i32::from_le_bytes(*m) as i64;
        let hi = (p >> 32) as i32;
        if hi >> 23 != hi >> 31 {
            return done;
        }
        let z = ((p as u32 >> 24) | ((hi as u32) << 8)) as i32;
        let z = z
            .saturating_add(i32::from_le_bytes(*b))
            .clamp(-16384, 16383);
        let at = ((z + 16384) >> 7) as usize;
        let (t0, t1) = (table[at] as i32, table[at + 1] as i32);
        *yo = (t0 + (((t1 - t0) * (z & 127)) >> 7)) as i16;
        done += 1;
    }
    done
}

#[cfg(all(feature = "dsp", target_arch = "arm"))]
fn layer6_tanh_i64_dsp(
    w: &[u8],
    x: &[i16],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    table: &[i16; 257],
) -> usize {
    let rows = y.len().min(mult.len()).min(bias.len()).min(w.len() / 12);
    if rows == 0 || x.len() < 6 {
        return layer6_tanh_i64_model(w, x, mult, bias, y, table);
    }
    // SAFETY: `x` holds six i16 (checked): three unaligned word reads.
    let (x0, x1, x2) = unsafe {
        let p = x.as_ptr() as *const u32;
        (
            p.read_unaligned(),
            p.add(1).read_unaligned(),
            p.add(2).read_unaligned(),
        )
    };
    let left: usize;
    // SAFETY: for each of at most `rows` rows, reads its 12 bytes of `w`
    // (three LDRs, any address; 12 * rows <= w.len()), one word each of
    // `mult` and `bias` (LDR) and one word of `table` at an index <= 255
    // (z clamped to [-16384, 16383] by SSAT first), and writes one i16 of
    // `y`: all within the slices (`rows` is the shortest). Registers and
    // flags otherwise; no stack.
    unsafe {
        core::arch::asm!(
            "2:",
            "movs {lo}, #0",
            "movs {hi}, #0",
            "ldr {w}, [{p}], #4",
            "smlald {lo}, {hi}, {w}, {x0}",
            "ldr {w}, [{p}], #4",
            "smlald {lo}, {hi}, {w}, {x1}",
            "ldr {w}, [{p}], #4",
            "smlald {lo}, {hi}, {w}, {x2}",
            // A sum past i32: leave (the caller's exact path).
            "cmp {hi}, {lo}, asr #31",
            "bne 3f",
            "ldr {w}, [{pm}]",
            "smull {lo}, {hi}, {lo}, {w}",
            // (p >> 24) past i32: leave.
            "asr {w}, {hi}, #23",
            "cmp {w}, {hi}, asr #31",
            "bne 3f",
            "adds {pm}, {pm}, #4",
            "lsr {lo}, {lo}, #24",
            "orr {lo}, {lo}, {hi}, lsl #8",
            "ldr {w}, [{pb}], #4",
            "qadd {lo}, {lo}, {w}",
            "ssat {lo}, #15, {lo}",
            "add {hi}, {lo}, #16384",
            "lsr {hi}, {hi}, #7",
            "ldr {w}, [{tbl}, {hi}, lsl #1]",
            "and {lo}, {lo}, #127",
            "sxth {hi}, {w}",
            "asr {w}, {w}, #16",
            "sub {w}, {w}, {hi}",
            "mul {w}, {w}, {lo}",
            "add {lo}, {hi}, {w}, asr #7",
            "strh {lo}, [{py}], #2",
            "subs {n}, {n}, #1",
            "bne 2b",
            "3:",
            n = inout(reg) rows => left,
            p = inout(reg) w.as_ptr() => _,
            pm = inout(reg) mult.as_ptr() => _,
            pb = inout(reg) bias.as_ptr() => _,
            py = inout(reg) y.as_mut_ptr() => _,
            tbl = in(reg) table.as_ptr(),
            x0 = in(reg) x0,
            x1 = in(reg) x1,
            x2 = in(reg) x2,
            lo = out(reg) _,
            hi = out(reg) _,
            w = out(reg) _,
            options(nostack),
        );
    }
    rows - left
}

/// A hidden layer's outputs from its sums (`acc`), per-channel multipliers
/// and biases (little-endian words) by the tanh table `table` (the
/// requantisation and `tanh_q12` of [`crate::mlp`]), in order, up to the
/// first channel whose sum is past i32 or whose scaled sum saturates:
/// returns how many channels it wrote (the caller does that one the exact
/// slow way and goes on). On the DSP path one assembly loop of 25
/// instructions a channel; [`requantise_tanh_model`] states it for the
/// host tests.
#[inline]
pub fn requantise_tanh(
    acc: &[i64],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    table: &[i16; 257],
) -> usize {
    #[cfg(all(feature = "dsp", target_arch = "arm"))]
    {
        requantise_tanh_dsp(acc, mult, bias, y, table)
    }
    #[cfg(not(all(feature = "dsp", target_arch = "arm")))]
    {
        requantise_tanh_model(acc, mult, bias, y, table)
    }
}

/// The algorithm of the DSP [`requantise_tanh`] in Rust, step for step.
pub fn requantise_tanh_model(
    acc: &[i64],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    table: &[i16; 257],
) -> usize {
    let n = acc.len().min(mult.len()).min(bias.len()).min(y.len());
    for k in 0..n {
        let (lo, hi) = (acc[k] as i32, (acc[k] >> 32) as i32);
        if hi != lo >> 31 {
            return k;
        }
        let p = lo as i64 * i32::from_le_bytes(mult[k]) as i64;
        let hi = (p >> 32) as i32;
        if hi >> 23 != hi >> 31 {
            return k;
        }
        let z = ((p as u32 >> 24) | ((hi as u32) << 8)) as i32;
        let z = z
            .saturating_add(i32::from_le_bytes(bias[k]))
            .clamp(-16384, 16383);
        let at = ((z + 16384) >> 7) as usize;
        let (a, b) = (table[at] as i32, table[at + 1] as i32);
        y[k] = (a + (((b - a) * (z & 127)) >> 7)) as i16;
    }
    n
}

#[cfg(all(feature = "dsp", target_arch = "arm"))]
fn requantise_tanh_dsp(
    acc: &[i64],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
    table: &[i16; 257],
) -> usize {
    let n = acc.len().min(mult.len()).min(bias.len()).min(y.len());
    if n == 0 || acc.as_ptr() as usize & 3 != 0 {
        // Nothing to do, or sums whose LDRDs would fault (an `[i64]` is
        // word-aligned: never).
        return requantise_tanh_model(acc, mult, bias, y, table);
    }
    let left: usize;
    // SAFETY: `n` rounds, each reading one i64 of `acc` (LDRD, aligned:
    // checked above), one word each of `mult` and `bias` (LDR: any
    // address), one i16 of `table` at `at` and at `at + 1` (a word LDR at
    // any address: `at` = (z + 16384) >> 7 <= 255 with z clamped to
    // [-16384, 16383], so within its 257), writing one i16 of `y`: all
    // within the slices (n is the shortest length). Registers and flags
    // otherwise; no stack.
    unsafe {
        core::arch::asm!(
            "2:",
            "ldrd {lo}, {hi}, [{pa}], #8",
            // A sum past i32: leave (the caller's exact path).
            "cmp {hi}, {lo}, asr #31",
            "bne 3f",
            "ldr {m}, [{pm}], #4",
            "smull {lo}, {hi}, {lo}, {m}",
            // (p >> 24) past i32: leave.
            "asr {m}, {hi}, #23",
            "cmp {m}, {hi}, asr #31",
            "bne 3f",
            "lsr {lo}, {lo}, #24",
            "orr {lo}, {lo}, {hi}, lsl #8",
            "ldr {m}, [{pb}], #4",
            "qadd {lo}, {lo}, {m}",
            // tanh: clamp to [-4, 4) in Q12, the two table entries in one
            // word, interpolate.
            "ssat {lo}, #15, {lo}",
            "add {hi}, {lo}, #16384",
            "lsr {hi}, {hi}, #7",
            "ldr {m}, [{tbl}, {hi}, lsl #1]",
            "and {lo}, {lo}, #127",
            "sxth {hi}, {m}",
            "asr {m}, {m}, #16",
            "sub {m}, {m}, {hi}",
            "mul {m}, {m}, {lo}",
            "add {m}, {hi}, {m}, asr #7",
            "strh {m}, [{py}], #2",
            "subs {n}, {n}, #1",
            "bne 2b",
            "3:",
            n = inout(reg) n => left,
            pa = inout(reg) acc.as_ptr() => _,
            pm = inout(reg) mult.as_ptr() => _,
            pb = inout(reg) bias.as_ptr() => _,
            py = inout(reg) y.as_mut_ptr() => _,
            tbl = in(reg) table.as_ptr(),
            lo = out(reg) _,
            hi = out(reg) _,
            m = out(reg) _,
            options(nostack),
        );
    }
    n - left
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
    fn the_two_row_kernel_is_the_portable_one_bit_for_bit() {
        let mut rng = Rng::new(23);
        for n_in in [
            0usize, 1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 15, 16, 21, 32, 64, 255, 256,
        ] {
            for rows in [1usize, 2, 3, 16] {
                for scale in [0.3f32, 1.0, 8.0] {
                    let w: Vec<u8> = (0..n_in * rows)
                        .flat_map(|_| ((rng.normal() * 12000.0) as i16).to_le_bytes())
                        .collect();
                    let x: Vec<i16> = (0..n_in)
                        .map(|_| (rng.normal() * scale * 4096.0).clamp(-32768.0, 32767.0) as i16)
                        .collect();
                    let want: Vec<i64> = w
                        .chunks(2 * n_in.max(1))
                        .map(|r| dot_i16_portable(r, &x))
                        .chain(core::iter::repeat(0))
                        .take(rows + 1)
                        .collect();
                    // One entry more than the rows: 0, as in the portable kernel.
                    for (kernel, name) in [
                        (
                            rows_i16_pairs_model as fn(&[u8], usize, &[i16], &mut [i64]),
                            "model",
                        ),
                        (rows_i16, "kernel"),
                        (rows_i16_portable, "portable"),
                    ] {
                        let mut got = vec![7i64; rows + 1];
                        kernel(&w, n_in, &x, &mut got);
                        let want = if n_in == 0 {
                            vec![0; rows + 1]
                        } else {
                            want.clone()
                        };
                        assert_eq!(got, want, "{name}: n_in {n_in} rows {rows}");
                    }
                }
            }
        }
        // The extremes: every product at its largest magnitude.
        let w: Vec<u8> = (0..512).flat_map(|_| i16::MIN.to_le_bytes()).collect();
        let x = [i16::MIN; 512];
        assert_eq!(
            dot2_i16_pairs_model(&w, &w, &x),
            [512 * (1i64 << 30), 512 * (1i64 << 30)]
        );
        // Unequal lengths: both over the shortest of the three.
        assert_eq!(
            dot2_i16_pairs_model(&w[..10], &w, &x[..7]),
            [5 * (1i64 << 30), 5 * (1i64 << 30)]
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
