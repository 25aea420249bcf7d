//! When a rollout may stop early without changing its cut: no later step
//! can beat the best reward R(t) so far. The reward's time term falls by
//! `tau` a step, so a later step beats the best only by ending closer to
//! the goal than some radius, and the robot's admissible time bound
//! ([`Dynamics::min_time_bound`]) says whether any trajectory can get
//! within that radius before the rollout's step cap.
//!
//! Exact: a stopped rollout keeps the cut it would have had rolled out to
//! the cap, bit for bit (the tests in `super::tests` compare both on random
//! queries of every robot, and the planner's trees).

use super::SteerSettings;
use crate::robot::{DimKind, Dynamics, Slack};
use crate::space::in_bounds;
use crate::Real;

/// What the time budget must exceed the bound by, relatively, before a
/// radius counts as out of reach: room for the rollout's discretisation
/// (RK4 steps, the step projection's first-order hold of the speed bounds)
/// against the continuous dynamics the bound relaxes.
const BUDGET_MARGIN: Real = 0.05;

/// The within-`r` slack of the state metric: a state within metric
/// distance `r` of the target has its position within `r` over the
/// smallest position weight and each angle within `r` over the smallest
/// angle weight, at any velocity (the metric is a weighted Euclidean norm,
/// so each weighted part is at most `r`).
pub fn metric_slack<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    r: Real,
) -> Slack {
    let w = robot.metric_weights();
    // By comparisons, not `Real::min` (a library call on a Cortex-M4F,
    // which keeps the compiler from folding the robot's constant weights).
    let smallest = |f: fn(DimKind) -> bool| {
        let mut m = Real::INFINITY;
        for i in (0..NX).filter(|&i| f(D::KINDS[i])) {
            if w[i] < m {
                m = w[i];
            }
        }
        m
    };
    Slack {
        position: r / smallest(|k| k == DimKind::Position),
        angle: r / smallest(|k| matches!(k, DimKind::Angle { .. })),
        free_velocity: true,
    }
}

/// Whether a step after the `k`-th (at most `settings.steps` in all) of a
/// rollout now at `y`, heading for `target` from a start at distance `ds`,
/// could still beat the best reward `best` so far (`true` when unsure).
///
/// A later step ends at time `t' >= (k + 1) tau` at distance `d'`, with
/// reward `alpha (ds - d') / ds - t' (+ beta if d' <= mu)`; beating `best`
/// needs `d' < ds (1 - (best + t' - bonus) / alpha)`: with the bonus, a
/// radius `r_b` (and `d' <= mu`), without it a radius `r_n`. When no
/// trajectory from `y` can get within either before the cap (the
/// admissible bound exceeds the remaining time), none of the rollout's
/// can. Without `settings.bounded` the speeds are not held within the
/// bounds the time bound assumes, so only the reward's own ceiling (`alpha
/// + beta - t'`) is used; so too from a state past the bounds.
#[allow(clippy::too_many_arguments)]
pub fn may_improve<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    settings: &SteerSettings,
    tau: Real,
    y: &[Real; NX],
    target: &[Real; NX],
    ds: Real,
    k: usize,
    best: Real,
) -> bool {
    let next = (k + 1) as Real * tau;
    let SteerSettings {
        alpha, beta, mu, ..
    } = *settings;
    // The reward's ceiling: progress at most alpha, the bonus at most beta.
    if alpha + beta - next <= best {
        return false;
    }
    if !(settings.bounded && alpha > 0.0 && in_bounds(robot, y)) {
        return true;
    }
    let left = settings.steps as usize - k.min(settings.steps as usize);
    let budget = left as Real * tau * (1.0 + BUDGET_MARGIN) + tau;
    let radius = |bonus: Real| ds * (1.0 - (best + next - bonus) / alpha);
    let reachable =
        |r: Real| r > 0.0 && robot.min_time_bound(y, target, metric_slack(robot, r)) <= budget;
    // A miss's radius first: while it is in reach, one bound decides.
    reachable(radius(0.0)) || reachable(radius(beta).min(mu))
}
