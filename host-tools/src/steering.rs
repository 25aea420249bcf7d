//! S3F steering on the host, through s3f-core's onboard code: load a blob,
//! wrap it as a policy (f32 or fixed point) and roll it out.

use anyhow::{anyhow, Result};
use s3f_core::model::Model;
use s3f_core::policy::{load_model, MlpPolicy};
use s3f_core::robot::Dynamics;
use s3f_core::space::{distance, in_bounds, validate_state};
use s3f_core::steer::refine::RefineSettings;
use s3f_core::steer::{policy_step, steer_policies, Policy, SteerScratch, SteerSettings, Steering};
use std::time::Instant;

/// Load `blob` for robot `D` (encoding, sizes and checksum checked).
pub fn load<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    blob: &[u8],
) -> Result<Model<'_>> {
    load_model::<D, NX, NU>(blob).map_err(|e| anyhow!("{e}"))
}

/// A model and the ensemble members steered beside it (s3f-core's
/// `rollout_ensemble_in`): one robot, one integration step.
pub struct Models<'a> {
    /// The model whose reward settings cut and compare every candidate.
    pub main: Model<'a>,
    /// The others.
    pub others: Vec<Model<'a>>,
}

/// Load `blob` and the ensemble members `others` for robot `D`; refuses a
/// member for another robot or with another integration step.
pub fn load_models<'a, D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    blob: &'a [u8],
    others: &'a [Vec<u8>],
) -> Result<Models<'a>> {
    let main = load::<D, NX, NU>(blob)?;
    let others = others
        .iter()
        .enumerate()
        .map(|(i, b)| {
            let m = load::<D, NX, NU>(b).map_err(|e| anyhow!("ensemble model {}: {e}", i + 1))?;
            let (p, q) = (m.header.propagator(), main.header.propagator());
            anyhow::ensure!(
                p == q,
                "ensemble model {} steps tau = {} s in {} sub-steps, the main model {} s in {}",
                i + 1,
                p.tau,
                p.substeps,
                q.tau,
                q.substeps
            );
            Ok(m)
        })
        .collect::<Result<Vec<_>>>()?;
    anyhow::ensure!(
        others.len() < s3f_core::steer::MAX_ENSEMBLE,
        "at most {} models steer together",
        s3f_core::steer::MAX_ENSEMBLE
    );
    Ok(Models { main, others })
}

/// The robot a model blob is for (its header's name), checksum checked.
pub fn blob_robot(blob: &[u8]) -> Result<String> {
    let (version, body) = s3f_core::model::checked_body(blob).map_err(|e| anyhow!("{e}"))?;
    let (h, _) = s3f_core::model::decode_body(version, body).map_err(|e| match e {
        s3f_core::model::ModelError::UnsupportedVersion(_) => {
            anyhow!("{e} (s3f requantize upgrades it)")
        }
        _ => anyhow!("{e}"),
    })?;
    Ok(h.robot.to_string())
}

/// One steering query's outcome.
#[derive(Clone, Debug)]
pub struct Outcome {
    /// Where the chosen end is.
    pub end: Vec<f64>,
    /// Duration to the chosen end, seconds (the S3F cost).
    pub duration: f64,
    /// Start-goal distance (state metric).
    pub ds: f64,
    /// End-goal distance.
    pub df: f64,
    /// Whether every state of the kept trajectory is within the state bounds
    /// (the NLP's connection always is).
    pub admissible: bool,
    /// Wall time of the steer call, seconds.
    pub secs: f64,
    /// The states after each kept step (the trajectory the policy visits).
    pub states: Vec<Vec<f64>>,
}

