//! `s3f eval-cost`'s figures: T̂ against the NLP's optimal time t_f on the
//! reference pairs, beside the weighted state metric (the ranking the
//! planner used before T̂) as it is and scaled by the constant that fits
//! t_f best; and the unreachable output against the policy's actual reach
//! on the same pairs.

use crate::references::Reference;
use crate::robot::RobotKind;
use anyhow::Result;
use plotters::prelude::*;
use s3f_core::policy::MlpPolicy;
use s3f_core::robot::Dynamics;
use s3f_core::space::distance;
use s3f_core::steer::{steer_policies, SteerScratch, Steering};
use std::path::Path;

/// The `q` quantile of `v` (NaN when empty), sorting `v`.
pub fn quantile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let pos = q * (v.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
}

/// Ranks from 1, ties given their mean rank.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        let mean = (i + j) as f64 / 2.0 + 1.0;
        for &k in &idx[i..=j] {
            r[k] = mean;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rank correlation of `a` and `b` (Pearson's on the ranks).
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let (ra, rb) = (ranks(a), ranks(b));
    let n = ra.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let (mut c, mut va, mut vb) = (0.0, 0.0, 0.0);
    for (x, y) in ra.iter().zip(&rb) {
        c += (x - ma) * (y - mb);
        va += (x - ma).powi(2);
        vb += (y - mb).powi(2);
    }
    c / (va * vb).sqrt()
}

/// Median and p90 of |est - t| / t.
pub fn rel_errors(est: &[f64], t: &[f64]) -> (f64, f64) {
    let mut e: Vec<f64> = est.iter().zip(t).map(|(a, b)| (a - b).abs() / b).collect();
    (quantile(&mut e, 0.5), quantile(&mut e, 0.9))
}

/// The constant c minimising the median of |c d - t| / t (searched over
/// every ratio t / d, where the optimum of a median of such terms lies
/// within a sample's breakpoint).
pub fn best_scale(d: &[f64], t: &[f64]) -> f64 {
    let mut cands: Vec<f64> = d
        .iter()
        .zip(t)
        .filter(|(d, _)| **d > 0.0)
        .map(|(d, t)| t / d)
        .collect();
    cands.sort_by(|a, b| a.total_cmp(b));
    cands.dedup();
    let score = |c: f64| {
        let s: Vec<f64> = d.iter().map(|v| c * v).collect();
        rel_errors(&s, t).0
    };
    // Every 4th candidate, then every one around the best of those.
    let coarse = cands
        .iter()
        .enumerate()
        .step_by(4)
        .map(|(i, &c)| (i, score(c)))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(0, |(i, _)| i);
    let lo = coarse.saturating_sub(8);
    let hi = (coarse + 8).min(cands.len().saturating_sub(1));
    (lo..=hi)
        .map(|i| (cands[i], score(cands[i])))
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map_or(1.0, |(c, _)| c)
}

/// Per-query figures.
#[derive(Clone, Debug)]
pub struct CostEval {
    /// The robot.
    pub robot: RobotKind,
    /// Pair index of each converged query.
    pub index: Vec<u64>,
    /// The NLP's optimal time, seconds.
    pub tf: Vec<f64>,
    /// T̂ (f32), seconds.
    pub est: Vec<f64>,
    /// T̂ in fixed point, seconds.
    pub est_fixed: Vec<f64>,
    /// The unreachable logit (f32).
    pub logit: Vec<f64>,
    /// The unreachable logit in fixed point.
    pub logit_fixed: Vec<f64>,
    /// The weighted state metric.
    pub metric: Vec<f64>,
    /// Whether the policy's rollout (the labels' steering) reached the goal.
    pub reached: Vec<bool>,
    /// The rollout's duration, seconds.
    pub policy_time: Vec<f64>,
    /// Non-converged references (infeasible and failed solves) and how
    /// many of them T̂ calls unreachable.
    pub unconverged: (usize, usize),
}

fn run_for<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    kind: RobotKind,
    robot: D,
    blob: &[u8],
    seed: u64,
    refs: &[Reference],
    queries: usize,
    r_error: f32,
) -> Result<CostEval> {
    let m = crate::steering::load::<D, NX, NU>(blob)?;
    let net = m.cost.as_ref().ok_or_else(|| {
        anyhow::anyhow!("the model has no cost-to-go section (s3f train-cost adds one)")
    })?;
    let steering = Steering {
        robot,
        prop: m.header.propagator(),
        settings: super::label_settings(m.header.steer_settings(), r_error),
    };
    let mut policy =
        MlpPolicy::new(robot, &m, m.mlp.is_none()).map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut scratch = Box::new(SteerScratch::<NX, NU>::new());
    let mut e = CostEval {
        robot: kind,
        index: Vec::new(),
        tf: Vec::new(),
        est: Vec::new(),
        est_fixed: Vec::new(),
        logit: Vec::new(),
        logit_fixed: Vec::new(),
        metric: Vec::new(),
        reached: Vec::new(),
        policy_time: Vec::new(),
        unconverged: (0, 0),
    };
    let conv: Vec<&Reference> = refs
        .iter()
        .filter(|r| r.converged())
        .take(queries)
        .collect();
    let last = conv.last().map_or(0, |r| r.index);
    let pb = crate::par::progress(conv.len() as u64, &format!("eval-cost {kind}"));
    for r in refs.iter().filter(|r| r.index <= last) {
        let (a, b) = crate::pairs::random_pair(kind, seed, r.index);
        let xa: [f32; NX] = core::array::from_fn(|i| a[i] as f32);
        let xb: [f32; NX] = core::array::from_fn(|i| b[i] as f32);
        let est = s3f_core::cost::estimate::<D, NX, NU>(net, &xa, &xb, false)
            .ok_or_else(|| anyhow::anyhow!("pair {}: no estimate", r.index))?;
        if !r.converged() {
            e.unconverged.0 += 1;
            e.unconverged.1 += (est.unreachable_logit > 0.0) as usize;
            continue;
        }
        let q = s3f_core::cost::estimate::<D, NX, NU>(net, &xa, &xb, true)
            .ok_or_else(|| anyhow::anyhow!("pair {}: no estimate", r.index))?;
        let out = steer_policies(
            &steering,
            None,
            core::iter::once(&mut policy),
            &xa,
            &xb,
            &mut |_| true,
            &mut scratch,
        );
        let (end, dur) = match out {
            Some(o) if !o.states.is_empty() => (o.states[o.states.len() - 1], o.duration as f64),
            _ => (xa, 0.0),
        };
        e.index.push(r.index);
        e.tf.push(r.tf);
        e.est.push(est.time as f64);
        e.est_fixed.push(q.time as f64);
        e.logit.push(est.unreachable_logit as f64);
        e.logit_fixed.push(q.unreachable_logit as f64);
        e.metric.push(distance(&robot, &xa, &xb) as f64);
        e.reached
            .push(dur > 0.0 && distance(&robot, &end, &xb) < r_error);
        e.policy_time.push(dur);
        pb.inc(1);
    }
    pb.finish();
    Ok(e)
}

