//! Problem files and the problem generator.
//!
//! Format, exactly: one problem per line, whitespace-separated,
//! `map_path robot start_values... goal_values...`, with `map_path` relative
//! to the problem file's folder and the state values in the robot's state
//! order; `#` starts a comment (to the end of the line); blank lines are
//! skipped.

use crate::io::map::TextMap;
use crate::robot::RobotKind;
use crate::HostMap;
use s3f_core::collision::state_valid;
use s3f_core::map::{cells_connected, CaSettings};
use s3f_core::rng::Rng;
use s3f_core::robot::Dynamics;
use s3f_core::Real;
use std::path::{Path, PathBuf};

/// One planning problem as read from a file.
#[derive(Clone, Debug, PartialEq)]
pub struct ProblemSpec {
    /// 1-based line in the problem file.
    pub line: usize,
    /// The map path as written.
    pub map: String,
    /// The map path resolved against the problem file's folder.
    pub map_path: PathBuf,
    /// Which robot.
    pub robot: RobotKind,
    /// Start state values.
    pub start: Vec<Real>,
    /// Goal state values.
    pub goal: Vec<Real>,
}

/// A malformed problem line.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{file}:{line}: {msg}")]
pub struct ProblemError {
    /// The file.
    pub file: String,
    /// 1-based line.
    pub line: usize,
    /// What is wrong.
    pub msg: String,
}

/// Parse a problem file's text; `base` is the folder map paths are relative to.
pub fn parse_problems(
    text: &str,
    base: &Path,
    file: &str,
) -> Result<Vec<ProblemSpec>, ProblemError> {
    let mut out = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let err = |msg: String| ProblemError {
            file: file.to_string(),
            line,
            msg,
        };
        let content = raw.split('#').next().unwrap_or("");
        let toks: Vec<&str> = content.split_whitespace().collect();
        if toks.is_empty() {
            continue;
        }
        if toks.len() < 2 {
            return Err(err("expected `map_path robot start... goal...`".into()));
        }
        let robot: RobotKind = toks[1].parse().map_err(err)?;
        let n = robot.nx();
        if toks.len() != 2 + 2 * n {
            return Err(err(format!(
                "{} needs {} start and {} goal values, found {} values",
                robot,
                n,
                n,
                toks.len() - 2
            )));
        }
        let mut vals = Vec::with_capacity(2 * n);
        for (k, t) in toks[2..].iter().enumerate() {
            let v: Real = t
                .parse()
                .map_err(|_| err(format!("value {} (`{t}`) is not a number", k + 1)))?;
            if !v.is_finite() {
                return Err(err(format!("value {} (`{t}`) is not finite", k + 1)));
            }
            vals.push(v);
        }
        out.push(ProblemSpec {
            line,
            map: toks[0].to_string(),
            map_path: base.join(toks[0]),
            robot,
            start: vals[..n].to_vec(),
            goal: vals[n..].to_vec(),
        });
    }
    Ok(out)
}

/// Read and parse a problem file.
pub fn read_problems(path: &Path) -> anyhow::Result<Vec<ProblemSpec>> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| anyhow::anyhow!("cannot read {}: {e}", path.display()))?;
    let base = path.parent().unwrap_or(Path::new("."));
    Ok(parse_problems(&text, base, &path.display().to_string())?)
}

/// Format one problem line.
pub fn problem_line(map: &str, robot: RobotKind, start: &[Real], goal: &[Real]) -> String {
    let mut s = format!("{map} {robot}");
    for v in start.iter().chain(goal) {
        s.push_str(&format!(" {v}"));
    }
    s
}

/// Settings of the problem generator.
#[derive(Clone, Debug)]
pub struct GenSettings {
    /// Problems to make.
    pub count: usize,
    /// Maps to spread them over.
    pub maps: usize,
    /// Seed of everything.
    pub seed: u64,
    /// Least start-goal distance in the plane, metres.
    pub min_separation: Real,
    /// The map generator.
    pub ca: CaSettings,
}

impl Default for GenSettings {
    fn default() -> Self {
        Self {
            count: 25,
            maps: 5,
            seed: 0,
            min_separation: 5.0,
            ca: CaSettings::default(),
        }
    }
}

/// A rest state for the problem generator: car and trailer at rest with a
/// uniform heading (trailer aligned), quadrotor at rest, level, altitude in
/// [0.5, 4.5] m, yaw 0.
pub fn rest_state(robot: RobotKind, rng: &mut Rng) -> Vec<Real> {
    use core::f32::consts::PI;
    let x = rng.uniform(-5.0, 5.0);
    let y = rng.uniform(-5.0, 5.0);
    match robot {
        RobotKind::Dubins => vec![x, y, rng.uniform(-PI, PI), 0.0],
        RobotKind::Trailer => {
            let th = rng.uniform(-PI, PI);
            vec![x, y, th, 0.0, th]
        }
        RobotKind::Quadrotor => {
            let mut s = vec![0.0; 12];
            s[0] = x;
            s[1] = y;
            s[2] = rng.uniform(0.5, 4.5);
            s
        }
    }
}

