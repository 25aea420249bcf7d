//! Model blobs: the single source of a trained policy's numbers (weights,
//! normalisation, rollout settings), flashed as bytes and loaded without
//! allocating: every slice borrows from the blob.
//!
//! Layout (little-endian):
//! ```text
//! magic "S3FM" | version u16 | body length u32 | crc32(body) u32 | body
//! ```
//! where the body is a `postcard` encoding of [`ModelHeader`]. The f32
//! weights are [`crate::mlp::Dense`] layers back to back; the fixed-point
//! weights are [`crate::mlp::DenseQ`] layers back to back, their weight
//! width ([`crate::mlp::WeightBits`]) given by `q_bits`.
//!
//! Version 3 added `q_bits` (version 2 blobs were all int8); `s3f
//! requantize` on the host rewrites an older blob from its f32 weights.
//! An empty f32 section is a fixed-point-only blob (`s3f strip`): for an MCU
//! without an FPU it carries only what that MCU runs, about a third of the
//! bytes at int16.
//!
//! Version 4 may follow the header with a second section in the same body:
//! a postcard [`CostHeader`], the learned cost-to-go network T̂ (estimated
//! minimum time between two states, for the planner's NearTo and NearFrom;
//! see [`crate::cost`]). Without one the body is a version-3 body; a
//! version-3 blob still loads, with no estimate.

use crate::mlp::{Dense, DenseQ, Mlp, MlpQ, WeightBits, MAX_INPUTS, MAX_LAYERS};
use core::fmt;
use serde::{Deserialize, Serialize};

/// First bytes of every model blob.
pub const MAGIC: [u8; 4] = *b"S3FM";
/// The blob format this crate writes (and reads).
pub const FORMAT_VERSION: u16 = 4;
/// The oldest blob format this crate still reads (no cost-to-go section).
pub const OLDEST_READABLE: u16 = 3;
/// Outputs of a cost-to-go network: the normalised log of the time, and
/// the logit of "this steering cannot connect the two states".
pub const COST_OUTPUTS: usize = 2;
const PREFIX: usize = 4 + 2 + 4 + 4;

/// Everything a trained policy is made of.
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct ModelHeader<'a> {
    /// Robot name (`dubins`, `trailer`, `quadrotor`).
    #[serde(borrow)]
    pub robot: &'a str,
    /// Layer widths from the input to the output, e.g. `[14, 256, 256, 2]`.
    pub widths: heapless::Vec<u16, 8>,
    /// Input encoding identifier (see the training code's documentation).
    pub encoding: u8,
    /// Per-input offset subtracted before scaling.
    pub input_mean: heapless::Vec<f32, MAX_INPUTS>,
    /// Per-input factor applied after the offset.
    pub input_scale: heapless::Vec<f32, MAX_INPUTS>,
    /// Seconds per policy step.
    pub tau: f32,
    /// RK4 sub-steps per policy step.
    pub substeps: u16,
    /// Rollout length n.
    pub steps: u16,
    /// Reward weight alpha.
    pub alpha: f32,
    /// Reward bonus beta.
    pub beta: f32,
    /// Reward bonus radius mu.
    pub mu: f32,
    /// Bits per fixed-point weight (8 or 16).
    pub q_bits: u8,
    /// Zero bytes that put the f32 weights at a multiple of 4 from the
    /// blob's start, so a 4-aligned blob is read as `&[f32]` in place.
    /// [`encode`] sets it; whatever is given is ignored.
    #[serde(borrow)]
    pub align: &'a [u8],
    /// f32 layers, back to back.
    #[serde(borrow)]
    pub f32_weights: &'a [u8],
    /// Fixed-point layers, back to back.
    #[serde(borrow)]
    pub q_weights: &'a [u8],
}

impl ModelHeader<'_> {
    /// The integration the model was trained with (one policy step).
    pub fn propagator(&self) -> crate::integrate::Propagator {
        crate::integrate::Propagator {
            tau: self.tau,
            substeps: self.substeps,
        }
    }

    /// The rollout settings stored with the model.
    pub fn steer_settings(&self) -> crate::steer::SteerSettings {
        crate::steer::SteerSettings {
            steps: self.steps,
            alpha: self.alpha,
            beta: self.beta,
            mu: self.mu,
            ..Default::default()
        }
    }
}

/// The cost-to-go section (format 4): a tanh MLP over the same kind of
/// input encoding as the policy, with two outputs ([`COST_OUTPUTS`]):
/// `y0`, the log of the time normalised as `ln t = log_time_mean +
/// log_time_scale * y0`, and `y1`, the logit of "unreachable".
#[derive(Serialize, Deserialize, Debug, Clone, PartialEq)]
pub struct CostHeader<'a> {
    /// Layer widths from the input to the output, e.g. `[6, 64, 64, 2]`.
    pub widths: heapless::Vec<u16, 8>,
    /// Input encoding identifier (as [`ModelHeader::encoding`]).
    pub encoding: u8,
    /// Per-input offset subtracted before scaling.
    pub input_mean: heapless::Vec<f32, MAX_INPUTS>,
    /// Per-input factor applied after the offset.
    pub input_scale: heapless::Vec<f32, MAX_INPUTS>,
    /// Offset of the log time (ln s).
    pub log_time_mean: f32,
    /// Factor of the log time.
    pub log_time_scale: f32,
    /// The longest time the network was trained on, seconds: estimates are
    /// clamped to it (beyond it the network extrapolates).
    pub max_time: f32,
    /// Bits per fixed-point weight (8 or 16).
    pub q_bits: u8,
    /// Padding that 4-aligns the f32 weights (set by [`encode_with`]).
    #[serde(borrow)]
    pub align: &'a [u8],
    /// f32 layers, back to back (empty: fixed-point only).
    #[serde(borrow)]
    pub f32_weights: &'a [u8],
    /// Fixed-point layers, back to back.
    #[serde(borrow)]
    pub q_weights: &'a [u8],
}

