//! Fitting T̂: a tanh MLP on [`Labelled`] pairs with two heads, squared
//! error on the normalised log time (reached pairs only) and logistic loss
//! on "unreachable" (all pairs, optionally the rare unreachable ones
//! weighted up); Adam on the training code's GEMM network,
//! the pairs of one rollout held out together. [`attach`] writes the fit
//! into a model blob (f32 and fixed point), leaving the policy's bytes as
//! they were.

use super::data::Labelled;
use crate::train::export::{quantise_layers, rewrite_with_cost};
use crate::train::net::{Adam, Net};
use anyhow::{ensure, Result};
use s3f_core::mlp::WeightBits;
use s3f_core::model::CostHeader;
use s3f_core::rng::Rng;

/// How to fit.
#[derive(Clone, Debug, PartialEq)]
pub struct FitSettings {
    /// Hidden layer widths.
    pub hidden: Vec<usize>,
    /// Passes over the training pairs.
    pub epochs: usize,
    /// Pairs per step.
    pub batch: usize,
    /// Adam's learning rate at the start (cosine decay to 1 % of it).
    pub lr: f32,
    /// Share of rollouts held out for validation.
    pub holdout: f32,
    /// Seed of the initial weights and the shuffles.
    pub seed: u64,
    /// Weight the rare unreachable pairs' logistic loss up, by
    /// sqrt(reached / unreachable) (at most 10). Off by default: on the
    /// quadrotor it made the output call 55 % of the evaluation queries
    /// unreachable, a third of them wrongly.
    pub balance_unreachable: bool,
}

impl Default for FitSettings {
    fn default() -> Self {
        Self {
            hidden: vec![64, 64],
            epochs: 60,
            batch: 256,
            lr: 2e-3,
            holdout: 0.1,
            seed: 5,
            balance_unreachable: false,
        }
    }
}

impl FitSettings {
    /// Refuse settings that cannot fit.
    pub fn validate(&self) -> Result<()> {
        ensure!(
            !self.hidden.is_empty() && self.hidden.len() < s3f_core::mlp::MAX_LAYERS,
            "1 to {} hidden layers",
            s3f_core::mlp::MAX_LAYERS - 1
        );
        ensure!(
            self.hidden
                .iter()
                .all(|&w| (1..=s3f_core::mlp::MAX_WIDTH).contains(&w)),
            "hidden widths 1 to {}",
            s3f_core::mlp::MAX_WIDTH
        );
        ensure!(
            self.epochs > 0 && self.batch > 0,
            "positive epochs and batch"
        );
        ensure!(
            self.lr > 0.0 && self.lr.is_finite(),
            "positive learning rate"
        );
        ensure!((0.0..0.5).contains(&self.holdout), "holdout in [0, 0.5)");
        Ok(())
    }
}

/// A fitted regressor and its normalisation.
#[derive(Clone, Debug)]
pub struct Fitted {
    /// The network (outputs: normalised log time, unreachable logit).
    pub net: Net,
    /// Input encoding identifier.
    pub encoding: u8,
    /// Per-input offsets.
    pub mean: Vec<f32>,
    /// Per-input factors.
    pub scale: Vec<f32>,
    /// ln t = log_mean + log_scale * y0.
    pub log_mean: f32,
    /// See `log_mean`.
    pub log_scale: f32,
    /// The longest labelled time, seconds.
    pub max_time: f32,
    /// Held-out figures after the last epoch.
    pub validation: Validation,
}

/// Held-out figures.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Validation {
    /// Pairs held out.
    pub pairs: usize,
    /// Median |T̂ - t| / t on reached held-out pairs.
    pub median_rel_error: f64,
    /// Share of held-out pairs whose unreachable output is right.
    pub reach_accuracy: f64,
}

fn sigmoid(z: f32) -> f32 {
    1.0 / (1.0 + (-z).exp())
}

