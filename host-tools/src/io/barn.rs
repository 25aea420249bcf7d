//! Problem sets on the real BARN grids (Perille et al., "Benchmarking Metric
//! Ground Navigation", SSRR 2020): the 300 grids `grid_<i>.txt` shipped in
//! `maps/barn/`, and problems in the benchmark's spirit, crossing each map
//! from its left edge to its right edge.
//!
//! BARN's grids are 30 x 30 cells of 0.15 m, 4.5 m across; s3f maps always
//! span [-5, 5] m (cell side 10 / width), so a BARN grid here is a 10 m
//! course of 1/3 m cells with the robots' own footprints.

use super::problems::{write_problems_file, Generated};
use crate::io::map::load_map;
use crate::robot::RobotKind;
use crate::HostMap;
use anyhow::{Context, Result};
use s3f_core::collision::state_valid;
use s3f_core::map::cells_connected;
use s3f_core::rng::Rng;
use s3f_core::robot::Dynamics;
use s3f_core::Real;
use std::path::{Path, PathBuf};

/// The file of BARN grid `i` in folder `dir`.
pub fn grid_path(dir: &Path, i: usize) -> PathBuf {
    dir.join(format!("grid_{i}.txt"))
}

/// Indices of the BARN grids (`grid_<i>.txt`) in `dir`, ascending.
pub fn grids_in(dir: &Path) -> Result<Vec<usize>> {
    let mut out: Vec<usize> = std::fs::read_dir(dir)
        .with_context(|| format!("cannot read the BARN folder {}", dir.display()))?
        .filter_map(|e| {
            let name = e.ok()?.file_name().into_string().ok()?;
            name.strip_prefix("grid_")?
                .strip_suffix(".txt")?
                .parse()
                .ok()
        })
        .collect();
    out.sort_unstable();
    anyhow::ensure!(
        !out.is_empty(),
        "{} holds no BARN grids (grid_<i>.txt)",
        dir.display()
    );
    Ok(out)
}

/// `k` distinct grids of `available`, drawn with `seed`, in drawing order.
pub fn pick(available: &[usize], k: usize, seed: u64) -> Result<Vec<usize>> {
    anyhow::ensure!(
        (1..=available.len()).contains(&k),
        "cannot pick {k} of {} BARN grids",
        available.len()
    );
    let mut pool = available.to_vec();
    let mut rng = Rng::new(seed ^ 0xba27_9a1d_5eed);
    for j in 0..k {
        let r = j + rng.below((pool.len() - j) as u32) as usize;
        pool.swap(j, r);
    }
    pool.truncate(k);
    Ok(pool)
}

/// Settings of BARN problems.
#[derive(Clone, Debug, PartialEq)]
pub struct BarnSettings {
    /// Problems to make (problem i on grid i mod grids).
    pub count: usize,
    /// Seed of the starts and goals.
    pub seed: u64,
    /// Starts lie within this distance of the left edge (x = -5), goals of
    /// the right edge (x = 5), metres; never closer than 0.2 m.
    pub edge_band: Real,
}

impl Default for BarnSettings {
    fn default() -> Self {
        Self {
            count: 25,
            seed: 0,
            edge_band: 1.0,
        }
    }
}

impl BarnSettings {
    /// Refuse settings that leave no room for a start or goal.
    pub fn validate(&self) -> Result<()> {
        anyhow::ensure!(
            self.edge_band > 0.2 && self.edge_band <= 5.0,
            "the edge band must be within (0.2, 5] m"
        );
        Ok(())
    }
}

fn free_at<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    map: &HostMap,
    x: Real,
    y: Real,
) -> Option<Vec<Real>> {
    let s = robot.rest_state(x, y, 0.0);
    state_valid(&robot, &map.view(), &s).then(|| s.to_vec())
}