/// Evaluate `blob`'s T̂ for `robot` on the first `queries` converged
/// references of `seed`.
pub fn evaluate(
    robot: RobotKind,
    blob: &[u8],
    seed: u64,
    refs: &[Reference],
    queries: usize,
    r_error: f32,
) -> Result<CostEval> {
    crate::with_robot!(robot, |r| run_for(
        robot, r, blob, seed, refs, queries, r_error
    ))
}

/// Columns of the summary CSV.
pub const SUMMARY_HEADER: [&str; 8] = [
    "robot",
    "estimator",
    "queries",
    "median_rel_error",
    "p90_rel_error",
    "spearman",
    "scale",
    "note",
];

impl CostEval {
    /// Summary rows: T̂ (f32, fixed point), the metric, the scaled metric.
    pub fn summary(&self) -> Vec<[String; 8]> {
        let n = self.tf.len();
        let c = best_scale(&self.metric, &self.tf);
        let scaled: Vec<f64> = self.metric.iter().map(|d| c * d).collect();
        let row = |name: &str, v: &[f64], scale: f64, note: &str| {
            let (m, p) = rel_errors(v, &self.tf);
            [
                self.robot.to_string(),
                name.to_string(),
                n.to_string(),
                format!("{m:.4}"),
                format!("{p:.4}"),
                format!("{:.4}", spearman(v, &self.tf)),
                format!("{scale:.4}"),
                note.to_string(),
            ]
        };
        vec![
            row("t_hat_f32", &self.est, 1.0, "learned cost-to-go"),
            row(
                "t_hat_fixed",
                &self.est_fixed,
                1.0,
                "learned cost-to-go, fixed point",
            ),
            row(
                "metric",
                &self.metric,
                1.0,
                "weighted state metric as it is",
            ),
            row(
                "metric_scaled",
                &scaled,
                c,
                "metric times the constant minimising the median relative error",
            ),
            row(
                "policy_time_reached",
                &self.reached_policy_times().0,
                1.0,
                "the policy's own time on the queries it reached (their count in queries)",
            ),
        ]
        .into_iter()
        .map(|mut r| {
            if r[1] == "policy_time_reached" {
                let (pt, tf) = self.reached_policy_times();
                let (m, p) = rel_errors(&pt, &tf);
                r[2] = pt.len().to_string();
                r[3] = format!("{m:.4}");
                r[4] = format!("{p:.4}");
                r[5] = format!("{:.4}", spearman(&pt, &tf));
            }
            r
        })
        .collect()
    }

