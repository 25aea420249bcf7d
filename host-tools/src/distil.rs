//! Distillation of a smaller student policy from a trained teacher (not in
//! the paper): the teacher's steering, run on fresh random pairs, labels the
//! data, so no NLP solve is needed and data are cheap (a steer call is
//! milliseconds where an NLP solve is about a second).
//!
//! Data: every rollout of the teacher (its default steering: the policy and
//! its symmetric images, best reward kept) that reaches its goal
//! (d_f / d_s <= [`DistilSettings::reach`]) becomes a dataset record in the
//! existing format (`crate::dataset`): the nodes are the rollout's own steps
//! (uniform in time, `tau` apart), the controls the teacher's, held per step.
//! Records of one step count share a file (`len-<steps>.s3fd`), since a
//! file's header fixes the node count. `crate::train` then trains the student
//! on them as on NLP optima: state supervision through RK4, and the
//! teacher's controls as the control targets.
//!
//! DAgger rounds (Ross et al. 2011): the student's own rollouts drift off the
//! teacher's; the states they visit ([`crate::dagger::visited_pairs`]), each
//! with its goal, are given to the teacher, whose reaching rollouts from
//! there join the data, and the student is trained again on all of it.

use crate::dagger::{visited_pairs, DaggerSettings};
use crate::dataset::{Entry, Header, Record, Writer};
use crate::pairs::{random_pair, Pair};
use crate::robot::RobotKind;
use crate::steering::{load_models, Models, Options, Work};
use crate::train::{TrainSettings, Trained};
use anyhow::{anyhow, ensure, Context, Result};
use rayon::prelude::*;
use s3f_core::policy::MlpPolicy;
use s3f_core::robot::{DimKind, Dynamics};
use s3f_core::space::{distance, validate_state};
use s3f_core::steer::{steer_policies, Steering};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What the teacher's data are drawn from.
#[derive(Clone, Debug, PartialEq)]
pub struct DistilSettings {
    /// Random pairs the teacher steers (the dataset sampler's stream).
    pub pairs: u64,
    /// Seed of those pairs (keep it apart from the evaluation's 9001).
    pub seed: u64,
    /// A rollout is kept when its end error over its start distance is at
    /// most this (the evaluation's reach criterion).
    pub reach: f64,
    /// DAgger rounds after the first training.
    pub dagger_rounds: usize,
    /// Student rollouts per DAgger round, one visited state drawn from each.
    pub dagger_pairs: u64,
}

impl Default for DistilSettings {
    fn default() -> Self {
        Self {
            pairs: 20_000,
            seed: 501,
            reach: 0.1,
            dagger_rounds: 0,
            dagger_pairs: 10_000,
        }
    }
}

impl DistilSettings {
    /// Refuse settings that would yield no data.
    pub fn validate(&self) -> Result<()> {
        ensure!(self.pairs >= 1, "at least one pair is needed");
        ensure!(
            self.reach.is_finite() && self.reach > 0.0,
            "the reach criterion must be finite and positive"
        );
        ensure!(
            self.dagger_rounds == 0 || self.dagger_pairs >= 1,
            "a DAgger round needs at least one pair"
        );
        Ok(())
    }
}

