//! `s3f eval-steer`'s figures: a model steered toward every NLP reference
//! query in f32 and in fixed point, scored as the paper scores S3F (the
//! distance left to the goal, d_f / d_s <= 0.1, and the cost against the
//! optimum, <= 1.25 x NLP), written as a CSV row per query, a summary row
//! per model and CDF curves. The distance criterion is also reported in the
//! plain Euclidean state distance (angles wrapped, no weights), so the
//! figures compare with work that does not use the project's metric.
//! The quadrotor's figures are also split by the pair's yaw change
//! (at most pi/2, the shipped data's range, and beyond).

use crate::pairs::Region;
use crate::plot::{cdf_plot, Curve};
use crate::references::Reference;
use crate::robot::RobotKind;
use crate::steering::{self, Options};
use anyhow::Result;
use s3f_core::robot::{DimKind, Dynamics};
use std::path::Path;

/// Per-query figures of one model in one arithmetic.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Steered {
    /// Distance left to the goal at the rollout's end (state metric).
    pub df: Vec<f64>,
    /// The same in the plain Euclidean state distance ([`euclidean`]).
    pub df_euclid: Vec<f64>,
    /// Duration of the steered trajectory, seconds.
    pub cost: Vec<f64>,
    /// Whether the trajectory stayed within the state bounds.
    pub admissible: Vec<bool>,
    /// Wall time of the steer call, seconds.
    pub secs: Vec<f64>,
}

/// One model's evaluation on one robot's converged references.
#[derive(Clone, Debug)]
pub struct Evaluation {
    /// Name of the model in files and legends (its file stem).
    pub label: String,
    /// The robot.
    pub robot: RobotKind,
    /// The queries: converged references, in pair order.
    pub queries: Vec<Reference>,
    /// Random pairs tried to find them (the rest had no NLP optimum).
    pub attempted: usize,
    /// Start distance d_s of every query (state metric).
    pub ds: Vec<f64>,
    /// Start distance of every query in the plain Euclidean state distance.
    pub ds_euclid: Vec<f64>,
    /// Yaw change of every query, the short way round (quadrotor; empty
    /// for the other robots).
    pub yaw: Vec<f64>,
    /// The f32 policy's figures.
    pub f32: Steered,
    /// The fixed-point policy's figures.
    pub fixed: Steered,
}

/// Columns of the per-query CSV (`_euclid`: the plain Euclidean state
/// distance, angles wrapped).
pub const QUERY_HEADER: [&str; 15] = [
    "index",
    "d_s",
    "d_f",
    "s3f_cost",
    "nlp_cost",
    "d_f_fixed",
    "s3f_cost_fixed",
    "steer_s",
    "steer_s_fixed",
    "nlp_s",
    "admissible",
    "admissible_fixed",
    "d_s_euclid",
    "d_f_euclid",
    "d_f_euclid_fixed",
];

/// Columns of `summary.csv`, a row per model (`_euclid`: d_f / d_s <= 0.1
/// in the plain Euclidean state distance, alone and with the cost).
pub const SUMMARY_HEADER: [&str; 21] = [
    "label",
    "robot",
    "queries",
    "reach_f32",
    "cost_f32",
    "reach_fixed",
    "cost_fixed",
    "both_f32",
    "both_fixed",
    "admissible_f32",
    "admissible_fixed",
    "all_f32",
    "all_fixed",
    "steer_ms_f32",
    "steer_ms_fixed",
    "nlp_ms",
    "nlp_over_steer",
    "reach_euclid_f32",
    "reach_euclid_fixed",
    "both_euclid_f32",
    "both_euclid_fixed",
];

/// The shares of queries one arithmetic meets the paper's criteria on.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scores {
    /// d_f / d_s <= 0.1.
    pub reach: f64,
    /// Cost <= 1.25 x NLP.
    pub cost: f64,
    /// Both at once (reach and cost can trade against each other through
    /// the reward; this cannot).
    pub both: f64,
    /// Within the state bounds (the paper does not say; the NLP's
    /// trajectories always are).
    pub admissible: f64,
    /// Both criteria, admissibly.
    pub all: f64,
    /// Mean wall time of a steer call, seconds.
    pub mean_steer_s: f64,
    /// d_f / d_s <= 0.1 in the plain Euclidean state distance.
    pub reach_euclid: f64,
    /// That and the cost criterion at once.
    pub both_euclid: f64,
}

