//! A trained [`Net`] to a model blob: f32 layers as they are, and their
//! fixed-point twins (int8 or int16 weights with one scale per output
//! channel, the requantisation multiplier `round(s * 2^24)`, biases in
//! Q12), the normalisation and the rollout settings, under s3f-core's
//! header. [`requantize`] rebuilds a blob's fixed-point twins at another
//! width from its f32 layers, and reads the previous format (2) too.

use super::net::Net;
use anyhow::{ensure, Result};
use s3f_core::mlp::WeightBits;
use s3f_core::model::{encode_with, CostHeader, ModelHeader};
use s3f_core::steer::SteerSettings;

/// What a blob stores besides the weights.
#[derive(Clone, Debug)]
pub struct BlobInfo<'a> {
    /// Robot name.
    pub robot: &'a str,
    /// Input encoding identifier.
    pub encoding: u8,
    /// Per-input offsets.
    pub mean: &'a [f32],
    /// Per-input factors.
    pub scale: &'a [f32],
    /// Seconds per policy step.
    pub tau: f32,
    /// RK4 sub-steps per policy step.
    pub substeps: u16,
    /// Rollout settings.
    pub steer: SteerSettings,
    /// Width of the fixed-point weights.
    pub weight_bits: WeightBits,
}

/// f32 layer bytes (little-endian weights then biases).
fn dense_bytes(p: &[f32]) -> Vec<u8> {
    p.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// One layer in s3f-core's `DenseQ` layout, weights `bits` wide.
pub fn quantise(p: &[f32], n_in: usize, n_out: usize, bits: WeightBits) -> Vec<u8> {
    let (w, b) = p.split_at(n_in * n_out);
    let mut q = Vec::with_capacity(s3f_core::mlp::DenseQ::byte_len(n_in, n_out, bits));
    let top = bits.max_level() as f32;
    let mut mults = Vec::with_capacity(4 * n_out);
    for o in 0..n_out {
        let row = &w[o * n_in..(o + 1) * n_in];
        // A dead row gets a harmless unit scale (all its weights are 0).
        let max = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let s = if max > 0.0 { max / top } else { 1.0 };
        for v in row {
            let l = (v / s).round().clamp(-top, top);
            match bits {
                WeightBits::I8 => q.push(l as i8 as u8),
                WeightBits::I16 => q.extend((l as i16).to_le_bytes()),
            }
        }
        // The accumulator is in Q12 times weight units: z = acc * s.
        let m = (s as f64 * (1u64 << 24) as f64)
            .round()
            .min(i32::MAX as f64) as i32;
        mults.extend(m.to_le_bytes());
    }
    q.extend(mults);
    for v in b {
        let z = (*v as f64 * 4096.0)
            .round()
            .clamp(i32::MIN as f64, i32::MAX as f64) as i32;
        q.extend(z.to_le_bytes());
    }
    q
}

/// The blob of `net` with `info`.
pub fn blob(net: &Net, info: &BlobInfo<'_>) -> Result<Vec<u8>> {
    ensure!(
        info.mean.len() == net.widths[0] && info.scale.len() == net.widths[0],
        "normalisation has {} entries for {} inputs",
        info.mean.len(),
        net.widths[0]
    );
    let f: Vec<u8> = net.params.iter().flat_map(|p| dense_bytes(p)).collect();
    encode_layers(&net.widths, &net.params, &f, info, None)
}

/// The fixed-point twins of f32 layers `params` of `widths`, back to back.
pub fn quantise_layers(widths: &[usize], params: &[Vec<f32>], bits: WeightBits) -> Vec<u8> {
    let mut q = Vec::new();
    for (l, p) in params.iter().enumerate() {
        q.extend(quantise(p, widths[l], widths[l + 1], bits));
    }
    q
}

/// f32 layers read back from their bytes (`None`: the bytes do not match
/// `widths`).
pub fn f32_layers(widths: &[usize], bytes: &[u8]) -> Option<Vec<Vec<f32>>> {
    let mut params = Vec::new();
    let mut at = 0;
    for w in widths.windows(2) {
        let n = 4 * (w[0] * w[1] + w[1]);
        let b = bytes.get(at..at + n)?;
        params.push(
            b.chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect(),
        );
        at += n;
    }
    (at == bytes.len()).then_some(params)
}

fn encode_layers(
    widths: &[usize],
    params: &[Vec<f32>],
    f: &[u8],
    info: &BlobInfo<'_>,
    cost: Option<&CostHeader<'_>>,
) -> Result<Vec<u8>> {
    let q = quantise_layers(widths, params, info.weight_bits);
    let widths: Vec<u16> = widths.iter().map(|&w| w as u16).collect();
    let header = ModelHeader {
        robot: info.robot,
        widths: heapless::Vec::from_slice(&widths)
            .map_err(|_| anyhow::anyhow!("too many layers"))?,
        encoding: info.encoding,
        input_mean: heapless::Vec::from_slice(info.mean)
            .map_err(|_| anyhow::anyhow!("too many inputs"))?,
        input_scale: heapless::Vec::from_slice(info.scale)
            .map_err(|_| anyhow::anyhow!("too many inputs"))?,
        tau: info.tau,
        substeps: info.substeps,
        steps: info.steer.steps,
        alpha: info.steer.alpha,
        beta: info.steer.beta,
        mu: info.steer.mu,
        q_bits: info.weight_bits.bits(),
        align: &[],
        f32_weights: f,
        q_weights: &q,
    };
    let extra = cost.map_or(0, |c| c.f32_weights.len() + c.q_weights.len() + 4096);
    let mut buf = vec![0u8; f.len() + q.len() + 4096 + extra];
    let n = encode_with(&header, cost, &mut buf).map_err(|e| anyhow::anyhow!("{e}"))?;
    buf.truncate(n);
    Ok(buf)
}

/// `blob` (the current format) with the reward settings alpha, beta and mu
/// of `steer`; every other byte of the body as it was.
pub fn with_reward(blob: &[u8], steer: &SteerSettings) -> Result<Vec<u8>> {
    rewrite(blob, |h| ModelHeader {
        alpha: steer.alpha,
        beta: steer.beta,
        mu: steer.mu,
        ..h
    })
}

/// `blob` (the current format) without its f32 networks (the policy's and
/// the cost-to-go's): what an MCU without an FPU runs, bit for bit the same
/// fixed-point policy and estimate; and the robot it is for. Refuses a blob
/// that is fixed-point only already.
pub fn fixed_only(blob: &[u8]) -> Result<(Vec<u8>, String)> {
    let mut robot = String::new();
    let mut had_f32 = false;
    let out = rewrite_with_cost(blob, |h, c| {
        robot = h.robot.to_string();
        had_f32 = !h.f32_weights.is_empty();
        (
            ModelHeader {
                f32_weights: &[],
                ..h
            },
            c.map(|c| CostHeader {
                f32_weights: &[],
                ..c
            }),
        )
    })?;
    ensure!(had_f32, "the model is fixed-point only already");
    Ok((out, robot))
}

/// Re-encode a blob (format 3 or the current one) in the current format
/// with its header changed by `f`, its cost-to-go section (if any) kept.
fn rewrite(blob: &[u8], f: impl FnOnce(ModelHeader) -> ModelHeader) -> Result<Vec<u8>> {
    rewrite_with_cost(blob, |h, c| (f(h), c))
}

/// Re-encode a blob (format 3 or the current one) in the current format
/// with its header and cost-to-go section changed by `f`.
pub fn rewrite_with_cost<'a>(
    blob: &'a [u8],
    f: impl FnOnce(ModelHeader<'a>, Option<CostHeader<'a>>) -> (ModelHeader<'a>, Option<CostHeader<'a>>),
) -> Result<Vec<u8>> {
    use s3f_core::model::{checked_body, decode_body, FORMAT_VERSION, OLDEST_READABLE};
    let (version, body) = checked_body(blob).map_err(|e| anyhow::anyhow!("{e}"))?;
    // A format-3 body is a format-4 body without a cost-to-go section.
    ensure!(
        (OLDEST_READABLE..=FORMAT_VERSION).contains(&version),
        "model format version {version} is not this build's ({FORMAT_VERSION}): run s3f requantize first"
    );
    let (h, c) = decode_body(version, body).map_err(|e| anyhow::anyhow!("{e}"))?;
    let (header, cost) = f(h, c);
    let extra = cost
        .as_ref()
        .map_or(0, |c| c.f32_weights.len() + c.q_weights.len());
    let mut buf = vec![0u8; blob.len() + extra + 4096];
    let n = encode_with(&header, cost.as_ref(), &mut buf).map_err(|e| anyhow::anyhow!("{e}"))?;
    buf.truncate(n);
    Ok(buf)
}

