//! Tanh MLP inference without an allocator: f32, and an integer-only path
//! for MCUs without an FPU. Weights are borrowed from a byte buffer (a
//! flashed model blob), never copied.
//!
//! Layout of every dense layer: weights row-major `[n_out][n_in]`, then
//! biases `[n_out]`. Hidden layers apply tanh; the last layer is linear.
//!
//! Fixed point: int8 or int16 weights with one scale per output channel
//! (`w ~ q * s_o`), activations in Q12 (`i16`, 4096 = 1.0). The input layer
//! sees normalised inputs clamped to [-7.99, 7.99]; hidden activations are
//! tanh outputs, |a| <= 4096. int8 weights accumulate in i32: with at most
//! 64 inputs and 512 hidden units every accumulator stays below 2^28. int16
//! weights (256 times finer, for robots whose closed loop amplifies the
//! int8 rounding) accumulate in i64, which a Cortex-M4 does in one
//! instruction per two products (`SMLALD`); elsewhere the hidden layers'
//! sums (inputs within [-1, 1]) go in exact i32 blocks of 16 products,
//! which vectorise (`pmaddwd` on x86_64), or, on an x86_64 CPU with AVX2,
//! through [`crate::mlp_x86`] (the same sums, one weight load for every
//! row of a batch: the planner's lockstep rollouts; the first layer's
//! weights interleaved once when the network is built, any inputs; the
//! requantisation and tanh eight channels at a time). Each channel's
//! requantisation multiplies by `m_o = round(s_o * 2^24)` (i64 product,
//! shift 24) and adds the bias in Q12; tanh is a 257-entry table over
//! [-4, 4) with linear interpolation (error below 1e-4). `requantise`
//! and [`tanh_q12`] are the reference every kernel matches bit for bit.

use crate::Error;

/// Widest layer supported (inputs or outputs).
pub const MAX_WIDTH: usize = 512;
/// Most dense layers.
pub const MAX_LAYERS: usize = 6;
/// Most network inputs.
pub const MAX_INPUTS: usize = 64;
/// One in Q12.
pub const Q12: i32 = 4096;
/// Most rows of one batched forward pass ([`Network::forward_batch`]): the
/// candidates of a steering call rolled out in lockstep. Its activations
/// live on the stack (`2 * MAX_BATCH * MAX_WIDTH` values, 32 KB in f32).
pub const MAX_BATCH: usize = 8;
/// Rows one f32 weight row is applied to at a time: four rows of eight
/// partial sums are eight SSE (or four AVX) registers.
const BLOCK: usize = 4;

fn f32_at(b: &[u8], i: usize) -> f32 {
    let o = 4 * i;
    f32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]])
}

/// One f32 dense layer borrowed from little-endian bytes. When the bytes
/// are 4-aligned (as the model encoder arranges) on a little-endian target,
/// the weights are read in place as `&[f32]`, which the compiler vectorises.
#[derive(Clone, Copy, Debug)]
pub struct Dense<'a> {
    n_in: usize,
    n_out: usize,
    w: &'a [u8],
    b: &'a [u8],
    aligned: Option<&'a [f32]>,
}

impl<'a> Dense<'a> {
    /// A layer over `n_out * n_in` weights then `n_out` biases (f32 LE).
    pub fn new(n_in: usize, n_out: usize, bytes: &'a [u8]) -> Result<Self, Error> {
        if n_in == 0 || n_out == 0 || n_in > MAX_WIDTH || n_out > MAX_WIDTH {
            return Err(Error::InvalidSetting("layer size"));
        }
        let nw = 4 * n_in * n_out;
        if bytes.len() != nw + 4 * n_out {
            return Err(Error::InvalidSetting("layer bytes"));
        }
        let aligned = if cfg!(target_endian = "little") {
            bytemuck::try_cast_slice::<u8, f32>(&bytes[..nw]).ok()
        } else {
            None
        };
        Ok(Self {
            n_in,
            n_out,
            w: &bytes[..nw],
            b: &bytes[nw..],
            aligned,
        })
    }

    /// Bytes a layer of this size occupies.
    pub const fn byte_len(n_in: usize, n_out: usize) -> usize {
        4 * (n_in * n_out + n_out)
    }

    /// [`Dense::byte_len`] for sizes read from untrusted bytes: `None` when
    /// a size is out of range or the length does not fit a `usize` (on a
    /// 32-bit target two u16 widths already overflow it).
    pub const fn checked_byte_len(n_in: usize, n_out: usize) -> Option<usize> {
        if n_in == 0 || n_out == 0 || n_in > MAX_WIDTH || n_out > MAX_WIDTH {
            return None;
        }
        match n_in.checked_mul(n_out) {
            Some(w) => match w.checked_add(n_out) {
                Some(n) => n.checked_mul(4),
                None => None,
            },
            None => None,
        }
    }

    /// [`Dense::apply`] over `rows` inputs (`x` rows of `n_in`, `y` rows of
    /// `n_out`): each weight row is read once per [`BLOCK`] inputs instead
    /// of once per input, and every output is summed in the single pass's
    /// order, so each row is bit-identical to [`Dense::apply`].
    fn apply_batch(&self, x: &[f32], y: &mut [f32], rows: usize, tanh: bool) {
        let (n_in, n_out) = (self.n_in, self.n_out);
        let rows = rows.min(x.len() / n_in).min(y.len() / n_out);
        let Some(w) = self.aligned else {
            // Unaligned weights (not what the encoder writes): row by row.
            for (xr, yr) in x
                .chunks_exact(n_in)
                .zip(y.chunks_exact_mut(n_out))
                .take(rows)
            {
                self.apply(xr, yr, tanh);
            }
            return;
        };
        let mut r0 = 0;
        while r0 < rows {
            let take = (rows - r0).min(BLOCK);
            let (x, y) = (&x[r0 * n_in..], &mut y[r0 * n_out..]);
            match take {
                4 => self.block::<4>(w, x, y, tanh),
                3 => self.block::<3>(w, x, y, tanh),
                2 => self.block::<2>(w, x, y, tanh),
                _ => self.block::<1>(w, x, y, tanh),
            }
            r0 += take;
        }
    }

    /// `R` rows of [`Dense::apply_batch`] (`x` and `y` hold at least `R`).
    #[inline(always)]
    fn block<const R: usize>(&self, w: &[f32], x: &[f32], y: &mut [f32], tanh: bool) {
        let (n_in, n_out) = (self.n_in, self.n_out);
        let xs: [&[f32]; R] =
            core::array::from_fn(|r| x.get(r * n_in..(r + 1) * n_in).unwrap_or(&[]));
        for (o, row) in w.chunks_exact(n_in).enumerate().take(n_out) {
            let sums = dot_rows::<R>(row, &xs);
            let b = f32_at(self.b, o);
            for (r, &sum) in sums.iter().enumerate() {
                let z = b + sum;
                if let Some(v) = y.get_mut(r * n_out + o) {
                    *v = if tanh { libm::tanhf(z) } else { z };
                }
            }
        }
    }

    fn apply(&self, x: &[f32], y: &mut [f32], tanh: bool) {
        let x = &x[..self.n_in.min(x.len())];
        if let Some(w) = self.aligned {
            for (o, (yo, row)) in y.iter_mut().zip(w.chunks_exact(self.n_in)).enumerate() {
                let [sum] = dot_rows::<1>(row, &[x]);
                let z = f32_at(self.b, o) + sum;
                *yo = if tanh { libm::tanhf(z) } else { z };
            }
            return;
        }
        for (o, (yo, row)) in y
            .iter_mut()
            .zip(self.w.chunks_exact(4 * self.n_in))
            .enumerate()
        {
            // Eight independent partial sums: no bounds checks in the loop,
            // and room for the CPU to overlap the multiply-adds.
            let mut acc = [0.0f32; 8];
            let mut xs = x.chunks_exact(8);
            let mut ws = row.chunks_exact(32);
            for (xc, wc) in (&mut xs).zip(&mut ws) {
                for j in 0..8 {
                    let b = &wc[4 * j..4 * j + 4];
                    acc[j] += f32::from_le_bytes([b[0], b[1], b[2], b[3]]) * xc[j];
                }
            }
            let mut tail = 0.0;
            for (xi, b) in xs.remainder().iter().zip(ws.remainder().chunks_exact(4)) {
                tail += f32::from_le_bytes([b[0], b[1], b[2], b[3]]) * xi;
            }
            let sum = ((acc[0] + acc[1]) + (acc[2] + acc[3]))
                + ((acc[4] + acc[5]) + (acc[6] + acc[7]))
                + tail;
            let z = f32_at(self.b, o) + sum;
            *yo = if tanh { libm::tanhf(z) } else { z };
        }
    }
}

/// One weight row times each of `R` input rows (as long as the row), each
/// summed in the same order: eight partial sums over chunks of eight, then
/// `((a0 + a1) + (a2 + a3)) + ((a4 + a5) + (a6 + a7)) + tail`. Chunks as
/// `[f32; 8]` arrays, so the compiler needs no bounds checks and keeps the
/// eight lanes in vector registers; elementwise multiplies and adds without
/// fusing, so every lane's result is that of the scalar loop, bit for bit.
/// Several rows at once keep more independent sums in flight (one row's
/// adds wait on each other) and read each weight once for all.
#[inline(always)]
fn dot_rows<const R: usize>(row: &[f32], xs: &[&[f32]; R]) -> [f32; R] {
    let n8 = row.len() / 8 * 8;
    let (head, tail) = row.split_at(n8);
    let w8: &[[f32; 8]] = bytemuck::try_cast_slice(head).unwrap_or(&[]);
    let x8: [&[[f32; 8]]; R] = core::array::from_fn(|r| {
        xs[r]
            .get(..n8)
            .and_then(|x| bytemuck::try_cast_slice(x).ok())
            .unwrap_or(&[])
    });
    let mut acc = [[0.0f32; 8]; R];
    for (c, w) in w8.iter().enumerate() {
        for r in 0..R {
            if let Some(x) = x8[r].get(c) {
                for j in 0..8 {
                    acc[r][j] += w[j] * x[j];
                }
            }
        }
    }
    core::array::from_fn(|r| {
        let t: f32 = xs[r]
            .get(n8..)
            .unwrap_or(&[])
            .iter()
            .zip(tail)
            .map(|(a, b)| a * b)
            .sum();
        let a = &acc[r];
        ((a[0] + a[1]) + (a[2] + a[3])) + ((a[4] + a[5]) + (a[6] + a[7])) + t
    })
}

