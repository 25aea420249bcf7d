//! Every candidate of a steering call, compared by the reward (not in the
//! paper): the policy's own rollout, its aim-point corrections, its images
//! under the robot's symmetries ([`Conjugate`]), the backwards-in-time
//! candidates, and the same for each member of an ensemble of models.

use super::rollout::{rollout_aimed, rollout_lanes, Kept, Lane, Track};
use super::{Policy, Rollout, SteerWork, Steering};
use crate::mlp::MAX_BATCH;
use crate::robot::{DimKind, Dynamics, Symmetry};
use crate::space::{difference, distance, in_bounds, normalize};
use crate::Real;

/// Roll `policy` out from `xa` toward `xb` and cut at the best reward.
/// Returns `None` when `xa` already equals `xb` (nothing to steer) or the
/// rollout leaves the finite numbers. Holds a [`SteerWork`] on the stack
/// and returns a copy of its result: a convenience for the host; onboard,
/// call [`rollout_in`] with a `SteerWork` of your own.
pub fn rollout<D, P, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    xa: &[Real; NX],
    xb: &[Real; NX],
) -> Option<Rollout<NX, NU>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let mut work = SteerWork::<NX, NU>::new();
    rollout_in(steering, policy, xa, xb, &mut |_| true, &mut work).cloned()
}

/// [`rollout`] that stops at the first step whose state `valid` refuses (a
/// planner's collision check) and cuts among the steps before it, so a
/// rollout into an obstacle costs only the steps up to it. With
/// `settings.retarget`, the aim-point corrections described there; with
/// `settings.symmetric`, the same for the policy's symmetric images, the
/// best reward kept (ties keep the policy's own rollout); with
/// `settings.reversed`, the backwards candidates too. All in `work`, whose
/// best rollout is returned.
pub fn rollout_in<'w, D, P, const NX: usize, const NU: usize, const STEPS: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &'w mut SteerWork<NX, NU, STEPS>,
) -> Option<&'w mut Rollout<NX, NU, STEPS>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    rollout_ensemble_in(steering, core::iter::once(policy), xa, xb, valid, work)
}

/// Most policies an ensemble ([`rollout_ensemble_in`], [`PolicySteer`](super::PolicySteer))
/// compares: six, the quadrotor's best measured ensemble (each member costs
/// its rollouts' time and its blob's flash, not RAM: candidates share one
/// [`SteerWork`]).
pub const MAX_ENSEMBLE: usize = 6;

/// [`rollout_in`] over several policies, an ensemble of models (not in the
/// paper): each policy's candidates in turn (its rollout, corrections,
/// images, backwards candidates), all cut and compared by the settings'
/// reward, the best kept (ties keep the earlier policy's). Why: like a
/// policy's symmetric images, a second network trained for the same robot
/// misses on other queries, and the reward, known onboard, picks. The
/// policies must share `steering.prop` (one model's integration step).
pub fn rollout_ensemble_in<'w, 'p, D, P, const NX: usize, const NU: usize, const STEPS: usize>(
    steering: &Steering<D>,
    policies: impl IntoIterator<Item = &'p mut P>,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &'w mut SteerWork<NX, NU, STEPS>,
) -> Option<&'w mut Rollout<NX, NU, STEPS>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU> + 'p,
{
    rollout_lockstep_in(steering, policies, xa, xb, valid, work, &mut [])
}

/// [`rollout_ensemble_in`] with each policy's first rollouts (its own, its
/// images', the backwards candidates' images) rolled out together in
/// lockstep, one batched forward pass per step ([`Policy::control_batch`]),
/// up to `1 + lanes.len()` at a time (`lanes`: the extra rollouts'
/// memory; none: one after the other). The result is exactly
/// [`rollout_ensemble_in`]'s: every rollout is the one it would be alone,
/// and the candidates are offered in the same order (the aim-point
/// corrections, which depend on the rollout before, follow one by one).
/// Only `valid`'s calls interleave. Ensemble members do not share a batch:
/// their networks differ, so there is no product to share.
pub fn rollout_lockstep_in<'w, 'p, D, P, const NX: usize, const NU: usize, const STEPS: usize>(
    steering: &Steering<D>,
    policies: impl IntoIterator<Item = &'p mut P>,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &'w mut SteerWork<NX, NU, STEPS>,
    lanes: &mut [Track<NX, NU, STEPS>],
) -> Option<&'w mut Rollout<NX, NU, STEPS>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU> + 'p,
{
    work.kept.has_best = false;
    {
        let SteerWork { kept, track } = &mut *work;
        let mut tracks: heapless::Vec<&mut Track<NX, NU, STEPS>, MAX_BATCH> = heapless::Vec::new();
        for t in core::iter::once(track).chain(lanes.iter_mut()) {
            if tracks.push(t).is_err() {
                break;
            }
        }
        for policy in policies {
            candidates(steering, policy, xa, xb, valid, kept, &mut tracks);
        }
    }
    work.result()
}

