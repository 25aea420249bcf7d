//! S3F's steering function: one steering call ([`steer_policies`]: every
//! candidate of every policy, the best refined), and a policy (or an
//! ensemble) behind the planners' [`Steer`] trait ([`PolicySteer`]).

use super::refine::{refine_rollout, RefineSettings, RefineWork};
use super::{
    rollout_ensemble_in, Policy, Rollout, SteerSettings, SteerWork, Steering, MAX_ENSEMBLE,
};
use crate::edge::{Controls, Steer};
use crate::integrate::Propagator;
use crate::robot::Dynamics;
use crate::{Error, Real};

/// A steering call's scratch memory: the rollouts' and the refinement's
/// (about 154 KB for the quadrotor), kept by the caller so that a firmware
/// can place it statically and the host can reuse one per thread.
pub struct SteerScratch<const NX: usize, const NU: usize> {
    /// The rollouts' (and the call's result).
    pub rollouts: SteerWork<NX, NU>,
    /// The refinement's.
    pub refine: RefineWork<NX, NU>,
}

impl<const NX: usize, const NU: usize> SteerScratch<NX, NU> {
    /// Empty scratch memory.
    pub const fn new() -> Self {
        Self {
            rollouts: SteerWork::new(),
            refine: RefineWork::new(),
        }
    }
}

impl<const NX: usize, const NU: usize> Default for SteerScratch<NX, NU> {
    fn default() -> Self {
        Self::new()
    }
}

/// One S3F steering call from `xa` toward `xb`: every candidate of every
/// policy ([`rollout_ensemble_in`], stopping where `valid` refuses a
/// state), and the best one, if it has a step, refined under `refine`
/// (`None`: not refined). The result lives in `scratch`; `None` when
/// nothing was steered. [`PolicySteer`] steers with this, and so does the
/// host's evaluation, so both measure the same code.
pub fn steer_policies<'w, 'p, D, P, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    refine: Option<&RefineSettings>,
    policies: impl IntoIterator<Item = &'p mut P>,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    scratch: &'w mut SteerScratch<NX, NU>,
) -> Option<&'w mut Rollout<NX, NU>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU> + 'p,
{
    let SteerScratch {
        rollouts,
        refine: work,
    } = scratch;
    let r = rollout_ensemble_in(steering, policies, xa, xb, valid, rollouts)?;
    if let Some(settings) = refine.filter(|_| !r.controls.is_empty()) {
        refine_rollout(steering, settings, xa, xb, r, work);
    }
    Some(r)
}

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
    /// The steering's scratch memory.
    pub scratch: SteerScratch<NX, NU>,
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
            scratch: SteerScratch::new(),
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
        let refine = self
            .refine_only_toward
            .is_none_or(|g| g == *to)
            .then_some(&self.refine);
        let best = steer_policies(
            &self.steering,
            refine,
            policies,
            from,
            to,
            valid,
            &mut self.scratch,
        );
        match best {
            Some(r) if !r.controls.is_empty() => {
                out.clone_from(&r.controls);
                true
            }
            _ => false,
        }
    }
}
