//! A trained [`Net`] to a model blob: f32 layers as they are, and their
//! fixed-point twins (int8 weights with one scale per output channel, the
//! requantisation multiplier `round(s * 2^24)`, biases in Q12), the
//! normalisation and the rollout settings, under s3f-core's header.

use super::net::Net;
use anyhow::{ensure, Result};
use s3f_core::model::{encode, ModelHeader};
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
}

/// f32 layer bytes (little-endian weights then biases).
fn dense_bytes(p: &[f32]) -> Vec<u8> {
    p.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// One layer in s3f-core's `DenseQ` layout.
pub fn quantise(p: &[f32], n_in: usize, n_out: usize) -> Vec<u8> {
    let (w, b) = p.split_at(n_in * n_out);
    let mut q = Vec::with_capacity(n_in * n_out + 8 * n_out);
    let mut mults = Vec::with_capacity(4 * n_out);
    for o in 0..n_out {
        let row = &w[o * n_in..(o + 1) * n_in];
        // A dead row gets a harmless unit scale (all its weights are 0).
        let max = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let s = if max > 0.0 { max / 127.0 } else { 1.0 };
        q.extend(
            row.iter()
                .map(|v| (v / s).round().clamp(-127.0, 127.0) as i8 as u8),
        );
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
    let mut f = Vec::new();
    let mut q = Vec::new();
    for (l, p) in net.params.iter().enumerate() {
        let (i, o) = (net.widths[l], net.widths[l + 1]);
        f.extend(dense_bytes(p));
        q.extend(quantise(p, i, o));
    }
    let widths: Vec<u16> = net.widths.iter().map(|&w| w as u16).collect();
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
        align: &[],
        f32_weights: &f,
        q_weights: &q,
    };
    let mut buf = vec![0u8; f.len() + q.len() + 4096];
    let n = encode(&header, &mut buf).map_err(|e| anyhow::anyhow!("{e}"))?;
    buf.truncate(n);
    Ok(buf)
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
    };
    blob(net, &info).expect("a valid test blob")
}