fn frac(v: impl Iterator<Item = bool>) -> f64 {
    let (mut k, mut n) = (0usize, 0usize);
    for b in v {
        k += b as usize;
        n += 1;
    }
    k as f64 / n.max(1) as f64
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// The plain Euclidean distance between two states: every dimension in its
/// own unit, unweighted, circular angles the short way round.
pub fn euclidean<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    a: &[f64],
    b: &[f64],
) -> f64 {
    use std::f64::consts::TAU;
    (0..NX)
        .map(|i| {
            let mut d = b[i] - a[i];
            if D::KINDS[i] == (DimKind::Angle { wrap: true }) {
                d -= TAU * (d / TAU).round();
            }
            d * d
        })
        .sum::<f64>()
        .sqrt()
}

/// Steer from every query's start to its goal in f32 and in fixed point
/// (models loaded once, one thread: the steer times are figures too).
fn steer_queries<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    kind: RobotKind,
    blob: &[u8],
    ensemble: &[Vec<u8>],
    (region, seed): (Region, u64),
    opts: Options,
    queries: &[Reference],
) -> Result<([Vec<f64>; 3], [Steered; 2])> {
    let m = steering::load_models::<D, NX, NU>(blob, ensemble)?;
    let mut work = steering::Work::boxed();
    let mut out = [Steered::default(), Steered::default()];
    let (mut ds, mut ds_euclid, mut yaw) = (vec![], vec![], vec![]);
    for r in queries {
        let (a, b) = crate::pairs::random_pair_in(kind, region, seed, r.index);
        yaw.extend(crate::pairs::yaw_change(kind, (&a, &b)));
        for (fixed_point, st) in [false, true].into_iter().zip(out.iter_mut()) {
            let o = Options {
                fixed_point,
                ..opts
            };
            let o = steering::steer(robot, &m, &o, &mut work, &a, &b)?;
            if !fixed_point {
                ds.push(o.ds);
                ds_euclid.push(euclidean::<D, NX, NU>(&a, &b));
            }
            st.df.push(o.df);
            st.df_euclid.push(euclidean::<D, NX, NU>(&o.end, &b));
            st.cost.push(o.duration);
            st.admissible.push(o.admissible);
            st.secs.push(o.secs);
        }
    }
    Ok(([ds, ds_euclid, yaw], out))
}

/// Evaluate the model `blob` (with `ensemble` members beside it, steered
/// with `opts`; its arithmetic is overridden: both are scored) on the first
/// `queries` converged references of `refs` (sorted by index, as
/// [`crate::references::references`] returns them), the pairs of `seed`
/// in `region`.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    label: String,
    robot: RobotKind,
    blob: &[u8],
    ensemble: &[Vec<u8>],
    (region, seed): (Region, u64),
    opts: Options,
    refs: &[Reference],
    queries: usize,
) -> Result<Evaluation> {
    let conv: Vec<Reference> = refs
        .iter()
        .filter(|r| r.converged())
        .take(queries)
        .cloned()
        .collect();
    let attempted = refs
        .iter()
        .take_while(|r| conv.last().is_none_or(|l| r.index <= l.index))
        .count();
    let ([ds, ds_euclid, yaw], [f32, fixed]) = crate::with_robot!(robot, |r| steer_queries(
        r,
        robot,
        blob,
        ensemble,
        (region, seed),
        opts,
        &conv
    ))?;
    Ok(Evaluation {
        label,
        robot,
        queries: conv,
        attempted,
        ds,
        ds_euclid,
        yaw,
        f32,
        fixed,
    })
}

impl Steered {
    fn pick(&self, keep: &[bool]) -> Steered {
        fn pick<T: Clone>(v: &[T], keep: &[bool]) -> Vec<T> {
            v.iter()
                .zip(keep)
                .filter(|(_, &k)| k)
                .map(|(x, _)| x.clone())
                .collect()
        }
        Steered {
            df: pick(&self.df, keep),
            df_euclid: pick(&self.df_euclid, keep),
            cost: pick(&self.cost, keep),
            admissible: pick(&self.admissible, keep),
            secs: pick(&self.secs, keep),
        }
    }
}