/// How to steer: arithmetic, bounds, refinement.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    /// The fixed-point network instead of f32.
    pub fixed_point: bool,
    /// Hold the velocity and rate bounds ([`SteerSettings::bounded`]).
    pub bounded: bool,
    /// The safety filter's look-ahead in steps ([`SteerSettings::lookahead`]).
    pub lookahead: u16,
    /// Aim-point corrections ([`SteerSettings::retarget`]).
    pub retarget: u8,
    /// Also steer with the policy's symmetric images ([`SteerSettings::symmetric`]).
    pub symmetric: bool,
    /// Also steer backwards through the time-reversing symmetries ([`SteerSettings::reversed`]).
    pub reversed: bool,
    /// Terminal refinement after the rollout (off by default).
    pub refine: RefineSettings,
    /// In a planner, refine only the steer calls toward the goal.
    pub refine_goal_only: bool,
    /// The largest heading error the policy is shown
    /// ([`SteerSettings::carrot`]; `None`: the settings' own, the default's
    /// 0.7 rad outside a planner, none inside).
    pub carrot: Option<f32>,
    /// Steps rolled out in place of the model's `n` (`None`: the model's).
    pub steps: Option<u16>,
}

impl Default for Options {
    /// As onboard: f32, bounded, unrefined.
    fn default() -> Self {
        Self {
            fixed_point: false,
            bounded: SteerSettings::default().bounded,
            lookahead: SteerSettings::default().lookahead,
            retarget: SteerSettings::default().retarget,
            symmetric: SteerSettings::default().symmetric,
            reversed: SteerSettings::default().reversed,
            refine: RefineSettings::default(),
            refine_goal_only: false,
            carrot: None,
            steps: None,
        }
    }
}

impl Options {
    /// `model`'s rollout settings with these runtime choices (bounds,
    /// look-ahead, corrections, candidates) in place of its defaults.
    pub fn apply(&self, model: SteerSettings) -> SteerSettings {
        SteerSettings {
            bounded: self.bounded,
            lookahead: self.lookahead,
            retarget: self.retarget,
            symmetric: self.symmetric,
            reversed: self.reversed,
            carrot: self.carrot.unwrap_or(model.carrot),
            steps: self.steps.unwrap_or(model.steps),
            ..model
        }
    }
}

/// The onboard steering's scratch memory (rollouts and refinement), boxed:
/// one per thread, reused across queries.
pub struct Work<const NX: usize, const NU: usize> {
    /// s3f-core's.
    pub scratch: SteerScratch<NX, NU>,
}

impl<const NX: usize, const NU: usize> Work<NX, NU> {
    /// Fresh scratch memory on the heap.
    pub fn boxed() -> Box<Self> {
        Box::new(Self {
            scratch: SteerScratch::new(),
        })
    }
}

/// Steer from `start` to `goal` with s3f-core's steering call
/// (`steer_policies`, the onboard code `PolicySteer` runs), always refined
/// under `o.refine` (off by default).
pub fn steer<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    ms: &Models<'_>,
    o: &Options,
    work: &mut Work<NX, NU>,
    start: &[f64],
    goal: &[f64],
) -> Result<Outcome> {
    let to = |v: &[f64]| -> Result<[f32; NX]> {
        let a: [f32; NX] = core::array::from_fn(|i| v.get(i).copied().unwrap_or(f64::NAN) as f32);
        validate_state(&robot, &a).map_err(|e| anyhow!("{e}"))
    };
    let (xa, xb) = (to(start)?, to(goal)?);
    let prop = ms.main.header.propagator();
    let st = o.apply(ms.main.header.steer_settings());
    let mut policies = core::iter::once(&ms.main)
        .chain(&ms.others)
        .map(|m| MlpPolicy::new(robot, m, o.fixed_point))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow!("{e}"))?;
    let t0 = Instant::now();
    let steering = Steering {
        robot,
        prop,
        settings: st,
    };
    let r = steer_policies(
        &steering,
        Some(&o.refine),
        &mut policies,
        &xa,
        &xb,
        &mut |_| true,
        &mut work.scratch,
    );
    let secs = t0.elapsed().as_secs_f64();
    let ds = distance(&robot, &xa, &xb) as f64;
    let (end, duration, admissible) = match &r {
        Some(r) if !r.states.is_empty() => (
            *r.states.last().unwrap_or(&xa),
            r.duration as f64,
            r.states.iter().all(|x| in_bounds(&robot, x)),
        ),
        _ => (xa, 0.0, true),
    };
    Ok(Outcome {
        end: end.iter().map(|&v| v as f64).collect(),
        duration,
        ds,
        df: distance(&robot, &end, &xb) as f64,
        admissible,
        secs,
        states: r.map_or_else(Vec::new, |r| {
            r.states
                .iter()
                .map(|x| x.iter().map(|&v| v as f64).collect())
                .collect()
        }),
    })
}

