//! S3F's steering function: one steering call ([`steer_policies`]: every
//! candidate of every policy, the best refined), and a policy (or an
//! ensemble) behind the planners' [`Steer`] trait ([`PolicySteer`]).

use super::candidates::{cut_controls_into, rollout_lockstep_in, steer_batch_in};
use super::refine::{refine_rollout, RefineSettings, RefineWork};
use super::{Policy, Rollout, SteerSettings, SteerWork, Steering, Track, MAX_ENSEMBLE};
use crate::edge::{ControlsView, Steer, MAX_EDGE_SEGMENTS};
use crate::integrate::Propagator;
use crate::robot::Dynamics;
use crate::{Error, Real};

/// Rollouts a [`SteerScratch`] rolls out together (lockstep): the policy
/// and three more, enough for every candidate of the car with its mirror
/// image and both backwards candidates, and for a batch of
/// [`STEER_BATCH`] calls with their images.
pub const LOCKSTEP: usize = 4;

/// Steering calls a [`PolicySteer`] over a [`SteerScratch`] steers together
/// ([`Steer::steer_batch`]: the planner's NearTo candidates): their
/// policies' rollouts in lockstep, then the images of those that want
/// them, each call's result as it would be alone. Two, so that both calls
/// and an image each fit the [`LOCKSTEP`] tracks.
pub const STEER_BATCH: usize = LOCKSTEP / 2;

/// A steering call's scratch memory: the rollouts' (with the lockstep
/// rollouts' three extra [`Track`]s, about 33 KB each for the quadrotor
/// and 12 KB for the car) and the refinement's, kept by the caller so that
/// a firmware can place it statically and the host can reuse one per
/// thread.
pub struct SteerScratch<const NX: usize, const NU: usize> {
    /// The rollouts' (and the call's result).
    pub rollouts: SteerWork<NX, NU>,
    /// The rollouts rolled out beside the first ([`LOCKSTEP`] in all).
    pub lanes: [Track<NX, NU>; LOCKSTEP - 1],
    /// The refinement's.
    pub refine: RefineWork<NX, NU>,
}

impl<const NX: usize, const NU: usize> SteerScratch<NX, NU> {
    /// Empty scratch memory.
    pub const fn new() -> Self {
        Self {
            rollouts: SteerWork::new(),
            lanes: [Track::new(), Track::new(), Track::new()],
            refine: RefineWork::new(),
        }
    }
}

impl<const NX: usize, const NU: usize> Default for SteerScratch<NX, NU> {
    fn default() -> Self {
        Self::new()
    }
}

/// A steering call's parts of a [`SteerMemory`]: the rollouts', the extra
/// lockstep tracks (none: one rollout after the other) and the
/// refinement's, if refinement can run.
pub type SteerParts<'a, const NX: usize, const NU: usize, const STEPS: usize = MAX_EDGE_SEGMENTS> = (
    &'a mut SteerWork<NX, NU, STEPS>,
    &'a mut [Track<NX, NU, STEPS>],
    Option<&'a mut RefineWork<NX, NU>>,
);

/// Where a [`PolicySteer`] keeps its scratch memory: the rollouts', and
/// the refinement's where refinement can run. Owned ([`SteerScratch`], or
/// a bare [`SteerWork`]: no refinement and no lockstep rollouts, 22.6 KB
/// less for the car and 86 KB less for the quadrotor, and the extra
/// tracks) or borrowed from a static (`&mut` of either).
pub trait SteerMemory<const NX: usize, const NU: usize, const STEPS: usize = MAX_EDGE_SEGMENTS> {
    /// The rollouts' scratch, the lockstep tracks, and the refinement's if
    /// there is one.
    fn parts(&mut self) -> SteerParts<'_, NX, NU, STEPS>;
}

impl<const NX: usize, const NU: usize> SteerMemory<NX, NU> for SteerScratch<NX, NU> {
    fn parts(&mut self) -> SteerParts<'_, NX, NU> {
        (&mut self.rollouts, &mut self.lanes, Some(&mut self.refine))
    }
}

impl<const NX: usize, const NU: usize, const STEPS: usize> SteerMemory<NX, NU, STEPS>
    for SteerWork<NX, NU, STEPS>
{
    fn parts(&mut self) -> SteerParts<'_, NX, NU, STEPS> {
        (self, &mut [], None)
    }
}

