//! The paper's table, a row per problem set and planner: failure rate and
//! time to the first solution, with the best cost at the limit, the cost
//! against the baseline's on the problems both solve, and iterations.

use super::{ReportError, Set};
use std::io::Write;
use std::path::Path;

/// One planner on one problem set.
#[derive(Clone, Debug, PartialEq)]
pub struct Row {
    /// The problem set.
    pub set: String,
    /// The planner.
    pub planner: String,
    /// Problems run.
    pub problems: usize,
    /// Problems solved by the end.
    pub solved: usize,
    /// Percentage unsolved.
    pub failure_pct: f64,
    /// Mean seconds to the first solution over the solved problems (the
    /// paper's t).
    pub first_mean: Option<f64>,
    /// Median of the same.
    pub first_median: Option<f64>,
    /// Mean best cost at the end over the solved problems, seconds.
    pub cost_mean: Option<f64>,
    /// Problems this planner and the baseline both solve (none for the
    /// baseline itself or without a baseline bench).
    pub both: Option<usize>,
    /// Mean over those problems of this planner's best cost over the
    /// baseline's.
    pub ratio_mean: Option<f64>,
    /// This planner's mean best cost over the baseline's on those problems
    /// (the ratio of the means).
    pub ratio_of_means: Option<f64>,
    /// Mean iterations per second (iterations over the budget).
    pub iterations_per_s: f64,
    /// Median iterations per run.
    pub iterations_median: f64,
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn median(v: &[f64]) -> Option<f64> {
    let mut v = v.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
    }
}

/// The rows of `set`, its benches in order; `baseline` names the planner
/// costs are compared with.
pub fn summarise(set: &Set, baseline: &str) -> Vec<Row> {
    let base = set.benches.iter().find(|b| b.planner == baseline);
    set.benches
        .iter()
        .map(|b| {
            let firsts: Vec<f64> = b.runs.iter().filter_map(|r| r.time_to_first).collect();
            let costs: Vec<f64> = b.runs.iter().filter_map(|r| r.best_cost).collect();
            let iters: Vec<f64> = b.runs.iter().map(|r| r.iterations as f64).collect();
            let problems = b.runs.len();
            let solved = b.runs.iter().filter(|r| r.solved).count();
            let pairs: Option<Vec<(f64, f64)>> = base.filter(|s| s.planner != b.planner).map(|s| {
                b.runs
                    .iter()
                    .zip(&s.runs)
                    .filter_map(|(r, q)| Some((r.best_cost?, q.best_cost?)))
                    .collect()
            });
            let (both, ratio_mean, ratio_of_means) = match &pairs {
                None => (None, None, None),
                Some(p) => {
                    let ratios: Vec<f64> = p.iter().map(|(a, s)| a / s).collect();
                    let mine: Vec<f64> = p.iter().map(|(a, _)| *a).collect();
                    let theirs: Vec<f64> = p.iter().map(|(_, s)| *s).collect();
                    let of_means = match (mean(&mine), mean(&theirs)) {
                        (Some(a), Some(s)) => Some(a / s),
                        _ => None,
                    };
                    (Some(p.len()), mean(&ratios), of_means)
                }
            };
            Row {
                set: set.name.clone(),
                planner: b.planner.clone(),
                problems,
                solved,
                failure_pct: 100.0 * (problems - solved) as f64 / problems.max(1) as f64,
                first_mean: mean(&firsts),
                first_median: median(&firsts),
                cost_mean: mean(&costs),
                both,
                ratio_mean,
                ratio_of_means,
                iterations_per_s: mean(&iters).unwrap_or(0.0) / set.limit,
                iterations_median: median(&iters).unwrap_or(0.0),
            }
        })
        .collect()
}

/// Columns of the table CSV.
pub const TABLE_HEADER: [&str; 13] = [
    "set",
    "planner",
    "problems",
    "solved",
    "failure_pct",
    "first_mean_s",
    "first_median_s",
    "best_cost_mean_s",
    "both_with_baseline",
    "cost_ratio_mean",
    "cost_ratio_of_means",
    "iterations_per_s",
    "iterations_median",
];

fn opt(v: Option<f64>, decimals: usize) -> String {
    v.map_or(String::new(), |x| format!("{x:.decimals$}"))
}

/// Write the rows as CSV ([`TABLE_HEADER`]).
pub fn write_csv(rows: &[Row], path: &Path) -> Result<(), ReportError> {
    let csv_err = |source| ReportError::Csv {
        path: path.to_path_buf(),
        source,
    };
    let mut w = csv::Writer::from_path(path).map_err(csv_err)?;
    w.write_record(TABLE_HEADER).map_err(csv_err)?;
    for r in rows {
        w.write_record([
            r.set.clone(),
            r.planner.clone(),
            r.problems.to_string(),
            r.solved.to_string(),
            format!("{:.1}", r.failure_pct),
            opt(r.first_mean, 6),
            opt(r.first_median, 6),
            opt(r.cost_mean, 6),
            r.both.map_or(String::new(), |n| n.to_string()),
            opt(r.ratio_mean, 6),
            opt(r.ratio_of_means, 6),
            format!("{:.3}", r.iterations_per_s),
            format!("{:.1}", r.iterations_median),
        ])
        .map_err(csv_err)?;
    }
    w.flush().map_err(|e| ReportError::io(path, e))
}

/// An iteration rate: whole numbers, but a slow planner's first decimal.
fn rate(x: f64) -> String {
    if x < 100.0 {
        format!("{x:.1}")
    } else {
        format!("{x:.0}")
    }
}

fn md(v: Option<f64>, decimals: usize) -> String {
    v.map_or("—".to_string(), |x| format!("{x:.decimals$}"))
}

/// Write the rows as a markdown table, each set named with its budget
/// (from `sets`).
pub fn write_markdown(
    rows: &[Row],
    sets: &[Set],
    baseline: &str,
    path: &Path,
) -> Result<(), ReportError> {
    let mut s = String::new();
    s.push_str(&format!(
        "| set | planner | problems | fails (%) | first solution, mean (s) | median (s) | \
         best cost at the limit, mean (s) | both solve with {baseline} | cost / {baseline}'s, \
         mean of ratios | ratio of means | iterations per s | iterations per run, median |\n"
    ));
    s.push_str("|---|---|--:|--:|--:|--:|--:|--:|--:|--:|--:|--:|\n");
    for r in rows {
        let limit = sets
            .iter()
            .find(|x| x.name == r.set)
            .map_or(String::new(), |x| format!(" ({} s)", x.limit));
        s.push_str(&format!(
            "| {}{limit} | {} | {} | {:.0} | {} | {} | {} | {} | {} | {} | {} | {:.0} |\n",
            r.set,
            r.planner,
            r.problems,
            r.failure_pct,
            md(r.first_mean, 3),
            md(r.first_median, 3),
            md(r.cost_mean, 2),
            r.both.map_or("—".to_string(), |n| n.to_string()),
            md(r.ratio_mean, 2),
            md(r.ratio_of_means, 2),
            rate(r.iterations_per_s),
            r.iterations_median,
        ));
    }
    let mut f = std::fs::File::create(path).map_err(|e| ReportError::io(path, e))?;
    f.write_all(s.as_bytes())
        .map_err(|e| ReportError::io(path, e))
}