/// Channels a layer's DSP path sums before requantising them (their i64
/// sums on the stack): a block's set-up is about 150 instructions, so 8
/// took a 6-64-64-2 pass 9 % more instructions than 16, and 32 4 % fewer;
/// a 6-32-32-2 pass 5 546 against 5 658 (docs/firmware.md, "The network's
/// kernel on the chip" and "A steering step on the chip").
const DSP_BLOCK: usize = 32;

/// Width of a fixed-point layer's weights.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum WeightBits {
    /// int8 weights, i32 accumulation: the smallest blob.
    I8,
    /// int16 weights (little-endian), i64 accumulation: 256 times finer.
    I16,
}

impl WeightBits {
    /// From the bit count a model header stores (8 or 16).
    pub const fn from_bits(bits: u8) -> Option<Self> {
        match bits {
            8 => Some(Self::I8),
            16 => Some(Self::I16),
            _ => None,
        }
    }

    /// The bit count (8 or 16).
    pub const fn bits(self) -> u8 {
        match self {
            Self::I8 => 8,
            Self::I16 => 16,
        }
    }

    /// Bytes per weight.
    pub const fn bytes(self) -> usize {
        self.bits() as usize / 8
    }

    /// The largest quantised magnitude (symmetric range).
    pub const fn max_level(self) -> i32 {
        match self {
            Self::I8 => i8::MAX as i32,
            Self::I16 => i16::MAX as i32,
        }
    }
}

/// One integer dense layer: weights `[n_out][n_in]` (int8, or int16
/// little-endian), then per channel an i32 multiplier (`round(s_o * 2^24)`)
/// and an i32 bias in Q12.
#[derive(Clone, Copy, Debug)]
pub struct DenseQ<'a> {
    n_in: usize,
    n_out: usize,
    bits: WeightBits,
    w: &'a [u8],
    mult: &'a [u8],
    bias: &'a [u8],
    /// Whether some int16 weight is -32768 (never written by the exporter,
    /// whose range is symmetric): such a layer keeps the i64 sums, since
    /// sixteen of its products could reach 2^31 ([`dot_i16_blocks`]).
    full_range: bool,
    /// Whether the AVX2 kernel's i32 lanes hold whole rows' sums
    /// ([`crate::mlp_x86::lanes_fit`]; x86_64 only, else `false`).
    #[cfg_attr(not(target_arch = "x86_64"), allow(dead_code))]
    lanes_fit: bool,
    /// The largest activation magnitude for which every row's sum fits i32
    /// and every sum times its multiplier fits 55 bits ([`x_limit`]; int16
    /// layers, 0 for int8): with activations no larger, the DSP path's
    /// whole-layer kernel ([`crate::mlp_dsp::layer_i16_i32`]) is exact.
    x_limit: u32,
}

/// The largest activation magnitude `X` for which an int16 layer's sums
/// and scaled sums stay in range whatever its activations within `X`:
/// every row's `sum |w| * X < 2^31` and `sum |w| * |mult| * X < 2^55`
/// (then `requantise` takes neither of its saturating paths). Rows of
/// `n_in` weights (little-endian), multipliers as words.
fn x_limit(w: &[u8], n_in: usize, mult: &[u8]) -> u32 {
    const SUM: u64 = (1 << 31) - 1;
    const SCALED: u64 = (1 << 55) - 1;
    let mut limit = u32::MAX as u64;
    if n_in == 0 {
        return 0;
    }
    for (row, m) in w.chunks_exact(2 * n_in).zip(mult.chunks_exact(4)) {
        let abs: u64 = row
            .chunks_exact(2)
            .map(|b| i16::from_le_bytes([b[0], b[1]]).unsigned_abs() as u64)
            .sum();
        let m = i32::from_le_bytes([m[0], m[1], m[2], m[3]]).unsigned_abs() as u64;
        if let Some(l) = SUM.checked_div(abs) {
            limit = limit.min(l);
        }
        if let Some(l) = SCALED.checked_div(abs * m) {
            limit = limit.min(l);
        }
    }
    limit as u32
}

impl<'a> DenseQ<'a> {
    /// A layer over `bytes` laid out as described on [`DenseQ`].
    pub fn new(
        n_in: usize,
        n_out: usize,
        bits: WeightBits,
        bytes: &'a [u8],
    ) -> Result<Self, Error> {
        if n_in == 0 || n_out == 0 || n_in > MAX_WIDTH || n_out > MAX_WIDTH {
            return Err(Error::InvalidSetting("layer size"));
        }
        let nw = n_in * n_out * bits.bytes();
        if bytes.len() != Self::byte_len(n_in, n_out, bits) {
            return Err(Error::InvalidSetting("layer bytes"));
        }
        let w = &bytes[..nw];
        let full_range = bits == WeightBits::I16
            && w.chunks_exact(2)
                .any(|b| i16::from_le_bytes([b[0], b[1]]) == i16::MIN);
        #[cfg(target_arch = "x86_64")]
        let lanes_fit = bits == WeightBits::I16 && crate::mlp_x86::lanes_fit(w, n_in);
        #[cfg(not(target_arch = "x86_64"))]
        let lanes_fit = false;
        let mult = &bytes[nw..nw + 4 * n_out];
        Ok(Self {
            x_limit: match bits {
                WeightBits::I16 => x_limit(w, n_in, mult),
                WeightBits::I8 => 0,
            },
            lanes_fit,
            n_in,
            n_out,
            bits,
            w,
            mult: &bytes[nw..nw + 4 * n_out],
            bias: &bytes[nw + 4 * n_out..],
            full_range,
        })
    }

    /// The largest activation magnitude for which this layer's sums and
    /// scaled sums stay in range ([`crate::mlp_dsp::layer_i16_i32`]'s
    /// condition; 0 for int8 layers).
    pub fn x_limit(&self) -> u32 {
        self.x_limit
    }

    /// Bytes a layer of this size occupies.
    pub const fn byte_len(n_in: usize, n_out: usize, bits: WeightBits) -> usize {
        n_in * n_out * bits.bytes() + 8 * n_out
    }

    /// [`DenseQ::byte_len`] for sizes read from untrusted bytes (see
    /// [`Dense::checked_byte_len`]).
    pub const fn checked_byte_len(n_in: usize, n_out: usize, bits: WeightBits) -> Option<usize> {
        if n_in == 0 || n_out == 0 || n_in > MAX_WIDTH || n_out > MAX_WIDTH {
            return None;
        }
        let w = match n_in.checked_mul(n_out) {
            Some(w) => w.checked_mul(bits.bytes()),
            None => None,
        };
        match (w, n_out.checked_mul(8)) {
            (Some(w), Some(c)) => w.checked_add(c),
            _ => None,
        }
    }

    fn apply(&self, x: &[i16], y: &mut [i16], tanh: bool) {
        self.apply_within(x, y, tanh, None)
    }

    /// [`DenseQ::apply`] to activations no larger than `x_max` in magnitude
    /// (`None`: unknown, looked at when it matters): a tanh layer's
    /// outputs are within one (Q12), and a known bound spares the DSP path
    /// a look at every activation before its whole-layer kernel.
    fn apply_within(&self, x: &[i16], y: &mut [i16], tanh: bool, x_max: Option<u32>) {
        let x = &x[..self.n_in.min(x.len())];
        let row_bytes = self.n_in * self.bits.bytes();
        if cfg!(all(feature = "dsp", target_arch = "arm")) && self.bits == WeightBits::I16 {
            if self.n_in == 6 && tanh && x.len() == 6 {
                // The car's first layer: within its limit (the kernel checks)
                // the i32 loop; past it 64-bit sums, each channel checked in
                // the loop, the exact path for a channel whose check fails.
                let (m, _) = self.mult.as_chunks::<4>();
                let (b, _) = self.bias.as_chunks::<4>();
                let n = self.n_out.min(y.len()).min(m.len()).min(b.len());
                let (w, t, limit) = (self.w, &TANH_TABLE, self.x_limit);
                if crate::mlp_dsp::layer6_tanh_within(w, x, m, b, &mut y[..n], t, limit) {
                    return;
                }
                let mut k = 0;
                while k < n {
                    let w = self.w.get(12 * k..).unwrap_or(&[]);
                    let (mk, bk) = (&m[k..n], &b[k..n]);
                    k += crate::mlp_dsp::layer6_tanh_i64(w, x, mk, bk, &mut y[k..n], &TANH_TABLE);
                    let Some(row) = self.w.get(12 * k..12 * k + 12).filter(|_| k < n) else {
                        break;
                    };
                    let (mk, bk) = (i32::from_le_bytes(m[k]), i32::from_le_bytes(b[k]));
                    y[k] = requantise(dot_i16_i64(row, x), mk, bk, true);
                    k += 1;
                }
                return;
            }
            // A Cortex-M4 whose layer's sums provably fit i32 for these
            // activations: the whole layer in one assembly loop.
            let fits = self.x_limit >= i16::MIN.unsigned_abs() as u32
                || x_max
                    .unwrap_or_else(|| x.iter().fold(0, |m, &v| m.max(v.unsigned_abs())) as u32)
                    <= self.x_limit;
            if fits && x.len() == self.n_in {
                let (m, _) = self.mult.as_chunks::<4>();
                let (b, _) = self.bias.as_chunks::<4>();
                let n = self.n_out.min(y.len());
                crate::mlp_dsp::layer_i16_i32(
                    self.w,
                    self.n_in,
                    x,
                    m,
                    b,
                    &mut y[..n],
                    tanh,
                    &TANH_TABLE,
                );
                return;
            }
            // A Cortex-M4: the rows' sums by pairs in one loop
            // ([`crate::mlp_dsp::rows_i16`]), [`DSP_BLOCK`] channels at a time.
            let mut acc = [0i64; DSP_BLOCK];
            let (m, _) = self.mult.as_chunks::<4>();
            let (b, _) = self.bias.as_chunks::<4>();
            let blocks = self
                .w
                .chunks(DSP_BLOCK * row_bytes)
                .zip(y.chunks_mut(DSP_BLOCK));
            let channels = m.chunks(DSP_BLOCK).zip(b.chunks(DSP_BLOCK));
            for ((w, y), (m, b)) in blocks.zip(channels) {
                let acc = &mut acc[..y.len()];
                crate::mlp_dsp::rows_i16(w, self.n_in, x, acc);
                // The activation chosen once a block, not once a channel.
                if tanh {
                    requantise_block::<true>(acc, m, b, y);
                } else {
                    requantise_block::<false>(acc, m, b, y);
                }
            }
            return;
        }
        let small = small_inputs(x);
        if small && self.apply_small_x86(&[x], y, tanh) {
            return;
        }
        for (yo, (row, (m, b))) in y
            .iter_mut()
            .zip(self.w.chunks_exact(row_bytes).zip(self.channels()))
        {
            *yo = requantise(self.dot(row, x, small), m, b, tanh);
        }
    }

