//! The NLP reference cache of `s3f eval-steer`: minimum-time optima of the
//! seeded random pairs (`pairs::random_pair`), one CSV row per solve,
//! `seed,index,status,tf,solve_s`; pairs of a region other than the
//! default (`pairs::Region`) have a cache file of their own. Rows are appended as solves finish, so a
//! killed run resumes where it stopped and a cache can ship with the models.

use crate::pairs::Region;
use crate::robot::RobotKind;
use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

/// One NLP reference: pair index, status, optimal time, solve time.
#[derive(Clone, Debug, PartialEq)]
pub struct Reference {
    /// Index of the random pair (`pairs::random_pair_in(robot, region, seed, index)`).
    pub index: u64,
    /// The solver's status (`converged`, `infeasible`, ...).
    pub status: String,
    /// Optimal time, seconds (NaN unless converged).
    pub tf: f64,
    /// Wall time of the solve, seconds.
    pub solve_s: f64,
}

impl Reference {
    /// Whether this reference is an optimum a steering can be scored against.
    pub fn converged(&self) -> bool {
        self.status == "converged" && self.tf.is_finite()
    }
}

/// The cache file of `robot`, `region` and `seed` in folder `dir`:
/// ROBOT-nlp-seedS.csv for the default region, ROBOT-REGION-nlp-seedS.csv
/// for another.
pub fn cache_path(dir: &Path, robot: RobotKind, region: Region, seed: u64) -> PathBuf {
    match region {
        Region::Default => dir.join(format!("{robot}-nlp-seed{seed}.csv")),
        r => dir.join(format!("{robot}-{r}-nlp-seed{seed}.csv")),
    }
}

/// The references in the cache file `path` (none if it does not exist).
/// Rows of another seed are refused; a malformed row (torn off by a killed
/// run) is skipped, so its pair is solved again.
pub fn read_cache(path: &Path, seed: u64) -> Result<Vec<Reference>> {
    let mut have = Vec::new();
    if !path.exists() {
        return Ok(have);
    }
    let mut r = csv::ReaderBuilder::new().flexible(true).from_path(path)?;
    for row in r.records() {
        let Ok(row) = row else { continue };
        let (Some(s), Some(i), Some(st), Some(tf), Some(t)) =
            (row.get(0), row.get(1), row.get(2), row.get(3), row.get(4))
        else {
            continue;
        };
        anyhow::ensure!(
            s.parse::<u64>().ok() == Some(seed),
            "{} holds references of seed {s}, not {seed}: use another --out",
            path.display()
        );
        let (Ok(index), Ok(solve_s)) = (i.parse(), t.parse()) else {
            continue;
        };
        have.push(Reference {
            index,
            status: st.to_string(),
            tf: tf.parse().unwrap_or(f64::NAN),
            solve_s,
        });
    }
    Ok(have)
}

/// Open the cache file for appending: a header if it is new, and a line
/// end after a torn last row, so that new rows start on a line of their own.
fn append_to(path: &Path) -> Result<csv::Writer<std::fs::File>> {
    let old = std::fs::read(path).ok();
    let mut file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("cannot write {}", path.display()))?;
    if old
        .as_ref()
        .is_some_and(|b| !b.is_empty() && !b.ends_with(b"\n"))
    {
        use std::io::Write;
        file.write_all(b"\n")?;
    }
    let mut w = csv::Writer::from_writer(file);
    if old.is_none_or(|b| b.is_empty()) {
        w.write_record(["seed", "index", "status", "tf", "solve_s"])?;
        w.flush()?;
    }
    Ok(w)
}

/// Solve (or read back from `path`) NLP references for `robot`'s pairs
/// in `region` until
/// `want` of them converged; sorted by pair index. Pairs are solved in
/// batches a little larger than what is missing, on `threads` workers.
pub fn references(
    robot: RobotKind,
    region: Region,
    seed: u64,
    want: usize,
    path: &Path,
    threads: Option<usize>,
) -> Result<Vec<Reference>> {
    let mut have = read_cache(path, seed)?;
    let mut w = append_to(path)?;
    let settings = crate::collocation::Settings::default();
    let done: std::collections::HashSet<u64> = have.iter().map(|r| r.index).collect();
    let mut next = 0u64;
    loop {
        let ok = have.iter().filter(|r| r.status == "converged").count();
        if ok >= want {
            break;
        }
        let need = ((want - ok) as f64 * 1.15).ceil() as u64 + 4;
        let mut batch = Vec::new();
        while (batch.len() as u64) < need {
            if !done.contains(&next) {
                batch.push(next);
            }
            next += 1;
        }
        crate::par::solve_all(
            &batch,
            threads,
            &format!("nlp references {robot}"),
            |&i| {
                let pair = crate::pairs::random_pair_in(robot, region, seed, i);
                crate::nlp::solve_pair(robot, &pair, &settings)
            },
            |_, &i, r| {
                let rf = Reference {
                    index: i,
                    status: r.status.to_string(),
                    tf: r.tf.unwrap_or(f64::NAN),
                    solve_s: r.solve_s,
                };
                w.write_record([
                    seed.to_string(),
                    i.to_string(),
                    rf.status.clone(),
                    format!("{:.6}", rf.tf),
                    format!("{:.6}", rf.solve_s),
                ])?;
                w.flush()?;
                let ok = rf.status == "converged";
                have.push(rf);
                Ok(ok)
            },
        )?;
    }
    have.sort_by_key(|r| r.index);
    Ok(have)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_torn_cache_resumes_and_another_seed_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = cache_path(dir.path(), RobotKind::Dubins, Region::Default, 4);
        assert!(path.ends_with("dubins-nlp-seed4.csv"));
        let any = cache_path(dir.path(), RobotKind::Quadrotor, Region::AnyYaw, 4);
        assert!(any.ends_with("quadrotor-any-yaw-nlp-seed4.csv"));
        // Two rows solved, a third torn off mid-write by a killed run.
        std::fs::write(
            &path,
            "seed,index,status,tf,solve_s\n4,0,converged,3.500000,0.100000\n4,1,infeasible,NaN,0.2\n4,2,conv",
        )
        .unwrap();
        let have = read_cache(&path, 4).unwrap();
        assert_eq!(have.len(), 2);
        assert!(have[0].converged() && !have[1].converged());
        assert_eq!(have[0].tf, 3.5);
        let e = read_cache(&path, 5).unwrap_err();
        assert!(e.to_string().contains("seed 4, not 5"), "{e}");
        // What a resumed run appends is read back.
        let mut w = append_to(&path).unwrap();
        w.write_record(["4", "2", "converged", "2.000000", "0.3"])
            .unwrap();
        w.flush().unwrap();
        let have = read_cache(&path, 4).unwrap();
        assert_eq!(have.iter().map(|r| r.index).collect::<Vec<_>>(), [0, 1, 2]);
        // A new cache starts with its header.
        let fresh = cache_path(dir.path(), RobotKind::Trailer, Region::Default, 4);
        append_to(&fresh).unwrap().flush().unwrap();
        assert_eq!(
            std::fs::read_to_string(&fresh).unwrap(),
            "seed,index,status,tf,solve_s\n"
        );
    }
}