    /// The policy's times and the NLP's on the reached queries.
    fn reached_policy_times(&self) -> (Vec<f64>, Vec<f64>) {
        self.reached
            .iter()
            .zip(self.policy_time.iter().zip(&self.tf))
            .filter(|(r, _)| **r)
            .map(|(_, (p, t))| (*p, *t))
            .unzip()
    }

    /// The unreachable output against the policy's reach: (accuracy, true
    /// positives, false positives, false negatives, true negatives) with
    /// "positive" = called unreachable; f32 then fixed point.
    pub fn reach_confusion(&self, fixed: bool) -> (f64, [usize; 4]) {
        let logits = if fixed {
            &self.logit_fixed
        } else {
            &self.logit
        };
        let mut c = [0usize; 4];
        for (l, r) in logits.iter().zip(&self.reached) {
            let called = *l > 0.0;
            let k = match (called, !r) {
                (true, true) => 0,
                (true, false) => 1,
                (false, true) => 2,
                (false, false) => 3,
            };
            c[k] += 1;
        }
        let n = logits.len().max(1) as f64;
        ((c[0] + c[3]) as f64 / n, c)
    }

    /// One line per figure, for the terminal and the model cards.
    pub fn describe(&self) -> String {
        let mut s = String::new();
        for r in self.summary() {
            s += &format!(
                "{} {:<20} n={:<5} median rel. error {:.3}  p90 {:.3}  Spearman {:.3}  (scale {})\n",
                r[0], r[1], r[2],
                r[3].parse::<f64>().unwrap_or(f64::NAN),
                r[4].parse::<f64>().unwrap_or(f64::NAN),
                r[5].parse::<f64>().unwrap_or(f64::NAN),
                r[6]
            );
        }
        for fixed in [false, true] {
            let (acc, c) = self.reach_confusion(fixed);
            s += &format!(
                "{} unreachable output ({}) vs the policy's reach: accuracy {:.3} (called unreachable: {} right, {} wrong; called reachable: {} wrong, {} right)\n",
                self.robot,
                if fixed { "fixed" } else { "f32" },
                acc, c[0], c[1], c[2], c[3]
            );
        }
        s += &format!(
            "{} references without an NLP optimum: {}, called unreachable by T̂: {}\n",
            self.robot, self.unconverged.0, self.unconverged.1
        );
        s
    }