impl Evaluation {
    /// The queries `keep` marks, as an evaluation of their own labelled
    /// `label` (`attempted` then counts the kept queries alone).
    pub fn subset(&self, label: String, keep: &[bool]) -> Evaluation {
        let pick = |v: &[f64]| -> Vec<f64> {
            v.iter()
                .zip(keep)
                .filter(|(_, &k)| k)
                .map(|(x, _)| *x)
                .collect()
        };
        let queries: Vec<Reference> = self
            .queries
            .iter()
            .zip(keep)
            .filter(|(_, &k)| k)
            .map(|(r, _)| r.clone())
            .collect();
        Evaluation {
            label,
            robot: self.robot,
            attempted: queries.len(),
            queries,
            ds: pick(&self.ds),
            ds_euclid: pick(&self.ds_euclid),
            yaw: pick(&self.yaw),
            f32: self.f32.pick(keep),
            fixed: self.fixed.pick(keep),
        }
    }

    /// The quadrotor's queries split by yaw change, at most pi/2 (the
    /// default region's range) and beyond, each part labelled
    /// `LABEL yaw<=pi/2` / `LABEL yaw>pi/2`; none unless both parts have
    /// queries (the default region's never turn beyond pi/2; the other
    /// robots have no yaw).
    pub fn split_by_yaw(&self) -> Vec<Evaluation> {
        let half = std::f64::consts::FRAC_PI_2;
        let small: Vec<bool> = self.yaw.iter().map(|&y| y <= half).collect();
        if self.yaw.len() != self.queries.len() || small.iter().all(|&s| s == small[0]) {
            return vec![];
        }
        let big: Vec<bool> = small.iter().map(|&s| !s).collect();
        vec![
            self.subset(format!("{} yaw<=pi/2", self.label), &small),
            self.subset(format!("{} yaw>pi/2", self.label), &big),
        ]
    }

    /// d_f / d_s of every query.
    pub fn distance_ratios(&self, s: &Steered) -> Vec<f64> {
        s.df.iter().zip(&self.ds).map(|(f, d)| f / d).collect()
    }

    /// d_f / d_s of every query in the plain Euclidean state distance.
    pub fn euclid_ratios(&self, s: &Steered) -> Vec<f64> {
        s.df_euclid
            .iter()
            .zip(&self.ds_euclid)
            .map(|(f, d)| f / d)
            .collect()
    }

    /// Steered cost over NLP cost of every query.
    pub fn cost_ratios(&self, s: &Steered) -> Vec<f64> {
        s.cost
            .iter()
            .zip(&self.queries)
            .map(|(c, r)| c / r.tf)
            .collect()
    }

    /// The criteria's shares for one arithmetic's figures.
    pub fn scores(&self, s: &Steered) -> Scores {
        let (d, c) = (self.distance_ratios(s), self.cost_ratios(s));
        let meets: Vec<bool> = d
            .iter()
            .zip(&c)
            .map(|(&d, &c)| d <= 0.1 && c <= 1.25)
            .collect();
        let e = self.euclid_ratios(s);
        Scores {
            reach: frac(d.iter().map(|&v| v <= 0.1)),
            cost: frac(c.iter().map(|&v| v <= 1.25)),
            both: frac(meets.iter().copied()),
            admissible: frac(s.admissible.iter().copied()),
            all: frac(meets.iter().zip(&s.admissible).map(|(&m, &ok)| m && ok)),
            mean_steer_s: mean(&s.secs),
            reach_euclid: frac(e.iter().map(|&v| v <= 0.1)),
            both_euclid: frac(e.iter().zip(&c).map(|(&e, &c)| e <= 0.1 && c <= 1.25)),
        }
    }

    /// Mean NLP solve time of the queries, seconds.
    pub fn nlp_mean_s(&self) -> f64 {
        mean(&self.queries.iter().map(|r| r.solve_s).collect::<Vec<_>>())
    }

    /// Write the per-query CSV ([`QUERY_HEADER`]).
    pub fn write_queries(&self, path: &Path) -> Result<()> {
        let (f, q) = (&self.f32, &self.fixed);
        let mut w = csv::Writer::from_path(path)?;
        w.write_record(QUERY_HEADER)?;
        for (i, r) in self.queries.iter().enumerate() {
            w.write_record([
                r.index.to_string(),
                format!("{:.6}", self.ds[i]),
                format!("{:.6}", f.df[i]),
                format!("{:.4}", f.cost[i]),
                format!("{:.6}", r.tf),
                format!("{:.6}", q.df[i]),
                format!("{:.4}", q.cost[i]),
                format!("{:.6}", f.secs[i]),
                format!("{:.6}", q.secs[i]),
                format!("{:.6}", r.solve_s),
                (f.admissible[i] as u8).to_string(),
                (q.admissible[i] as u8).to_string(),
                format!("{:.6}", self.ds_euclid[i]),
                format!("{:.6}", f.df_euclid[i]),
                format!("{:.6}", q.df_euclid[i]),
            ])?;
        }
        w.flush()?;
        Ok(())
    }