/// Distances to the goal after every step of a full rollout (no cut), for
/// choosing alpha, beta and mu after training.
pub fn distances<D: Dynamics<NX, NU>, P: Policy<NX, NU>, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    steps: usize,
    xa: &[f32; NX],
    xb: &[f32; NX],
) -> Vec<f32> {
    let mut x = *xa;
    let mut out = Vec::with_capacity(steps);
    for _ in 0..steps {
        x = policy_step(steering, policy, &x, xb).0;
        if x.iter().any(|v| !v.is_finite()) {
            break;
        }
        out.push(distance(&steering.robot, &x, xb));
    }
    out
}

/// Steer every pair with `blob` and its `ensemble` (loaded once).
pub fn steer_pairs<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    blob: &[u8],
    ensemble: &[Vec<u8>],
    pairs: &[crate::pairs::Pair],
    o: &Options,
) -> Result<Vec<Outcome>> {
    let m = load_models::<D, NX, NU>(blob, ensemble)?;
    let mut work = Work::boxed();
    pairs
        .iter()
        .enumerate()
        .map(|(i, (s, g))| {
            steer(robot, &m, o, &mut work, s, g).map_err(|e| anyhow!("pair {}: {e}", i + 1))
        })
        .collect()
}

/// Check that `blob` is a usable model for `robot`.
pub fn check_blob(robot: crate::robot::RobotKind, blob: &[u8]) -> Result<()> {
    fn go<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(_: D, b: &[u8]) -> Result<()> {
        load::<D, NX, NU>(b).map(|_| ())
    }
    crate::with_robot!(robot, |r| go(r, blob))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::train::export::dubins_test_blob;
    use crate::train::net::Net;
    use s3f_core::robot::Dubins;
    use s3f_core::steer::cut;

    /// The reward cut over full rollouts (used to tune alpha, beta, mu)
    /// picks the same end as the rollout, early exit and all, for several
    /// reward settings.
    #[test]
    fn cut_agrees_with_the_onboard_rollout() {
        let net = Net::new(&[6, 16, 2], 2);
        for (alpha, beta, mu) in [(10.0, 5.0, 0.2), (40.0, 0.0, 0.1), (2.0, 20.0, 0.5)] {
            let st = SteerSettings {
                steps: 150,
                alpha,
                beta,
                mu,
                ..SteerSettings::default()
            };
            let b = dubins_test_blob(&net, st);
            let m = load::<Dubins, 4, 2>(&b).unwrap();
            let (prop, st) = (m.header.propagator(), m.header.steer_settings());
            let d = Dubins::default();
            for g in [
                [2.0, 1.0, 0.3, 0.0],
                [-1.0, 0.5, 2.0, 1.0],
                [0.3, 0.0, 0.0, 0.5],
            ] {
                let xa = [0.0f32, 0.0, 0.0, 0.5];
                let mut p = MlpPolicy::new(d, &m, false).unwrap();
                let steering = Steering {
                    robot: d,
                    prop,
                    settings: st,
                };
                let full = distances(&steering, &mut p, st.steps as usize, &xa, &g);
                let k = cut(&st, distance(&d, &xa, &g), prop.tau, full).steps;
                let r = s3f_core::steer::rollout(&steering, &mut p, &xa, &g).unwrap();
                assert_eq!(r.states.len(), k, "{alpha} {beta} {mu} {g:?}");
            }
        }
    }
}
