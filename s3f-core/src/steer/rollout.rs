//! The paper's rollout: a policy rolled out step by step toward a goal and
//! cut at the step of best reward R(t) ([`SteerSettings::reward`]), into
//! caller-owned scratch memory ([`SteerWork`]).

use super::step::control_step;
use super::stop::may_improve;
use super::{Policy, SteerSettings, Steering};
use crate::edge::{Segment, MAX_EDGE_SEGMENTS};
use crate::mlp::MAX_BATCH;
use crate::robot::Dynamics;
use crate::space::{distance, normalize};
use crate::Real;
use core::cmp::Ordering;

/// A rollout's result: controls up to the chosen end, and where it ends.
#[derive(Clone, Debug, PartialEq)]
pub struct Rollout<const NX: usize, const NU: usize, const STEPS: usize = MAX_EDGE_SEGMENTS> {
    /// One control per step (consecutive equal controls merged).
    pub controls: heapless::Vec<Segment<NU>, STEPS>,
    /// States after each kept step (`[0]` is after the first step).
    pub states: heapless::Vec<[Real; NX], STEPS>,
    /// Duration of the kept controls, seconds.
    pub duration: Real,
    /// Reward of the chosen end.
    pub reward: Real,
}

impl<const NX: usize, const NU: usize, const STEPS: usize> Rollout<NX, NU, STEPS> {
    /// An empty rollout (no step, reward minus infinity).
    pub const fn new() -> Self {
        Self {
            controls: heapless::Vec::new(),
            states: heapless::Vec::new(),
            duration: 0.0,
            reward: Real::NEG_INFINITY,
        }
    }
}

impl<const NX: usize, const NU: usize, const STEPS: usize> Default for Rollout<NX, NU, STEPS> {
    fn default() -> Self {
        Self::new()
    }
}

/// The paper's cut: the step count whose end has the best reward R(t) among
/// those offered so far (ties keep the earlier). The rollout keeps one as it
/// steps; [`cut`] applies it to distances recorded beforehand.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RewardCut {
    /// Steps up to the best end (0: none offered yet).
    pub steps: usize,
    /// That end's reward.
    pub reward: Real,
}

impl RewardCut {
    /// No step offered yet.
    pub const fn new() -> Self {
        Self {
            steps: 0,
            reward: Real::NEG_INFINITY,
        }
    }

    /// Offer the end after `steps` steps, whose reward is `reward`.
    pub fn offer(&mut self, steps: usize, reward: Real) {
        if reward > self.reward {
            (self.steps, self.reward) = (steps, reward);
        }
    }
}

impl Default for RewardCut {
    fn default() -> Self {
        Self::new()
    }
}

/// The cut of a rollout that ends at distances `d` from its goal after one,
/// two, ... steps of `tau` seconds, for a start at distance `ds`: the same
/// rule as the rollout's (R(t) under `settings`, ties keep the earlier).
/// For choosing alpha, beta and mu over rollouts recorded in full.
pub fn cut(
    settings: &SteerSettings,
    ds: Real,
    tau: Real,
    d: impl IntoIterator<Item = Real>,
) -> RewardCut {
    let mut c = RewardCut::new();
    for (k, dk) in d.into_iter().enumerate() {
        c.offer(k + 1, settings.reward(ds, dk, (k + 1) as Real * tau));
    }
    c
}

/// One rollout being rolled out: its states and per-step controls, and its
/// cut so far. A steering call has one in its [`SteerWork`]; lockstep
/// rollouts ([`SteerScratch`](super::SteerScratch)) have one per candidate
/// rolled out together.
pub struct Track<const NX: usize, const NU: usize, const STEPS: usize = MAX_EDGE_SEGMENTS> {
    /// The states, one per step.
    pub(super) states: heapless::Vec<[Real; NX], STEPS>,
    /// The controls, one per step.
    pub(super) us: heapless::Vec<[Real; NU], STEPS>,
    /// The cut.
    pub(super) cut: RewardCut,
}

