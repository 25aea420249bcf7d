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

/// Where random pairs are drawn: the robots' default region, or a named
/// variant of it (a dataset records its region in its header, a reference
/// cache in its file name).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Region {
    /// `random_state`'s region (the quadrotor near hover, yaw within
    /// pi/4): the shipped models' data and the committed seed-9001
    /// references. Kept as the default so that those stay reproducible.
    #[default]
    Default,
    /// The default region with the heading uniform on the circle at both
    /// ends: the quadrotor near hover at any yaw (yaw changes up to pi),
    /// the region S3F-RRT* samples (`Quadrotor::sample_state`). The dubins
    /// car's and the trailer's headings already are uniform: for them it is
    /// the default region.
    AnyYaw,
}

impl Region {
    /// Code in a dataset header (0: the default).
    pub fn code(self) -> u8 {
        match self {
            Region::Default => 0,
            Region::AnyYaw => 1,
        }
    }

    /// The region of header code `c`, if one.
    pub fn from_code(c: u8) -> Option<Region> {
        match c {
            0 => Some(Region::Default),
            1 => Some(Region::AnyYaw),
            _ => None,
        }
    }

    /// The name on the command line and in file names.
    pub fn name(self) -> &'static str {
        match self {
            Region::Default => "default",
            Region::AnyYaw => "any-yaw",
        }
    }
}

impl std::fmt::Display for Region {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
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

/// One random state of `region` (see [`Region`]). With
/// [`Region::AnyYaw`] the quadrotor's state is [`random_state`]'s with the
/// yaw then redrawn on the circle, so both regions consume the generator
/// alike up to that draw.
pub fn random_state_in(robot: RobotKind, region: Region, rng: &mut Rng) -> Vec<f64> {
    let mut s = random_state(robot, rng);
    if region == Region::AnyYaw && robot == RobotKind::Quadrotor {
        s[8] = rng.uniform(-PI as f32, PI as f32) as f64;
    }
    s
}

/// Pair `index` of the random stream `seed`: each index has its own
/// generator, so any subset (a shard, a resumed run) is reproducible alone.
pub fn random_pair(robot: RobotKind, seed: u64, index: u64) -> Pair {
    random_pair_in(robot, Region::Default, seed, index)
}

/// Pair `index` of the random stream `seed` in `region`.
pub fn random_pair_in(robot: RobotKind, region: Region, seed: u64, index: u64) -> Pair {
    let mut rng = Rng::new(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15).wrapping_add(index));
    let a = random_state_in(robot, region, &mut rng);
    (a, random_state_in(robot, region, &mut rng))
}

/// The yaw change of a quadrotor pair, the short way round, in [0, pi]
/// (`None` for the other robots).
pub fn yaw_change(robot: RobotKind, (a, b): (&[f64], &[f64])) -> Option<f64> {
    (robot == RobotKind::Quadrotor).then(|| {
        let d = b[8] - a[8];
        (d - std::f64::consts::TAU * (d / std::f64::consts::TAU).round()).abs()
    })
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

    #[test]
    fn any_yaw_redraws_the_quadrotors_yaw_alone() {
        let q = RobotKind::Quadrotor;
        // The default region's stream is unchanged by the regions' code.
        assert_eq!(
            random_pair_in(q, Region::Default, 9001, 4),
            random_pair(q, 9001, 4)
        );
        let (mut big, n) = (0, 2000);
        for i in 0..n {
            let (a, b) = random_pair_in(q, Region::AnyYaw, 121, i);
            for s in [&a, &b] {
                assert!(s[8].abs() <= PI && s[6].abs() <= 0.2 && s[7].abs() <= 0.2);
                assert!(s[2] >= 0.5 && s[2] <= 4.5 && s[5].abs() <= 0.3);
                assert!(s[9..].iter().all(|r| r.abs() <= 0.2));
            }
            let d = yaw_change(q, (&a, &b)).unwrap();
            assert!((0.0..=PI).contains(&d));
            big += (d > PI / 2.0) as usize;
            // The default region never changes yaw by more than pi/2.
            let (a, b) = random_pair(q, 121, i);
            assert!(yaw_change(q, (&a, &b)).unwrap() <= PI / 2.0);
        }
        // Uniform yaw at both ends: the change is uniform on [0, pi].
        let share = big as f64 / n as f64;
        assert!((share - 0.5).abs() < 0.05, "{share}");
        // The other robots' headings already are uniform.
        let t = RobotKind::Trailer;
        assert_eq!(
            random_pair_in(t, Region::AnyYaw, 3, 1),
            random_pair(t, 3, 1)
        );
        assert_eq!(yaw_change(t, (&[0.0; 5], &[1.0; 5])), None);
        assert_eq!(
            Region::from_code(Region::AnyYaw.code()),
            Some(Region::AnyYaw)
        );
        assert_eq!(Region::from_code(7), None);
    }
}
