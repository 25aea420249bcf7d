//! Training pairs for T̂ from the policy's own rollouts: a rollout from
//! `x_a` toward `x_b` that ends within `r_error` labels `(x_a, x_b)` with
//! its duration, one that does not labels it unreachable; and every
//! sub-piece `(s_i, s_j)` of any rollout is a trajectory of the policy too,
//! labelled `(j - i) tau` (the sub-goal principle the policy's training
//! uses: a piece of a trajectory connects its ends in its own time). These
//! are the policy's times, an upper bound on the optimal ones.
//!
//! Pairs are drawn as the planner draws them: a start and a goal within
//! the near radius (state metric) of it, and, for the rest, uniform pairs
//! ([`crate::pairs::random_state`]).

use crate::robot::RobotKind;
use anyhow::{anyhow, Result};
use rayon::prelude::*;
use s3f_core::policy::{encode_as, MlpPolicy};
use s3f_core::rng::Rng;
use s3f_core::robot::Dynamics;
use s3f_core::space::distance;
use s3f_core::steer::{steer_policies, SteerScratch, Steering};
use s3f_core::Real;

/// How many pairs, drawn how.
#[derive(Clone, Debug, PartialEq)]
pub struct DataSettings {
    /// Rollouts (each gives one pair and its sub-pieces).
    pub rollouts: usize,
    /// Share of rollouts whose goal is within `near_radius` of the start.
    pub near_share: f32,
    /// The planner's near radius (state metric).
    pub near_radius: Real,
    /// The planner's arrival tolerance (state metric).
    pub r_error: Real,
    /// Sub-pieces sampled per rollout.
    pub pieces: usize,
    /// Seed of the pairs (not the evaluation's).
    pub seed: u64,
    /// Worker threads (`None`: all cores).
    pub threads: Option<usize>,
}

impl Default for DataSettings {
    fn default() -> Self {
        let p = s3f_core::planner::RrtStarSettings::default();
        Self {
            rollouts: 4000,
            near_share: 0.7,
            near_radius: p.near_radius,
            r_error: p.r_error,
            pieces: 12,
            seed: 71,
            threads: Some(1),
        }
    }
}

impl DataSettings {
    /// Refuse settings that give no data.
    pub fn validate(&self) -> Result<()> {
        anyhow::ensure!(self.rollouts > 0, "at least one rollout");
        anyhow::ensure!(
            (0.0..=1.0).contains(&self.near_share),
            "the near share is a fraction"
        );
        anyhow::ensure!(
            self.near_radius > 0.0 && self.r_error > 0.0,
            "positive radii"
        );
        Ok(())
    }
}

/// Labelled pairs, encoded as the model's policy encodes its inputs.
#[derive(Clone, Debug, Default)]
pub struct Labelled {
    /// Inputs per pair.
    pub n_in: usize,
    /// The encoding identifier.
    pub encoding: u8,
    /// Encoded inputs, `n_in` per pair.
    pub x: Vec<f32>,
    /// Time in seconds, `NaN` when unreachable.
    pub t: Vec<f32>,
    /// The rollout each pair comes from (for a held-out split by rollout).
    pub group: Vec<u32>,
    /// Rollouts that reached their goal.
    pub reached: usize,
}

impl Labelled {
    /// Pairs.
    pub fn len(&self) -> usize {
        self.t.len()
    }

    /// No pairs.
    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }
}

/// A uniform state of `robot` in its typed form.
pub fn state<const NX: usize>(robot: RobotKind, rng: &mut Rng) -> [Real; NX] {
    let v = crate::pairs::random_state(robot, rng);
    core::array::from_fn(|i| v[i] as Real)
}

