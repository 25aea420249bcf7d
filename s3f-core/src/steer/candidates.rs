//! Every candidate of a steering call, compared by the reward (not in the
//! paper): the policy's own rollout, its aim-point corrections, its images
//! under the robot's symmetries ([`Conjugate`]), the backwards-in-time
//! candidates, and the same for each member of an ensemble of models.

use super::rollout::{rollout_aimed, rollout_lanes, Kept, Lane, Track};
use super::{Policy, Rollout, SteerWork, Steering};
use crate::edge::{ControlsView, Segment};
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
/// The policy's own chain and the backwards candidates first; its images
/// only on demand, when the call's best candidate so far does not end
/// within `mu` of `xb` (see [`SteerSettings::symmetric`](super::SteerSettings::symmetric)).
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
    let syms = D::SYMMETRIES.iter().enumerate();
    let back = syms
        .clone()
        .filter(|(_, s)| s.reverses_time && settings.reversed)
        .map(|(i, _)| Chain::Reversed(i));
    let first = core::iter::once(Chain::Own).chain(back);
    let mut chains = Chains {
        steering,
        policy,
        xa,
        xb,
        ds,
        valid,
        kept,
        tracks,
    };
    chains.run(first);
    let kept = &*chains.kept;
    let end = if kept.has_best {
        kept.best.states.last().copied()
    } else {
        None
    };
    let duration = kept.best.duration;
    if !wants_images(steering, chains.policy, xa, xb, end.as_ref(), duration) {
        return;
    }
    let images = syms
        .filter(|(_, s)| !s.reverses_time)
        .map(|(i, _)| Chain::Image(i));
    chains.run(images);
}

/// An arrival slower than this many times the policy's estimate of the
/// optimal time has its images rolled out too.
const SLOW_ARRIVAL: Real = 1.25;

/// Whether a call whose best candidate so far ends at `end` (`None`: it
/// has none) after `duration` seconds rolls out the policy's images (see
/// [`SteerSettings::symmetric`](super::SteerSettings::symmetric)): when it
/// does not end within `mu` of `xb`, unless the policy's own estimate of
/// the optimal time (its cost-to-go) puts `xb` beyond the rollout's steps
/// (the image would miss too); when it arrived more slowly than
/// [`SLOW_ARRIVAL`] times that estimate.
fn wants_images<D, P, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    xa: &[Real; NX],
    xb: &[Real; NX],
    end: Option<&[Real; NX]>,
    duration: Real,
) -> bool
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let Steering {
        robot,
        prop,
        settings,
    } = steering;
    if !settings.symmetric {
        return false;
    }
    let estimate = policy.time_to(xa, xb);
    let ds = distance(robot, xa, xb);
    let reach = settings.mu.min(REACHED * ds);
    if end.is_some_and(|e| distance(robot, e, xb) <= reach) {
        estimate.is_some_and(|t| duration > SLOW_ARRIVAL * t)
    } else {
        // An estimate of "unreachable" is the policy's own miss, where an
        // image may arrive.
        !estimate.is_some_and(|t| t.is_finite() && t > settings.steps as Real * prop.tau)
    }
}

/// An end within `mu` and within this fraction of the start's distance
/// from the goal has arrived (the steering evaluation's reach,
/// `d_f <= 0.1 d_s`): an image could not make the call arrive.
const REACHED: Real = 0.1;