    /// [`DenseQ::apply`] over `rows` inputs (`x` rows of `n_in`, `y` rows
    /// of `n_out`): each weight row is used by every input while it is in
    /// the cache. Integer sums are exact, so each row is bit-identical to
    /// [`DenseQ::apply`].
    fn apply_batch(&self, x: &[i16], y: &mut [i16], rows: usize, tanh: bool) {
        let (n_in, n_out) = (self.n_in, self.n_out);
        let rows = rows.min(x.len() / n_in).min(y.len() / n_out).min(MAX_BATCH);
        let row_bytes = n_in * self.bits.bytes();
        let mut small = [false; MAX_BATCH];
        for (s, xr) in small.iter_mut().zip(x.chunks_exact(n_in)).take(rows) {
            *s = small_inputs(xr);
        }
        let channels = self.w.chunks_exact(row_bytes).zip(self.channels());
        if small[..rows].iter().all(|&s| s) {
            let xs: [&[i16]; MAX_BATCH] =
                core::array::from_fn(|r| x.get(r * n_in..(r + 1) * n_in).unwrap_or(&[]));
            if self.apply_small_x86(&xs[..rows], y, tanh) {
                return;
            }
        }
        for (o, (row, (m, b))) in channels.enumerate().take(n_out) {
            for (r, xr) in x.chunks_exact(n_in).enumerate().take(rows) {
                y[r * n_out + o] = requantise(self.dot(row, xr, small[r]), m, b, tanh);
            }
        }
    }

    /// The int16 layer over activation rows `xs` all within [-1, 1] into
    /// `y` (rows of `n_out`) on x86_64's AVX2 kernel ([`crate::mlp_x86`]:
    /// the same exact sums as [`DenseQ::dot`], each output `requantise`'s,
    /// eight channels at a time); `false`, with `y` untouched, where it
    /// does not apply (another weight width, a -32768 weight, no AVX2,
    /// another architecture).
    #[inline(always)]
    fn apply_small_x86(&self, xs: &[&[i16]], y: &mut [i16], tanh: bool) -> bool {
        #[cfg(target_arch = "x86_64")]
        if self.bits == WeightBits::I16 && !self.full_range {
            return crate::mlp_x86::layer(
                self.w,
                self.n_in,
                self.n_out,
                self.mult,
                self.bias,
                xs,
                y,
                tanh,
                self.lanes_fit,
            );
        }
        let _ = (xs, y, tanh);
        false
    }

    /// [`DenseQ::apply_batch`] as a network's first layer, whose weights
    /// [`DenseQ::prepare`] interleaved (on x86_64 with AVX2: any inputs,
    /// eight channels a `vpmaddwd`); elsewhere the layer's own kernel.
    /// Bit-identical either way.
    fn apply_first(&self, first: &FirstLayer, x: &[i16], y: &mut [i16], rows: usize, tanh: bool) {
        #[cfg(target_arch = "x86_64")]
        {
            let n_in = self.n_in;
            let rows = rows
                .min(x.len() / n_in)
                .min(y.len() / self.n_out)
                .min(MAX_BATCH);
            let xs: [&[i16]; MAX_BATCH] =
                core::array::from_fn(|r| x.get(r * n_in..(r + 1) * n_in).unwrap_or(&[]));
            if first.apply(self.mult, self.bias, &xs[..rows], y, tanh) {
                return;
            }
        }
        let _ = first;
        if rows == 1 {
            self.apply(x, y, tanh);
        } else {
            self.apply_batch(x, y, rows, tanh);
        }
    }

    /// What a network keeps of its first layer for [`DenseQ::apply_first`]:
    /// on x86_64 its int16 weights interleaved by input pairs (when this
    /// CPU has AVX2 and no weight is -32768), elsewhere nothing.
    #[cfg(target_arch = "x86_64")]
    fn prepare(&self) -> FirstLayer {
        let int16 = self.bits == WeightBits::I16 && !self.full_range;
        crate::mlp_x86::Packed::new(if int16 { self.w } else { &[] }, self.n_in, self.n_out)
    }

    /// What a network keeps of its first layer: nothing off x86_64.
    #[cfg(not(target_arch = "x86_64"))]
    fn prepare(&self) -> FirstLayer {}

    /// One weight row times the activations `x`, in i64; `small` when every
    /// |x| <= 1 (see [`small_inputs`]).
    #[inline(always)]
    fn dot(&self, row: &[u8], x: &[i16], small: bool) -> i64 {
        // Integer sums are exact in any order: let the compiler vectorise.
        match self.bits {
            // A Cortex-M4's DSP kernel: the same wrapping i32 sum, exactly.
            WeightBits::I8 if cfg!(all(feature = "dsp", target_arch = "arm")) => {
                crate::mlp_dsp::dot_i8(row, x) as i64
            }
            WeightBits::I8 => row
                .iter()
                .zip(x)
                .map(|(&w, &xi)| (w as i8 as i32) * xi as i32)
                .sum::<i32>() as i64,
            // A Cortex-M4's DSP kernel: the same i64 sum, exactly.
            WeightBits::I16 if cfg!(all(feature = "dsp", target_arch = "arm")) => {
                crate::mlp_dsp::dot_i16(row, x)
            }
            WeightBits::I16 if small && !self.full_range => dot_i16_blocks(row, x),
            WeightBits::I16 => dot_i16_i64(row, x),
        }
    }

    /// Each output channel's multiplier and bias, in order. Decoded as
    /// whole words (indexing the bytes one by one cost more than the
    /// requantisation itself).
    fn channels(&self) -> impl Iterator<Item = (i32, i32)> + '_ {
        let (m, _) = self.mult.as_chunks::<4>();
        let (b, _) = self.bias.as_chunks::<4>();
        m.iter()
            .zip(b)
            .map(|(m, b)| (i32::from_le_bytes(*m), i32::from_le_bytes(*b)))
    }
}

/// A channel's output from its sum `acc`, multiplier `mult` and bias
/// `bias`: scaled, biased, activated.
#[inline(always)]
pub(crate) fn requantise(acc: i64, mult: i32, bias: i32, tanh: bool) -> i16 {
    // Saturating: the products of a sane blob are far from the i64
    // range, and a pathological one must not wrap around. A sum within
    // i32 (every sum of a sane blob) cannot reach it: |acc * mult| <= 2^62,
    // so its product is one 32 x 32 -> 64 multiply (`SMULL` on a
    // Cortex-M4, where the saturating i64 product is about 20 instructions).
    let p = match i32::try_from(acc) {
        Ok(a) => crate::mlp_dsp::mul_i32(a, mult),
        Err(_) => acc.saturating_mul(mult as i64),
    };
    // `(p >> 24)` clamped to i32: it fits when the high word does in 24
    // bits (then two instructions make it).
    let hi = (p >> 32) as i32;
    let z = if hi >> 23 == hi >> 31 {
        (p >> 24) as i32
    } else if hi < 0 {
        i32::MIN
    } else {
        i32::MAX
    };
    let z = z.saturating_add(bias);
    if tanh {
        tanh_q12(z)
    } else {
        z.clamp(i16::MIN as i32, i16::MAX as i32) as i16
    }
}

/// `requantise` over a block of channels: sums, multipliers and biases
/// (little-endian words) in order.
#[inline(always)]
fn requantise_block<const TANH: bool>(
    acc: &[i64],
    mult: &[[u8; 4]],
    bias: &[[u8; 4]],
    y: &mut [i16],
) {
    if TANH && cfg!(all(feature = "dsp", target_arch = "arm")) {
        // A Cortex-M4: the assembly loop, which stops at a channel it
        // cannot do exactly (a sum past i32, a saturating product).
        let n = acc.len().min(mult.len()).min(bias.len()).min(y.len());
        let mut k = 0;
        while k < n {
            k += crate::mlp_dsp::requantise_tanh(
                &acc[k..n],
                &mult[k..n],
                &bias[k..n],
                &mut y[k..n],
                &TANH_TABLE,
            );
            if k < n {
                y[k] = requantise(
                    acc[k],
                    i32::from_le_bytes(mult[k]),
                    i32::from_le_bytes(bias[k]),
                    true,
                );
                k += 1;
            }
        }
        return;
    }
    for (((yo, &a), m), b) in y.iter_mut().zip(acc).zip(mult).zip(bias) {
        *yo = requantise(a, i32::from_le_bytes(*m), i32::from_le_bytes(*b), TANH);
    }
}

/// Whether every activation is within [-1, 1] (Q12): hidden layers see tanh
/// outputs, whose int16 products are summed in i32 blocks
/// ([`dot_i16_blocks`], which vectorises) before joining the i64 total.
fn small_inputs(x: &[i16]) -> bool {
    // The largest magnitude, not `all` (whose early exit does not vectorise).
    x.iter().fold(0, |m, &v| m.max(v.unsigned_abs())) <= Q12 as u16
}

/// Products per i32 block of [`dot_i16_blocks`].
const BLOCK_I16: usize = 16;

/// The exact i64 sum of int16 weights (little-endian bytes, none -32768)
/// times activations within [-1, 1] (Q12), over the shorter of the two:
/// blocks of 16 products summed in i32, each block's sum joining the i64
/// total. Exact: a block's sum is at most 16 * 32767 * 4096 < 2^31 in
/// magnitude, and wrapping i32 arithmetic is exact modulo 2^32, so however
/// the compiler splits a block into vector lanes (on x86_64, `pmaddwd` and
/// `paddd` over SSE2, no target feature asked for), the block's total is
/// the true one. The weights are read sixteen at a time as a plain array
/// (bytes decoded one by one do not vectorise), so each block is a few
/// vector instructions instead of sixteen multiply-adds.
fn dot_i16_blocks(w: &[u8], x: &[i16]) -> i64 {
    let n = (w.len() / 2).min(x.len());
    let (w, x) = (&w[..2 * n], &x[..n]);
    let (wb, wt) = w.as_chunks::<{ 2 * BLOCK_I16 }>();
    let (xb, xt) = x.as_chunks::<BLOCK_I16>();
    let mut total = 0i64;
    for (wc, xc) in wb.iter().zip(xb) {
        let wq: [i16; BLOCK_I16] = bytemuck::cast(*wc);
        let mut s = 0i32;
        for k in 0..BLOCK_I16 {
            // `from_le`: the bytes are little-endian (a no-op on x86_64 and ARM).
            s = s.wrapping_add((i16::from_le(wq[k]) as i32).wrapping_mul(xc[k] as i32));
        }
        total += s as i64;
    }
    total + dot_i16_i64(wt, xt)
}