/// The rollouts of one robot's model.
fn generate_for<D: Dynamics<NX, NU> + Sync, const NX: usize, const NU: usize>(
    kind: RobotKind,
    robot: D,
    blob: &[u8],
    s: &DataSettings,
) -> Result<Labelled> {
    let m = crate::steering::load::<D, NX, NU>(blob)?;
    let enc = m.header.encoding;
    let settings = super::label_settings(m.header.steer_settings(), s.r_error);
    let steering = Steering {
        robot,
        prop: m.header.propagator(),
        settings,
    };
    let tau = m.header.tau;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(s.threads.unwrap_or(0))
        .build()?;
    let pb = crate::par::progress(s.rollouts as u64, &format!("cost-to-go rollouts {kind}"));
    type Row = (Vec<f32>, f32);
    let per: Vec<(Vec<Row>, bool)> = pool.install(|| {
        (0..s.rollouts)
            .into_par_iter()
            .map_init(
                || Box::new(SteerScratch::<NX, NU>::new()),
                |scratch, k| {
                    let mut rng = Rng::new(
                        s.seed
                            .wrapping_mul(0x9E37_79B9_7F4A_7C15)
                            .wrapping_add(k as u64),
                    );
                    let near = rng.uniform(0.0, 1.0) < s.near_share;
                    let xa: [Real; NX] = state(kind, &mut rng);
                    let mut xb: [Real; NX] = state(kind, &mut rng);
                    if near {
                        // Rejection: the planner steers only to samples this close.
                        for _ in 0..10_000 {
                            if distance(&robot, &xa, &xb) < s.near_radius {
                                break;
                            }
                            xb = state(kind, &mut rng);
                        }
                    }
                    let mut policy = match MlpPolicy::new(robot, &m, false) {
                        Ok(p) => p,
                        Err(_) => return (Vec::new(), false),
                    };
                    let r = steer_policies(
                        &steering,
                        None,
                        core::iter::once(&mut policy),
                        &xa,
                        &xb,
                        &mut |_| true,
                        scratch,
                    );
                    let mut path = vec![xa];
                    if let Some(r) = r {
                        path.extend(r.states.iter().copied());
                    }
                    let end = path[path.len() - 1];
                    let reached = path.len() > 1 && distance(&robot, &end, &xb) < s.r_error;
                    let mut rows = Vec::new();
                    let mut push = |a: &[Real; NX], b: &[Real; NX], t: f32| {
                        let mut buf = [0.0; s3f_core::mlp::MAX_INPUTS];
                        let n = encode_as::<D, NX, NU>(enc, a, b, &mut buf);
                        rows.push((buf[..n].to_vec(), t));
                    };
                    let k = path.len() - 1;
                    if reached {
                        push(&xa, &xb, k as f32 * tau);
                    } else if distance(&robot, &xa, &xb) >= s.r_error {
                        push(&xa, &xb, f32::NAN);
                    }
                    if k >= 1 {
                        for _ in 0..s.pieces {
                            let i = rng.below(k as u32) as usize;
                            if reached && rng.below(3) == 0 {
                                // To the goal itself, from a state on the way.
                                push(&path[i], &xb, (k - i) as f32 * tau);
                            } else {
                                let j = i + 1 + rng.below((k - i) as u32) as usize;
                                push(&path[i], &path[j], (j - i) as f32 * tau);
                            }
                        }
                    }
                    pb.inc(1);
                    (rows, reached)
                },
            )
            .collect()
    });
    pb.finish();
    let mut out = Labelled {
        encoding: enc,
        n_in: s3f_core::policy::input_len::<D, NX, NU>(enc)
            .ok_or_else(|| anyhow!("unknown input encoding {enc}"))?,
        ..Default::default()
    };
    for (g, (rows, reached)) in per.into_iter().enumerate() {
        out.reached += reached as usize;
        for (x, t) in rows {
            out.x.extend(x);
            out.t.push(t);
            out.group.push(g as u32);
        }
    }
    Ok(out)
}

/// Labelled pairs from `blob`'s policy for `robot` (f32 network).
pub fn generate(robot: RobotKind, blob: &[u8], s: &DataSettings) -> Result<Labelled> {
    s.validate()?;
    crate::with_robot!(robot, |r| generate_for(robot, r, blob, s))
}