/// A collision-free state at rest with `heading` near (x, 0), searching
/// outward in y in steps of 0.1 m (the default start and goal of `s3f
/// plan`); `None` if the whole line x = const is blocked.
pub fn free_rest_state<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    map: &HostMap,
    x: Real,
    heading: Real,
) -> Option<Vec<Real>> {
    for k in 0..100 {
        let dy = (k as Real) * 0.1;
        for y in [dy, -dy] {
            let s = robot.rest_state(x, y, heading);
            if state_valid(&robot, &map.view(), &s) {
                return Some(s.to_vec());
            }
        }
    }
    None
}

fn valid_on<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    map: &HostMap,
    s: &[Real],
) -> bool {
    let Ok(x) = <[Real; NX]>::try_from(s) else {
        return false;
    };
    state_valid(&robot, &map.view(), &x)
}

/// A generated problem: which map, start and goal state values.
#[derive(Clone, Debug, PartialEq)]
pub struct Generated {
    /// Index of its map.
    pub map: usize,
    /// Start state values.
    pub start: Vec<Real>,
    /// Goal state values.
    pub goal: Vec<Real>,
}

/// Generate `maps` BARN-style maps and `count` problems on them (problem i
/// on map i mod maps): start and goal collision-free, at least
/// `min_separation` apart, in the same free-space component of the grid.
pub fn generate(
    robot: RobotKind,
    s: &GenSettings,
) -> anyhow::Result<(Vec<HostMap>, Vec<Generated>)> {
    anyhow::ensure!(s.maps > 0, "--maps must be at least 1");
    let mut maps = Vec::with_capacity(s.maps);
    for m in 0..s.maps {
        let seed = s.seed.wrapping_mul(1_000_003).wrapping_add(m as u64);
        maps.push(HostMap::generate(&s.ca, seed).map_err(|e| anyhow::anyhow!("map {m}: {e}"))?);
    }
    let mut rng = Rng::new(s.seed ^ 0x5eed_0f9b_0b1e);
    let mut problems = Vec::with_capacity(s.count);
    for i in 0..s.count {
        let mi = i % s.maps;
        let map = &maps[mi];
        let mut found = None;
        for _ in 0..100_000 {
            let a = rest_state(robot, &mut rng);
            let b = rest_state(robot, &mut rng);
            let sep = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
            if sep < s.min_separation {
                continue;
            }
            let ok = crate::with_robot!(robot, |r| valid_on(r, map, &a) && valid_on(r, map, &b));
            if !ok {
                continue;
            }
            let v = map.view();
            let (ca, ra) = v.cell_of(a[0], a[1]);
            let (cb, rb) = v.cell_of(b[0], b[1]);
            let conn = cells_connected::<{ crate::MAX_CELLS }>(
                &v,
                (ca as usize, ra as usize),
                (cb as usize, rb as usize),
                0,
            )?;
            if conn {
                found = Some((a, b));
                break;
            }
        }
        let (a, b) =
            found.ok_or_else(|| anyhow::anyhow!("no valid start/goal pair found on map {mi}"))?;
        problems.push(Generated {
            map: mi,
            start: a,
            goal: b,
        });
    }
    Ok((maps, problems))
}

/// Write maps (`map_<k>.txt`) and `problems.txt` into `dir`; returns the problem file path.
pub fn write_problem_set(
    dir: &Path,
    robot: RobotKind,
    maps: &[HostMap],
    problems: &[Generated],
    header: &str,
) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir)?;
    let mut names = Vec::with_capacity(maps.len());
    for (k, m) in maps.iter().enumerate() {
        let name = format!("map_{k}.txt");
        std::fs::write(dir.join(&name), TextMap(m).to_string())?;
        names.push(name);
    }
    write_problems_file(dir, robot, &names, problems, header)
}