/// Format 2's header: format 3's without `q_bits` (its weights were int8).
#[derive(serde::Deserialize)]
#[cfg_attr(test, derive(serde::Serialize))]
struct HeaderV2<'a> {
    robot: &'a str,
    widths: heapless::Vec<u16, 8>,
    encoding: u8,
    input_mean: heapless::Vec<f32, { s3f_core::mlp::MAX_INPUTS }>,
    input_scale: heapless::Vec<f32, { s3f_core::mlp::MAX_INPUTS }>,
    tau: f32,
    substeps: u16,
    steps: u16,
    alpha: f32,
    beta: f32,
    mu: f32,
    #[allow(dead_code)]
    align: &'a [u8],
    f32_weights: &'a [u8],
    #[allow(dead_code)]
    q_weights: &'a [u8],
}

impl<'a> From<ModelHeader<'a>> for HeaderV2<'a> {
    /// Everything but `q_bits` (what [`requantize`] needs of either format).
    fn from(h: ModelHeader<'a>) -> Self {
        Self {
            robot: h.robot,
            widths: h.widths,
            encoding: h.encoding,
            input_mean: h.input_mean,
            input_scale: h.input_scale,
            tau: h.tau,
            substeps: h.substeps,
            steps: h.steps,
            alpha: h.alpha,
            beta: h.beta,
            mu: h.mu,
            align: h.align,
            f32_weights: h.f32_weights,
            q_weights: h.q_weights,
        }
    }
}