/// Sum of int16 (little-endian bytes) times Q12 products in i64.
fn dot_i16_i64(w: &[u8], x: &[i16]) -> i64 {
    w.chunks_exact(2)
        .zip(x)
        .map(|(w, &xi)| i16::from_le_bytes([w[0], w[1]]) as i64 * xi as i64)
        .sum()
}

/// A dense layer of some number type: what [`Network`] chains.
pub trait Layer: Copy {
    /// The activation type (f32, or Q12 `i16`).
    type A: Copy + Default;
    /// Inputs.
    fn n_in(&self) -> usize;
    /// Outputs.
    fn n_out(&self) -> usize;
    /// `y = act(W x + b)`, tanh if `tanh`, else linear.
    fn apply(&self, x: &[Self::A], y: &mut [Self::A], tanh: bool);
    /// [`Layer::apply`] to a tanh layer's outputs (each within [-1, 1]),
    /// which a kernel may rely on; bit-identical to it. By default
    /// [`Layer::apply`].
    fn apply_after_tanh(&self, x: &[Self::A], y: &mut [Self::A], tanh: bool) {
        self.apply(x, y, tanh)
    }
    /// [`Layer::apply`] to `rows` inputs at once (`x` rows of `n_in()`, `y`
    /// rows of `n_out()`), each row's outputs bit-identical to
    /// [`Layer::apply`]'s. By default row by row.
    fn apply_batch(&self, x: &[Self::A], y: &mut [Self::A], rows: usize, tanh: bool) {
        let (n_in, n_out) = (self.n_in(), self.n_out());
        for (xr, yr) in x
            .chunks_exact(n_in)
            .zip(y.chunks_exact_mut(n_out))
            .take(rows)
        {
            self.apply(xr, yr, tanh);
        }
    }
    /// What a network keeps of its first layer, made once when it is built
    /// (a layout of the weights a faster kernel reads).
    type First: Clone + core::fmt::Debug;
    /// The first layer's [`Layer::First`].
    fn prepare(&self) -> Self::First;
    /// [`Layer::apply_batch`] as the first layer, with what
    /// [`Layer::prepare`] made of it; bit-identical to it.
    fn apply_first(
        &self,
        first: &Self::First,
        x: &[Self::A],
        y: &mut [Self::A],
        rows: usize,
        tanh: bool,
    ) {
        let _ = first;
        self.apply_batch(x, y, rows, tanh)
    }
}

/// What a fixed-point network keeps of its first layer: on x86_64 its
/// weights interleaved for the AVX2 kernel ([`crate::mlp_x86::Packed`],
/// 16 KB), elsewhere nothing (a chip's networks stay their blob's bytes).
#[cfg(target_arch = "x86_64")]
pub type FirstLayer = crate::mlp_x86::Packed;
/// What a fixed-point network keeps of its first layer: on x86_64 its
/// weights interleaved for the AVX2 kernel, elsewhere nothing (a chip's
/// networks stay their blob's bytes).
#[cfg(not(target_arch = "x86_64"))]
pub type FirstLayer = ();

impl Layer for Dense<'_> {
    type A = f32;
    fn n_in(&self) -> usize {
        self.n_in
    }
    fn n_out(&self) -> usize {
        self.n_out
    }
    fn apply(&self, x: &[f32], y: &mut [f32], tanh: bool) {
        Dense::apply(self, x, y, tanh)
    }
    fn apply_batch(&self, x: &[f32], y: &mut [f32], rows: usize, tanh: bool) {
        Dense::apply_batch(self, x, y, rows, tanh)
    }
    type First = ();
    fn prepare(&self) {}
}

impl Layer for DenseQ<'_> {
    type A = i16;
    fn n_in(&self) -> usize {
        self.n_in
    }
    fn n_out(&self) -> usize {
        self.n_out
    }
    fn apply(&self, x: &[i16], y: &mut [i16], tanh: bool) {
        DenseQ::apply(self, x, y, tanh)
    }
    fn apply_after_tanh(&self, x: &[i16], y: &mut [i16], tanh: bool) {
        // `tanh_q12`'s outputs are within one in Q12 (its table's are, and
        // it interpolates between two of them).
        DenseQ::apply_within(self, x, y, tanh, Some(Q12 as u32))
    }
    fn apply_batch(&self, x: &[i16], y: &mut [i16], rows: usize, tanh: bool) {
        DenseQ::apply_batch(self, x, y, rows, tanh)
    }
    type First = FirstLayer;
    fn prepare(&self) -> FirstLayer {
        DenseQ::prepare(self)
    }
    fn apply_first(&self, first: &FirstLayer, x: &[i16], y: &mut [i16], rows: usize, tanh: bool) {
        DenseQ::apply_first(self, first, x, y, rows, tanh)
    }
}

/// An MLP: tanh hidden layers, a linear output layer.
///
/// `F` is what it keeps of its first layer ([`Layer::First`]), a parameter
/// rather than the projection so that a network stays covariant in its
/// layers' lifetime.
#[derive(Clone, Debug)]
pub struct Network<L, F = ()> {
    layers: heapless::Vec<L, MAX_LAYERS>,
    /// The widest layer's inputs or outputs: what the pass's buffers hold.
    width: usize,
    /// The first layer as its faster kernel reads it ([`Layer::prepare`]).
    first: F,
}

/// Widths of [`Network::forward`]'s activation buffers for networks no
/// wider: clearing two buffers of [`MAX_WIDTH`] took a 6-64-64-2 fixed-point
/// pass 770 instructions on a Cortex-M4, and they are 2 KB of a chip's
/// stack (the trailer's 256-wide network has a few hundred bytes to spare).
const SMALL_WIDTH: usize = 64;
/// The narrowest class: the car's 2 x 32 planning student (clearing
/// 64-wide buffers was about 60 instructions of its 4 500 a pass).
const TINY_WIDTH: usize = 32;
const MID_WIDTH: usize = 256;

/// A forward pass's two activation buffers, word-aligned so that a layer's
/// inputs start on a word (the DSP kernel's `LDRD`s need it).
#[repr(C, align(8))]
struct Buffers<A, const W: usize>([[A; W]; 2]);

/// The f32 network.
pub type Mlp<'a> = Network<Dense<'a>>;
/// The integer-only network (Q12 activations, int8 or int16 weights).
pub type MlpQ<'a> = Network<DenseQ<'a>, FirstLayer>;

impl<L: Layer<First = F>, F> Network<L, F> {
    /// Chain layers; each layer's inputs must match the previous outputs.
    pub fn new(layers: &[L]) -> Result<Self, Error> {
        if layers.is_empty() || layers[0].n_in() > MAX_INPUTS {
            return Err(Error::InvalidSetting("mlp layers"));
        }
        if layers.windows(2).any(|w| w[0].n_out() != w[1].n_in()) {
            return Err(Error::InvalidSetting("mlp layer sizes"));
        }
        let mut v = heapless::Vec::new();
        for l in layers {
            v.push(*l)
                .map_err(|_| Error::CapacityExceeded("mlp layers"))?;
        }
        let width = layers.iter().map(|l| l.n_in().max(l.n_out())).max();
        Ok(Self {
            first: layers[0].prepare(),
            layers: v,
            width: width.unwrap_or(MAX_WIDTH),
        })
    }

    /// Inputs expected.
    pub fn inputs(&self) -> usize {
        self.layers[0].n_in()
    }

    /// Outputs produced.
    pub fn outputs(&self) -> usize {
        self.layers[self.layers.len() - 1].n_out()
    }

    /// Evaluate into `out` (its first `outputs()` entries).
    pub fn forward(&self, x: &[L::A], out: &mut [L::A]) -> Result<(), Error> {
        if x.len() != self.inputs() || out.len() < self.outputs() {
            return Err(Error::InvalidSetting("mlp input/output length"));
        }
        if self.width <= TINY_WIDTH {
            self.forward_in::<TINY_WIDTH>(x, out);
        } else if self.width <= SMALL_WIDTH {
            self.forward_in::<SMALL_WIDTH>(x, out);
        } else if self.width <= MID_WIDTH {
            self.forward_in::<MID_WIDTH>(x, out);
        } else {
            self.forward_in::<MAX_WIDTH>(x, out);
        }
        Ok(())
    }

    /// [`Network::forward`] in buffers of `W` activations (at least the
    /// network's width; lengths checked by the caller). Never inlined: the
    /// stack frame of a pass is then its own width's, not the widest
    /// instance's.
    #[inline(never)]
    fn forward_in<const W: usize>(&self, x: &[L::A], out: &mut [L::A]) {
        let mut bufs = Buffers([[L::A::default(); W]; 2]);
        let [a, b] = &mut bufs.0;
        // The layers ping-pong between the two buffers: the references are
        // swapped, not the contents (swapping 1 KB arrays after every layer
        // took an eighth of a small network's pass on a Cortex-M4). The
        // first layer reads `x` where it lies on a word (as the buffers do,
        // for the DSP kernels' LDRDs), and the last writes `out`: two
        // copies fewer (about 100 instructions of a 2 x 32 pass on the
        // chip, in library calls).
        let (mut a, mut b) = (a, b);
        let direct = (x.as_ptr() as usize).is_multiple_of(4);
        if !direct {
            a[..x.len()].copy_from_slice(x);
        }
        let last = self.layers.len() - 1;
        for (k, l) in self.layers.iter().enumerate() {
            let input = if k == 0 && direct { x } else { &a[..l.n_in()] };
            let y = if k == last {
                &mut out[..l.n_out()]
            } else {
                &mut b[..l.n_out()]
            };
            if k == 0 {
                l.apply_first(&self.first, input, y, 1, k != last);
            } else {
                // Every layer before the last is a tanh layer.
                l.apply_after_tanh(input, y, k != last);
            }
            core::mem::swap(&mut a, &mut b);
        }
    }

