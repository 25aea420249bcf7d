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

use crate::mlp::{Dense, DenseQ, Mlp, MlpQ, WeightBits, MAX_INPUTS, MAX_LAYERS};
use core::fmt;
use serde::{Deserialize, Serialize};

/// First bytes of every model blob.
pub const MAGIC: [u8; 4] = *b"S3FM";
/// The blob format this crate reads and writes.
pub const FORMAT_VERSION: u16 = 3;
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
    if version != FORMAT_VERSION {
        return Err(ModelError::UnsupportedVersion(version));
    }
    let header: ModelHeader<'a> = postcard::from_bytes(body).map_err(|_| ModelError::Malformed)?;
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
    Ok(Model { header, mlp, mlp_q })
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

/// Encode a header into `buf`; returns the blob's length. The f32 weights
/// land 4-aligned relative to the blob's start (see [`ModelHeader::align`]).
pub fn encode(header: &ModelHeader<'_>, buf: &mut [u8]) -> Result<usize, ModelError> {
    const ZEROS: [u8; 3] = [0; 3];
    if buf.len() < PREFIX {
        return Err(ModelError::BufferTooSmall);
    }
    let (prefix, rest) = buf.split_at_mut(PREFIX);
    let mut h = header.clone();
    let mut len = 0;
    for pad in 0..4 {
        h.align = &ZEROS[..pad.min(3)];
        len = postcard::to_slice(&h, &mut *rest)
            .map_err(|_| ModelError::BufferTooSmall)?
            .len();
        // The body ends with the fixed-point section (varint length, bytes),
        // just after the f32 section.
        let q = h.q_weights.len();
        let f_start = PREFIX + len - q - varint_len(q) - h.f32_weights.len();
        if f_start.is_multiple_of(4) {
            break;
        }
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
        }
    }
}