/// Fit `data` under `s`.
pub fn fit(data: &Labelled, s: &FitSettings, mut log: impl FnMut(&str)) -> Result<Fitted> {
    s.validate()?;
    ensure!(data.len() >= 16, "too few pairs to fit ({})", data.len());
    let n_in = data.n_in;
    // Rollouts held out whole, chosen by a hash of their index.
    let held = |g: u32| {
        let h = (g as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 40;
        (h as f64 / (1u64 << 24) as f64) < s.holdout as f64
    };
    let (train, valid): (Vec<usize>, Vec<usize>) =
        (0..data.len()).partition(|&i| !held(data.group[i]));
    ensure!(
        !train.is_empty(),
        "no training pairs left after the holdout"
    );
    // Normalisation from the training pairs.
    let mut mean = vec![0.0f64; n_in];
    let mut sq = vec![0.0f64; n_in];
    for &i in &train {
        for (k, v) in data.x[i * n_in..(i + 1) * n_in].iter().enumerate() {
            mean[k] += *v as f64;
            sq[k] += (*v as f64).powi(2);
        }
    }
    let n = train.len() as f64;
    let mean: Vec<f32> = mean.iter().map(|m| (m / n) as f32).collect();
    let scale: Vec<f32> = sq
        .iter()
        .zip(&mean)
        .map(|(q, m)| {
            let var = q / n - (*m as f64).powi(2);
            (1.0 / var.max(1e-6).sqrt()) as f32
        })
        .collect();
    let logs: Vec<f64> = train
        .iter()
        .filter(|&&i| data.t[i].is_finite())
        .map(|&i| (data.t[i] as f64).ln())
        .collect();
    ensure!(!logs.is_empty(), "no reached pairs to learn times from");
    let lm = logs.iter().sum::<f64>() / logs.len() as f64;
    let ls = (logs.iter().map(|v| (v - lm).powi(2)).sum::<f64>() / logs.len() as f64)
        .sqrt()
        .max(1e-3);
    let max_time = train
        .iter()
        .map(|&i| data.t[i])
        .filter(|t| t.is_finite())
        .fold(0.0f32, f32::max);
    // Unreachable pairs are rare (every sub-piece of a rollout is reached):
    // optionally their logistic loss is weighted by sqrt(reached /
    // unreachable), at most 10, so that the logit learns them instead of
    // nearly always saying "reached".
    let n_u = train.iter().filter(|&&i| !data.t[i].is_finite()).count();
    let w_u = if n_u == 0 || !s.balance_unreachable {
        1.0
    } else {
        ((logs.len() as f32 / n_u as f32).sqrt()).clamp(1.0, 10.0)
    };
    let inputs = |idx: &[usize]| -> Vec<f32> {
        let mut x = Vec::with_capacity(idx.len() * n_in);
        for &i in idx {
            for k in 0..n_in {
                x.push((data.x[i * n_in + k] - mean[k]) * scale[k]);
            }
        }
        x
    };
    let mut widths = vec![n_in];
    widths.extend(&s.hidden);
    widths.push(s3f_core::model::COST_OUTPUTS);
    let mut net = Net::new(&widths, s.seed);
    let mut adam = Adam::new(&net);
    let mut rng = Rng::new(s.seed ^ 0xC057);
    let mut order = train.clone();
    let steps_per_epoch = order.len().div_ceil(s.batch);
    let total = (steps_per_epoch * s.epochs) as f32;
    let mut step = 0usize;
    for epoch in 0..s.epochs {
        for i in (1..order.len()).rev() {
            order.swap(i, rng.below(i as u32 + 1) as usize);
        }
        let mut loss = 0.0f64;
        for chunk in order.chunks(s.batch) {
            let x = inputs(chunk);
            let act = net.forward(&x, chunk.len());
            let y = &act.a[act.a.len() - 1];
            let b = chunk.len() as f32;
            let mut dy = vec![0.0f32; 2 * chunk.len()];
            for (r, &i) in chunk.iter().enumerate() {
                let t = data.t[i];
                let p = sigmoid(y[2 * r + 1]);
                let unreachable = !t.is_finite();
                let (label, w) = if unreachable { (1.0, w_u) } else { (0.0, 1.0) };
                dy[2 * r + 1] = w * (p - label) / b;
                loss -=
                    (w * (if unreachable { p } else { 1.0 - p }).max(1e-7).ln()) as f64 / b as f64;
                if !unreachable {
                    let target = ((t as f64).ln() - lm) / ls;
                    let e = y[2 * r] - target as f32;
                    dy[2 * r] = 2.0 * e / b;
                    loss += (e * e / b) as f64;
                }
            }
            let g = net.backward(&act, &dy);
            let lr = s.lr
                * (0.01 + 0.99 * 0.5 * (1.0 + (std::f32::consts::PI * step as f32 / total).cos()));
            adam.step(&mut net, &g, lr, 0.0);
            step += 1;
        }
        if epoch % 10 == 9 || epoch + 1 == s.epochs {
            let v = validate(&net, data, &valid, &inputs, lm, ls);
            log(&format!(
                "epoch {}: training loss {:.4}, held out: {} pairs, median relative error {:.3}, reach accuracy {:.3}",
                epoch + 1,
                loss / steps_per_epoch as f64,
                v.pairs,
                v.median_rel_error,
                v.reach_accuracy
            ));
        }
    }
    let validation = validate(&net, data, &valid, &inputs, lm, ls);
    Ok(Fitted {
        net,
        encoding: data.encoding,
        mean,
        scale,
        log_mean: lm as f32,
        log_scale: ls as f32,
        max_time,
        validation,
    })
}

fn validate(
    net: &Net,
    data: &Labelled,
    idx: &[usize],
    inputs: &impl Fn(&[usize]) -> Vec<f32>,
    lm: f64,
    ls: f64,
) -> Validation {
    if idx.is_empty() {
        return Validation::default();
    }
    let act = net.forward(&inputs(idx), idx.len());
    let y = &act.a[act.a.len() - 1];
    let mut rel = Vec::new();
    let mut right = 0usize;
    for (r, &i) in idx.iter().enumerate() {
        let t = data.t[i];
        right += ((y[2 * r + 1] > 0.0) != t.is_finite()) as usize;
        if t.is_finite() {
            let est = (lm + ls * y[2 * r] as f64).exp();
            rel.push((est - t as f64).abs() / t as f64);
        }
    }
    Validation {
        pairs: idx.len(),
        median_rel_error: super::eval::quantile(&mut rel, 0.5),
        reach_accuracy: right as f64 / idx.len() as f64,
    }
}

/// `blob` (the current format) with `fit` as its cost-to-go section, the
/// fixed-point twin at the policy's weight width; the policy's sections
/// byte for byte as they were. A fixed-point-only blob gets a
/// fixed-point-only section.
pub fn attach(blob: &[u8], fit: &Fitted) -> Result<Vec<u8>> {
    let f: Vec<u8> = fit
        .net
        .params
        .iter()
        .flat_map(|p| p.iter().flat_map(|v| v.to_le_bytes()))
        .collect();
    let widths: Vec<u16> = fit.net.widths.iter().map(|&w| w as u16).collect();
    let mut q = Vec::new();
    let mut bits = 0u8;
    let mut fixed_only = false;
    // First pass: the policy's weight width and whether it is stripped.
    rewrite_with_cost(blob, |h, c| {
        bits = h.q_bits;
        fixed_only = h.f32_weights.is_empty();
        (h, c)
    })?;
    let wb = WeightBits::from_bits(bits)
        .ok_or_else(|| anyhow::anyhow!("unknown weight width {bits}"))?;
    q.extend(quantise_layers(&fit.net.widths, &fit.net.params, wb));
    let cost = CostHeader {
        widths: heapless::Vec::from_slice(&widths)
            .map_err(|_| anyhow::anyhow!("too many layers"))?,
        encoding: fit.encoding,
        input_mean: heapless::Vec::from_slice(&fit.mean)
            .map_err(|_| anyhow::anyhow!("too many inputs"))?,
        input_scale: heapless::Vec::from_slice(&fit.scale)
            .map_err(|_| anyhow::anyhow!("too many inputs"))?,
        log_time_mean: fit.log_mean,
        log_time_scale: fit.log_scale,
        max_time: fit.max_time,
        q_bits: bits,
        align: &[],
        f32_weights: if fixed_only { &[] } else { &f },
        q_weights: &q,
    };
    rewrite_with_cost(blob, |h, _| (h, Some(cost.clone())))
}
