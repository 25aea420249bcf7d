//! One boundary-value solve per pair, reported in plain vectors for the CLI
//! and the dataset writer.

use crate::collocation::{solve, timed, Settings};
use crate::pairs::Pair;
use crate::robot::RobotKind;
use s3f_core::robot::Dynamics;

/// What one solve produced.
#[derive(Clone, Debug, PartialEq)]
pub struct NlpResult {
    /// `converged`, `infeasible`, `max_iterations`, `numerical_error` or `invalid_input`.
    pub status: &'static str,
    /// The failure's message (empty when converged).
    pub message: String,
    /// Optimal time, seconds.
    pub tf: Option<f64>,
    /// Wall time of the solve, seconds.
    pub solve_s: f64,
    /// SCvx iterations over all of the solve's subproblems.
    pub iterations: usize,
    /// State reached by re-integrating the returned controls.
    pub reached: Option<Vec<f64>>,
    /// States at the collocation nodes.
    pub x: Vec<Vec<f64>>,
    /// Controls at the collocation nodes.
    pub u: Vec<Vec<f64>>,
}

fn generic<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    pair: &Pair,
    s: &Settings,
) -> NlpResult {
    let (Ok(a), Ok(b)) = (
        <[f64; NX]>::try_from(pair.0.as_slice()),
        <[f64; NX]>::try_from(pair.1.as_slice()),
    ) else {
        return NlpResult {
            status: "invalid_input",
            message: format!("expected {NX} values per state"),
            tf: None,
            solve_s: 0.0,
            iterations: 0,
            reached: None,
            x: vec![],
            u: vec![],
        };
    };
    let (r, secs) = timed(|| solve(&robot, &a, &b, s));
    match r {
        Ok(o) => NlpResult {
            status: "converged",
            message: String::new(),
            tf: Some(o.traj.tf),
            solve_s: secs,
            iterations: o.total_iterations,
            reached: Some(o.reached.to_vec()),
            x: o.traj.x.iter().map(|v| v.to_vec()).collect(),
            u: o.traj.u.iter().map(|v| v.to_vec()).collect(),
        },
        Err(e) => NlpResult {
            status: e.status(),
            message: e.to_string(),
            tf: None,
            solve_s: secs,
            iterations: 0,
            reached: None,
            x: vec![],
            u: vec![],
        },
    }
}

/// Solve one pair for `robot`.
pub fn solve_pair(robot: RobotKind, pair: &Pair, s: &Settings) -> NlpResult {
    crate::with_robot!(robot, |r| generic(r, pair, s))
}

/// Median and 95th percentile of a sample (nearest rank).
pub fn median_p95(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    let q = |p: f64| s[((p * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1];
    Some((q(0.5), q(0.95)))
}