    /// This model's row of `summary.csv` ([`SUMMARY_HEADER`]).
    pub fn summary_record(&self) -> Vec<String> {
        let (f, q) = (self.scores(&self.f32), self.scores(&self.fixed));
        let nlp_s = self.nlp_mean_s();
        vec![
            self.label.clone(),
            self.robot.to_string(),
            self.queries.len().to_string(),
            format!("{:.4}", f.reach),
            format!("{:.4}", f.cost),
            format!("{:.4}", q.reach),
            format!("{:.4}", q.cost),
            format!("{:.4}", f.both),
            format!("{:.4}", q.both),
            format!("{:.4}", f.admissible),
            format!("{:.4}", q.admissible),
            format!("{:.4}", f.all),
            format!("{:.4}", q.all),
            format!("{:.4}", 1e3 * f.mean_steer_s),
            format!("{:.4}", 1e3 * q.mean_steer_s),
            format!("{:.2}", 1e3 * nlp_s),
            format!("{:.1}", nlp_s / f.mean_steer_s.max(1e-12)),
            format!("{:.4}", f.reach_euclid),
            format!("{:.4}", q.reach_euclid),
            format!("{:.4}", f.both_euclid),
            format!("{:.4}", q.both_euclid),
        ]
    }

    /// The figures in words, a few lines for a terminal.
    pub fn describe(&self) -> String {
        let line = |s: &Scores| {
            format!(
                "d_f/d_s <= 0.1 on {:5.1}%, cost <= 1.25 x NLP on {:5.1}%, both {:5.1}%; within the state bounds {:5.1}%, all three {:5.1}%; mean steer {:.3} ms\n               plain Euclidean distance (angles wrapped): d_f/d_s <= 0.1 on {:5.1}%, with the cost {:5.1}%",
                100.0 * s.reach,
                100.0 * s.cost,
                100.0 * s.both,
                100.0 * s.admissible,
                100.0 * s.all,
                1e3 * s.mean_steer_s,
                100.0 * s.reach_euclid,
                100.0 * s.both_euclid
            )
        };
        let (f, q) = (self.scores(&self.f32), self.scores(&self.fixed));
        let nlp_s = self.nlp_mean_s();
        format!(
            "{} ({}, {} queries of {} random pairs; the rest had no NLP optimum):\n  f32:         {}\n  fixed point: {}\n  NLP mean solve {:.1} ms: S3F (f32) steers {:.0}x faster",
            self.label,
            self.robot,
            self.queries.len(),
            self.attempted,
            line(&f),
            line(&q),
            1e3 * nlp_s,
            nlp_s / f.mean_steer_s.max(1e-12)
        )
    }

    /// CDF curves of d_f / d_s and of the cost ratio, f32 solid and fixed
    /// point dashed, in palette colour `colour`.
    pub fn curves(&self, colour: usize) -> (Vec<Curve>, Vec<Curve>) {
        let (mut dist, mut cost) = (vec![], vec![]);
        for (s, dashed, tag) in [(&self.f32, false, "f32"), (&self.fixed, true, "fixed")] {
            dist.push(Curve {
                label: format!("{} {tag}", self.label),
                values: self.distance_ratios(s),
                dashed,
                colour,
            });
            cost.push(Curve {
                label: format!("{} {tag}", self.label),
                values: self.cost_ratios(s),
                dashed,
                colour,
            });
        }
        (dist, cost)
    }
}

/// Write `dist_cdf` and `cost_cdf`, as SVG and PNG, into `dir`.
pub fn write_plots(dir: &Path, dist: &[Curve], cost: &[Curve]) -> Result<()> {
    for ext in ["svg", "png"] {
        cdf_plot(
            &dir.join(format!("dist_cdf.{ext}")),
            "S3F steering: distance left to the goal",
            "d_f / d_s",
            dist,
            (0.0, 0.5),
            Some(0.1),
        )?;
        cdf_plot(
            &dir.join(format!("cost_cdf.{ext}")),
            "S3F steering: cost against the NLP optimum",
            "S3F cost / NLP cost",
            cost,
            (0.5, 2.0),
            Some(1.25),
        )?;
    }
    Ok(())
}