    /// Per-query CSV.
    pub fn write_queries(&self, path: &Path) -> Result<()> {
        let mut w = csv::Writer::from_path(path)?;
        w.write_record([
            "index",
            "nlp_tf",
            "t_hat",
            "t_hat_fixed",
            "unreachable_logit",
            "unreachable_logit_fixed",
            "metric",
            "policy_reached",
            "policy_time",
        ])?;
        for i in 0..self.tf.len() {
            w.write_record([
                self.index[i].to_string(),
                format!("{:.6}", self.tf[i]),
                format!("{:.6}", self.est[i]),
                format!("{:.6}", self.est_fixed[i]),
                format!("{:.4}", self.logit[i]),
                format!("{:.4}", self.logit_fixed[i]),
                format!("{:.6}", self.metric[i]),
                (self.reached[i] as u8).to_string(),
                format!("{:.4}", self.policy_time[i]),
            ])?;
        }
        w.flush()?;
        Ok(())
    }

    /// Scatter of T̂ and the scaled metric against t_f (SVG or PNG by
    /// extension).
    pub fn scatter(&self, path: &Path, label: &str) -> Result<()> {
        crate::plot::register_fonts();
        let dims = (720, 640);
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("png"))
        {
            self.draw(BitMapBackend::new(path, dims).into_drawing_area(), label)
        } else {
            self.draw(SVGBackend::new(path, dims).into_drawing_area(), label)
        }
    }

    fn draw<DB: DrawingBackend>(
        &self,
        root: DrawingArea<DB, plotters::coord::Shift>,
        label: &str,
    ) -> Result<()>
    where
        DB::ErrorType: 'static,
    {
        root.fill(&WHITE)?;
        let c = best_scale(&self.metric, &self.tf);
        let top = self
            .tf
            .iter()
            .chain(&self.est)
            .fold(0.0f64, |m, v| m.max(*v))
            .max(1.0)
            * 1.05;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                format!(
                    "{label}: estimated vs NLP optimal time ({} queries)",
                    self.tf.len()
                ),
                ("sans-serif", 18),
            )
            .margin(14)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..top, 0.0..top)?;
        chart
            .configure_mesh()
            .x_desc("NLP optimal time t_f (s)")
            .y_desc("estimate (s)")
            .label_style(("sans-serif", 13))
            .draw()?;
        chart.draw_series(std::iter::once(PathElement::new(
            vec![(0.0, 0.0), (top, top)],
            RGBColor(120, 120, 120).stroke_width(1),
        )))?;
        let red = RGBColor(220, 60, 30);
        let blue = RGBColor(30, 80, 220);
        chart
            .draw_series(
                self.tf
                    .iter()
                    .zip(&self.metric)
                    .map(|(t, d)| Circle::new((*t, (c * d).min(top)), 2, red.mix(0.35).filled())),
            )?
            .label(format!("metric x {c:.2}"))
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, red.filled()));
        chart
            .draw_series(
                self.tf
                    .iter()
                    .zip(&self.est)
                    .map(|(t, e)| Circle::new((*t, e.min(top)), 2, blue.mix(0.5).filled())),
            )?
            .label("T̂ (f32)")
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, blue.filled()));
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()?;
        root.present()
            .map_err(|e| anyhow::anyhow!("cannot write the plot: {e}"))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rank_statistics() {
        assert_eq!(ranks(&[3.0, 1.0, 2.0, 2.0]), vec![4.0, 1.0, 2.5, 2.5]);
        let a = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert!((spearman(&a, &[2.0, 4.0, 9.0, 16.0, 100.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&a, &[5.0, 4.0, 3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        let mut v = vec![4.0, 1.0, 3.0, 2.0];
        assert_eq!(quantile(&mut v, 0.5), 2.5);
        // A metric that is the time over 3 is scaled back by 3 exactly.
        let t: Vec<f64> = (1..50).map(|i| i as f64 * 0.3).collect();
        let d: Vec<f64> = t.iter().map(|v| v / 3.0).collect();
        assert!((best_scale(&d, &t) - 3.0).abs() < 1e-9);
        assert_eq!(rel_errors(&t, &t), (0.0, 0.0));
    }
}