/// `blob` (format 2, 3 or the current one, any robot) with its fixed-point
/// weights requantised from its f32 weights at `bits`, everything else
/// kept; and the robot it is for. A cost-to-go section is requantised at
/// `bits` too when it has f32 weights, and kept as it is otherwise.
pub fn requantize(blob: &[u8], bits: WeightBits) -> Result<(Vec<u8>, String)> {
    use s3f_core::model::{checked_body, decode_body, FORMAT_VERSION, OLDEST_READABLE};
    let (version, body) = checked_body(blob).map_err(|e| anyhow::anyhow!("{e}"))?;
    let (h, cost): (HeaderV2, Option<CostHeader>) = match version {
        2 => (postcard::from_bytes(body)?, None),
        v if (OLDEST_READABLE..=FORMAT_VERSION).contains(&v) => {
            let (h, c) = decode_body(v, body).map_err(|e| anyhow::anyhow!("{e}"))?;
            (h.into(), c)
        }
        v => anyhow::bail!("model format version {v} is not supported (2 to {FORMAT_VERSION})"),
    };
    let cost_q = match &cost {
        Some(c) if !c.f32_weights.is_empty() => {
            let w: Vec<usize> = c.widths.iter().map(|&w| w as usize).collect();
            let p = f32_layers(&w, c.f32_weights).ok_or_else(|| {
                anyhow::anyhow!("model blob's cost-to-go f32 layers do not match its widths")
            })?;
            Some(quantise_layers(&w, &p, bits))
        }
        _ => None,
    };
    let cost = cost.map(|c| match &cost_q {
        Some(q) => CostHeader {
            q_bits: bits.bits(),
            q_weights: q,
            ..c
        },
        None => c,
    });
    let widths: Vec<usize> = h.widths.iter().map(|&w| w as usize).collect();
    ensure!(widths.len() >= 2, "model blob has fewer than two widths");
    ensure!(
        !h.f32_weights.is_empty(),
        "the model is fixed-point only (no f32 weights to requantize from): requantize the full blob"
    );
    let mut params = Vec::new();
    let mut at = 0;
    for w in widths.windows(2) {
        let n = 4 * (w[0] * w[1] + w[1]);
        let bytes = h
            .f32_weights
            .get(at..at + n)
            .ok_or_else(|| anyhow::anyhow!("model blob's f32 layers are short"))?;
        params.push(
            bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect::<Vec<f32>>(),
        );
        at += n;
    }
    ensure!(
        at == h.f32_weights.len(),
        "model blob's f32 layers are long"
    );
    let info = BlobInfo {
        robot: h.robot,
        encoding: h.encoding,
        mean: &h.input_mean,
        scale: &h.input_scale,
        tau: h.tau,
        substeps: h.substeps,
        steer: SteerSettings {
            steps: h.steps,
            alpha: h.alpha,
            beta: h.beta,
            mu: h.mu,
            ..SteerSettings::default()
        },
        weight_bits: bits,
    };
    Ok((
        encode_layers(&widths, &params, h.f32_weights, &info, cost.as_ref())?,
        h.robot.to_string(),
    ))
}

