//! Boundary-value pairs: the pairs file format and the random sampler that
//! `s3f nlp --random` and `s3f dataset` share.
//!
//! Pairs file, exactly: one pair per line, start values then goal values
//! (the robot's state order), whitespace-separated; `#` starts a comment.

use crate::robot::RobotKind;
use s3f_core::rng::Rng;
use std::f64::consts::PI;

/// One start/goal pair.
pub type Pair = (Vec<f64>, Vec<f64>);

/// Parse a pairs file for `robot`; errors name the file and line.
pub fn parse_pairs(text: &str, robot: RobotKind, file: &str) -> anyhow::Result<Vec<Pair>> {
    let n = robot.nx();
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let content = raw.split('#').next().unwrap_or("");
        let toks: Vec<&str> = content.split_whitespace().collect();
        if toks.is_empty() {
            continue;
        }
        anyhow::ensure!(
            toks.len() == 2 * n,
            "{file}:{}: {robot} needs {n} start and {n} goal values, found {}",
            i + 1,
            toks.len()
        );
        let mut v = Vec::with_capacity(2 * n);
        for (k, t) in toks.iter().enumerate() {
            let x: f64 = t.parse().map_err(|_| {
                anyhow::anyhow!("{file}:{}: value {} (`{t}`) is not a number", i + 1, k + 1)
            })?;
            anyhow::ensure!(
                x.is_finite(),
                "{file}:{}: value {} is not finite",
                i + 1,
                k + 1
            );
            v.push(x);
        }
        out.push((v[..n].to_vec(), v[n..].to_vec()));
    }
    Ok(out)
}

/// Pairs in the pairs-file format, a line each (`{:?}` of f64: read back exactly).
pub fn format_pairs(pairs: &[Pair]) -> String {
    pairs
        .iter()
        .map(|(a, b)| {
            let v: Vec<String> = a.iter().chain(b).map(|x| format!("{x:?}")).collect();
            v.join(" ") + "\n"
        })
        .collect()
}

/// One random state for boundary-value problems.
///
/// dubins and trailer: uniform over the full state space, as the paper
/// samples its dataset. quadrotor: with gravity about 98 % of uniform pairs
/// over the paper's bounds are infeasible (counted with an independent IPOPT
/// collocation: roll or pitch near pi/2, large rates, |zd| <= 1), so states
/// are drawn near hover: x, y uniform in [-5, 5], z in [0.5, 4.5] m,
/// horizontal velocity within 0.5 m/s and vertical within 0.3 m/s per axis,
/// pitch and roll within 0.2 rad, yaw within pi/4, every rate within
/// 0.2 rad/s. A physically sensible region for a quadrotor that plans
/// between waypoints.
pub fn random_state(robot: RobotKind, rng: &mut Rng) -> Vec<f64> {
    let mut u = |lo: f64, hi: f64| rng.uniform(lo as f32, hi as f32) as f64;
    match robot {
        RobotKind::Dubins => vec![u(-5.0, 5.0), u(-5.0, 5.0), u(-PI, PI), u(-3.0, 3.0)],
        RobotKind::Trailer => vec![
            u(-5.0, 5.0),
            u(-5.0, 5.0),
            u(-PI, PI),
            u(-1.0, 1.0),
            u(-PI, PI),
        ],
        RobotKind::Quadrotor => vec![
            u(-5.0, 5.0),
            u(-5.0, 5.0),
            u(0.5, 4.5),
            u(-0.5, 0.5),
            u(-0.5, 0.5),
            u(-0.3, 0.3),
            u(-0.2, 0.2),
            u(-0.2, 0.2),
            u(-PI / 4.0, PI / 4.0),
            u(-0.2, 0.2),
            u(-0.2, 0.2),
            u(-0.2, 0.2),
        ],
    }
}

/// Pair `index` of the random stream `seed`: each index has its own
/// generator, so any subset (a shard, a resumed run) is reproducible alone.
pub fn random_pair(robot: RobotKind, seed: u64, index: u64) -> Pair {
    let mut rng = Rng::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(index));
    (random_state(robot, &mut rng), random_state(robot, &mut rng))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pairs_parse_and_refuse() {
        let p = parse_pairs("# c\n0 0 0 0  4 0 0 0\n", RobotKind::Dubins, "f").unwrap();
        assert_eq!(p, vec![(vec![0.0; 4], vec![4.0, 0.0, 0.0, 0.0])]);
        let e = parse_pairs("0 0 0\n", RobotKind::Dubins, "f")
            .unwrap_err()
            .to_string();
        assert!(e.contains("f:1") && e.contains("needs 4"), "{e}");
        let e = parse_pairs("\n0 0 0 0 4 0 q 0\n", RobotKind::Dubins, "f")
            .unwrap_err()
            .to_string();
        assert!(e.contains("f:2") && e.contains("value 7"), "{e}");
    }

    #[test]
    fn formatted_pairs_read_back_exactly() {
        let p: Vec<Pair> = (0..3)
            .map(|i| random_pair(RobotKind::Trailer, 5, i))
            .collect();
        let q = parse_pairs(&format_pairs(&p), RobotKind::Trailer, "f").unwrap();
        assert_eq!(p, q);
    }

    #[test]
    fn random_pairs_are_reproducible_per_index() {
        assert_eq!(
            random_pair(RobotKind::Trailer, 3, 17),
            random_pair(RobotKind::Trailer, 3, 17)
        );
        assert_ne!(
            random_pair(RobotKind::Trailer, 3, 17),
            random_pair(RobotKind::Trailer, 3, 18)
        );
        let (a, _) = random_pair(RobotKind::Quadrotor, 1, 2);
        assert!(a[2] >= 0.5 && a[2] <= 4.5 && a[6].abs() <= 0.2);
    }
}