/// A candidate chain of one policy: its first rollout, and what follows it.
#[derive(Clone, Copy)]
enum Chain {
    /// The policy itself (and its aim-point corrections).
    Own,
    /// Backwards in time through `SYMMETRIES[s]`: the image's rollout, then
    /// its replay.
    Reversed(usize),
    /// The policy's image under `SYMMETRIES[s]` (and its corrections).
    Image(usize),
}

/// Every candidate of one policy, offered to `kept` in order: the chains'
/// first rollouts in lockstep, as many at a time as there are `tracks`.
fn candidates<D, P, const NX: usize, const NU: usize, const STEPS: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    kept: &mut Kept<NX, NU, STEPS>,
    tracks: &mut [&mut Track<NX, NU, STEPS>],
) where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let settings = &steering.settings;
    let ds = distance(&steering.robot, xa, xb);
    if !(ds.is_finite() && ds > 0.0) || tracks.is_empty() {
        return;
    }
    // Backwards-in-time candidates first, then the images.
    let syms = D::SYMMETRIES.iter().enumerate();
    let back = syms
        .clone()
        .filter(|(_, s)| s.reverses_time && settings.reversed)
        .map(|(i, _)| Chain::Reversed(i));
    let images = syms
        .filter(|(_, s)| !s.reverses_time && settings.symmetric)
        .map(|(i, _)| Chain::Image(i));
    let mut order = core::iter::once(Chain::Own).chain(back).chain(images);
    let width = tracks.len().min(MAX_BATCH);
    loop {
        let mut chains: heapless::Vec<Chain, MAX_BATCH> = heapless::Vec::new();
        let mut lanes: heapless::Vec<Lane<NX>, MAX_BATCH> = heapless::Vec::new();
        for c in order.by_ref().take(width) {
            let lane = match c {
                Chain::Own => forward_lane(xa, xb, None),
                Chain::Image(s) => forward_lane(xa, xb, Some(s)),
                Chain::Reversed(s) => {
                    // The policy's rollout from R xb toward R xa; obstacles
                    // are the original robot's: the replay is checked.
                    let sym = &D::SYMMETRIES[s];
                    let (mut ya, mut yb) = (sym.state(xb), sym.state(xa));
                    normalize::<D, NX, NU>(&mut ya);
                    normalize::<D, NX, NU>(&mut yb);
                    Lane {
                        start: ya,
                        aim: yb,
                        target: yb,
                        image: None,
                        checked: false,
                    }
                }
            };
            // Cannot fail: both hold `width` <= MAX_BATCH.
            let _ = chains.push(c);
            let _ = lanes.push(lane);
        }
        if chains.is_empty() {
            return;
        }
        let mut ok = [false; MAX_BATCH];
        rollout_lanes(steering, policy, &lanes, valid, tracks, &mut ok);
        for (i, c) in chains.iter().enumerate() {
            if !ok[i] {
                continue;
            }
            let track = &mut *tracks[i];
            match *c {
                Chain::Own => corrections(steering, policy, None, xa, xb, valid, kept, track),
                Chain::Image(s) => {
                    corrections(steering, policy, Some(s), xa, xb, valid, kept, track)
                }
                Chain::Reversed(s) => {
                    replay_reversed(steering, &D::SYMMETRIES[s], ds, xa, xb, valid, kept, track)
                }
            };
        }
    }
}

/// The lane of a rollout from `xa` toward `xb`, of the policy or its image.
fn forward_lane<const NX: usize>(
    xa: &[Real; NX],
    xb: &[Real; NX],
    image: Option<usize>,
) -> Lane<NX> {
    Lane {
        start: *xa,
        aim: *xb,
        target: *xb,
        image,
        checked: true,
    }
}

/// A policy seen through a symmetry M of its robot: `M_u^-1 pi(M x, M g)`.
/// Its rollouts are the images under M^-1 of the policy's rollouts between
/// the images of the query (the dynamics commute with M), so it steers the
/// same robot, differently wherever the learned policy is not equivariant.
pub struct Conjugate<'a, D, P, const NX: usize, const NU: usize> {
    /// The policy conjugated.
    pub inner: &'a mut P,
    /// The symmetry (time-preserving: a time-reversing map swaps start and goal).
    pub sym: &'a Symmetry<NX, NU>,
    /// The robot whose angles are wrapped.
    pub robot: core::marker::PhantomData<D>,
}