/// A dubins blob of `net` (6 inputs: encoding 1, unit normalisation scaled
/// by 0.3; tau 0.05 s in 2 sub-steps) with rollout settings `steer`, for
/// tests that need a model but not a trained one.
#[cfg(test)]
pub(crate) fn dubins_test_blob(net: &Net, steer: s3f_core::steer::SteerSettings) -> Vec<u8> {
    let info = BlobInfo {
        robot: "dubins",
        encoding: 1,
        mean: &[0.0; 6],
        scale: &[0.3; 6],
        tau: 0.05,
        substeps: 2,
        steer,
        weight_bits: WeightBits::I8,
    };
    blob(net, &info).expect("a valid test blob")
}

#[cfg(test)]
mod tests {
    use super::*;
    use s3f_core::model::MAGIC;

    fn dubins(bits: WeightBits) -> Vec<u8> {
        let net = Net::new(&[6, 8, 2], 4);
        let st = SteerSettings {
            alpha: 17.0,
            ..SteerSettings::default()
        };
        let mut b = dubins_test_blob(&net, st);
        if bits == WeightBits::I16 {
            b = requantize(&b, bits).unwrap().0;
        }
        b
    }

    #[test]
    fn requantize_round_trips_and_keeps_the_f32_policy() {
        let b8 = dubins(WeightBits::I8);
        let (b16, robot) = requantize(&b8, WeightBits::I16).unwrap();
        assert_eq!(robot, "dubins");
        let m16 = s3f_core::model::load(&b16, "dubins", 6, 2).unwrap();
        let m8 = s3f_core::model::load(&b8, "dubins", 6, 2).unwrap();
        assert_eq!((m8.header.q_bits, m16.header.q_bits), (8, 16));
        assert_eq!(m16.header.f32_weights, m8.header.f32_weights);
        assert_eq!(m16.header.alpha, 17.0);
        assert!(m16.header.q_weights.len() > m8.header.q_weights.len());
        // Back to int8: the bytes the exporter wrote in the first place.
        assert_eq!(requantize(&b16, WeightBits::I8).unwrap().0, b8);
    }

    /// Only the reward changes: weights, normalisation and rollout length
    /// read back the same; writing the model's own reward back gives its
    /// bytes; a corrupted blob is refused.
    #[test]
    fn with_reward_rewrites_the_reward_alone() {
        let b = dubins(WeightBits::I16);
        let st = SteerSettings {
            alpha: 40.0,
            beta: 2.0,
            mu: 0.3,
            ..SteerSettings::default()
        };
        let r = with_reward(&b, &st).unwrap();
        let (m, n) = (
            s3f_core::model::load(&b, "dubins", 6, 2).unwrap(),
            s3f_core::model::load(&r, "dubins", 6, 2).unwrap(),
        );
        assert_eq!(
            (n.header.alpha, n.header.beta, n.header.mu),
            (40.0, 2.0, 0.3)
        );
        assert_eq!(n.header.f32_weights, m.header.f32_weights);
        assert_eq!(n.header.q_weights, m.header.q_weights);
        assert_eq!(n.header.input_scale, m.header.input_scale);
        assert_eq!(n.header.steps, m.header.steps);
        assert_eq!(with_reward(&r, &m.header.steer_settings()).unwrap(), b);
        let mut bad = b.clone();
        let k = bad.len() - 1;
        bad[k] ^= 1;
        assert!(with_reward(&bad, &st).is_err());
    }