    /// [`Network::forward`] of `rows` inputs at once (`x`: `rows` rows of
    /// `inputs()`, back to back; `out`: rows of `outputs()`), one
    /// matrix-matrix product per layer instead of `rows` matrix-vector
    /// products. Each row's outputs are bit-identical to [`Network::forward`]'s.
    /// Refuses more than [`MAX_BATCH`] rows.
    pub fn forward_batch(&self, x: &[L::A], rows: usize, out: &mut [L::A]) -> Result<(), Error> {
        let (n_in, n_out) = (self.inputs(), self.outputs());
        if rows > MAX_BATCH || x.len() != rows * n_in || out.len() < rows * n_out {
            return Err(Error::InvalidSetting("mlp batch length"));
        }
        if self.width <= SMALL_WIDTH {
            self.forward_batch_in::<{ MAX_BATCH * SMALL_WIDTH }>(x, rows, out);
        } else if self.width <= MID_WIDTH {
            self.forward_batch_in::<{ MAX_BATCH * MID_WIDTH }>(x, rows, out);
        } else {
            self.forward_batch_in::<{ MAX_BATCH * MAX_WIDTH }>(x, rows, out);
        }
        Ok(())
    }

    /// [`Network::forward_batch`] in two buffers of `B` activations (at
    /// least [`MAX_BATCH`] rows of the network's width; lengths checked by
    /// the caller): clearing buffers of the widest network's size took a
    /// 256-wide fixed-point pair of rows 16 KB of stores.
    ///
    /// Never inlined: its two batch buffers (up to 32 KB in f32) then sit
    /// in its own stack frame, taken only while it runs, not in the frame
    /// of every caller that merely may call it (a fixed-point rollout on a
    /// chip).
    #[inline(never)]
    fn forward_batch_in<const B: usize>(&self, x: &[L::A], rows: usize, out: &mut [L::A]) {
        let n_out = self.outputs();
        let mut bufs = [[L::A::default(); B]; 2];
        let [a, b] = &mut bufs;
        // Swapping the references, not the contents (see `forward`).
        let (mut a, mut b) = (a, b);
        a[..x.len()].copy_from_slice(x);
        let last = self.layers.len() - 1;
        for (k, l) in self.layers.iter().enumerate() {
            let (i, o) = (rows * l.n_in(), rows * l.n_out());
            if k == 0 {
                l.apply_first(&self.first, &a[..i], &mut b[..o], rows, k != last);
            } else {
                l.apply_batch(&a[..i], &mut b[..o], rows, k != last);
            }
            core::mem::swap(&mut a, &mut b);
        }
        out[..rows * n_out].copy_from_slice(&a[..rows * n_out]);
    }
}

/// An f32 to Q12 conversion clamped to [-7.99, 7.99], rounded half away
/// from zero (NaN: 0).
pub fn to_q12(v: f32) -> i16 {
    // NaN stays NaN through the clamp and converts to 0 (`as` saturates,
    // NaN to 0). Within the clamp |y| < 2^15, so the fraction `y - t` is
    // exact, doubled it is exact, and truncated it is +-1 exactly when it
    // is at least a half: `round_to_i32`'s value without its range test
    // and two comparisons (an encoding's six conversions took about 200
    // instructions of a car's policy step on the chip).
    let y = v.clamp(-7.99, 7.99) * Q12 as f32;
    let t = y as i32;
    (t + ((y - t as f32) * 2.0) as i32) as i16
}

/// Q12 to f32.
pub fn from_q12(v: i16) -> f32 {
    v as f32 / Q12 as f32
}

/// tanh(k / 64) in Q12 for k = -256..=256, i.e. over [-4, 4].
pub(crate) const TANH_TABLE: [i16; 257] = {
    // Computed at compile time with a rational approximation accurate to
    // 1e-7 on [-4, 4] (Lambert's continued fraction, 9 terms).
    let mut t = [0i16; 257];
    let mut k = 0;
    while k < 257 {
        let x = (k as f64 - 128.0) / 32.0;
        let x2 = x * x;
        let num = x * (135135.0 + x2 * (17325.0 + x2 * (378.0 + x2)));
        let den = 135135.0 + x2 * (62370.0 + x2 * (3150.0 + x2 * 28.0));
        let v = num / den;
        let v = if v > 1.0 {
            1.0
        } else if v < -1.0 {
            -1.0
        } else {
            v
        };
        let q = v * 4096.0;
        t[k] = (if q >= 0.0 { q + 0.5 } else { q - 0.5 }) as i16;
        k += 1;
    }
    t
};

/// The table [`tanh_q12`] interpolates, as the DSP kernels take it
/// ([`crate::mlp_dsp::requantise_tanh`], [`crate::mlp_dsp::layer_i16_i32`]).
pub fn tanh_table() -> &'static [i16; 257] {
    &TANH_TABLE
}

