//! Pairs for DAgger-style aggregation (Ross et al. 2011; not in the paper):
//! the states a policy's own rollouts visit, each paired with the goal it
//! was steering to, for the NLP to label (`s3f dataset --pairs`).
//!
//! Why: the paper's loss trains on states of optimal trajectories only, but
//! a rollout drifts off them, and the policy was never shown what to do
//! there. The quadrotor, held to its bounds by the safety filter, spends
//! its rollouts exactly in such states (tilted at the speed bounds, or
//! being levelled by the filter).

use crate::pairs::{random_pair, Pair};
use crate::robot::RobotKind;
use crate::steering::{steer, Options};
use anyhow::Result;
use rayon::prelude::*;
use s3f_core::rng::Rng;
use s3f_core::robot::Dynamics;
use s3f_core::space::{distance, validate_state};

/// How visited states are drawn.
#[derive(Clone, Copy, Debug)]
pub struct DaggerSettings {
    /// Random pairs rolled out (the dataset sampler's stream of `seed`).
    pub count: u64,
    /// Seed of those pairs (keep it apart from training and evaluation).
    pub seed: u64,
    /// States drawn per rollout, uniformly among its kept steps.
    pub per_rollout: usize,
    /// Drawn states nearer their goal than this (state metric) are skipped:
    /// nothing left to learn there.
    pub min_distance: f32,
}

impl Default for DaggerSettings {
    fn default() -> Self {
        Self {
            count: 1000,
            seed: 301,
            per_rollout: 1,
            min_distance: 0.1,
        }
    }
}

/// Roll the model in `blob` out on `s.count` random pairs and return
/// (visited state, goal) pairs: states within the state bounds only (the NLP
/// needs an admissible start). Deterministic for a seed.
pub fn visited_pairs<D: Dynamics<NX, NU> + Sync, const NX: usize, const NU: usize>(
    robot: D,
    kind: RobotKind,
    blob: &[u8],
    ensemble: &[Vec<u8>],
    o: &Options,
    s: &DaggerSettings,
) -> Result<Vec<Pair>> {
    let m = crate::steering::load_models::<D, NX, NU>(blob, ensemble)?;
    let per: Vec<Vec<Pair>> = (0..s.count)
        .into_par_iter()
        .map_init(
            crate::steering::Work::<NX, NU>::boxed,
            |work, i| -> Result<Vec<Pair>> {
                let (a, b) = random_pair(kind, s.seed, i);
                let out = steer(robot, &m, o, work, &a, &b)?;
                let mut rng = Rng::new(s.seed ^ (i + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
                let mut picked = Vec::new();
                if out.states.is_empty() {
                    return Ok(picked);
                }
                let goal: [f32; NX] = core::array::from_fn(|k| b[k] as f32);
                for _ in 0..s.per_rollout {
                    let k = rng.below(out.states.len() as u32) as usize;
                    let x: [f32; NX] = core::array::from_fn(|d| out.states[k][d] as f32);
                    let Ok(x) = validate_state(&robot, &x) else {
                        continue;
                    };
                    if distance(&robot, &x, &goal) < s.min_distance {
                        continue;
                    }
                    picked.push((x.iter().map(|&v| v as f64).collect(), b.clone()));
                }
                Ok(picked)
            },
        )
        .collect::<Result<_>>()?;
    Ok(per.into_iter().flatten().collect())
}

/// A pairs file's text for `pairs` (start then goal, one pair per line).
pub fn pairs_text(pairs: &[Pair], comment: &str) -> String {
    let mut t = format!("# {comment}\n");
    for (a, b) in pairs {
        let v: Vec<String> = a.iter().chain(b).map(|x| format!("{x:.6}")).collect();
        t.push_str(&v.join(" "));
        t.push('\n');
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::export::dubins_test_blob;
    use crate::train::net::Net;
    use s3f_core::robot::Dubins;
    use s3f_core::steer::SteerSettings;

    #[test]
    fn visited_states_are_admissible_paired_with_their_goals_and_reproducible() {
        let net = Net::new(&[6, 16, 2], 7);
        let b = dubins_test_blob(
            &net,
            SteerSettings {
                steps: 60,
                ..Default::default()
            },
        );
        let s = DaggerSettings {
            count: 20,
            seed: 5,
            per_rollout: 2,
            min_distance: 0.0,
        };
        let d = Dubins::default();
        let o = Options::default();
        let p = visited_pairs(d, RobotKind::Dubins, &b, &[], &o, &s).unwrap();
        assert!(!p.is_empty() && p.len() <= 40, "{}", p.len());
        let goals: Vec<Vec<f64>> = (0..20)
            .map(|i| random_pair(RobotKind::Dubins, 5, i).1)
            .collect();
        for (x, g) in &p {
            let xs: [f32; 4] = core::array::from_fn(|k| x[k] as f32);
            assert!(validate_state(&d, &xs).is_ok(), "{x:?}");
            assert!(goals.contains(g));
        }
        assert_eq!(
            p,
            visited_pairs(d, RobotKind::Dubins, &b, &[], &o, &s).unwrap()
        );
        // The pairs file parses back to the same pairs (to 1e-6).
        let back =
            crate::pairs::parse_pairs(&pairs_text(&p, "test"), RobotKind::Dubins, "t").unwrap();
        assert_eq!(back.len(), p.len());
        for ((a, b), (c, e)) in back.iter().zip(&p) {
            assert!(a
                .iter()
                .zip(c)
                .chain(b.iter().zip(e))
                .all(|(u, v)| (u - v).abs() < 1e-5));
        }
    }
}