/// Why a blob was refused. Each failure has its own variant.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ModelError {
    /// Shorter than its prefix or than the length it declares.
    Truncated,
    /// Not a model blob.
    BadMagic,
    /// Written in another format version.
    UnsupportedVersion(u16),
    /// The checksum does not match: corrupted.
    Corrupted,
    /// The body does not decode, or its sections are inconsistent.
    Malformed,
    /// A model for another robot.
    WrongRobot,
    /// Input or output sizes differ from what the caller needs.
    WrongSizes,
    /// The output buffer is too small to encode into.
    BufferTooSmall,
    /// An input encoding this build does not know (for this robot).
    UnknownEncoding(u8),
    /// A fixed-point weight width this build does not know.
    UnknownQuantisation(u8),
    /// The step tau is not finite and positive, or the horizon `steps x
    /// tau` overflows f32.
    InvalidTau,
    /// Zero RK4 sub-steps per policy step.
    InvalidSubsteps,
    /// A stored steering setting is out of range (the setting's name).
    InvalidSteering(&'static str),
    /// An input's normalisation offset is not finite, or its scale is not
    /// finite and positive (the input's index).
    InvalidNormalisation(u8),
    /// The cost-to-go section does not decode, its layers do not add up,
    /// or bytes follow it.
    MalformedCost,
    /// The cost-to-go network's input or output sizes do not fit the robot
    /// (or its output count is not [`COST_OUTPUTS`]).
    CostWrongSizes,
    /// The cost-to-go section's normalisation (an input's offset or scale,
    /// the log-time offset or scale, or the time bound) is not finite, or a
    /// scale or the bound is not positive.
    InvalidCostNormalisation,
}

impl fmt::Display for ModelError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ModelError::Truncated => write!(f, "model blob is truncated"),
            ModelError::BadMagic => write!(f, "not an s3f model blob (bad magic)"),
            ModelError::UnsupportedVersion(v) => {
                write!(
                    f,
                    "model format version {v} is not supported (this build reads {FORMAT_VERSION})"
                )
            }
            ModelError::Corrupted => write!(f, "model blob checksum mismatch (corrupted)"),
            ModelError::Malformed => write!(f, "model blob body is malformed"),
            ModelError::WrongRobot => write!(f, "model is for another robot"),
            ModelError::WrongSizes => write!(f, "model input/output sizes do not match"),
            ModelError::BufferTooSmall => write!(f, "buffer too small for the model blob"),
            ModelError::UnknownEncoding(e) => {
                write!(f, "model input encoding {e} is unknown for this robot")
            }
            ModelError::UnknownQuantisation(b) => {
                write!(
                    f,
                    "model fixed-point weights of {b} bits are unknown (8 or 16)"
                )
            }
            ModelError::InvalidTau => write!(
                f,
                "model step tau is not a positive finite number of seconds (or its horizon overflows)"
            ),
            ModelError::InvalidSubsteps => write!(f, "model has zero RK4 sub-steps per step"),
            ModelError::InvalidSteering(name) => {
                write!(f, "model steering setting `{name}` is out of range")
            }
            ModelError::InvalidNormalisation(i) => write!(
                f,
                "model normalisation of input {i} is not finite (or its scale is not positive)"
            ),
            ModelError::MalformedCost => write!(f, "model cost-to-go section is malformed"),
            ModelError::CostWrongSizes => {
                write!(f, "model cost-to-go network sizes do not match the robot")
            }
            ModelError::InvalidCostNormalisation => write!(
                f,
                "model cost-to-go normalisation is not finite (or a scale is not positive)"
            ),
        }
    }
}

impl core::error::Error for ModelError {}

/// A loaded model: header and both networks, borrowing from the blob.
#[derive(Debug, Clone)]
pub struct Model<'a> {
    /// The header (rollout settings, normalisation).
    pub header: ModelHeader<'a>,
    /// The f32 network; `None` for a fixed-point-only blob.
    pub mlp: Option<Mlp<'a>>,
    /// The fixed-point network.
    pub mlp_q: MlpQ<'a>,
    /// The cost-to-go network; `None` when the blob has none (format 3,
    /// or a format-4 blob written without one).
    pub cost: Option<CostNet<'a>>,
}

/// A loaded cost-to-go network (see [`CostHeader`]), borrowing from the blob.
#[derive(Debug, Clone)]
pub struct CostNet<'a> {
    /// Its header (normalisation, output scaling).
    pub header: CostHeader<'a>,
    /// The f32 network; `None` in a fixed-point-only blob.
    pub mlp: Option<Mlp<'a>>,
    /// The fixed-point network.
    pub mlp_q: MlpQ<'a>,
}

fn layers<'a, L>(
    widths: &[u16],
    bytes: &'a [u8],
    make: impl Fn(usize, usize, &'a [u8]) -> Result<L, crate::Error>,
    len: impl Fn(usize, usize) -> Option<usize>,
) -> Result<heapless::Vec<L, MAX_LAYERS>, ModelError> {
    let mut out = heapless::Vec::new();
    let mut at: usize = 0;
    for w in widths.windows(2) {
        let (i, o) = (w[0] as usize, w[1] as usize);
        // The widths come from the blob: every length is checked, so a
        // 32-bit target neither overflows nor wraps.
        let n = len(i, o).ok_or(ModelError::Malformed)?;
        let end = at.checked_add(n).ok_or(ModelError::Malformed)?;
        let slice = bytes.get(at..end).ok_or(ModelError::Malformed)?;
        out.push(make(i, o, slice).map_err(|_| ModelError::Malformed)?)
            .map_err(|_| ModelError::Malformed)?;
        at = end;
    }
    if at != bytes.len() {
        return Err(ModelError::Malformed);
    }
    Ok(out)
}