impl<const NX: usize, const NU: usize, const STEPS: usize> Track<NX, NU, STEPS> {
    /// Empty.
    pub const fn new() -> Self {
        Self {
            states: heapless::Vec::new(),
            us: heapless::Vec::new(),
            cut: RewardCut::new(),
        }
    }

    /// Start a rollout.
    pub(super) fn start(&mut self) {
        self.us.clear();
        self.restart_cut();
    }

    /// Forget the states and cut, keeping the controls (the backwards
    /// replay reuses them).
    pub(super) fn restart_cut(&mut self) {
        self.states.clear();
        self.cut = RewardCut::new();
    }

    /// Record a step to `x` under `u` whose end has reward `r`; `None` when
    /// an edge cannot hold another step.
    pub(super) fn push(&mut self, x: [Real; NX], u: [Real; NU], r: Real) -> Option<()> {
        self.us.push(u).ok()?;
        self.push_state(x, r)
    }

    /// Record the state and reward of a step whose control is already in
    /// `us` (the backwards replay).
    pub(super) fn push_state(&mut self, x: [Real; NX], r: Real) -> Option<()> {
        self.states.push(x).ok()?;
        self.cut.offer(self.states.len(), r);
        Some(())
    }

    /// Where the cut ends, if it has a step.
    pub(super) fn cut_end(&self) -> Option<[Real; NX]> {
        let k = self.cut.steps.checked_sub(1)?;
        self.states.get(k).copied()
    }
}

impl<const NX: usize, const NU: usize, const STEPS: usize> Default for Track<NX, NU, STEPS> {
    fn default() -> Self {
        Self::new()
    }
}

/// The best rollout a steering call has been offered.
pub(super) struct Kept<const NX: usize, const NU: usize, const STEPS: usize> {
    /// The best rollout so far (the result).
    pub(super) best: Rollout<NX, NU, STEPS>,
    /// Whether `best` holds a candidate of this call.
    pub(super) has_best: bool,
}

impl<const NX: usize, const NU: usize, const STEPS: usize> Kept<NX, NU, STEPS> {
    /// Offer `track`'s rollout, cut at its best reward, as the result:
    /// kept if it is the call's first or beats the best reward so far (ties
    /// keep the earlier). `None` when its controls do not fit an edge.
    pub(super) fn offer(&mut self, track: &Track<NX, NU, STEPS>, tau: Real) -> Option<()> {
        let better = track.cut.reward.partial_cmp(&self.best.reward) == Some(Ordering::Greater);
        if self.has_best && !better {
            return Some(());
        }
        let k = track.cut.steps;
        // In place: a `Controls` by value is several KB of stack (a chip's).
        merge_steps_into(&track.us[..k], &mut self.best.controls)?;
        self.best.states.clear();
        // Cannot fail: both hold MAX_EDGE_SEGMENTS.
        self.best
            .states
            .extend_from_slice(&track.states[..k])
            .ok()?;
        self.best.duration = k as Real * tau;
        self.best.reward = track.cut.reward;
        self.has_best = true;
        Some(())
    }
}

/// The steering's scratch memory: the best rollout so far and the one
/// being rolled out (its states and per-step controls, a [`Track`]): 67.6
/// KB for the quadrotor, 30.8 KB for the trailer, 26.7 KB for the car. Why
/// a caller-owned value: with the images, the corrections and the
/// backwards candidates, returning each candidate's result by value held
/// up to four rollouts (34.8 KB each for the quadrotor) and a step buffer
/// on the stack at once; now a steering call needs this one value whatever
/// it rolls out (each rollout is offered to the best as it ends), and a
/// firmware can place it statically.
pub struct SteerWork<const NX: usize, const NU: usize, const STEPS: usize = MAX_EDGE_SEGMENTS> {
    /// The best rollout so far.
    pub(super) kept: Kept<NX, NU, STEPS>,
    /// The current rollout.
    pub(super) track: Track<NX, NU, STEPS>,
}