impl<'a, D, P, const NX: usize, const NU: usize> Conjugate<'a, D, P, NX, NU> {
    /// `policy` seen through `sym`.
    pub fn new(policy: &'a mut P, sym: &'a Symmetry<NX, NU>) -> Self {
        Self {
            inner: policy,
            sym,
            robot: core::marker::PhantomData,
        }
    }
}

impl<D, P, const NX: usize, const NU: usize> Policy<NX, NU> for Conjugate<'_, D, P, NX, NU>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    fn control(&mut self, x: &[Real; NX], goal: &[Real; NX]) -> [Real; NU] {
        let (mut mx, mut mg) = (self.sym.state(x), self.sym.state(goal));
        normalize::<D, NX, NU>(&mut mx);
        normalize::<D, NX, NU>(&mut mg);
        self.sym.control_inverse(&self.inner.control(&mx, &mg))
    }
}

/// Steering from `xa` to `xb` backwards in time through the time-reversing
/// symmetry `sym` (see [`SteerSettings::reversed`](super::SteerSettings::reversed)),
/// once `track` holds the policy's rollout from `R xb` toward `R xa`: its
/// kept controls mapped and replayed in reverse order from `xa`, cut at the
/// best reward toward `xb` (start distance `ds`), offered to `kept`.
#[allow(clippy::too_many_arguments)]
fn replay_reversed<D, const NX: usize, const NU: usize, const STEPS: usize>(
    steering: &Steering<D>,
    sym: &Symmetry<NX, NU>,
    ds: Real,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    kept: &mut Kept<NX, NU, STEPS>,
    track: &mut Track<NX, NU, STEPS>,
) -> Option<()>
where
    D: Dynamics<NX, NU>,
{
    let Steering {
        robot,
        prop,
        settings,
    } = steering;
    // The image's kept controls, mapped and in reverse order, in place:
    // the replay's controls.
    let k = track.cut.steps;
    track.us.truncate(k);
    track.us.reverse();
    for u in track.us.iter_mut() {
        *u = sym.control_inverse(u);
    }
    track.restart_cut();
    let mut x = *xa;
    for j in 0..k {
        x = prop.propagate(robot, &x, &track.us[j], 1);
        normalize::<D, NX, NU>(&mut x);
        // The replay is open loop from off the image's trajectory, so no
        // step projection holds its bounds: it ends where it leaves them.
        if !in_bounds(robot, &x) || !valid(&x) {
            break;
        }
        let r = settings.reward(ds, distance(robot, &x, xb), (j + 1) as Real * prop.tau);
        track.push_state(x, r)?;
    }
    if track.cut.steps == 0 {
        return None;
    }
    kept.offer(track, prop.tau)
}

/// Offer `track`'s first rollout of the policy (or of its image under
/// `SYMMETRIES[image]`) to `kept`, then its aim-point corrections (see
/// [`SteerSettings::retarget`](super::SteerSettings::retarget)), each
/// rolled out in `track` and offered in turn.
#[allow(clippy::too_many_arguments)]
fn corrections<D, P, const NX: usize, const NU: usize, const STEPS: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    image: Option<usize>,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    kept: &mut Kept<NX, NU, STEPS>,
    track: &mut Track<NX, NU, STEPS>,
) -> Option<()>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let Steering {
        robot,
        prop,
        settings,
    } = steering;
    kept.offer(track, prop.tau)?;
    // This policy's best so far: its reward and where its cut ends.
    let (mut best_r, mut best_end) = (track.cut.reward, track.cut_end());
    let mut last_end = best_end;
    let mut aim = *xb;
    for _ in 0..settings.retarget {
        let (Some(end), Some(kept_end)) = (last_end, best_end) else {
            break;
        };
        if distance(robot, &kept_end, xb) <= settings.mu {
            break;
        }
        // Move the aim by the last rollout's miss (a fixed-point iteration
        // on the aim point; the policy's closed loop does the rest).
        let miss = difference::<D, NX, NU>(&end, xb);
        for ((a, m), (&(lo, hi), kind)) in aim
            .iter_mut()
            .zip(miss)
            .zip(robot.state_bounds().iter().zip(D::KINDS))
        {
            *a += m;
            if kind != (DimKind::Angle { wrap: true }) {
                *a = a.clamp(lo, hi);
            }
        }
        normalize::<D, NX, NU>(&mut aim);
        let lane = Lane {
            aim,
            ..forward_lane(xa, xb, image)
        };
        if rollout_aimed(steering, policy, lane, valid, track).is_none() {
            break;
        }
        kept.offer(track, prop.tau)?;
        last_end = track.cut_end();
        if track.cut.reward > best_r {
            (best_r, best_end) = (track.cut.reward, last_end);
        }
    }
    Some(())
}