/// The label of the `k`-th of `models`: its file stem, with `#k` when
/// another model of the list shares the stem.
pub fn label(models: &[std::path::PathBuf], k: usize, robot: RobotKind) -> String {
    let model = &models[k];
    let stem = model
        .file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| robot.to_string());
    if models
        .iter()
        .filter(|m| m.file_stem() == model.file_stem())
        .count()
        > 1
    {
        format!("{stem}#{k}")
    } else {
        stem
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reference(index: u64, tf: f64) -> Reference {
        Reference {
            index,
            status: "converged".into(),
            tf,
            solve_s: 0.5,
        }
    }

    #[test]
    fn scores_count_the_papers_criteria() {
        let e = Evaluation {
            label: "m".into(),
            robot: RobotKind::Dubins,
            queries: vec![reference(0, 2.0), reference(3, 4.0)],
            attempted: 4,
            ds: vec![1.0, 2.0],
            ds_euclid: vec![2.0, 2.0],
            yaw: vec![],
            f32: Steered {
                df: vec![0.05, 0.5],
                df_euclid: vec![0.3, 0.1],
                cost: vec![2.4, 4.0],
                admissible: vec![false, true],
                secs: vec![0.001, 0.003],
            },
            fixed: Steered::default(),
        };
        let s = e.scores(&e.f32);
        assert_eq!((s.reach, s.cost, s.both), (0.5, 1.0, 0.5));
        assert_eq!((s.admissible, s.all), (0.5, 0.0));
        assert!((s.mean_steer_s - 0.002).abs() < 1e-12);
        assert_eq!((s.reach_euclid, s.both_euclid), (0.5, 0.5));
        let row = e.summary_record();
        assert_eq!(row.len(), SUMMARY_HEADER.len());
        assert_eq!(&row[..4], ["m", "dubins", "2", "0.5000"]);
        assert_eq!(row[16], "250.0");
        assert_eq!(&row[17..], ["0.5000", "0.0000", "0.5000", "0.0000"]);
        assert!(e.split_by_yaw().is_empty(), "no yaw: no split");
    }

    #[test]
    fn the_quadrotors_queries_split_by_yaw_change() {
        let steered = Steered {
            df: vec![0.05, 0.5, 0.01],
            df_euclid: vec![0.3, 0.1, 0.0],
            cost: vec![2.4, 4.0, 1.0],
            admissible: vec![false, true, true],
            secs: vec![0.001, 0.003, 0.002],
        };
        let e = Evaluation {
            label: "q".into(),
            robot: RobotKind::Quadrotor,
            queries: vec![reference(0, 2.0), reference(3, 4.0), reference(5, 1.0)],
            attempted: 6,
            ds: vec![1.0, 2.0, 1.0],
            ds_euclid: vec![2.0, 2.0, 1.0],
            yaw: vec![0.3, 2.9, 1.5],
            f32: steered.clone(),
            fixed: steered,
        };
        let parts = e.split_by_yaw();
        assert_eq!(parts.len(), 2);
        assert_eq!(parts[0].label, "q yaw<=pi/2");
        assert_eq!(parts[1].label, "q yaw>pi/2");
        assert_eq!(
            parts[0].queries.iter().map(|r| r.index).collect::<Vec<_>>(),
            [0, 5]
        );
        let (small, big) = (
            parts[0].scores(&parts[0].f32),
            parts[1].scores(&parts[1].fixed),
        );
        assert_eq!((small.reach, small.cost, small.admissible), (1.0, 1.0, 0.5));
        assert_eq!((big.reach, big.cost, big.reach_euclid), (0.0, 1.0, 1.0));
        assert_eq!(parts[1].yaw, [2.9]);
        // No split of queries all on one side.
        let near = e.subset("n".into(), &[true, false, true]);
        assert!(near.split_by_yaw().is_empty());
    }

    #[test]
    fn euclidean_wraps_angles_and_weighs_nothing() {
        use s3f_core::robot::Dubins;
        let pi = std::f64::consts::PI;
        let d = euclidean::<Dubins, 4, 2>(&[0.0, 0.0, pi - 0.1, 0.0], &[3.0, 0.0, -pi + 0.1, 4.0]);
        assert!((d - (9.0f64 + 0.04 + 16.0).sqrt()).abs() < 1e-12, "{d}");
    }

    #[test]
    fn labels_tell_models_of_one_stem_apart() {
        let m: Vec<std::path::PathBuf> = ["a/dubins.s3f", "b/dubins.s3f", "trailer.s3f"]
            .map(Into::into)
            .to_vec();
        assert_eq!(label(&m, 1, RobotKind::Dubins), "dubins#1");
        assert_eq!(label(&m, 2, RobotKind::Trailer), "trailer");
    }
}