/// Write `dir/problems.txt`: a comment line `header`, a comment naming the
/// columns, then a line per problem, its map named by `map_names[map]`
/// (relative to `dir`); returns the file's path.
pub fn write_problems_file(
    dir: &Path,
    robot: RobotKind,
    map_names: &[String],
    problems: &[Generated],
    header: &str,
) -> anyhow::Result<PathBuf> {
    let mut text = format!(
        "# {header}\n# map_path robot {} | goal\n",
        robot.state_names().join(" ")
    );
    for g in problems {
        let map = map_names
            .get(g.map)
            .ok_or_else(|| anyhow::anyhow!("problem on map {}: no such map", g.map))?;
        text.push_str(&problem_line(map, robot, &g.start, &g.goal));
        text.push('\n');
    }
    let path = dir.join("problems.txt");
    std::fs::write(&path, text)?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parse_good_and_bad_lines() {
        let base = Path::new("/tmp/x");
        let p = parse_problems(
            "# comment\n\nm.txt dubins 1 2 0 0  3 4 0 0 # trailing\n",
            base,
            "p.txt",
        )
        .unwrap();
        assert_eq!(p.len(), 1);
        assert_eq!(p[0].line, 3);
        assert_eq!(p[0].map_path, base.join("m.txt"));
        assert_eq!(p[0].start, vec![1.0, 2.0, 0.0, 0.0]);
        assert_eq!(p[0].goal, vec![3.0, 4.0, 0.0, 0.0]);
        let e = parse_problems("m.txt dubins 1 2 3\n", base, "p.txt").unwrap_err();
        assert_eq!(e.line, 1);
        assert!(e.to_string().contains("needs 4 start and 4 goal values"));
        let e = parse_problems("\nm.txt car 1 2 3\n", base, "p.txt").unwrap_err();
        assert!(e.line == 2 && e.msg.contains("unknown robot"));
        let e = parse_problems("m.txt dubins 1 2 0 0 3 x 0 0\n", base, "p.txt").unwrap_err();
        assert!(e.msg.contains("value 6"));
        let e = parse_problems("m.txt dubins 1 2 0 0 3 NaN 0 0\n", base, "p.txt").unwrap_err();
        assert!(e.msg.contains("not finite"));
    }

    #[test]
    fn default_states_rest_where_asked() {
        use s3f_core::robot::{DimKind, Dubins, Quadrotor, Trailer};
        fn check<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(r: D) -> Vec<Real> {
            let mut map = HostMap::new(30).unwrap();
            // Block (-4.3, 0): the state found is the nearest free one up or down.
            let v = map.view();
            let (c, row) = v.cell_of(-4.3, 0.0);
            map.set(c as usize, row as usize, s3f_core::map::FULL)
                .unwrap();
            let s = free_rest_state(r, &map, -4.3, 0.5).unwrap();
            assert_eq!(s[0], -4.3);
            assert!(s[1].abs() > 0.1 && s[1].abs() < 1.0, "{s:?}");
            for (v, k) in s.iter().zip(D::KINDS) {
                if matches!(k, DimKind::Velocity | DimKind::Rate) {
                    assert_eq!(*v, 0.0);
                }
            }
            s
        }
        assert_eq!(check(Dubins::default())[2], 0.5);
        let t = check(Trailer::default());
        assert_eq!((t[2], t[4]), (0.5, 0.5));
        let q = check(Quadrotor::default());
        assert_eq!((q[2], q[6], q[7], q[8]), (1.5, 0.0, 0.0, 0.5));
    }

    #[test]
    fn generated_problems_are_valid_and_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        for robot in RobotKind::ALL {
            let s = GenSettings {
                count: 4,
                maps: 2,
                seed: 3,
                ..GenSettings::default()
            };
            let (maps, probs) = generate(robot, &s).unwrap();
            assert_eq!((maps.len(), probs.len()), (2, 4));
            let path =
                write_problem_set(&dir.path().join(robot.name()), robot, &maps, &probs, "test")
                    .unwrap();
            let back = read_problems(&path).unwrap();
            assert_eq!(back.len(), 4);
            for (b, gp) in back.iter().zip(&probs) {
                let (a, g) = (&gp.start, &gp.goal);
                assert_eq!(b.robot, robot);
                assert_eq!(&b.start, a);
                assert_eq!(&b.goal, g);
                let m = crate::io::map::load_map(&b.map_path).unwrap();
                assert_eq!(m.cells(), maps[gp.map].cells());
                let sep = ((a[0] - g[0]).powi(2) + (a[1] - g[1]).powi(2)).sqrt();
                assert!(sep >= 5.0);
            }
        }
    }
}

/// Hostile problem files: arbitrary text, and lines built from the format's
/// own tokens. Property: a typed error naming a line of the file, or
/// problems with finite values of the robot's state size.
#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;

    fn check(text: &str) {
        match parse_problems(text, Path::new("/base"), "p.txt") {
            Ok(ps) => {
                for p in ps {
                    assert!(p.line >= 1 && p.line <= text.lines().count());
                    assert_eq!(p.start.len(), p.robot.nx());
                    assert_eq!(p.goal.len(), p.robot.nx());
                    assert!(p.start.iter().chain(&p.goal).all(|v| v.is_finite()));
                }
            }
            Err(e) => {
                assert!(e.line >= 1 && e.line <= text.lines().count().max(1));
                assert!(e.to_string().starts_with("p.txt:"));
            }
        }
    }

    fn token() -> impl Strategy<Value = String> {
        prop_oneof![
            Just("dubins".to_string()),
            Just("trailer".to_string()),
            Just("quadrotor".to_string()),
            Just("m.txt".to_string()),
            Just("#".to_string()),
            Just("NaN".to_string()),
            Just("inf".to_string()),
            Just("-1e39".to_string()),
            Just("1e-50".to_string()),
            any::<f32>().prop_map(|v| v.to_string()),
            "[ -~]{0,6}",
        ]
    }

    proptest! {
        #![proptest_config(crate::fuzz::config(512))]

        #[test]
        fn arbitrary_text(s in any::<String>()) {
            check(&s);
        }

        #[test]
        fn lines_of_tokens(
            lines in prop::collection::vec(prop::collection::vec(token(), 0..30), 0..6),
            crlf in any::<bool>(),
        ) {
            let end = if crlf { "\r\n" } else { "\n" };
            let text: String = lines.iter().map(|l| l.join(" ") + end).collect();
            check(&text);
        }
    }
}