/// Steer `policy` from each query's start toward its goal, the steering
/// call of each exactly as [`rollout_lockstep_in`] makes it alone, but the
/// queries' own rollouts in lockstep (`tracks[i]` for query `i`), then the
/// images of those that want them ([`wants_images`]) in lockstep, each in a
/// track of its own. `kept[i]`: the track holding query `i`'s result
/// (`None`: nothing steered). Only for the settings whose candidates are
/// the policy's rollout and its images (no corrections, no backwards
/// candidates) and as many queries as the tracks hold with their images:
/// `false` (nothing steered) otherwise.
pub(super) fn steer_batch_in<D, P, const NX: usize, const NU: usize, const STEPS: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    queries: &[([Real; NX], [Real; NX])],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    tracks: &mut [&mut Track<NX, NU, STEPS>],
    kept: &mut [Option<usize>],
) -> bool
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let settings = &steering.settings;
    let images = D::SYMMETRIES
        .iter()
        .enumerate()
        .filter(|(_, s)| !s.reverses_time)
        .map(|(i, _)| i);
    let per_query = 1 + if settings.symmetric {
        images.clone().count()
    } else {
        0
    };
    let n = queries.len();
    let fits = n * per_query <= tracks.len().min(MAX_BATCH) && n <= kept.len();
    if n == 0 || !fits || settings.retarget != 0 || settings.reversed {
        return false;
    }
    let mut lanes: heapless::Vec<Lane<NX>, MAX_BATCH> = heapless::Vec::new();
    for (a, b) in queries {
        // Cannot fail: n <= MAX_BATCH.
        let _ = lanes.push(forward_lane(a, b, None));
    }
    let mut ok = [false; MAX_BATCH];
    rollout_lanes(steering, policy, &lanes, valid, tracks, &mut ok);
    // The images wanted, and whose they are.
    lanes.clear();
    let mut owner: heapless::Vec<usize, MAX_BATCH> = heapless::Vec::new();
    for (i, (a, b)) in queries.iter().enumerate() {
        kept[i] = ok[i].then_some(i);
        let (end, duration) = match ok[i] {
            true => (
                tracks[i].cut_end(),
                tracks[i].cut.steps as Real * steering.prop.tau,
            ),
            false => (None, 0.0),
        };
        if wants_images(steering, policy, a, b, end.as_ref(), duration) {
            for s in images.clone() {
                // Cannot fail: n * per_query <= MAX_BATCH.
                let _ = lanes.push(forward_lane(a, b, Some(s)));
                let _ = owner.push(i);
            }
        }
    }
    if lanes.is_empty() {
        return true;
    }
    let mut best = [Real::NEG_INFINITY; MAX_BATCH];
    for (i, b) in best.iter_mut().enumerate().take(n) {
        if let Some(t) = kept[i] {
            *b = tracks[t].cut.reward;
        }
    }
    let (_, rest) = tracks.split_at_mut(n);
    let mut ok = [false; MAX_BATCH];
    rollout_lanes(steering, policy, &lanes, valid, rest, &mut ok);
    // Offered in order, kept only if better (ties keep the earlier), as
    // one call keeps its candidates.
    for (j, &i) in owner.iter().enumerate() {
        let r = rest[j].cut.reward;
        if ok[j] && (kept[i].is_none() || r > best[i]) {
            (kept[i], best[i]) = (Some(n + j), r);
        }
    }
    true
}

/// A track's cut controls into `out` as segments (consecutive equal
/// controls merged, as a steering call's result is); `false` when there
/// are none or they do not fit.
pub(super) fn cut_controls_into<const NX: usize, const NU: usize, const STEPS: usize>(
    track: &Track<NX, NU, STEPS>,
    out: &mut ControlsView<NU>,
) -> bool {
    out.clear();
    for u in track.us.iter().take(track.cut.steps) {
        match out.last_mut() {
            Some(s) if s.u == *u && s.steps < u16::MAX => s.steps += 1,
            _ => {
                if out.push(Segment { u: *u, steps: 1 }).is_err() {
                    out.clear();
                    return false;
                }
            }
        }
    }
    !out.is_empty()
}

/// What rolling out a policy's candidate chains shares ([`candidates`]).
struct Chains<'s, 't, 'v, D, P, const NX: usize, const NU: usize, const STEPS: usize> {
    steering: &'s Steering<D>,
    policy: &'s mut P,
    xa: &'s [Real; NX],
    xb: &'s [Real; NX],
    /// The metric distance from `xa` to `xb`.
    ds: Real,
    valid: &'s mut (dyn FnMut(&[Real; NX]) -> bool + 'v),
    kept: &'s mut Kept<NX, NU, STEPS>,
    tracks: &'s mut [&'t mut Track<NX, NU, STEPS>],
}

impl<D, P, const NX: usize, const NU: usize, const STEPS: usize>
    Chains<'_, '_, '_, D, P, NX, NU, STEPS>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    /// Roll out `order`'s chains, their first rollouts in lockstep (as many
    /// at a time as there are tracks), each chain's candidates offered to
    /// `kept` in order.
    fn run(&mut self, mut order: impl Iterator<Item = Chain>) {
        let (xa, xb) = (self.xa, self.xb);
        let width = self.tracks.len().min(MAX_BATCH);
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
            let (steering, policy, valid) = (self.steering, &mut *self.policy, &mut *self.valid);
            rollout_lanes(steering, policy, &lanes, valid, self.tracks, &mut ok);
            for (i, c) in chains.iter().enumerate() {
                if !ok[i] {
                    continue;
                }
                let (kept, track) = (&mut *self.kept, &mut *self.tracks[i]);
                match *c {
                    Chain::Own => corrections(steering, policy, None, xa, xb, valid, kept, track),
                    Chain::Image(s) => {
                        corrections(steering, policy, Some(s), xa, xb, valid, kept, track)
                    }
                    Chain::Reversed(s) => {
                        let sym = &D::SYMMETRIES[s];
                        replay_reversed(steering, sym, self.ds, xa, xb, valid, kept, track)
                    }
                };
            }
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