impl<const NX: usize, const NU: usize, const STEPS: usize> SteerWork<NX, NU, STEPS> {
    /// Empty scratch memory.
    pub const fn new() -> Self {
        Self {
            kept: Kept {
                best: Rollout::new(),
                has_best: false,
            },
            track: Track::new(),
        }
    }

    /// The call's best rollout, if any candidate was kept.
    pub(super) fn result(&mut self) -> Option<&mut Rollout<NX, NU, STEPS>> {
        if self.kept.has_best {
            Some(&mut self.kept.best)
        } else {
            None
        }
    }
}

impl<const NX: usize, const NU: usize, const STEPS: usize> Default for SteerWork<NX, NU, STEPS> {
    fn default() -> Self {
        Self::new()
    }
}

/// One rollout of a lockstep group ([`rollout_lanes`]): the policy, or its
/// image under a symmetry, rolled out from `start` aiming at `aim`, cut by
/// the reward toward `target`.
#[derive(Clone, Copy, Debug)]
pub(super) struct Lane<const NX: usize> {
    /// Where it starts.
    pub(super) start: [Real; NX],
    /// Where the policy aims.
    pub(super) aim: [Real; NX],
    /// What the reward measures progress toward.
    pub(super) target: [Real; NX],
    /// Conjugate the policy by this entry of [`Dynamics::SYMMETRIES`]
    /// (`None`: the policy itself), as [`Conjugate`](super::Conjugate) does.
    pub(super) image: Option<usize>,
    /// Whether the caller's `valid` applies (the obstacles are the robot's
    /// own, not an image's).
    pub(super) checked: bool,
}