/// Refuse a header whose numbers no rollout can use: a step that is not
/// finite and positive, zero sub-steps, a horizon `steps x tau` beyond
/// f32, steering settings out of range, a normalisation that is not finite
/// (or a scale that is not positive). The checksum only proves the bytes
/// are the ones written, not that the writer was sane.
fn validate_header(h: &ModelHeader<'_>) -> Result<(), ModelError> {
    if !(h.tau.is_finite() && h.tau > 0.0) {
        return Err(ModelError::InvalidTau);
    }
    if h.substeps == 0 {
        return Err(ModelError::InvalidSubsteps);
    }
    if !(h.tau * h.steps as f32).is_finite() {
        return Err(ModelError::InvalidTau);
    }
    h.steer_settings().validate().map_err(|e| match e {
        crate::Error::InvalidSetting(name) => ModelError::InvalidSteering(name),
        _ => ModelError::InvalidSteering("steering"),
    })?;
    for (i, (m, s)) in h.input_mean.iter().zip(&h.input_scale).enumerate() {
        if !m.is_finite() {
            return Err(ModelError::InvalidNormalisation(i as u8));
        }
        if !(s.is_finite() && *s > 0.0) {
            return Err(ModelError::InvalidNormalisation(i as u8));
        }
    }
    Ok(())
}

/// A blob's format version and its checksummed body, whatever the version
/// (so a host tool can read an older format): refuses a short blob, a bad
/// magic, a body shorter than declared and a checksum mismatch.
pub fn checked_body(blob: &[u8]) -> Result<(u16, &[u8]), ModelError> {
    if blob.len() < PREFIX {
        return Err(ModelError::Truncated);
    }
    if blob[..4] != MAGIC {
        return Err(ModelError::BadMagic);
    }
    let version = u16::from_le_bytes([blob[4], blob[5]]);
    let len = u32::from_le_bytes([blob[6], blob[7], blob[8], blob[9]]) as usize;
    let crc = u32::from_le_bytes([blob[10], blob[11], blob[12], blob[13]]);
    let end = PREFIX.checked_add(len).ok_or(ModelError::Truncated)?;
    let body = blob.get(PREFIX..end).ok_or(ModelError::Truncated)?;
    if crc32fast::hash(body) != crc {
        return Err(ModelError::Corrupted);
    }
    Ok((version, body))
}

/// A checked body's sections: the header, and the cost-to-go header if the
/// body has one (format 4; a format-3 body never has). Decodes only: the
/// sections' numbers are checked by [`load_with`].
pub fn decode_body(
    version: u16,
    body: &[u8],
) -> Result<(ModelHeader<'_>, Option<CostHeader<'_>>), ModelError> {
    if !(OLDEST_READABLE..=FORMAT_VERSION).contains(&version) {
        return Err(ModelError::UnsupportedVersion(version));
    }
    let (header, rest) =
        postcard::take_from_bytes::<ModelHeader<'_>>(body).map_err(|_| ModelError::Malformed)?;
    if version < 4 || rest.is_empty() {
        return Ok((header, None));
    }
    let (cost, rest) =
        postcard::take_from_bytes::<CostHeader<'_>>(rest).map_err(|_| ModelError::MalformedCost)?;
    if !rest.is_empty() {
        return Err(ModelError::MalformedCost);
    }
    Ok((header, Some(cost)))
}

/// Check a cost-to-go section against the robot (`inputs_for`, as for the
/// policy) and borrow its networks.
fn load_cost<'a>(
    c: CostHeader<'a>,
    inputs_for: &impl Fn(u8) -> Option<usize>,
) -> Result<CostNet<'a>, ModelError> {
    let inputs = inputs_for(c.encoding).ok_or(ModelError::UnknownEncoding(c.encoding))?;
    let w = &c.widths;
    if w.len() < 2 || w[0] as usize != inputs || w[w.len() - 1] as usize != COST_OUTPUTS {
        return Err(ModelError::CostWrongSizes);
    }
    if c.input_mean.len() != inputs || c.input_scale.len() != inputs {
        return Err(ModelError::MalformedCost);
    }
    let positive = |v: f32| v.is_finite() && v > 0.0;
    if !c.input_mean.iter().all(|m| m.is_finite())
        || !c.input_scale.iter().all(|s| positive(*s))
        || !c.log_time_mean.is_finite()
        || !positive(c.log_time_scale)
        || !positive(c.max_time)
    {
        return Err(ModelError::InvalidCostNormalisation);
    }
    let malformed = |_| ModelError::MalformedCost;
    let mlp = if c.f32_weights.is_empty() {
        None
    } else {
        let f = layers(w, c.f32_weights, Dense::new, Dense::checked_byte_len).map_err(malformed)?;
        Some(Mlp::new(&f).map_err(|_| ModelError::MalformedCost)?)
    };
    let bits = WeightBits::from_bits(c.q_bits).ok_or(ModelError::UnknownQuantisation(c.q_bits))?;
    let q = layers(
        w,
        c.q_weights,
        |i, o, b| DenseQ::new(i, o, bits, b),
        |i, o| DenseQ::checked_byte_len(i, o, bits),
    )
    .map_err(malformed)?;
    let mlp_q = MlpQ::new(&q).map_err(|_| ModelError::MalformedCost)?;
    Ok(CostNet {
        header: c,
        mlp,
        mlp_q,
    })
}

/// Check and load a blob for `robot` with `inputs` and `outputs`.
pub fn load<'a>(
    blob: &'a [u8],
    robot: &str,
    inputs: usize,
    outputs: usize,
) -> Result<Model<'a>, ModelError> {
    load_with(blob, robot, outputs, |_| Some(inputs))
}