    /// The fixed-point-only blob is the same fixed-point policy (the same
    /// controls, bit for bit), refuses f32 inference with its own error,
    /// cannot be stripped twice nor requantised.
    #[test]
    fn fixed_only_keeps_the_fixed_point_policy() {
        use s3f_core::policy::MlpPolicy;
        use s3f_core::steer::Policy;
        let b = dubins(WeightBits::I16);
        let (q, robot) = fixed_only(&b).unwrap();
        assert_eq!(robot, "dubins");
        let (m, n) = (
            s3f_core::model::load(&b, "dubins", 6, 2).unwrap(),
            s3f_core::model::load(&q, "dubins", 6, 2).unwrap(),
        );
        assert!(n.mlp.is_none() && n.header.f32_weights.is_empty());
        assert!(q.len() + m.header.f32_weights.len() <= b.len() + 3);
        let d = s3f_core::robot::Dubins::default();
        let mut full = MlpPolicy::new(d, &m, true).unwrap();
        let mut only = MlpPolicy::new(d, &n, true).unwrap();
        for k in 0..20 {
            let x = [k as f32 * 0.3 - 3.0, 1.0, 0.2 * k as f32 - 2.0, 1.5];
            let g = [2.0, -1.0, 0.5, 0.0];
            assert_eq!(full.control(&x, &g), only.control(&x, &g));
        }
        assert_eq!(
            MlpPolicy::new(d, &n, false).err(),
            Some(s3f_core::Error::NoF32Network)
        );
        assert!(fixed_only(&q).is_err(), "fixed-point only already");
        assert!(requantize(&q, WeightBits::I8).is_err(), "no f32 weights");
        let mut bad = b.clone();
        bad[20] ^= 1;
        assert!(fixed_only(&bad).is_err(), "corrupted");
    }

    #[test]
    fn requantize_upgrades_format_2_and_refuses_bad_blobs() {
        let b8 = dubins(WeightBits::I8);
        let m = s3f_core::model::load(&b8, "dubins", 6, 2).unwrap();
        let v2: HeaderV2 = m.header.clone().into();
        let body = postcard::to_allocvec(&v2).unwrap();
        let mut old = MAGIC.to_vec();
        old.extend(2u16.to_le_bytes());
        old.extend((body.len() as u32).to_le_bytes());
        old.extend(crc32fast::hash(&body).to_le_bytes());
        old.extend(&body);
        // This build refuses to load it, and requantize brings it over.
        assert_eq!(
            s3f_core::model::load(&old, "dubins", 6, 2).err(),
            Some(s3f_core::model::ModelError::UnsupportedVersion(2))
        );
        let (new, _) = requantize(&old, WeightBits::I8).unwrap();
        assert_eq!(new, b8);
        let mut bad = b8.clone();
        let last = bad.len() - 1;
        bad[last] ^= 1;
        let e = requantize(&bad, WeightBits::I16).unwrap_err().to_string();
        assert!(e.contains("corrupted"), "{e}");
        assert!(requantize(b"S3FM", WeightBits::I16).is_err());
        let mut v9 = b8.clone();
        v9[4] = 9;
        let e = requantize(&v9, WeightBits::I16).unwrap_err().to_string();
        assert!(e.contains("version 9"), "{e}");
    }
}

/// The host-side rewriters (`requantize`, `strip`, reward changes) read
/// blobs too, in both formats: hostile ones must give an error, and what
/// they write must be a blob that s3f-core reads back.
#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;
    use s3f_core::model::checked_body;

    fn shipped(k: usize) -> Vec<u8> {
        let r = ["dubins", "trailer", "quadrotor"][k];
        let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../models/{r}.s3f"));
        std::fs::read(p).unwrap()
    }

    fn reseal(mut b: Vec<u8>, version: u16) -> Vec<u8> {
        if b.len() >= 14 {
            let len = (b.len() - 14) as u32;
            let crc = crc32fast::hash(&b[14..]);
            b[4..6].copy_from_slice(&version.to_le_bytes());
            b[6..10].copy_from_slice(&len.to_le_bytes());
            b[10..14].copy_from_slice(&crc.to_le_bytes());
        }
        b
    }

    proptest! {
        #![proptest_config(crate::fuzz::config(128))]

        #[test]
        fn mutated_blobs(
            k in 0usize..3,
            version in prop_oneof![Just(2u16), Just(3u16), Just(4u16)],
            edits in prop::collection::vec((prop_oneof![14usize..300, any::<usize>()], any::<u8>(), 0u8..3), 1..4),
        ) {
            let mut b = shipped(k);
            for &(p, x, op) in &edits {
                let i = p % b.len();
                match op {
                    0 => b[i] ^= x | 1,
                    1 => { b.insert(i, x); }
                    _ => { b.remove(i); }
                }
            }
            let b = reseal(b, version);
            let outs = [
                requantize(&b, WeightBits::I16).map(|r| r.0),
                fixed_only(&b).map(|r| r.0),
                with_reward(&b, &SteerSettings::default()),
            ];
            for out in outs.into_iter().flatten() {
                prop_assert!(checked_body(&out).is_ok());
            }
        }
    }
}