/// Roll every lane out together, step by step, into its track (`tracks[i]`
/// for `lanes[i]`): at each step one [`Policy::control_batch`] of the lanes
/// still running (a single [`Policy::control`] when one is left), so a
/// network reads its weights once for all of them. A lane ends as it would
/// alone (its reward cut, `valid` refusing a state, a state leaving the
/// finite numbers, a full edge) and drops out of the batch. Each lane's
/// states, controls and cut are exactly those of rolling it out alone;
/// `ok[i]` says whether lane `i` has a rollout (`false`: nothing to steer,
/// a state left the finite numbers or an edge cannot hold the steps). At
/// most [`MAX_BATCH`] lanes (the rest are left alone).
pub(super) fn rollout_lanes<D, P, const NX: usize, const NU: usize, const STEPS: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    lanes: &[Lane<NX>],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    tracks: &mut [&mut Track<NX, NU, STEPS>],
    ok: &mut [bool],
) where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let Steering {
        robot,
        prop,
        settings,
    } = steering;
    let n = lanes.len().min(tracks.len()).min(ok.len()).min(MAX_BATCH);
    let mut x = [[0.0 as Real; NX]; MAX_BATCH];
    let mut ds = [0.0 as Real; MAX_BATCH];
    let mut running = [false; MAX_BATCH];
    for i in 0..n {
        let l = &lanes[i];
        ds[i] = distance(robot, &l.start, &l.target);
        ok[i] = ds[i].is_finite() && ds[i] > 0.0;
        running[i] = ok[i];
        if ok[i] {
            tracks[i].start();
            x[i] = l.start;
        }
    }
    let image = |i: usize| lanes[i].image.and_then(|s| D::SYMMETRIES.get(s));
    // The batch: the running lanes' (mapped) states and aims.
    let mut at = [0usize; MAX_BATCH];
    let mut bx = [[0.0 as Real; NX]; MAX_BATCH];
    let mut bg = [[0.0 as Real; NX]; MAX_BATCH];
    let mut bu = [[0.0 as Real; NU]; MAX_BATCH];
    for k in 0..settings.steps as usize {
        let mut m = 0;
        for i in (0..n).filter(|&i| running[i]) {
            at[m] = i;
            // The goal the policy is shown (the carrot), limited in the
            // robot's own frame before any image maps it.
            let aim = robot.limit_goal(&x[i], &lanes[i].aim, settings.carrot);
            (bx[m], bg[m]) = match image(i) {
                Some(sym) => {
                    let (mut mx, mut mg) = (sym.state(&x[i]), sym.state(&aim));
                    normalize::<D, NX, NU>(&mut mx);
                    normalize::<D, NX, NU>(&mut mg);
                    (mx, mg)
                }
                None => (x[i], aim),
            };
            m += 1;
        }
        if m == 0 {
            break;
        }
        if m == 1 {
            // Alone: the single pass (and its smaller stack).
            bu[0] = policy.control(&bx[0], &bg[0]);
        } else {
            policy.control_batch(&bx[..m], &bg[..m], &mut bu[..m]);
        }
        let t = (k + 1) as Real * prop.tau;
        for j in 0..m {
            let i = at[j];
            let u = match image(i) {
                Some(sym) => sym.control_inverse(&bu[j]),
                None => bu[j],
            };
            let (y, u) = control_step(steering, &x[i], u);
            x[i] = y;
            if y.iter().any(|v| !v.is_finite()) {
                (ok[i], running[i]) = (false, false);
                continue;
            }
            if lanes[i].checked && !valid(&y) {
                // The trajectory is unusable from here: cut among the steps
                // before (the planner rejects the edge unless that cut
                // still ends near its target).
                running[i] = false;
                continue;
            }
            let d = distance(robot, &y, &lanes[i].target);
            if tracks[i].push(y, u, settings.reward(ds[i], d, t)).is_none() {
                (ok[i], running[i]) = (false, false);
                continue;
            }
            // No later step can beat the best (by the reward's ceiling and
            // the robot's time bound): stopping here changes nothing but
            // the work done, for arrivals (short edges end soon after they
            // arrive) and misses (a rollout that can no longer get closer
            // in the steps left) alike.
            let (target, best) = (&lanes[i].target, tracks[i].cut.reward);
            if !may_improve(robot, settings, prop.tau, &y, target, ds[i], k + 1, best) {
                running[i] = false;
            }
        }
    }
}

/// One rollout whose policy aims at `aim`, cut by the reward toward `xb`,
/// into `track`; `None` when there is nothing to steer, the states leave
/// the finite numbers or an edge cannot hold the steps.
pub(super) fn rollout_aimed<D, P, const NX: usize, const NU: usize, const STEPS: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    lane: Lane<NX>,
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    track: &mut Track<NX, NU, STEPS>,
) -> Option<()>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let mut ok = [false];
    rollout_lanes(steering, policy, &[lane], valid, &mut [track], &mut ok);
    ok[0].then_some(())
}

/// Per-step controls as segments into `out`, consecutive equal controls
/// merged; `out` is left untouched (`None`) when they need more segments
/// than it holds.
pub(super) fn merge_steps_into<const NU: usize, const C: usize>(
    us: &[[Real; NU]],
    out: &mut heapless::Vec<Segment<NU>, C>,
) -> Option<()> {
    // Count the segments first, so that a refusal leaves `out` as it was.
    let mut segments = 0usize;
    let mut run = 0u32;
    for (i, u) in us.iter().enumerate() {
        if i == 0 || us[i - 1] != *u || run == u16::MAX as u32 {
            segments += 1;
            run = 0;
        }
        run += 1;
    }
    if segments > out.capacity() {
        return None;
    }
    out.clear();
    for u in us {
        match out.last_mut() {
            Some(s) if s.u == *u && s.steps < u16::MAX => s.steps += 1,
            // Cannot fail: counted above.
            _ => out.push(Segment { u: *u, steps: 1 }).ok()?,
        }
    }
    Some(())
}