impl<M, const NX: usize, const NU: usize, const STEPS: usize> SteerMemory<NX, NU, STEPS> for &mut M
where
    M: SteerMemory<NX, NU, STEPS> + ?Sized,
{
    fn parts(&mut self) -> SteerParts<'_, NX, NU, STEPS> {
        (**self).parts()
    }
}

/// One S3F steering call from `xa` toward `xb`: every candidate of every
/// policy ([`rollout_ensemble_in`](super::rollout_ensemble_in), stopping where `valid` refuses a
/// state; the first rollouts in lockstep over the scratch's tracks), and the best one, if it has a step, refined under `refine`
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
    let (rollouts, lanes, work) = scratch.parts();
    steer_in(
        steering,
        refine,
        policies,
        xa,
        xb,
        valid,
        (rollouts, lanes, work),
    )
}

/// [`steer_policies`] over the scratch's parts: without a refinement
/// scratch, nothing is refined.
fn steer_in<'w, 'p, D, P, const NX: usize, const NU: usize, const STEPS: usize>(
    steering: &Steering<D>,
    refine: Option<&RefineSettings>,
    policies: impl IntoIterator<Item = &'p mut P>,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    (rollouts, lanes, work): SteerParts<'w, NX, NU, STEPS>,
) -> Option<&'w mut Rollout<NX, NU, STEPS>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU> + 'p,
{
    let r = rollout_lockstep_in(steering, policies, xa, xb, valid, rollouts, lanes)?;
    if let (Some(settings), Some(work)) = (refine.filter(|_| !r.controls.is_empty()), work) {
        refine_rollout(steering, settings, xa, xb, r, work);
    }
    Some(r)
}

/// A [`Steer`] from a policy: S3F's steering function for the RRT*, with
/// optional terminal refinement ([`super::refine`]), its scratch memory in
/// `M` ([`SteerMemory`]: by default owned, with refinement's).
pub struct PolicySteer<
    D,
    P,
    const NX: usize,
    const NU: usize,
    M = SteerScratch<NX, NU>,
    const STEPS: usize = MAX_EDGE_SEGMENTS,
> {
    /// The robot, its integration (must be the planner's) and the rollout
    /// settings.
    pub steering: Steering<D>,
    /// The policy.
    pub policy: P,
    /// More policies whose candidates are compared with the policy's (an
    /// ensemble of models, see [`rollout_ensemble_in`](super::rollout_ensemble_in); empty by default).
    pub others: heapless::Vec<P, { MAX_ENSEMBLE - 1 }>,
    /// Refinement after each rollout (off by default; only with a
    /// scratch memory that has refinement's).
    pub refine: RefineSettings,
    /// Refine only the rollouts toward this state (the planner's goal;
    /// `None`: every rollout). Arriving exactly matters most at the goal,
    /// while most of a planner's steer calls aim at random samples, where
    /// refinement's time costs iterations.
    pub refine_only_toward: Option<[Real; NX]>,
    /// The steering's scratch memory.
    pub scratch: M,
    /// The last batch's results ([`Steer::steer_batch`]): per call, the
    /// scratch's track holding it (0: the rollouts', `k`: lane `k - 1`).
    batch: [Option<usize>; STEER_BATCH],
}

impl<D, P, const NX: usize, const NU: usize> PolicySteer<D, P, NX, NU> {
    /// Steering with `policy` under `settings`, unrefined, owning its
    /// scratch memory (refinement's included); settings that cannot steer
    /// ([`SteerSettings::validate`]) are refused, so a steering function
    /// that exists has usable ones.
    pub fn new(
        robot: D,
        policy: P,
        prop: Propagator,
        settings: SteerSettings,
    ) -> Result<Self, Error> {
        Self::with_scratch(robot, policy, prop, settings, SteerScratch::new())
    }
}

