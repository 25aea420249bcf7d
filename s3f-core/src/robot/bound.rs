//! Admissible lower bounds on the minimum time between two states: what a
//! planner may prune with and still never lose the optimum (informed
//! search). Each robot's bound relaxes its dynamics to what its speed,
//! acceleration and turning bounds alone allow: a 1-D double integrator
//! along the path, per axis for the quadrotor.

use crate::Real;

/// How far the far end of a bound may give: a goal region's tolerances
/// (positions within `position`, angles within `angle`, end velocities and
/// rates free), or none ([`Slack::EXACT`]) toward a state.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Slack {
    /// Metres the end position may lie from the target's.
    pub position: Real,
    /// Radians each end angle may lie from the target's.
    pub angle: Real,
    /// Whether the end velocities and rates are free.
    pub free_velocity: bool,
}

impl Slack {
    /// Toward a state exactly.
    pub const EXACT: Slack = Slack {
        position: 0.0,
        angle: 0.0,
        free_velocity: false,
    };
}

/// The least time a 1-D double integrator with `|v| <= v_max` and
/// `|a| <= a_max` needs to move `d` (metres, at least 0: signs are taken
/// along the move) from speed `v0` to speed `v1` (`None`: any end speed).
///
/// Closed form: the fastest profile accelerates to a peak (capped at
/// `v_max`, cruising there) and brakes to `v1`; a change of speed takes
/// `|v1 - v0| / a_max` however short the move. A move that may be longer
/// than `d` (a curved path) only needs at least `d`, which this allows.
pub fn double_integrator_time(
    d: Real,
    v0: Real,
    v1: Option<Real>,
    v_max: Real,
    a_max: Real,
) -> Real {
    let d = d.max(0.0);
    let v0 = v0.clamp(-v_max, v_max);
    match v1 {
        None => {
            let d_peak = (v_max * v_max - v0 * v0) / (2.0 * a_max);
            if d <= d_peak {
                (crate::float::sqrt(v0 * v0 + 2.0 * a_max * d) - v0) / a_max
            } else {
                (v_max - v0) / a_max + (d - d_peak) / v_max
            }
        }
        Some(v1) => {
            let v1 = v1.clamp(-v_max, v_max);
            let change = (v1 - v0).abs() / a_max;
            let peak = crate::float::sqrt(0.5 * (2.0 * a_max * d + v0 * v0 + v1 * v1));
            let t = if peak <= v_max {
                (2.0 * peak - v0 - v1) / a_max
            } else {
                let cruise = d - (2.0 * v_max * v_max - v0 * v0 - v1 * v1) / (2.0 * a_max);
                (2.0 * v_max - v0 - v1) / a_max + cruise.max(0.0) / v_max
            };
            t.max(change)
        }
    }
}

/// The bound of a ground vehicle whose speed `v` (state bounds `v_max`,
/// control `a_max`) moves it along its heading and turns it at most
/// `|v| / r_min`: the path must be at least as long as the straight line
/// and as the turns need (`r_min` per radian of heading, `per_rad` per
/// radian of each other angle in `turns`).
pub(crate) fn ground_time(
    dist: Real,
    turns: &[(Real, Real)],
    v0: Real,
    v1: Real,
    v_max: Real,
    a_max: Real,
    slack: Slack,
) -> Real {
    let mut len = (dist - slack.position).max(0.0);
    for &(angle, per_rad) in turns {
        len = len.max((angle.abs() - slack.angle).max(0.0) * per_rad);
    }
    if slack.free_velocity {
        double_integrator_time(len, v0.abs(), None, v_max, a_max)
    } else {
        let signed = (v1 - v0).abs() / a_max;
        double_integrator_time(len, v0.abs(), Some(v1.abs()), v_max, a_max).max(signed)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Rest to rest over 4 m at 1 m/s^2 without a speed cap: 4 s; with a
    /// 1 m/s cap: 1 s up, 2 m cruise, 1 s down, 5 s.
    #[test]
    fn closed_form_matches_hand_computed_profiles() {
        let t = double_integrator_time(4.0, 0.0, Some(0.0), 10.0, 1.0);
        assert!((t - 4.0).abs() < 1e-5, "{t}");
        let t = double_integrator_time(4.0, 0.0, Some(0.0), 1.0, 1.0);
        assert!((t - 5.0).abs() < 1e-5, "{t}");
        // Free end: d = t^2 / 2.
        let t = double_integrator_time(2.0, 0.0, None, 10.0, 1.0);
        assert!((t - 2.0).abs() < 1e-5, "{t}");
        // Already moving at 2 m/s, to stop: braking alone covers 2 m.
        let t = double_integrator_time(0.5, 2.0, Some(0.0), 3.0, 1.0);
        assert!((t - 2.0).abs() < 1e-5, "{t}");
        assert_eq!(double_integrator_time(0.0, 0.0, Some(0.0), 1.0, 1.0), 0.0);
    }

    /// Against a brute-force search over bang-bang-cruise profiles: the
    /// closed form never exceeds a time some feasible profile achieves.
    #[test]
    fn never_above_a_feasible_profile() {
        let mut rng = crate::rng::Rng::new(3);
        for _ in 0..2000 {
            let (vm, am) = (rng.uniform(0.5, 3.0), rng.uniform(0.5, 3.0));
            let v0 = rng.uniform(-vm, vm);
            // Simulate: full acceleration for t1, then full braking, at
            // steps of 1 ms; record distance and end speed.
            let t1 = rng.uniform(0.0, 5.0);
            let t2 = rng.uniform(0.0, 5.0);
            let (mut x, mut v, h) = (0.0f64, v0 as f64, 1e-3f64);
            let mut t = 0.0;
            while t < (t1 + t2) as f64 {
                let a = (if t < t1 as f64 { am } else { -am }) as f64;
                v = (v + a * h).clamp(-vm as f64, vm as f64);
                x += v * h;
                t += h;
            }
            if x <= 0.0 {
                continue;
            }
            let lb = double_integrator_time(x as Real, v0, Some(v as Real), vm, am);
            assert!(
                lb <= (t1 + t2) + 2e-2,
                "lb {lb} > {} ({vm} {am} {v0})",
                t1 + t2
            );
            let free = double_integrator_time(x as Real, v0, None, vm, am);
            assert!(free <= lb + 1e-4, "free end {free} above {lb}");
        }
    }
}