/// Problems on `maps` (problem i on map i mod maps): start at rest facing
/// +x within `edge_band` of the left edge, goal at rest facing +x within
/// it of the right edge, both collision-free and in the same free-space
/// component of the grid (BARN's task: cross the course).
pub fn generate(robot: RobotKind, maps: &[HostMap], s: &BarnSettings) -> Result<Vec<Generated>> {
    s.validate()?;
    anyhow::ensure!(!maps.is_empty(), "no BARN grids to put problems on");
    let mut rng = Rng::new(s.seed ^ 0xba27_0f9b_0b1e);
    let (lo, hi) = (-5.0 + 0.2, -5.0 + s.edge_band);
    let mut problems = Vec::with_capacity(s.count);
    for i in 0..s.count {
        let mi = i % maps.len();
        let map = &maps[mi];
        let mut found = None;
        for _ in 0..100_000 {
            let (xa, ya) = (rng.uniform(lo, hi), rng.uniform(-5.0, 5.0));
            let (xb, yb) = (-rng.uniform(lo, hi), rng.uniform(-5.0, 5.0));
            let Some((a, b)) = crate::with_robot!(robot, |r| free_at(r, map, xa, ya)
                .zip(free_at(r, map, xb, yb)))
            else {
                continue;
            };
            let v = map.view();
            let (ca, ra) = v.cell_of(a[0], a[1]);
            let (cb, rb) = v.cell_of(b[0], b[1]);
            if cells_connected::<{ crate::MAX_CELLS }>(
                &v,
                (ca as usize, ra as usize),
                (cb as usize, rb as usize),
                0,
            )? {
                found = Some((a, b));
                break;
            }
        }
        let (a, b) = found.ok_or_else(|| {
            anyhow::anyhow!("no start and goal found crossing BARN map {mi} of the list")
        })?;
        problems.push(Generated {
            map: mi,
            start: a,
            goal: b,
        });
    }
    Ok(problems)
}

/// Load the grids `ids` of `dir`, make the problems, copy the grids into
/// `out` (so the set is self-contained) and write `out/problems.txt`;
/// returns its path.
pub fn write_barn_set(
    dir: &Path,
    ids: &[usize],
    robot: RobotKind,
    s: &BarnSettings,
    out: &Path,
    header: &str,
) -> Result<(PathBuf, usize)> {
    let mut maps = Vec::with_capacity(ids.len());
    for &i in ids {
        let p = grid_path(dir, i);
        maps.push(load_map(&p).with_context(|| format!("cannot load BARN grid {}", p.display()))?);
    }
    let problems = generate(robot, &maps, s)?;
    std::fs::create_dir_all(out)?;
    let mut names = Vec::with_capacity(ids.len());
    for &i in ids {
        let name = format!("grid_{i}.txt");
        std::fs::copy(grid_path(dir, i), out.join(&name))
            .with_context(|| format!("cannot copy BARN grid {i} into {}", out.display()))?;
        names.push(name);
    }
    let path = write_problems_file(out, robot, &names, &problems, header)?;
    Ok((path, problems.len()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::io::problems::read_problems;

    /// A BARN-like grid: walls on top and bottom, a wall across the middle
    /// with a gap.
    fn grid() -> String {
        let mut rows = vec![vec!["0"; 30]; 30];
        rows[0] = vec!["1"; 30];
        rows[29] = vec!["1"; 30];
        for (r, row) in rows.iter_mut().enumerate().take(29).skip(1) {
            if !(12..16).contains(&r) {
                row[15] = "1";
            }
        }
        rows.iter().map(|r| r.join(" ") + "\n").collect()
    }

    #[test]
    fn barn_problems_cross_the_course() {
        let dir = tempfile::tempdir().unwrap();
        let barn = dir.path().join("barn");
        std::fs::create_dir(&barn).unwrap();
        for i in [3, 7, 11] {
            std::fs::write(grid_path(&barn, i), grid()).unwrap();
        }
        assert_eq!(grids_in(&barn).unwrap(), [3, 7, 11]);
        let ids = pick(&[3, 7, 11], 2, 5).unwrap();
        assert_eq!(ids.len(), 2);
        assert_ne!(ids[0], ids[1]);
        assert_eq!(ids, pick(&[3, 7, 11], 2, 5).unwrap());
        assert!(pick(&[3, 7, 11], 4, 5).is_err());
        for robot in RobotKind::ALL {
            let s = BarnSettings {
                count: 4,
                seed: 2,
                ..BarnSettings::default()
            };
            let out = dir.path().join(robot.name());
            let (path, n) = write_barn_set(&barn, &ids, robot, &s, &out, "test").unwrap();
            assert_eq!(n, 4);
            let back = read_problems(&path).unwrap();
            assert_eq!(back.len(), 4);
            for (k, p) in back.iter().enumerate() {
                assert_eq!(p.map, format!("grid_{}.txt", ids[k % 2]));
                assert_eq!(std::fs::read_to_string(&p.map_path).unwrap(), grid());
                assert!((-4.8..=-4.0).contains(&p.start[0]), "{:?}", p.start);
                assert!((4.0..=4.8).contains(&p.goal[0]), "{:?}", p.goal);
            }
        }
    }
}
