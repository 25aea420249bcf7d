//! S3F's steering function for the planners: a policy (or an ensemble)
//! behind the planner's [`Steer`] trait, with optional refinement.

use super::refine::{refine_rollout, RefineSettings, RefineWork};
use super::{rollout_ensemble_in, Policy, SteerSettings, SteerWork, Steering, MAX_ENSEMBLE};
use crate::edge::{Controls, Steer};
use crate::integrate::Propagator;
use crate::robot::Dynamics;
use crate::{Error, Real};

/// A [`Steer`] from a policy: S3F's steering function for the RRT*, with
/// optional terminal refinement ([`super::refine`]).
pub struct PolicySteer<D, P, const NX: usize, const NU: usize> {
    /// The robot, its integration (must be the planner's) and the rollout
    /// settings.
    pub steering: Steering<D>,
    /// The policy.
    pub policy: P,
    /// More policies whose candidates are compared with the policy's (an
    /// ensemble of models, see [`rollout_ensemble_in`]; empty by default).
    pub others: heapless::Vec<P, { MAX_ENSEMBLE - 1 }>,
    /// Refinement after each rollout (off by default).
    pub refine: RefineSettings,
    /// Refine only the rollouts toward this state (the planner's goal;
    /// `None`: every rollout). Arriving exactly matters most at the goal,
    /// while most of a planner's steer calls aim at random samples, where
    /// refinement's time costs iterations.
    pub refine_only_toward: Option<[Real; NX]>,
    /// Refinement's scratch memory.
    pub work: RefineWork<NX, NU>,
    /// The rollouts' scratch memory.
    pub steer_work: SteerWork<NX, NU>,
}

impl<D, P, const NX: usize, const NU: usize> PolicySteer<D, P, NX, NU> {
    /// Steering with `policy` under `settings`, unrefined.
    pub fn new(robot: D, policy: P, prop: Propagator, settings: SteerSettings) -> Self {
        Self {
            steering: Steering {
                robot,
                prop,
                settings,
            },
            policy,
            others: heapless::Vec::new(),
            refine: RefineSettings::default(),
            refine_only_toward: None,
            work: RefineWork::new(),
            steer_work: SteerWork::new(),
        }
    }

    /// The same, with `others` compared too (an ensemble of models sharing
    /// `prop`); refuses more than `MAX_ENSEMBLE` policies in all.
    pub fn with_others(mut self, others: impl IntoIterator<Item = P>) -> Result<Self, Error> {
        for p in others {
            self.add_other(p)?;
        }
        Ok(self)
    }

    /// Compare `policy` too; refuses more than `MAX_ENSEMBLE` policies in all.
    pub fn add_other(&mut self, policy: P) -> Result<(), Error> {
        self.others
            .push(policy)
            .map_err(|_| Error::InvalidSetting("ensemble"))
    }

    /// The same, refining every rollout under `refine`.
    pub fn with_refine(mut self, refine: RefineSettings) -> Self {
        self.refine = refine;
        self
    }

    /// The same, refining only the rollouts toward `goal`.
    pub fn refining_only_toward(mut self, goal: [Real; NX]) -> Self {
        self.refine_only_toward = Some(goal);
        self
    }
}

impl<D: Dynamics<NX, NU>, P: Policy<NX, NU>, const NX: usize, const NU: usize> Steer<NX, NU>
    for PolicySteer<D, P, NX, NU>
{
    fn steer(&mut self, from: &[Real; NX], to: &[Real; NX], out: &mut Controls<NU>) -> bool {
        self.steer_valid(from, to, out, &mut |_| true)
    }

    fn steer_valid(
        &mut self,
        from: &[Real; NX],
        to: &[Real; NX],
        out: &mut Controls<NU>,
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    ) -> bool {
        let policies = core::iter::once(&mut self.policy).chain(self.others.iter_mut());
        let best = rollout_ensemble_in(
            &self.steering,
            policies,
            from,
            to,
            valid,
            &mut self.steer_work,
        );
        match best {
            Some(r) if !r.controls.is_empty() => {
                if self.refine_only_toward.is_none_or(|g| g == *to) {
                    refine_rollout(&self.steering, &self.refine, from, to, r, &mut self.work);
                }
                out.clone_from(&r.controls);
                true
            }
            _ => false,
        }
    }
}