/// Like [`load`], with the input count a function of the blob's input
/// encoding (`None`: unknown encoding), as a policy knows it.
pub fn load_with<'a>(
    blob: &'a [u8],
    robot: &str,
    outputs: usize,
    inputs_for: impl Fn(u8) -> Option<usize>,
) -> Result<Model<'a>, ModelError> {
    let (version, body) = checked_body(blob)?;
    let (header, cost) = decode_body(version, body)?;
    if header.robot != robot {
        return Err(ModelError::WrongRobot);
    }
    let inputs = inputs_for(header.encoding).ok_or(ModelError::UnknownEncoding(header.encoding))?;
    let w = &header.widths;
    if w.len() < 2 || w[0] as usize != inputs || w[w.len() - 1] as usize != outputs {
        return Err(ModelError::WrongSizes);
    }
    if header.input_mean.len() != inputs || header.input_scale.len() != inputs {
        return Err(ModelError::Malformed);
    }
    validate_header(&header)?;
    let mlp = if header.f32_weights.is_empty() {
        None
    } else {
        let f = layers(w, header.f32_weights, Dense::new, Dense::checked_byte_len)?;
        Some(Mlp::new(&f).map_err(|_| ModelError::Malformed)?)
    };
    let bits = WeightBits::from_bits(header.q_bits)
        .ok_or(ModelError::UnknownQuantisation(header.q_bits))?;
    let q = layers(
        w,
        header.q_weights,
        |i, o, b| DenseQ::new(i, o, bits, b),
        |i, o| DenseQ::checked_byte_len(i, o, bits),
    )?;
    let mlp_q = MlpQ::new(&q).map_err(|_| ModelError::Malformed)?;
    let cost = cost.map(|c| load_cost(c, &inputs_for)).transpose()?;
    Ok(Model {
        header,
        mlp,
        mlp_q,
        cost,
    })
}

/// Bytes of postcard's varint for `n`.
fn varint_len(mut n: usize) -> usize {
    let mut k = 1;
    while n >= 0x80 {
        n >>= 7;
        k += 1;
    }
    k
}