impl<D, P, const NX: usize, const NU: usize, M, const STEPS: usize>
    PolicySteer<D, P, NX, NU, M, STEPS>
{
    /// Steering with `policy` under `settings`, unrefined, over `scratch`:
    /// a firmware lends one from a static, and one without refinement's
    /// part (a [`SteerWork`]) when refinement is off, and one sized to its
    /// step cap (`STEPS`, the rollouts' capacity: the planner's 80 steps
    /// take 10.6 KB of the quadrotor's scratch, 512 take 67.6 KB). Settings
    /// are checked as by [`PolicySteer::new`], and their steps against
    /// `STEPS`.
    pub fn with_scratch(
        robot: D,
        policy: P,
        prop: Propagator,
        settings: SteerSettings,
        scratch: M,
    ) -> Result<Self, Error> {
        settings.validate()?;
        if settings.steps as usize > STEPS {
            return Err(Error::InvalidSetting("steps beyond the scratch's capacity"));
        }
        Ok(Self {
            steering: Steering {
                robot,
                prop,
                settings,
            },
            policy,
            others: heapless::Vec::new(),
            refine: RefineSettings::default(),
            refine_only_toward: None,
            scratch,
            batch: [None; STEER_BATCH],
        })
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

impl<D, P, const NX: usize, const NU: usize, M, const STEPS: usize> Steer<NX, NU>
    for PolicySteer<D, P, NX, NU, M, STEPS>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
    M: SteerMemory<NX, NU, STEPS>,
{
    fn steer(&mut self, from: &[Real; NX], to: &[Real; NX], out: &mut ControlsView<NU>) -> bool {
        self.steer_valid(from, to, out, &mut |_| true)
    }

    fn steer_valid(
        &mut self,
        from: &[Real; NX],
        to: &[Real; NX],
        out: &mut ControlsView<NU>,
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    ) -> bool {
        // The tracks are about to be reused: the last batch is gone.
        self.batch = [None; STEER_BATCH];
        let policies = core::iter::once(&mut self.policy).chain(self.others.iter_mut());
        let refine = self
            .refine_only_toward
            .is_none_or(|g| g == *to)
            .then_some(&self.refine);
        let best = steer_in(
            &self.steering,
            refine,
            policies,
            from,
            to,
            valid,
            self.scratch.parts(),
        );
        out.clear();
        match best {
            // Copied in place: a clone would pass through the stack.
            Some(r) if !r.controls.is_empty() => out.extend_from_slice(&r.controls).is_ok(),
            _ => false,
        }
    }

    /// [`STEER_BATCH`] calls a batch where the int16 kernel batches rows
    /// (x86_64: one weight load serves every row), one call elsewhere: a
    /// chip's kernel passes row after row, so a batch saves nothing there
    /// and holds a second call's rollouts on the stack (7.4 KB more in the
    /// quadrotor's firmware, past its reserve). Results are the same
    /// either way: a batch's calls are steered exactly as alone.
    fn batch_capacity(&self) -> usize {
        if cfg!(target_arch = "x86_64") {
            STEER_BATCH
        } else {
            1
        }
    }

    /// A batch of one policy, unrefined calls (no ensemble, refinement
    /// off or aimed elsewhere) over a scratch with the lockstep tracks.
    fn steer_batch(
        &mut self,
        queries: &[([Real; NX], [Real; NX])],
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    ) -> bool {
        self.batch = [None; STEER_BATCH];
        let refined = |to: &[Real; NX]| {
            self.refine.iterations != 0 && self.refine_only_toward.is_none_or(|g| g == *to)
        };
        if !self.others.is_empty() || queries.iter().any(|(_, to)| refined(to)) {
            return false;
        }
        let (work, lanes, _) = self.scratch.parts();
        let mut tracks: heapless::Vec<&mut Track<NX, NU, STEPS>, LOCKSTEP> = heapless::Vec::new();
        for t in core::iter::once(&mut work.track).chain(lanes.iter_mut()) {
            if tracks.push(t).is_err() {
                break;
            }
        }
        steer_batch_in(
            &self.steering,
            &mut self.policy,
            queries,
            valid,
            &mut tracks,
            &mut self.batch,
        )
    }

    fn take_batch(&mut self, i: usize, out: &mut ControlsView<NU>) -> bool {
        out.clear();
        let Some(&Some(t)) = self.batch.get(i) else {
            return false;
        };
        let (work, lanes, _) = self.scratch.parts();
        let track = match t {
            0 => &work.track,
            k => match lanes.get(k - 1) {
                Some(l) => l,
                None => return false,
            },
        };
        cut_controls_into(track, out)
    }

    /// The smallest estimate of the policies that have one (the steering
    /// keeps the best candidate of all of them); `None` if none has.
    fn time_to(&mut self, from: &[Real; NX], to: &[Real; NX]) -> Option<Real> {
        core::iter::once(&mut self.policy)
            .chain(self.others.iter_mut())
            .filter_map(|p| p.time_to(from, to))
            .reduce(Real::min)
    }
}