/// tanh of a Q12 value, in Q12, by table and linear interpolation.
pub fn tanh_q12(z: i32) -> i16 {
    // Table step: 4 / 128 = 1/32 of a unit = 128 in Q12.
    let zc = z.clamp(-4 * Q12, 4 * Q12 - 1);
    let s = zc + 4 * Q12; // 0 ..= 8 Q12 - 1
    let k = (s >> 7) as usize; // 0..=255
    let frac = s & 127;
    let a = TANH_TABLE[k] as i32;
    let b = TANH_TABLE[k + 1] as i32;
    (a + (((b - a) * frac) >> 7)) as i16
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::rng::Rng;
    use std::vec::Vec;

    /// `n` (sum, multiplier, bias) triples for the requantisation's tests:
    /// sums within and past i32 (to the i64 ends), multipliers from small
    /// to near i32's, biases of either sign.
    pub(crate) fn requantise_cases(seed: u64, n: usize) -> Vec<(i64, i32, i32)> {
        let mut rng = Rng::new(seed);
        (0..n)
            .map(|k| {
                let acc = match k % 4 {
                    0 => (rng.normal() * 3.0e8) as i64,
                    1 => (rng.normal() * 3.0e9) as i64,
                    2 => (rng.normal() * 1.0e4) as i64,
                    _ => (rng.normal() * 9.0e18) as i64,
                };
                let mult = match k % 3 {
                    0 => (rng.normal() * 3000.0) as i32,
                    1 => (rng.normal() * 3.0e6) as i32,
                    _ => (rng.normal() * 2.0e9) as i32,
                };
                (acc, mult, (rng.normal() * 20000.0) as i32)
            })
            .collect()
    }

    fn dense_bytes(rng: &mut Rng, n_in: usize, n_out: usize, scale: f32) -> Vec<u8> {
        (0..n_in * n_out + n_out)
            .flat_map(|_| (rng.normal() * scale).to_le_bytes())
            .collect()
    }

    /// Quantise an f32 layer (as the exporter does) for the agreement test.
    fn quantise(bytes: &[u8], n_in: usize, n_out: usize, bits: WeightBits) -> Vec<u8> {
        let w: Vec<f32> = (0..n_in * n_out).map(|i| f32_at(bytes, i)).collect();
        let b: Vec<f32> = (0..n_out)
            .map(|i| f32_at(bytes, n_in * n_out + i))
            .collect();
        let mut q = Vec::new();
        let mut mults = Vec::new();
        for o in 0..n_out {
            let row = &w[o * n_in..(o + 1) * n_in];
            let s = row.iter().fold(0.0f32, |m, v| m.max(v.abs())) / bits.max_level() as f32;
            for v in row {
                let l = libm::roundf(v / s) as i32;
                match bits {
                    WeightBits::I8 => q.push(l as i8 as u8),
                    WeightBits::I16 => q.extend((l as i16).to_le_bytes()),
                }
            }
            // acc is in Q12 * q units: z_q12 = acc * s.
            mults.extend(((s as f64 * (1u64 << 24) as f64).round() as i32).to_le_bytes());
        }
        q.extend(mults);
        for v in b {
            q.extend((libm::roundf(v * Q12 as f32) as i32).to_le_bytes());
        }
        q
    }

    /// [`to_q12`] is the clamp, `round_to_i32` and NaN to 0 it replaced,
    /// bit for bit: around every half step of Q12 in the clamp's range,
    /// the clamp's edges, signed zeros, infinities, NaNs and random bit
    /// patterns.
    #[test]
    fn to_q12_is_the_clamped_rounding() {
        let reference = |v: f32| -> i16 {
            let v = if v.is_nan() {
                0.0
            } else {
                v.clamp(-7.99, 7.99)
            };
            crate::float::round_to_i32(v * Q12 as f32) as i16
        };
        let mut vals = std::vec![
            0.0f32,
            -0.0,
            7.99,
            -7.99,
            8.0,
            -8.0,
            f32::INFINITY,
            f32::NEG_INFINITY,
            f32::NAN,
            -f32::NAN,
            f32::MIN_POSITIVE,
            1e-30,
            -1e-30,
            f32::MAX,
            f32::MIN,
        ];
        for k in -65456i32..=65456 {
            // Every half step of Q12 and its neighbours.
            let h = k as f32 / 8192.0;
            vals.extend([
                h,
                f32::from_bits(h.to_bits() + 1),
                f32::from_bits(h.to_bits().wrapping_sub(1)),
            ]);
        }
        let mut rng = Rng::new(61);
        for _ in 0..1_000_000 {
            vals.push(f32::from_bits(rng.next_u32()));
            vals.push(rng.uniform(-9.0, 9.0));
        }
        for v in vals {
            assert_eq!(to_q12(v), reference(v), "{v:e} ({:#x})", v.to_bits());
        }
    }

    #[test]
    fn tanh_table_is_accurate() {
        for k in -40000..40000 {
            let z = k;
            let exact = libm::tanhf(z as f32 / Q12 as f32);
            let got = from_q12(tanh_q12(z));
            assert!((exact - got).abs() < 1.2e-3, "z {z}: {got} vs {exact}");
        }
    }

    /// Mean and worst |f32 - fixed| over 200 random inputs, and the f32
    /// outputs' largest magnitude, for one random network at `bits`.
    fn agreement(bits: WeightBits) -> (f32, f32, f32) {
        let mut rng = Rng::new(5);
        let sizes = [(8usize, 64usize), (64, 64), (64, 2)];
        let f: Vec<Vec<u8>> = sizes
            .iter()
            .map(|&(i, o)| dense_bytes(&mut rng, i, o, 0.3))
            .collect();
        let q: Vec<Vec<u8>> = sizes
            .iter()
            .zip(&f)
            .map(|(&(i, o), b)| quantise(b, i, o, bits))
            .collect();
        let lf: Vec<Dense> = sizes
            .iter()
            .zip(&f)
            .map(|(&(i, o), b)| Dense::new(i, o, b).unwrap())
            .collect();
        let lq: Vec<DenseQ> = sizes
            .iter()
            .zip(&q)
            .map(|(&(i, o), b)| DenseQ::new(i, o, bits, b).unwrap())
            .collect();
        let mf = Mlp::new(&lf).unwrap();
        let mq = MlpQ::new(&lq).unwrap();
        let (mut worst, mut sum, mut scale) = (0.0f32, 0.0f32, 0.0f32);
        for _ in 0..200 {
            let x: Vec<f32> = (0..8).map(|_| rng.normal()).collect();
            let xq: Vec<i16> = x.iter().map(|&v| to_q12(v)).collect();
            let mut of = [0.0f32; 2];
            let mut oq = [0i16; 2];
            mf.forward(&x, &mut of).unwrap();
            mq.forward(&xq, &mut oq).unwrap();
            for k in 0..2 {
                let d = (of[k] - from_q12(oq[k])).abs();
                worst = worst.max(d);
                sum += d;
                scale = scale.max(of[k].abs());
            }
        }
        (sum / 400.0, worst, scale)
    }

    #[test]
    fn fixed_point_agrees_with_f32() {
        // int8 weights: about 1 % of the output range on average, a few %
        // at worst, for random (untrained) weights of this size.
        let (mean, worst, scale) = agreement(WeightBits::I8);
        assert!(
            mean < 0.01 * scale && worst < 0.05 * scale,
            "int8: mean {mean}, worst {worst}, range {scale}"
        );
        // int16 weights: what is left is the Q12 activations' rounding.
        let (mean16, worst16, scale16) = agreement(WeightBits::I16);
        assert!(
            mean16 < 0.002 * scale16 && worst16 < 0.01 * scale16 && mean16 < mean / 4.0,
            "int16: mean {mean16}, worst {worst16}, range {scale16} (int8 mean {mean})"
        );
    }

    #[test]
    fn int16_sums_agree_whatever_the_input_range() {
        // 21 inputs: two chunks of eight and a remainder of five.
        let mut rng = Rng::new(3);
        let w: Vec<u8> = (0..21)
            .flat_map(|_| ((rng.normal() * 9000.0) as i16).to_le_bytes())
            .collect();
        let mut bytes = w.clone();
        bytes.extend((1i32 << 24).to_le_bytes());
        bytes.extend(0i32.to_le_bytes());
        let l = DenseQ::new(21, 1, WeightBits::I16, &bytes).unwrap();
        // Within [-1, 1] (the i32-chunked sums), then past it (i64 only).
        for scale in [0.3f32, 3.0] {
            let x: Vec<i16> = (0..21)
                .map(|_| to_q12((rng.normal() * scale).clamp(-1.0, 8.0)))
                .collect();
            let want = dot_i16_i64(&w, &x).clamp(i16::MIN as i64, i16::MAX as i64) as i16;
            let mut y = [0i16; 1];
            l.apply(&x, &mut y, false);
            assert_eq!(y[0], want, "input scale {scale}");
        }
    }

    /// The blocked i32 kernel is the i64 sum exactly, at the extremes of
    /// its range too (every product +-32767 * 4096, blocks of one sign),
    /// for lengths with and without a tail; a layer holding a -32768
    /// weight (whose sixteen products could reach 2^31) keeps the i64 sums
    /// and still agrees.
    #[test]
    fn blocked_int16_sums_are_the_i64_sums_bit_for_bit() {
        let mut rng = Rng::new(17);
        for n in [1usize, 15, 16, 17, 33, 64, 255, 256, 512] {
            for case in 0..6 {
                let w: Vec<i16> = (0..n)
                    .map(|_| match case {
                        0 => i16::MAX,
                        1 => -i16::MAX,
                        _ => (rng.normal() * 12000.0).clamp(-32767.0, 32767.0) as i16,
                    })
                    .collect();
                let x: Vec<i16> = (0..n)
                    .map(|_| match case {
                        0 | 1 => Q12 as i16,
                        2 => -(Q12 as i16),
                        _ => (rng.normal() * 3000.0).clamp(-4096.0, 4096.0) as i16,
                    })
                    .collect();
                let wb: Vec<u8> = w.iter().flat_map(|v| v.to_le_bytes()).collect();
                assert_eq!(
                    dot_i16_blocks(&wb, &x),
                    dot_i16_i64(&wb, &x),
                    "n {n} case {case}"
                );
                // Unequal lengths: over the shorter.
                assert_eq!(
                    dot_i16_blocks(&wb[..2 * (n / 2)], &x),
                    dot_i16_i64(&wb[..2 * (n / 2)], &x)
                );
            }
        }
        // Sixteen products of (-32768) * (-4096) are 2^31: past i32.
        let mut bytes: Vec<u8> = (0..16).flat_map(|_| i16::MIN.to_le_bytes()).collect();
        bytes.extend((1i32 << 24).to_le_bytes());
        bytes.extend(0i32.to_le_bytes());
        let l = DenseQ::new(16, 1, WeightBits::I16, &bytes).unwrap();
        assert!(l.full_range);
        let x = [-(Q12 as i16); 16];
        assert_eq!(l.dot(&bytes[..32], &x, true), 1i64 << 31);
    }

    /// The DSP requantisation loop's algorithm is `requantise` with tanh,
    /// bit for bit, wherever it goes (and stops where it cannot).
    #[test]
    fn the_requantisation_loop_is_requantise_bit_for_bit() {
        let mut cases = requantise_cases(29, 20000);
        for acc in [
            0,
            1,
            -1,
            i32::MAX as i64,
            i32::MIN as i64,
            i64::MAX,
            i64::MIN,
        ] {
            for mult in [0, 1, -1, i32::MAX, i32::MIN, 1 << 24] {
                for bias in [0, i32::MAX, i32::MIN, -16384, 16383] {
                    cases.push((acc, mult, bias));
                }
            }
        }
        let acc: Vec<i64> = cases.iter().map(|c| c.0).collect();
        let mult: Vec<[u8; 4]> = cases.iter().map(|c| c.1.to_le_bytes()).collect();
        let bias: Vec<[u8; 4]> = cases.iter().map(|c| c.2.to_le_bytes()).collect();
        let want: Vec<i16> = cases
            .iter()
            .map(|&(a, m, b)| requantise(a, m, b, true))
            .collect();
        let mut got = vec![0i16; cases.len()];
        let (mut k, mut stops) = (0, 0);
        while k < cases.len() {
            k += crate::mlp_dsp::requantise_tanh_model(
                &acc[k..],
                &mult[k..],
                &bias[k..],
                &mut got[k..],
                &TANH_TABLE,
            );
            if k < cases.len() {
                // Where it stopped, it had to: a sum past i32 or a
                // product past (i32 << 24).
                let (a, m) = (acc[k], i32::from_le_bytes(mult[k]) as i64);
                let fits = i32::try_from(a).is_ok() && i32::try_from((a * m) >> 24).is_ok();
                assert!(!fits, "stopped at {a} * {m}");
                got[k] = requantise(
                    acc[k],
                    i32::from_le_bytes(mult[k]),
                    i32::from_le_bytes(bias[k]),
                    true,
                );
                k += 1;
                stops += 1;
            }
        }
        assert_eq!(got, want);
        assert!(stops > 100 && stops < cases.len() / 2, "{stops} stops");
        // Through a layer too (the firmware's path on a chip).
        let mut y = vec![0i16; cases.len()];
        requantise_block::<true>(&acc, &mult, &bias, &mut y);
        assert_eq!(y, want);
    }

    /// A whole int16 layer, one row and batches, is the portable loop's
    /// (each channel requantised from its i64 sum), bit for bit, whichever
    /// kernel this CPU runs (on x86_64 with AVX2, [`crate::mlp_x86`]).
    #[test]
    fn int16_layers_are_the_portable_loop_bit_for_bit() {
        let mut rng = Rng::new(41);
        for (n_in, n_out) in [(256usize, 256usize), (256, 2), (37, 13), (64, 1)] {
            let f = dense_bytes(&mut rng, n_in, n_out, 0.3);
            let q = quantise(&f, n_in, n_out, WeightBits::I16);
            let l = DenseQ::new(n_in, n_out, WeightBits::I16, &q).unwrap();
            for rows in 1..=MAX_BATCH {
                let x: Vec<i16> = (0..rows * n_in)
                    .map(|_| to_q12((rng.normal() * 0.6).clamp(-1.0, 1.0)))
                    .collect();
                let mut want = vec![0i16; rows * n_out];
                for (xr, yr) in x.chunks_exact(n_in).zip(want.chunks_exact_mut(n_out)) {
                    for (o, (row, (m, b))) in q
                        .chunks_exact(2 * n_in)
                        .zip(l.channels())
                        .take(n_out)
                        .enumerate()
                    {
                        yr[o] = requantise(dot_i16_i64(row, xr), m, b, true);
                    }
                }
                let mut got = vec![0i16; rows * n_out];
                l.apply_batch(&x, &mut got, rows, true);
                assert_eq!(got, want, "{n_in}x{n_out} rows {rows}");
                let mut one = vec![0i16; n_out];
                l.apply(&x[..n_in], &mut one, true);
                assert_eq!(one[..], want[..n_out], "{n_in}x{n_out} one row");
            }
        }
    }

    /// Whole int16 networks (the robots' shapes and odd ones, widths 2 to
    /// 512), every batch size, inputs far past [-1, 1] and at the int16
    /// extremes (the first layer's), multipliers and biases that saturate
    /// or leave the vector form's range (its scalar lanes): on x86_64 with
    /// AVX2 (the packed first layer, the fused hidden layers), output for
    /// output the networks built and run with those kernels switched off.
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn int16_networks_are_the_portable_kernels_bit_for_bit() {
        use crate::mlp_x86::{avx2, portable};
        let mut rng = Rng::new(43);
        for sizes in [
            &[(10usize, 256usize), (256, 256), (256, 2)][..],
            &[(18, 256), (256, 256), (256, 256), (256, 4)],
            &[(6, 64), (64, 64), (64, 2)],
            &[(7, 37), (37, 13), (13, 3)],
            &[(3, 512), (512, 9), (9, 2)],
            &[(64, 64), (64, 2)],
            &[(2, 2), (2, 1)],
        ] {
            let q: Vec<Vec<u8>> = sizes
                .iter()
                .map(|&(i, o)| {
                    let f = dense_bytes(&mut rng, i, o, 0.3);
                    let mut q = quantise(&f, i, o, WeightBits::I16);
                    // A few channels' multipliers and biases at extremes.
                    let words = i * o * 2;
                    for k in (0..o).step_by(7) {
                        let m = [i32::MAX, -(1 << 30), 1 << 28][k % 3];
                        q[words + 4 * k..words + 4 * k + 4].copy_from_slice(&m.to_le_bytes());
                        let b = [i32::MAX, i32::MIN, 40000][k % 3];
                        let at = words + 4 * o + 4 * k;
                        q[at..at + 4].copy_from_slice(&b.to_le_bytes());
                    }
                    q
                })
                .collect();
            let layers = || -> Vec<DenseQ> {
                sizes
                    .iter()
                    .zip(&q)
                    .map(|(&(i, o), b)| DenseQ::new(i, o, WeightBits::I16, b).unwrap())
                    .collect()
            };
            let fast = MlpQ::new(&layers()).unwrap();
            assert_eq!(fast.first.is_packed(), avx2(), "{sizes:?}");
            let slow = portable(|| MlpQ::new(&layers()).unwrap());
            assert!(!slow.first.is_packed());
            let (n_in, n_out) = (fast.inputs(), fast.outputs());
            for rows in 1..=MAX_BATCH {
                let x: Vec<i16> = (0..rows * n_in)
                    .map(|k| match k % 11 {
                        0 => i16::MAX,
                        1 => i16::MIN,
                        _ => to_q12(3.0 * rng.normal()),
                    })
                    .collect();
                let mut got = vec![0i16; rows * n_out];
                fast.forward_batch(&x, rows, &mut got).unwrap();
                let mut want = vec![0i16; rows * n_out];
                portable(|| slow.forward_batch(&x, rows, &mut want)).unwrap();
                assert_eq!(got, want, "{sizes:?} rows {rows}");
                for r in 0..rows {
                    let (xr, wr) = (
                        &x[r * n_in..(r + 1) * n_in],
                        &want[r * n_out..(r + 1) * n_out],
                    );
                    let mut one = vec![0i16; n_out];
                    fast.forward(xr, &mut one).unwrap();
                    assert_eq!(one, wr, "{sizes:?} row {r} of {rows}");
                    portable(|| slow.forward(xr, &mut one)).unwrap();
                    assert_eq!(one, wr, "{sizes:?} row {r} of {rows}, portable");
                }
            }
        }
    }

    /// The shipped int16 models take the AVX2 kernels' fast forms: the
    /// first layer interleaved, every hidden layer's lanes holding whole
    /// rows (the policies and their cost-to-go networks).
    #[test]
    #[cfg(target_arch = "x86_64")]
    fn the_shipped_models_take_the_fast_kernels() {
        use crate::robot::{Dubins, Quadrotor, Trailer};
        #[repr(C, align(4))]
        struct Blob<T: ?Sized>(T);
        static TRAILER: &Blob<[u8]> = &Blob(*include_bytes!("../../models/trailer.s3f"));
        static CAR: &Blob<[u8]> = &Blob(*include_bytes!("../../models/dubins.s3f"));
        static CAR_PLAN: &Blob<[u8]> = &Blob(*include_bytes!("../../models/dubins-plan.s3f"));
        static QUAD: &Blob<[u8]> = &Blob(*include_bytes!("../../models/quadrotor.s3f"));
        if !crate::mlp_x86::avx2() {
            return;
        }
        let models = [
            crate::policy::load_model::<Trailer, 5, 2>(&TRAILER.0).unwrap(),
            crate::policy::load_model::<Dubins, 4, 2>(&CAR.0).unwrap(),
            crate::policy::load_model::<Dubins, 4, 2>(&CAR_PLAN.0).unwrap(),
            crate::policy::load_model::<Quadrotor, 12, 4>(&QUAD.0).unwrap(),
        ];
        for m in &models {
            assert_eq!(m.header.q_bits, 16, "{}", m.header.robot);
            let cost = m.cost.as_ref().map(|c| &c.mlp_q);
            for net in core::iter::once(&m.mlp_q).chain(cost) {
                assert!(net.first.is_packed(), "{}", m.header.robot);
                let hidden = &net.layers[1..net.layers.len() - 1];
                assert!(hidden.iter().all(|l| l.lanes_fit), "{}", m.header.robot);
            }
        }
    }

    /// The whole-layer i32 kernel ([`crate::mlp_dsp::layer_i16_i32`], its
    /// algorithm on the host) is `requantise` of the exact sums, bit for
    /// bit, for activations within the layer's `x_limit`; layers of many
    /// shapes (the car's six inputs, multiples of eight, odd row counts),
    /// tanh and linear, weights up to full scale so that the limit is
    /// sometimes below one in Q12 and the network's own path must take the
    /// exact one.
    #[test]
    fn the_i32_layer_kernel_is_requantise_within_its_limit() {
        use crate::mlp_dsp::{layer_i16_i32, layer_i16_i32_model};
        let mut rng = Rng::new(59);
        let mut tight = 0;
        for (n_in, n_out) in [
            (6usize, 32usize),
            (32, 32),
            (32, 2),
            (6, 7),
            (16, 5),
            (24, 9),
            (37, 13),
            (64, 4),
            (1, 3),
        ] {
            for scale in [0.3f32, 3.0, 40.0] {
                let f = dense_bytes(&mut rng, n_in, n_out, scale);
                let q = quantise(&f, n_in, n_out, WeightBits::I16);
                let l = DenseQ::new(n_in, n_out, WeightBits::I16, &q).unwrap();
                let limit = l.x_limit.min(i16::MAX as u32 + 1);
                if limit < Q12 as u32 {
                    tight += 1;
                }
                let (m, _) = l.mult.as_chunks::<4>();
                let (b, _) = l.bias.as_chunks::<4>();
                for round in 0..20 {
                    // Activations at the limit's edge and inside it.
                    let x: Vec<i16> = (0..n_in)
                        .map(|k| {
                            let v = if round % 2 == 0 && k % 3 == 0 {
                                limit as f32
                            } else {
                                rng.uniform(-1.0, 1.0) * limit as f32
                            };
                            let v = if rng.uniform(0.0, 1.0) < 0.5 { -v } else { v };
                            // Within the limit, and within i16 (-32768 only
                            // where the limit allows it).
                            let lo = -(limit.min(32768) as f32);
                            v.clamp(lo, limit.min(32767) as f32) as i16
                        })
                        .collect();
                    for tanh in [true, false] {
                        let want: Vec<i16> = q
                            .chunks_exact(2 * n_in)
                            .zip(l.channels())
                            .map(|(row, (mm, bb))| requantise(dot_i16_i64(row, &x), mm, bb, tanh))
                            .collect();
                        let mut got = vec![0i16; n_out];
                        layer_i16_i32_model(&q, n_in, &x, m, b, &mut got, tanh, &TANH_TABLE);
                        assert_eq!(got, want, "{n_in}x{n_out} scale {scale} tanh {tanh}: model");
                        let mut got = vec![0i16; n_out];
                        layer_i16_i32(&q, n_in, &x, m, b, &mut got, tanh, &TANH_TABLE);
                        assert_eq!(got, want, "{n_in}x{n_out} scale {scale} tanh {tanh}");
                        // And the layer itself, whichever path it takes.
                        let mut got = vec![0i16; n_out];
                        l.apply(&x, &mut got, tanh);
                        assert_eq!(got, want, "{n_in}x{n_out} scale {scale} tanh {tanh}: layer");
                    }
                }
            }
        }
        assert!(tight > 0, "no layer had a limit below one");
        // The limit itself: one row of 2 x 32767 with multiplier 2^24
        // keeps its sum in i32 up to (2^31 - 1) / 65534 and its scaled sum
        // in 55 bits up to (2^55 - 1) / (65534 * 2^24).
        let mut bytes = Vec::new();
        bytes.extend(i16::MAX.to_le_bytes());
        bytes.extend(i16::MIN.to_le_bytes());
        bytes.extend((1i32 << 24).to_le_bytes());
        bytes.extend(0i32.to_le_bytes());
        let l = DenseQ::new(2, 1, WeightBits::I16, &bytes).unwrap();
        let sum = ((1u64 << 31) - 1) / 65535;
        let scaled = ((1u64 << 55) - 1) / (65535 << 24);
        assert_eq!(l.x_limit as u64, sum.min(scaled));
    }

    /// The six-input kernel for any activations ([`crate::mlp_dsp::layer6_tanh_i64`],
    /// its algorithm on the host) stops exactly where `requantise` would
    /// leave its fast path, and with the exact path for that channel, as
    /// the layer runs it past its limit, gives `requantise` of the exact
    /// sums bit for bit: weights and activations up to full scale, huge
    /// multipliers.
    #[test]
    fn the_six_input_kernel_is_requantise_for_any_input() {
        use crate::mlp_dsp::layer6_tanh_i64;
        let mut rng = Rng::new(67);
        let (mut stops, mut within) = (0, 0);
        for round in 0..400 {
            let n_out = 1 + round % 9;
            let full = round % 3 == 0;
            let mut q = Vec::new();
            for _ in 0..6 * n_out {
                let v = if full {
                    rng.uniform(-32768.0, 32767.0)
                } else {
                    rng.normal() * 3000.0
                };
                q.extend((v.clamp(-32768.0, 32767.0) as i16).to_le_bytes());
            }
            for _ in 0..n_out {
                let m = if round % 4 == 0 {
                    rng.uniform(-2.0e9, 2.0e9)
                } else {
                    rng.uniform(1e5, 3e7)
                };
                q.extend((m as i32).to_le_bytes());
            }
            for _ in 0..n_out {
                q.extend(((rng.normal() * 3000.0) as i32).to_le_bytes());
            }
            let l = DenseQ::new(6, n_out, WeightBits::I16, &q).unwrap();
            let (m, _) = l.mult.as_chunks::<4>();
            let (b, _) = l.bias.as_chunks::<4>();
            let x: Vec<i16> = (0..6)
                .map(|_| rng.uniform(-32768.0, 32767.0).clamp(-32768.0, 32767.0) as i16)
                .collect();
            let want: Vec<i16> = q
                .chunks_exact(12)
                .take(n_out)
                .zip(l.channels())
                .map(|(row, (mm, bb))| requantise(dot_i16_i64(row, &x), mm, bb, true))
                .collect();
            let mut got = vec![0i16; n_out];
            let mut k = 0;
            while k < n_out {
                k += layer6_tanh_i64(
                    &q[12 * k..],
                    &x,
                    &m[k..],
                    &b[k..],
                    &mut got[k..],
                    &TANH_TABLE,
                );
                if k < n_out {
                    let (mm, bb) = (i32::from_le_bytes(m[k]), i32::from_le_bytes(b[k]));
                    got[k] = requantise(dot_i16_i64(&q[12 * k..12 * k + 12], &x), mm, bb, true);
                    k += 1;
                    stops += 1;
                }
            }
            assert_eq!(got, want, "round {round}");
            // Within the layer's limit, the i32 loop, which checks it.
            let mut fast = vec![7i16; n_out];
            let limit = l.x_limit().min(i16::MAX as u32);
            let inside = x.iter().all(|v| v.unsigned_abs() as u32 <= limit);
            let ran =
                crate::mlp_dsp::layer6_tanh_within(&q, &x, m, b, &mut fast, &TANH_TABLE, limit);
            assert_eq!(ran, inside, "round {round}");
            if ran {
                assert_eq!(fast, want, "round {round}: within the limit");
                within += 1;
            } else {
                assert!(fast.iter().all(|&v| v == 7), "round {round}: touched");
            }
        }
        assert!(stops > 0, "no channel left the fast path");
        assert!(within > 0, "no activations within a limit");
    }

    /// The car's planning student, which the firmware flashes: its hidden
    /// and output layers take the DSP path's whole-layer kernel for any
    /// tanh outputs (a limit of at least one in Q12), its first layer for
    /// inputs within 13 708 (3.35 in Q12; beyond, the exact i64 path).
    #[test]
    fn the_car_students_layers_fit_the_i32_kernel() {
        use crate::robot::Dubins;
        #[repr(C, align(4))]
        struct Blob<T: ?Sized>(T);
        static CAR_PLAN: &Blob<[u8]> = &Blob(*include_bytes!("../../models/dubins-plan-fixed.s3f"));
        let m = crate::policy::load_model::<Dubins, 4, 2>(&CAR_PLAN.0).unwrap();
        let layers = &m.mlp_q.layers;
        std::println!(
            "dubins-plan-fixed x_limit: {:?}",
            layers.iter().map(|l| l.x_limit).collect::<Vec<_>>()
        );
        assert_eq!(layers[0].x_limit, 13_708);
        assert!(layers[1..].iter().all(|l| l.x_limit >= Q12 as u32));
    }

    #[test]
    fn saturates_instead_of_wrapping() {
        // Weights at full scale, a huge multiplier and bias: the output
        // saturates at the Q12 range's end rather than wrapping negative.
        let mut bytes = vec![0x7fu8; 4 * 2];
        bytes.extend(i32::MAX.to_le_bytes());
        bytes.extend(i32::MAX.to_le_bytes());
        let l = DenseQ::new(4, 1, WeightBits::I16, &bytes).unwrap();
        let mut y = [0i16; 1];
        l.apply(&[i16::MAX; 4], &mut y, false);
        assert_eq!(y[0], i16::MAX);
        l.apply(&[i16::MAX; 4], &mut y, true);
        assert!(y[0] > Q12 as i16 - 8, "tanh of a saturated sum: {}", y[0]);
    }

    #[test]
    fn aligned_and_unaligned_weights_agree() {
        let mut rng = Rng::new(9);
        let bytes = dense_bytes(&mut rng, 13, 5, 0.4);
        // A u32 buffer is 4-aligned; one byte in is not.
        let words: Vec<u32> = vec![0; bytes.len() / 4 + 1];
        let mut store: Vec<u8> = bytemuck::cast_slice(&words).to_vec();
        let base = store.as_ptr() as usize % 4;
        let at = (4 - base) % 4;
        store.resize(bytes.len() + 8, 0);
        store[at..at + bytes.len()].copy_from_slice(&bytes);
        let mut other = store.clone();
        other.copy_within(at..at + bytes.len(), at + 1);
        let base2 = other.as_ptr() as usize % 4;
        let at2 = (4 - base2) % 4 + 1;
        other[at2..at2 + bytes.len()].copy_from_slice(&bytes);
        let a = Dense::new(13, 5, &store[at..at + bytes.len()]).unwrap();
        let b = Dense::new(13, 5, &other[at2..at2 + bytes.len()]).unwrap();
        assert!(a.aligned.is_some() && b.aligned.is_none());
        let x: Vec<f32> = (0..13).map(|_| rng.normal()).collect();
        let (mut ya, mut yb) = ([0.0f32; 5], [0.0f32; 5]);
        a.apply(&x, &mut ya, true);
        b.apply(&x, &mut yb, true);
        assert_eq!(ya, yb);
    }

    /// Each row of a batched pass is the single pass's, bit for bit: f32
    /// (aligned, and unaligned bytes) and fixed point (int8 and int16),
    /// random networks with widths that leave tails, every batch size.
    #[test]
    fn batched_rows_are_single_passes_bit_for_bit() {
        let mut rng = Rng::new(21);
        for sizes in [
            [(6usize, 64usize), (64, 64), (64, 2)],
            [(18, 37), (37, 13), (13, 4)],
            [(10, 256), (256, 256), (256, 2)],
        ] {
            let f: Vec<Vec<u8>> = sizes
                .iter()
                .map(|&(i, o)| dense_bytes(&mut rng, i, o, 0.3))
                .collect();
            // One byte in: the weights cannot be read in place.
            let shifted: Vec<Vec<u8>> = f
                .iter()
                .map(|b| {
                    let mut v = vec![0u8];
                    v.extend(b);
                    v
                })
                .collect();
            let lf: Vec<Dense> = sizes
                .iter()
                .zip(&f)
                .map(|(&(i, o), b)| Dense::new(i, o, b).unwrap())
                .collect();
            let lu: Vec<Dense> = sizes
                .iter()
                .zip(&shifted)
                .map(|(&(i, o), b)| Dense::new(i, o, &b[1..]).unwrap())
                .collect();
            assert!(
                lf.iter().all(|l| l.aligned.is_some()) && lu.iter().all(|l| l.aligned.is_none())
            );
            let n_in = sizes[0].0;
            let n_out = sizes[2].1;
            let unaligned = Mlp::new(&lu).unwrap();
            for mlp in [Mlp::new(&lf).unwrap(), Mlp::new(&lu).unwrap()] {
                for rows in 0..=MAX_BATCH {
                    let x: Vec<f32> = (0..rows * n_in).map(|_| 2.0 * rng.normal()).collect();
                    let mut got = vec![0.0f32; rows * n_out];
                    mlp.forward_batch(&x, rows, &mut got).unwrap();
                    // And the weights read in place agree with the bytes
                    // decoded one by one (the reference loop).
                    let mut reference = vec![0.0f32; rows * n_out];
                    unaligned.forward_batch(&x, rows, &mut reference).unwrap();
                    assert!(got
                        .iter()
                        .zip(&reference)
                        .all(|(a, b)| a.to_bits() == b.to_bits()));
                    for r in 0..rows {
                        let mut want = vec![0.0f32; n_out];
                        mlp.forward(&x[r * n_in..(r + 1) * n_in], &mut want)
                            .unwrap();
                        let g = &got[r * n_out..(r + 1) * n_out];
                        assert!(
                            g.iter().zip(&want).all(|(a, b)| a.to_bits() == b.to_bits()),
                            "f32 rows {rows} row {r}: {g:?} vs {want:?}"
                        );
                    }
                }
            }
            for bits in [WeightBits::I8, WeightBits::I16] {
                let q: Vec<Vec<u8>> = sizes
                    .iter()
                    .zip(&f)
                    .map(|(&(i, o), b)| quantise(b, i, o, bits))
                    .collect();
                let lq: Vec<DenseQ> = sizes
                    .iter()
                    .zip(&q)
                    .map(|(&(i, o), b)| DenseQ::new(i, o, bits, b).unwrap())
                    .collect();
                let mq = MlpQ::new(&lq).unwrap();
                for rows in 0..=MAX_BATCH {
                    // Inputs past [-1, 1] too (the i64-only sums).
                    let x: Vec<i16> = (0..rows * n_in)
                        .map(|_| to_q12(3.0 * rng.normal()))
                        .collect();
                    let mut got = vec![0i16; rows * n_out];
                    mq.forward_batch(&x, rows, &mut got).unwrap();
                    for r in 0..rows {
                        let mut want = vec![0i16; n_out];
                        mq.forward(&x[r * n_in..(r + 1) * n_in], &mut want).unwrap();
                        assert_eq!(
                            &got[r * n_out..(r + 1) * n_out],
                            &want[..],
                            "{bits:?} rows {rows} row {r}"
                        );
                    }
                }
            }
        }
        // Wrong lengths and too many rows are refused.
        let b = dense_bytes(&mut rng, 3, 2, 0.3);
        let m = Mlp::new(&[Dense::new(3, 2, &b).unwrap()]).unwrap();
        assert!(m.forward_batch(&[0.0; 5], 2, &mut [0.0; 4]).is_err());
        assert!(m.forward_batch(&[0.0; 6], 2, &mut [0.0; 3]).is_err());
        let big = [0.0; 3 * (MAX_BATCH + 1)];
        assert!(m
            .forward_batch(&big, MAX_BATCH + 1, &mut [0.0; 2 * (MAX_BATCH + 1)])
            .is_err());
    }

    #[test]
    fn bad_shapes_are_refused() {
        assert!(Dense::new(3, 2, &[0; 10]).is_err());
        assert!(DenseQ::new(3, 2, WeightBits::I8, &[0; 10]).is_err());
        assert!(DenseQ::new(3, 2, WeightBits::I16, &[0; 22]).is_err());
        let a = [0u8; Dense::byte_len(3, 4)];
        let b = [0u8; Dense::byte_len(5, 2)];
        let l = [Dense::new(3, 4, &a).unwrap(), Dense::new(5, 2, &b).unwrap()];
        assert!(Mlp::new(&l).is_err());
        let m = Mlp::new(&l[..1]).unwrap();
        assert!(m.forward(&[0.0; 2], &mut [0.0; 4]).is_err());
    }
}