/// Postcard-encode `value` into `buf` with the padding `set_align` puts
/// before its f32 section chosen so that section starts at a multiple of 4
/// from `base` (the offset of `buf` in the blob); returns the length. The
/// value ends with its f32 section then its fixed-point one (varint length,
/// bytes).
fn encode_aligned<T: Serialize + Clone>(
    value: &T,
    set_align: impl Fn(&mut T, &'static [u8]),
    f32_len: usize,
    q_len: usize,
    base: usize,
    buf: &mut [u8],
) -> Result<usize, ModelError> {
    const ZEROS: [u8; 3] = [0; 3];
    let mut v = value.clone();
    let mut len = 0;
    for pad in 0..4 {
        set_align(&mut v, &ZEROS[..pad.min(3)]);
        len = postcard::to_slice(&v, &mut *buf)
            .map_err(|_| ModelError::BufferTooSmall)?
            .len();
        let f_start = base + len - q_len - varint_len(q_len) - f32_len;
        if f_start.is_multiple_of(4) {
            break;
        }
    }
    Ok(len)
}

/// Encode a header into `buf`; returns the blob's length. The f32 weights
/// land 4-aligned relative to the blob's start (see [`ModelHeader::align`]).
pub fn encode(header: &ModelHeader<'_>, buf: &mut [u8]) -> Result<usize, ModelError> {
    encode_with(header, None, buf)
}

/// Encode a header and, if given, a cost-to-go section into `buf`; returns
/// the blob's length. Both f32 sections land 4-aligned from the blob's start.
pub fn encode_with(
    header: &ModelHeader<'_>,
    cost: Option<&CostHeader<'_>>,
    buf: &mut [u8],
) -> Result<usize, ModelError> {
    if buf.len() < PREFIX {
        return Err(ModelError::BufferTooSmall);
    }
    let (prefix, rest) = buf.split_at_mut(PREFIX);
    let mut len = encode_aligned(
        header,
        |h, a| h.align = a,
        header.f32_weights.len(),
        header.q_weights.len(),
        PREFIX,
        rest,
    )?;
    if let Some(c) = cost {
        let tail = rest.get_mut(len..).ok_or(ModelError::BufferTooSmall)?;
        len += encode_aligned(
            c,
            |h, a| h.align = a,
            c.f32_weights.len(),
            c.q_weights.len(),
            PREFIX + len,
            tail,
        )?;
    }
    let body = &rest[..len];
    let crc = crc32fast::hash(body);
    prefix[..4].copy_from_slice(&MAGIC);
    prefix[4..6].copy_from_slice(&FORMAT_VERSION.to_le_bytes());
    prefix[6..10].copy_from_slice(&(len as u32).to_le_bytes());
    prefix[10..14].copy_from_slice(&crc.to_le_bytes());
    Ok(PREFIX + len)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::vec;
    use std::vec::Vec;

    fn blob() -> Vec<u8> {
        blob_with(WeightBits::I8, 8)
    }

    /// A blob whose fixed-point section is laid out for `bits` and whose
    /// header says `q_bits`.
    fn blob_with(bits: WeightBits, q_bits: u8) -> Vec<u8> {
        let widths = [3u16, 4, 2];
        let f: Vec<u8> = (0..Dense::byte_len(3, 4) + Dense::byte_len(4, 2))
            .map(|i| (i % 7) as u8)
            .collect();
        let q = vec![1u8; DenseQ::byte_len(3, 4, bits) + DenseQ::byte_len(4, 2, bits)];
        let h = ModelHeader {
            robot: "dubins",
            widths: heapless::Vec::from_slice(&widths).unwrap(),
            encoding: 1,
            input_mean: heapless::Vec::from_slice(&[0.0; 3]).unwrap(),
            input_scale: heapless::Vec::from_slice(&[1.0; 3]).unwrap(),
            tau: 0.05,
            substeps: 2,
            steps: 128,
            alpha: 10.0,
            beta: 5.0,
            mu: 0.2,
            q_bits,
            align: &[],
            f32_weights: &f,
            q_weights: &q,
        };
        let mut buf = vec![0u8; 4096];
        let n = encode(&h, &mut buf).unwrap();
        buf.truncate(n);
        buf
    }

    #[test]
    fn round_trip() {
        let b = blob();
        let m = load(&b, "dubins", 3, 2).unwrap();
        let off = m.header.f32_weights.as_ptr() as usize - b.as_ptr() as usize;
        assert_eq!(off % 4, 0, "f32 weights at offset {off}");
        assert_eq!(m.header.steps, 128);
        let f = m.mlp.as_ref().unwrap();
        assert_eq!((f.inputs(), f.outputs()), (3, 2));
        assert_eq!((m.mlp_q.inputs(), m.mlp_q.outputs()), (3, 2));
        let wide = blob_with(WeightBits::I16, 16);
        let m = load(&wide, "dubins", 3, 2).unwrap();
        assert_eq!(m.header.q_bits, 16);
        assert_eq!((m.mlp_q.inputs(), m.mlp_q.outputs()), (3, 2));
    }

    /// The test blob's header with a cost section (3 -> 5 -> 2) edited by
    /// `edit`, sealed; `extra` bytes appended to the body.
    fn blob_with_cost(edit: impl FnOnce(&mut CostHeader<'_>), extra: &[u8]) -> Vec<u8> {
        let b = blob();
        let h = load(&b, "dubins", 3, 2).unwrap().header;
        let f: Vec<u8> = (0..Dense::byte_len(3, 5) + Dense::byte_len(5, 2))
            .map(|i| (i % 5) as u8)
            .collect();
        let q = vec![
            2u8;
            DenseQ::byte_len(3, 5, WeightBits::I16)
                + DenseQ::byte_len(5, 2, WeightBits::I16)
        ];
        let mut c = CostHeader {
            widths: heapless::Vec::from_slice(&[3, 5, 2]).unwrap(),
            encoding: 1,
            input_mean: heapless::Vec::from_slice(&[0.0; 3]).unwrap(),
            input_scale: heapless::Vec::from_slice(&[1.0; 3]).unwrap(),
            log_time_mean: 1.0,
            log_time_scale: 0.6,
            max_time: 10.0,
            q_bits: 16,
            align: &[],
            f32_weights: &f,
            q_weights: &q,
        };
        edit(&mut c);
        let mut buf = vec![0u8; 8192];
        let n = encode_with(&h, Some(&c), &mut buf).unwrap();
        buf.truncate(n);
        if !extra.is_empty() {
            buf.extend_from_slice(extra);
            let len = (buf.len() - PREFIX) as u32;
            let crc = crc32fast::hash(&buf[PREFIX..]);
            buf[6..10].copy_from_slice(&len.to_le_bytes());
            buf[10..14].copy_from_slice(&crc.to_le_bytes());
        }
        buf
    }

    #[test]
    fn a_cost_section_round_trips_aligned() {
        let b = blob_with_cost(|_| (), &[]);
        let m = load(&b, "dubins", 3, 2).unwrap();
        let c = m.cost.as_ref().unwrap();
        for f in [m.header.f32_weights, c.header.f32_weights] {
            let off = f.as_ptr() as usize - b.as_ptr() as usize;
            assert_eq!(off % 4, 0, "f32 weights at offset {off}");
        }
        assert_eq!((c.mlp_q.inputs(), c.mlp_q.outputs()), (3, COST_OUTPUTS));
        assert!(c.mlp.is_some());
        assert_eq!(c.header.max_time, 10.0);
        // The decoded sections encode back to the same bytes.
        let (h, ch) = decode_body(4, &b[PREFIX..]).unwrap();
        let mut buf = vec![0u8; 8192];
        let n = encode_with(&h, ch.as_ref(), &mut buf).unwrap();
        assert_eq!(&buf[..n], &b[..]);
        // Without a cost section a format-4 blob has no estimate.
        assert!(load(&blob(), "dubins", 3, 2).unwrap().cost.is_none());
    }

    #[test]
    fn a_format_3_blob_loads_without_an_estimate() {
        // The same body under version 3 (the checksum covers the body only);
        // a cost section after a format-3 header is not read.
        for b in [blob(), blob_with_cost(|_| (), &[])] {
            let mut old = b.clone();
            old[4..6].copy_from_slice(&3u16.to_le_bytes());
            let m = load(&old, "dubins", 3, 2).unwrap();
            assert!(m.cost.is_none());
            assert_eq!(m.header, load(&b, "dubins", 3, 2).unwrap().header);
        }
        let mut v2 = blob();
        v2[4..6].copy_from_slice(&2u16.to_le_bytes());
        assert_eq!(
            load(&v2, "dubins", 3, 2).err(),
            Some(ModelError::UnsupportedVersion(2))
        );
    }

    /// A change to a cost header.
    type CostEdit = fn(&mut CostHeader<'_>);

    #[test]
    fn a_bad_cost_section_is_refused_by_name() {
        use ModelError::*;
        let cases: [(CostEdit, ModelError); 11] = [
            (|c| c.widths[2] = 3, CostWrongSizes),
            (|c| c.widths[0] = 4, CostWrongSizes),
            (|c| c.widths.truncate(1), CostWrongSizes),
            (|c| c.encoding = 9, UnknownEncoding(9)),
            (|c| c.log_time_scale = 0.0, InvalidCostNormalisation),
            (|c| c.log_time_mean = f32::NAN, InvalidCostNormalisation),
            (|c| c.max_time = f32::INFINITY, InvalidCostNormalisation),
            (|c| c.input_scale[1] = -1.0, InvalidCostNormalisation),
            (|c| c.input_mean.truncate(2), MalformedCost),
            (|c| c.q_bits = 12, UnknownQuantisation(12)),
            (|c| c.q_bits = 8, MalformedCost),
        ];
        let inputs = |e: u8| (e == 1).then_some(3);
        for (f, want) in cases {
            let b = blob_with_cost(f, &[]);
            assert_eq!(load_with(&b, "dubins", 2, inputs).err(), Some(want));
            assert!(want.to_string().starts_with("model "));
        }
        // Short weights, bytes after the section, a section that does not decode.
        let short = blob_with_cost(|c| c.q_weights = &c.q_weights[1..], &[]);
        assert_eq!(load(&short, "dubins", 3, 2).err(), Some(MalformedCost));
        let long = blob_with_cost(|_| (), &[0]);
        assert_eq!(load(&long, "dubins", 3, 2).err(), Some(MalformedCost));
        let mut junk = blob();
        junk.extend_from_slice(&[0xff; 9]);
        let len = (junk.len() - PREFIX) as u32;
        let crc = crc32fast::hash(&junk[PREFIX..]);
        junk[6..10].copy_from_slice(&len.to_le_bytes());
        junk[10..14].copy_from_slice(&crc.to_le_bytes());
        assert_eq!(load(&junk, "dubins", 3, 2).err(), Some(MalformedCost));
    }

    #[test]
    fn an_empty_f32_section_is_a_fixed_point_only_model() {
        let b = blob();
        let m = load(&b, "dubins", 3, 2).unwrap();
        let h = ModelHeader {
            f32_weights: &[],
            ..m.header.clone()
        };
        let mut buf = vec![0u8; 4096];
        let n = encode(&h, &mut buf).unwrap();
        let q = load(&buf[..n], "dubins", 3, 2).unwrap();
        assert!(q.mlp.is_none());
        assert_eq!(q.header.q_weights, m.header.q_weights);
        assert_eq!((q.mlp_q.inputs(), q.mlp_q.outputs()), (3, 2));
        // The f32 bytes are gone (the alignment padding may move by up to 3).
        assert!(n + m.header.f32_weights.len() <= b.len() + 3);
    }

    /// A change to a header.
    type Edit = fn(&mut ModelHeader<'_>);

    /// A blob whose header is `f` of the test header's, sealed with a
    /// valid checksum.
    fn blob_where(f: impl FnOnce(&mut ModelHeader<'_>)) -> Vec<u8> {
        let b = blob();
        let mut h = load(&b, "dubins", 3, 2).unwrap().header;
        f(&mut h);
        let mut buf = vec![0u8; 4096];
        let n = encode(&h, &mut buf).unwrap();
        buf.truncate(n);
        buf
    }

    #[test]
    fn a_sealed_blob_with_a_bad_header_is_refused_by_name() {
        use ModelError::*;
        let cases: [(Edit, ModelError); 12] = [
            (|h| h.tau = f32::NAN, InvalidTau),
            (|h| h.tau = 0.0, InvalidTau),
            (|h| h.tau = -0.05, InvalidTau),
            (|h| h.tau = f32::INFINITY, InvalidTau),
            (|h| h.tau = f32::MAX, InvalidTau),
            (|h| h.substeps = 0, InvalidSubsteps),
            (|h| h.steps = 0, InvalidSteering("steps")),
            (|h| h.mu = f32::NAN, InvalidSteering("mu")),
            (|h| h.alpha = -1.0, InvalidSteering("alpha")),
            (|h| h.beta = f32::INFINITY, InvalidSteering("beta")),
            (|h| h.input_mean[1] = f32::NAN, InvalidNormalisation(1)),
            (|h| h.input_scale[2] = 0.0, InvalidNormalisation(2)),
        ];
        for (f, want) in cases {
            let b = blob_where(f);
            let got = load(&b, "dubins", 3, 2).err();
            assert_eq!(got, Some(want));
            let text = want.to_string();
            assert!(text.starts_with("model "), "{text}");
        }
        assert!(load(&blob_where(|_| ()), "dubins", 3, 2).is_ok());
    }

    #[test]
    fn a_length_near_u32_max_is_truncated_not_an_overflow() {
        let mut b = blob();
        b[6..10].copy_from_slice(&u32::MAX.to_le_bytes());
        assert_eq!(load(&b, "dubins", 3, 2).err(), Some(ModelError::Truncated));
    }

    #[test]
    fn each_failure_has_its_own_error() {
        let b = blob();
        assert_eq!(
            load(&b[..10], "dubins", 3, 2).err(),
            Some(ModelError::Truncated)
        );
        assert_eq!(
            load(&b[..b.len() - 1], "dubins", 3, 2).err(),
            Some(ModelError::Truncated)
        );
        let mut m = b.clone();
        m[0] = b'X';
        assert_eq!(load(&m, "dubins", 3, 2).err(), Some(ModelError::BadMagic));
        let mut v = b.clone();
        v[4] = 9;
        assert_eq!(
            load(&v, "dubins", 3, 2).err(),
            Some(ModelError::UnsupportedVersion(9))
        );
        let mut c = b.clone();
        let last = c.len() - 1;
        c[last] ^= 0x40;
        assert_eq!(load(&c, "dubins", 3, 2).err(), Some(ModelError::Corrupted));
        assert_eq!(
            load(&b, "trailer", 3, 2).err(),
            Some(ModelError::WrongRobot)
        );
        assert_eq!(load(&b, "dubins", 5, 2).err(), Some(ModelError::WrongSizes));
        assert_eq!(load(&b, "dubins", 3, 4).err(), Some(ModelError::WrongSizes));
        assert_eq!(
            load(&blob_with(WeightBits::I8, 12), "dubins", 3, 2).err(),
            Some(ModelError::UnknownQuantisation(12))
        );
        // A header that claims int16 over an int8 section (or the reverse)
        // does not add up.
        assert_eq!(
            load(&blob_with(WeightBits::I8, 16), "dubins", 3, 2).err(),
            Some(ModelError::Malformed)
        );
        assert_eq!(
            load(&blob_with(WeightBits::I16, 8), "dubins", 3, 2).err(),
            Some(ModelError::Malformed)
        );
    }
}

/// Hostile blobs: arbitrary bytes, arbitrary bodies under a valid prefix,
/// and mutations of the shipped models (bytes, and header fields re-encoded)
/// with the checksum recomputed so that they reach the decoder. Property: a
/// typed error, or a model whose header is sane and whose networks run.
#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;
    use std::vec;
    use std::vec::Vec;

    /// The shipped blobs (robot name, bytes).
    fn shipped() -> Vec<(std::string::String, Vec<u8>)> {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models");
        ["dubins", "trailer", "quadrotor"]
            .iter()
            .map(|r| {
                let p = dir.join(std::format!("{r}.s3f"));
                let b = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
                (r.to_string(), b)
            })
            .collect()
    }

    /// The blob with its length and checksum made to match its body.
    fn reseal(mut blob: Vec<u8>) -> Vec<u8> {
        if blob.len() < PREFIX {
            return blob;
        }
        let len = (blob.len() - PREFIX) as u32;
        let crc = crc32fast::hash(&blob[PREFIX..]);
        blob[6..10].copy_from_slice(&len.to_le_bytes());
        blob[10..14].copy_from_slice(&crc.to_le_bytes());
        blob
    }

    /// Load as `robot` with the sizes of the unmutated blob `orig`, and check
    /// the property on success.
    fn check(blob: &[u8], robot: &str, orig: &[u8]) -> Result<(), ModelError> {
        let (_, body) = checked_body(orig).unwrap();
        let h: ModelHeader = postcard::from_bytes(body).unwrap();
        let (enc, n_in) = (h.encoding, h.widths[0] as usize);
        let n_out = h.widths[h.widths.len() - 1] as usize;
        let m = load_with(blob, robot, n_out, |e| (e == enc).then_some(n_in))?;
        let h = &m.header;
        assert!(h.tau.is_finite() && h.tau > 0.0 && h.substeps > 0);
        assert!(h.steer_settings().validate().is_ok());
        assert!(h.input_scale.iter().all(|s| s.is_finite() && *s > 0.0));
        assert!(h.input_mean.iter().all(|v| v.is_finite()));
        let mut out = [0.0f32; 16];
        if let Some(f) = &m.mlp {
            f.forward(&vec![0.5; n_in], &mut out).unwrap();
        }
        let mut q = [0i16; 16];
        m.mlp_q.forward(&vec![2000; n_in], &mut q).unwrap();
        if let Some(c) = &m.cost {
            let k = c.mlp_q.inputs();
            assert_eq!(c.mlp_q.outputs(), COST_OUTPUTS);
            assert!(c.header.log_time_scale > 0.0 && c.header.max_time > 0.0);
            if let Some(f) = &c.mlp {
                f.forward(&vec![0.5; k], &mut out).unwrap();
            }
            c.mlp_q.forward(&vec![2000; k], &mut q).unwrap();
        }
        Ok(())
    }

    #[derive(Clone, Debug)]
    enum Mutation {
        Flip(usize, u8),
        Set(usize, u8),
        Insert(usize, Vec<u8>),
        Delete(usize, usize),
        Truncate(usize),
    }

    fn mutation() -> impl Strategy<Value = Mutation> {
        // Positions are taken modulo the body's length, weighted toward the
        // header fields at its start (robot, widths, normalisation, tau...).
        let pos = prop_oneof![3 => 0usize..400, 1 => any::<usize>()];
        prop_oneof![
            (pos.clone(), 0u8..8).prop_map(|(p, b)| Mutation::Flip(p, b)),
            (pos.clone(), any::<u8>()).prop_map(|(p, v)| Mutation::Set(p, v)),
            (pos.clone(), prop::collection::vec(any::<u8>(), 1..9))
                .prop_map(|(p, v)| Mutation::Insert(p, v)),
            (pos.clone(), 1usize..64).prop_map(|(p, n)| Mutation::Delete(p, n)),
            pos.prop_map(Mutation::Truncate),
        ]
    }

    fn mutate(blob: &[u8], ms: &[Mutation]) -> Vec<u8> {
        let mut body = blob[PREFIX..].to_vec();
        for m in ms {
            let n = body.len().max(1);
            match m {
                Mutation::Flip(p, b) => {
                    if let Some(v) = body.get_mut(p % n) {
                        *v ^= 1 << b;
                    }
                }
                Mutation::Set(p, x) => {
                    if let Some(v) = body.get_mut(p % n) {
                        *v = *x;
                    }
                }
                Mutation::Insert(p, v) => {
                    let at = p % (body.len() + 1);
                    body.splice(at..at, v.iter().copied());
                }
                Mutation::Delete(p, k) => {
                    let at = p % n;
                    let end = (at + k).min(body.len());
                    body.drain(at.min(end)..end);
                }
                Mutation::Truncate(p) => body.truncate(p % n),
            }
        }
        let mut out = blob[..PREFIX].to_vec();
        out.extend(body);
        reseal(out)
    }

    fn f32_any() -> impl Strategy<Value = f32> {
        prop_oneof![
            Just(f32::NAN),
            Just(f32::INFINITY),
            Just(f32::NEG_INFINITY),
            Just(0.0),
            Just(-0.0),
            Just(f32::MAX),
            Just(f32::MIN_POSITIVE),
            -10.0f32..10.0,
            any::<f32>(),
        ]
    }

    /// Header fields a writer could get wrong.
    #[derive(Clone, Debug)]
    struct Fields {
        tau: f32,
        substeps: u16,
        steps: u16,
        alpha: f32,
        beta: f32,
        mu: f32,
        mean: (usize, f32),
        scale: (usize, f32),
        width: (usize, u16),
        q_bits: u8,
        which: u16,
    }

    fn fields() -> impl Strategy<Value = Fields> {
        (
            (f32_any(), any::<u16>(), any::<u16>(), f32_any(), f32_any()),
            (
                f32_any(),
                (0usize..64, f32_any()),
                (0usize..64, f32_any()),
                (0usize..8, any::<u16>()),
                prop_oneof![Just(8u8), Just(16), any::<u8>()],
                any::<u16>(),
            ),
        )
            .prop_map(
                |((tau, substeps, steps, alpha, beta), (mu, mean, scale, width, q_bits, which))| {
                    Fields {
                        tau,
                        substeps,
                        steps,
                        alpha,
                        beta,
                        mu,
                        mean,
                        scale,
                        width,
                        q_bits,
                        which,
                    }
                },
            )
    }

    proptest! {
        #![proptest_config(crate::fuzz::config(256))]

        #[test]
        fn arbitrary_bytes(bytes in prop::collection::vec(any::<u8>(), 0..512)) {
            let _ = load(&bytes, "dubins", 6, 2);
            let _ = checked_body(&bytes);
        }

        #[test]
        fn arbitrary_bodies_under_a_valid_prefix(
            body in prop::collection::vec(any::<u8>(), 0..1024),
            k in 0usize..3,
        ) {
            let (robot, orig) = &shipped()[k];
            let mut blob = orig[..PREFIX].to_vec();
            blob.extend(body);
            let _ = check(&reseal(blob), robot, orig);
        }

        #[test]
        fn mutated_shipped_blobs(
            k in 0usize..3,
            ms in prop::collection::vec(mutation(), 1..4),
        ) {
            let (robot, orig) = &shipped()[k];
            let blob = mutate(orig, &ms);
            let _ = check(&blob, robot, orig);
        }

        #[test]
        fn shipped_blobs_with_wrong_header_fields(k in 0usize..3, f in fields()) {
            let (robot, orig) = &shipped()[k];
            let (_, body) = checked_body(orig).unwrap();
            let h: ModelHeader = postcard::from_bytes(body).unwrap();
            let mut mean = h.input_mean.clone();
            let mut scale = h.input_scale.clone();
            let mut widths = h.widths.clone();
            let w = f.which;
            // Each bit of `which` decides whether one field is replaced.
            let pick = |b: u16| w & (1 << b) != 0;
            if pick(0) { let i = f.mean.0 % mean.len(); mean[i] = f.mean.1; }
            if pick(1) { let i = f.scale.0 % scale.len(); scale[i] = f.scale.1; }
            if pick(2) { let i = f.width.0 % widths.len(); widths[i] = f.width.1; }
            let g = ModelHeader {
                tau: if pick(3) { f.tau } else { h.tau },
                substeps: if pick(4) { f.substeps } else { h.substeps },
                steps: if pick(5) { f.steps } else { h.steps },
                alpha: if pick(6) { f.alpha } else { h.alpha },
                beta: if pick(7) { f.beta } else { h.beta },
                mu: if pick(8) { f.mu } else { h.mu },
                q_bits: if pick(9) { f.q_bits } else { h.q_bits },
                input_mean: mean,
                input_scale: scale,
                widths,
                ..h.clone()
            };
            let mut buf = vec![0u8; orig.len() + 64];
            let n = encode(&g, &mut buf).unwrap();
            let r = check(&buf[..n], robot, orig);
            // An untouched header still loads; a bad step is refused by name.
            if w & 0x3ff == 0 {
                prop_assert!(r.is_ok(), "{:?}", r);
            }
            if pick(3) && !(f.tau.is_finite() && f.tau > 0.0) && !pick(2) {
                prop_assert_eq!(r.err(), Some(ModelError::InvalidTau));
            }
        }

        #[test]
        fn shipped_blobs_with_wrong_cost_fields(
            k in 0usize..3,
            vals in (f32_any(), f32_any(), f32_any(), (0usize..64, f32_any()), (0usize..64, f32_any())),
            width in (0usize..8, any::<u16>()),
            q_bits in prop_oneof![Just(8u8), Just(16), any::<u8>()],
            encoding in prop_oneof![Just(0u8), Just(1), any::<u8>()],
            which in any::<u8>(),
        ) {
            let (robot, orig) = &shipped()[k];
            let (_, body) = checked_body(orig).unwrap();
            let (h, c) = decode_body(FORMAT_VERSION, body).unwrap();
            let c = c.expect("the shipped blobs have a cost-to-go section");
            let (lm, ls, mt, mean_v, scale_v) = vals;
            let pick = |b: u8| which & (1 << b) != 0;
            let mut g = c.clone();
            if pick(0) { let i = mean_v.0 % g.input_mean.len(); g.input_mean[i] = mean_v.1; }
            if pick(1) { let i = scale_v.0 % g.input_scale.len(); g.input_scale[i] = scale_v.1; }
            if pick(2) { let i = width.0 % g.widths.len(); g.widths[i] = width.1; }
            if pick(3) { g.log_time_mean = lm; }
            if pick(4) { g.log_time_scale = ls; }
            if pick(5) { g.max_time = mt; }
            if pick(6) { g.q_bits = q_bits; }
            if pick(7) { g.encoding = encoding; }
            let mut buf = vec![0u8; orig.len() + 256];
            let n = encode_with(&h, Some(&g), &mut buf).unwrap();
            let r = check(&buf[..n], robot, orig);
            if which == 0 {
                prop_assert!(r.is_ok(), "{:?}", r);
            }
            let bad_scale = !(ls.is_finite() && ls > 0.0);
            if pick(4) && bad_scale && !pick(2) && !pick(7) {
                prop_assert_eq!(r.err(), Some(ModelError::InvalidCostNormalisation));
            }
        }

        /// The declared body length, up to u32::MAX: `PREFIX + len` once
        /// overflowed on a 32-bit target (a panic with overflow checks).
        #[test]
        fn declared_lengths(
            len in prop_oneof![any::<u32>(), (u32::MAX - 64)..=u32::MAX],
            k in 0usize..3,
        ) {
            let (robot, orig) = &shipped()[k];
            let mut b = orig.clone();
            b[6..10].copy_from_slice(&len.to_le_bytes());
            let r = check(&b, robot, orig);
            if len as usize != orig.len() - PREFIX {
                prop_assert!(r.is_err());
            }
        }

        /// Lengths from u16 widths are checked, whatever the word size: the
        /// checked lengths agree with the plain ones in range and refuse the
        /// rest instead of wrapping.
        #[test]
        fn layer_lengths_are_checked(i in any::<u16>(), o in any::<u16>()) {
            let (i, o) = (i as usize, o as usize);
            let in_range = (1..=crate::mlp::MAX_WIDTH).contains(&i)
                && (1..=crate::mlp::MAX_WIDTH).contains(&o);
            for bits in [WeightBits::I8, WeightBits::I16] {
                let q = DenseQ::checked_byte_len(i, o, bits);
                prop_assert_eq!(q, in_range.then(|| DenseQ::byte_len(i, o, bits)));
                prop_assert!(q.is_none_or(|n| n <= u32::MAX as usize));
            }
            let f = Dense::checked_byte_len(i, o);
            prop_assert_eq!(f, in_range.then(|| Dense::byte_len(i, o)));
        }
    }

    #[test]
    fn the_shipped_blobs_load() {
        for (robot, b) in shipped() {
            check(&b, &robot, &b).unwrap_or_else(|e| panic!("{robot}: {e}"));
            let (v, body) = checked_body(&b).unwrap();
            assert_eq!(v, FORMAT_VERSION, "{robot}");
            assert!(
                decode_body(v, body).unwrap().1.is_some(),
                "{robot}: no cost-to-go"
            );
        }
    }
}