/// The teacher's rollout from `a` toward `b` as a record (`None` when it
/// does not reach, leaves the state space or is shorter than two nodes).
/// Wrapped angles are unwrapped along the nodes, as the NLP writes them, so
/// the training interpolant does not swing the long way between two nodes.
fn teacher_record<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    teacher: &Models<'_>,
    work: &mut Work<NX, NU>,
    reach: f64,
    index: u64,
    (a, b): &Pair,
) -> Result<Option<Record>> {
    let to = |v: &[f64]| -> Option<[f32; NX]> {
        let x: [f32; NX] = core::array::from_fn(|i| v.get(i).copied().unwrap_or(f64::NAN) as f32);
        validate_state(&robot, &x).ok()
    };
    let (Some(xa), Some(xb)) = (to(a), to(b)) else {
        return Ok(None);
    };
    let o = Options::default();
    let prop = teacher.main.header.propagator();
    let steering = Steering {
        robot,
        prop,
        settings: o.apply(teacher.main.header.steer_settings()),
    };
    let mut policies = [MlpPolicy::new(robot, &teacher.main, false).map_err(|e| anyhow!("{e}"))?];
    let Some(r) = steer_policies(
        &steering,
        None,
        &mut policies,
        &xa,
        &xb,
        &mut |_| true,
        &mut work.scratch,
    ) else {
        return Ok(None);
    };
    let ds = distance(&robot, &xa, &xb) as f64;
    let Some(end) = r.states.last() else {
        return Ok(None);
    };
    if ds <= 0.0 || distance(&robot, end, &xb) as f64 > reach * ds {
        return Ok(None);
    }
    let mut u: Vec<Vec<f64>> = Vec::with_capacity(r.states.len() + 1);
    for seg in &r.controls {
        for _ in 0..seg.steps {
            u.push(seg.u.iter().map(|&v| v as f64).collect());
        }
    }
    if u.len() != r.states.len() || u.is_empty() {
        return Ok(None);
    }
    // The last node's control: the one held into it.
    u.push(u[u.len() - 1].clone());
    let mut x: Vec<Vec<f64>> = Vec::with_capacity(u.len());
    x.push(xa.iter().map(|&v| v as f64).collect());
    for s in r.states.iter() {
        let prev = &x[x.len() - 1];
        let next = (0..NX)
            .map(|i| {
                let v = s[i] as f64;
                if D::KINDS[i] == (DimKind::Angle { wrap: true }) {
                    let d = v - prev[i];
                    prev[i] + (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                        - std::f64::consts::PI
                } else {
                    v
                }
            })
            .collect();
        x.push(next);
    }
    if x.iter()
        .flatten()
        .chain(u.iter().flatten())
        .any(|v| !v.is_finite())
    {
        return Ok(None);
    }
    Ok(Some(Record {
        index,
        tf: r.states.len() as f64 * prop.tau as f64,
        start: xa.iter().map(|&v| v as f64).collect(),
        goal: xb.iter().map(|&v| v as f64).collect(),
        x,
        u,
    }))
}

/// The teacher's reaching rollouts on `pairs` (index `i` of the stream is
/// `base + i`), in index order. Deterministic: one rollout per pair, no
/// shared state between them.
pub fn teacher_records<D: Dynamics<NX, NU> + Sync, const NX: usize, const NU: usize>(
    robot: D,
    teacher: &[u8],
    reach: f64,
    base: u64,
    pairs: &[Pair],
) -> Result<Vec<Record>> {
    let m = load_models::<D, NX, NU>(teacher, &[])?;
    let out: Vec<Option<Record>> = pairs
        .par_iter()
        .enumerate()
        .map_init(Work::<NX, NU>::boxed, |work, (i, p)| {
            teacher_record(robot, &m, work, reach, base + i as u64, p)
        })
        .collect::<Result<_>>()?;
    Ok(out.into_iter().flatten().collect())
}

/// Write `records` into `dir` as one file per node count, named
/// `<prefix>len-<steps>.s3fd`, each with a header of `seed` and `count`.
/// Files are created new (an existing one is an error): callers write a
/// batch once.
pub fn write_records(
    dir: &Path,
    prefix: &str,
    robot: RobotKind,
    nu: u32,
    seed: u64,
    count: u64,
    records: &[Record],
) -> Result<usize> {
    let mut by_len: BTreeMap<usize, Vec<&Record>> = BTreeMap::new();
    for r in records {
        by_len.entry(r.x.len()).or_default().push(r);
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    for (nodes, rs) in &by_len {
        let header = Header {
            robot: robot.name().to_string(),
            nx: robot.nx() as u32,
            nu,
            nodes: *nodes as u32,
            seed,
            count,
            shard: 0,
            shards: 1,
            velocity_margin: 0.0,
            region: crate::pairs::Region::Default,
        };
        let path = dir.join(format!("{prefix}len-{:03}.s3fd", nodes - 1));
        let (mut w, _) = Writer::open(&path, header, false)?;
        w.sync_every(None);
        for r in rs {
            w.append(&Entry::Optimum((*r).clone()))?;
        }
        w.sync()?;
    }
    Ok(by_len.len())
}

/// The pairs of the first batch: `s.pairs` of the random stream `s.seed`.
pub fn first_pairs(kind: RobotKind, s: &DistilSettings) -> Vec<Pair> {
    (0..s.pairs).map(|i| random_pair(kind, s.seed, i)).collect()
}

/// Pairs of DAgger round `round` (1-based): states the student's rollouts
/// visit, each with its goal, on pairs of a seed of their own.
pub fn dagger_pairs<D: Dynamics<NX, NU> + Sync, const NX: usize, const NU: usize>(
    robot: D,
    kind: RobotKind,
    student: &[u8],
    s: &DistilSettings,
    round: usize,
) -> Result<Vec<Pair>> {
    let d = DaggerSettings {
        count: s.dagger_pairs,
        seed: dagger_seed(s.seed, round),
        per_rollout: 1,
        min_distance: 0.1,
    };
    visited_pairs(robot, kind, student, &[], &Options::default(), &d)
}

/// The pair stream (and header seed) of DAgger round `round`.
pub fn dagger_seed(seed: u64, round: usize) -> u64 {
    seed ^ ((round as u64) << 40)
}

/// The first index of round `round`'s records: rounds never share an
/// index, so the validation split (by index) and the reader's de-duplication
/// (by seed and index) treat them as distinct trajectories.
pub fn round_base(round: usize) -> u64 {
    (round as u64) << 32
}

/// One round of [`distil`]: its data and the student it trained.
#[derive(Clone, Debug)]
pub struct Round {
    /// 0 for the teacher's rollouts on random pairs, then the DAgger rounds.
    pub round: usize,
    /// Pairs the teacher was given this round.
    pub pairs: usize,
    /// Of them, rollouts kept (reached their goal).
    pub kept: usize,
    /// Records in the data after this round.
    pub total: usize,
    /// Whether this round's data were read back from an earlier run.
    pub reused: bool,
    /// Where its student was written.
    pub out: PathBuf,
    /// The training's result.
    pub trained: Trained,
}

/// Where round `round`'s student goes: `out` itself without DAgger, else
/// `OUT.round<r>.s3f` (the last round is also copied to `out`).
pub fn round_out(out: &Path, round: usize, rounds: usize) -> PathBuf {
    if rounds == 0 {
        out.to_path_buf()
    } else {
        PathBuf::from(format!("{}.round{round}.s3f", out.display()))
    }
}

/// The data of round `round`: `data/round-<r>/`, made by `make` and
/// written whole (a temporary folder renamed into place, holding a marker
/// file that names the settings), or read back from an earlier run
/// (resumption). A folder made under other settings is an error.
fn round_data(
    data: &Path,
    round: usize,
    tag: &str,
    kind: RobotKind,
    nu: u32,
    seed: u64,
    make: impl FnOnce() -> Result<(usize, Vec<Record>)>,
) -> Result<(usize, usize, bool)> {
    let dir = data.join(format!("round-{round}"));
    let marker = dir.join("made-by.txt");
    if dir.exists() {
        let text = std::fs::read_to_string(&marker)
            .with_context(|| format!("cannot read {}", marker.display()))?;
        let mut lines = text.lines();
        ensure!(
            lines.next() == Some(tag),
            "{} was made with other settings ({}); use another --data folder",
            dir.display(),
            text.lines().next().unwrap_or("")
        );
        let mut num = || -> Result<usize> {
            lines
                .next()
                .and_then(|l| l.parse().ok())
                .with_context(|| format!("{} is corrupt", marker.display()))
        };
        let (pairs, kept) = (num()?, num()?);
        return Ok((pairs, kept, true));
    }
    let tmp = data.join(format!(".tmp-round-{round}"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    let (pairs, recs) = make()?;
    write_records(&tmp, "", kind, nu, seed, pairs as u64, &recs)?;
    std::fs::write(
        tmp.join("made-by.txt"),
        format!("{tag}\n{pairs}\n{}\n", recs.len()),
    )?;
    std::fs::rename(&tmp, &dir)?;
    crate::io::atomic::sync_dir(&dir)?;
    Ok((pairs, recs.len(), false))
}

/// The training folder of round `round`: `data/train-<r>/`, hard links (or
/// copies) of the files of rounds 0 to `round`, so each round's training
/// reads the same data when resumed, whatever later rounds hold.
fn train_dir(data: &Path, round: usize) -> Result<PathBuf> {
    let dir = data.join(format!("train-{round}"));
    if dir.exists() {
        std::fs::remove_dir_all(&dir)?;
    }
    std::fs::create_dir_all(&dir)?;
    for r in 0..=round {
        for f in crate::dataset::files_in(&data.join(format!("round-{r}")))? {
            let name = format!(
                "r{r}-{}",
                f.file_name().and_then(|n| n.to_str()).unwrap_or("")
            );
            let to = dir.join(name);
            if std::fs::hard_link(&f, &to).is_err() {
                std::fs::copy(&f, &to)?;
            }
        }
    }
    Ok(dir)
}

/// Distil `teacher` into a student trained under `t` (its rollout length,
/// step and sub-steps are the teacher's), with data in `data` and the
/// student written to `out`: the teacher's rollouts on `s.pairs` random
/// pairs, then `s.dagger_rounds` DAgger rounds, each training anew on all the
/// data so far. With `resume`, rounds whose data exist are read back and
/// trainings continue from their checkpoints.
#[allow(clippy::too_many_arguments)]
pub fn distil<D: Dynamics<NX, NU> + Send + Sync, const NX: usize, const NU: usize>(
    robot: D,
    kind: RobotKind,
    teacher: &[u8],
    data: &Path,
    out: &Path,
    s: &DistilSettings,
    t: &TrainSettings,
    resume: bool,
) -> Result<Vec<Round>> {
    s.validate()?;
    let m = crate::steering::load::<D, NX, NU>(teacher)?;
    let mut t = t.clone();
    t.prop = m.header.propagator();
    t.steps = m.header.steps;
    let crc = crc32fast::hash(teacher);
    let mut rounds = Vec::new();
    let mut total = 0;
    let mut student: Option<Vec<u8>> = None;
    for round in 0..=s.dagger_rounds {
        let (pairs, kept, reused) = if round == 0 {
            let tag = format!(
                "teacher crc32 {crc:08x}, pairs {}, seed {}, reach {}",
                s.pairs, s.seed, s.reach
            );
            round_data(data, 0, &tag, kind, NU as u32, s.seed, || {
                let p = first_pairs(kind, s);
                Ok((p.len(), teacher_records(robot, teacher, s.reach, 0, &p)?))
            })?
        } else {
            let st = student.as_deref().context("no student")?;
            let tag = format!(
                "teacher crc32 {crc:08x}, student crc32 {:08x}, pairs {}, seed {}, reach {}",
                crc32fast::hash(st),
                s.dagger_pairs,
                dagger_seed(s.seed, round),
                s.reach
            );
            round_data(
                data,
                round,
                &tag,
                kind,
                NU as u32,
                dagger_seed(s.seed, round),
                || {
                    let p = dagger_pairs(robot, kind, st, s, round)?;
                    let r = teacher_records(robot, teacher, s.reach, round_base(round), &p)?;
                    Ok((p.len(), r))
                },
            )?
        };
        total += kept;
        let o = round_out(out, round, s.dagger_rounds);
        let dir = train_dir(data, round)?;
        let trained = crate::train::train(robot, &dir, &o, &t, resume)?;
        student = Some(trained.blob.clone());
        rounds.push(Round {
            round,
            pairs,
            kept,
            total,
            reused,
            out: o,
            trained,
        });
    }
    if s.dagger_rounds > 0 {
        let b = student.context("no student")?;
        crate::io::atomic_write(out, &b)
            .with_context(|| format!("cannot write {}", out.display()))?;
    }
    Ok(rounds)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::export::dubins_test_blob;
    use crate::train::net::Net;
    use s3f_core::robot::Dubins;
    use s3f_core::steer::SteerSettings;

    /// A teacher's records re-integrate: node k+1 is node k propagated under
    /// control k (angles unwrapped), the duration is the node count's, and
    /// the records round-trip through the dataset files.
    #[test]
    fn teacher_records_follow_the_dynamics_and_round_trip() {
        let net = Net::new(&[6, 16, 2], 3);
        let blob = dubins_test_blob(
            &net,
            SteerSettings {
                steps: 60,
                ..Default::default()
            },
        );
        let d = Dubins::default();
        let s = DistilSettings {
            pairs: 200,
            seed: 7,
            reach: 10.0,
            ..Default::default()
        };
        let pairs = first_pairs(RobotKind::Dubins, &s);
        let recs = teacher_records(d, &blob, s.reach, 0, &pairs).unwrap();
        assert!(!recs.is_empty());
        let m = crate::steering::load::<Dubins, 4, 2>(&blob).unwrap();
        let prop = m.header.propagator();
        for r in &recs {
            assert_eq!(r.x.len(), r.u.len());
            assert!((r.tf - (r.x.len() - 1) as f64 * prop.tau as f64).abs() < 1e-9);
            assert_eq!(r.x[0], r.start);
            for k in 0..r.x.len() - 1 {
                let x: [f32; 4] = core::array::from_fn(|i| r.x[k][i] as f32);
                let u: [f32; 2] = core::array::from_fn(|i| r.u[k][i] as f32);
                let y = prop.propagate(&d, &x, &u, 1);
                for (i, (&yi, &xi)) in y.iter().zip(&r.x[k + 1]).enumerate() {
                    let e = (yi as f64 - xi).abs();
                    // Angles: the same up to the unwrapping's whole turns.
                    let e = if i == 2 {
                        (e + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU)
                            - std::f64::consts::PI
                    } else {
                        e
                    };
                    assert!(e.abs() < 1e-4, "record {} node {k} dim {i}: {e}", r.index);
                }
                // Unwrapped: no jump of more than half a turn between nodes.
                assert!((r.x[k + 1][2] - r.x[k][2]).abs() < std::f64::consts::PI);
            }
        }
        // Deterministic, whatever the thread count.
        assert_eq!(recs, teacher_records(d, &blob, s.reach, 0, &pairs).unwrap());
        let dir = std::env::temp_dir().join(format!("s3f-distil-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        write_records(&dir, "", RobotKind::Dubins, 2, s.seed, s.pairs, &recs).unwrap();
        let back = crate::train::read_dataset(&dir, "dubins").unwrap();
        let mut got: Vec<Record> = back
            .entries
            .into_iter()
            .filter_map(|e| match e {
                Entry::Optimum(r) => Some(r),
                Entry::Failure { .. } => None,
            })
            .collect();
        got.sort_by_key(|r| r.index);
        assert_eq!(got, recs);
        // A second write of the same batch is refused, not mixed in.
        assert!(write_records(&dir, "", RobotKind::Dubins, 2, s.seed, s.pairs, &recs).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn settings_refuse_empty_data() {
        assert!(DistilSettings::default().validate().is_ok());
        for s in [
            DistilSettings {
                pairs: 0,
                ..Default::default()
            },
            DistilSettings {
                reach: 0.0,
                ..Default::default()
            },
            DistilSettings {
                dagger_rounds: 1,
                dagger_pairs: 0,
                ..Default::default()
            },
        ] {
            assert!(s.validate().is_err(), "{s:?}");
        }
    }
}
