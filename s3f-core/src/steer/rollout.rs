//! The paper's rollout: a policy rolled out step by step toward a goal and
//! cut at the step of best reward R(t) ([`SteerSettings::reward`]), into
//! caller-owned scratch memory ([`SteerWork`]).

use super::{policy_step, Policy, SteerSettings, Steering};
use crate::edge::{Controls, Segment, MAX_EDGE_SEGMENTS};
use crate::robot::Dynamics;
use crate::space::distance;
use crate::Real;
use core::cmp::Ordering;

/// A rollout's result: controls up to the chosen end, and where it ends.
#[derive(Clone, Debug, PartialEq)]
pub struct Rollout<const NX: usize, const NU: usize> {
    /// One control per step (consecutive equal controls merged).
    pub controls: Controls<NU>,
    /// States after each kept step (`[0]` is after the first step).
    pub states: heapless::Vec<[Real; NX], MAX_EDGE_SEGMENTS>,
    /// Duration of the kept controls, seconds.
    pub duration: Real,
    /// Reward of the chosen end.
    pub reward: Real,
}

impl<const NX: usize, const NU: usize> Rollout<NX, NU> {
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

impl<const NX: usize, const NU: usize> Default for Rollout<NX, NU> {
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

/// The steering's scratch memory: the best rollout so far and the one
/// being rolled out (its states and per-step controls): 67.6 KB for the
/// quadrotor, 30.8 KB for the trailer, 26.7 KB for the car. Why a
/// caller-owned value: with the images, the corrections and the backwards
/// candidates, returning each candidate's result by value held up to four
/// rollouts (34.8 KB each for the quadrotor) and a step buffer on the stack
/// at once; now a steering call needs this one value whatever it rolls out
/// (each rollout is offered to the best as it ends), and a firmware can
/// place it statically.
pub struct SteerWork<const NX: usize, const NU: usize> {
    /// The best rollout so far (the result).
    pub(super) best: Rollout<NX, NU>,
    /// Whether `best` holds a candidate of this call.
    pub(super) has_best: bool,
    /// The current rollout's states, one per step.
    pub(super) states: heapless::Vec<[Real; NX], MAX_EDGE_SEGMENTS>,
    /// The current rollout's controls, one per step.
    pub(super) us: heapless::Vec<[Real; NU], MAX_EDGE_SEGMENTS>,
    /// The current rollout's cut.
    pub(super) cut: RewardCut,
}

impl<const NX: usize, const NU: usize> SteerWork<NX, NU> {
    /// Empty scratch memory.
    pub const fn new() -> Self {
        Self {
            best: Rollout::new(),
            has_best: false,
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

    /// Forget the current rollout's states and cut, keeping its controls
    /// (the backwards replay reuses them).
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

    /// The call's best rollout, if any candidate was kept.
    pub(super) fn result(&mut self) -> Option<&mut Rollout<NX, NU>> {
        if self.has_best {
            Some(&mut self.best)
        } else {
            None
        }
    }

    /// Where the current rollout's cut ends, if it has a step.
    pub(super) fn cut_end(&self) -> Option<[Real; NX]> {
        let k = self.cut.steps.checked_sub(1)?;
        self.states.get(k).copied()
    }

    /// Offer the current rollout, cut at its best reward, as the result:
    /// kept if it is the call's first or beats the best reward so far (ties
    /// keep the earlier). `None` when its controls do not fit an edge.
    pub(super) fn offer(&mut self, tau: Real) -> Option<()> {
        let better = self.cut.reward.partial_cmp(&self.best.reward) == Some(Ordering::Greater);
        if self.has_best && !better {
            return Some(());
        }
        let k = self.cut.steps;
        self.best.controls = merge_steps(&self.us[..k])?;
        self.best.states.clear();
        // Cannot fail: both hold MAX_EDGE_SEGMENTS.
        self.best.states.extend_from_slice(&self.states[..k]).ok()?;
        self.best.duration = k as Real * tau;
        self.best.reward = self.cut.reward;
        self.has_best = true;
        Some(())
    }
}

impl<const NX: usize, const NU: usize> Default for SteerWork<NX, NU> {
    fn default() -> Self {
        Self::new()
    }
}

/// One rollout whose policy aims at `aim`, cut by the reward toward `xb`,
/// into `work`'s current rollout; `None` when there is nothing to steer,
/// the states leave the finite numbers or an edge cannot hold the steps.
pub(super) fn rollout_aimed<D, P, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    xa: &[Real; NX],
    aim: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &mut SteerWork<NX, NU>,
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
    let ds = distance(robot, xa, xb);
    if !(ds.is_finite() && ds > 0.0) {
        return None;
    }
    work.start();
    let mut x = *xa;
    for k in 0..settings.steps as usize {
        let u;
        (x, u) = policy_step(steering, policy, &x, aim);
        if x.iter().any(|v| !v.is_finite()) {
            return None;
        }
        if !valid(&x) {
            // The trajectory is unusable from here: cut among the steps
            // before (the planner rejects the edge unless that cut still
            // ends near its target).
            break;
        }
        let d = distance(robot, &x, xb);
        let t = (k + 1) as Real * prop.tau;
        work.push(x, u, settings.reward(ds, d, t))?;
        // No later step can beat the best: its reward is at most
        // alpha + beta - t' with t' > t. Stopping here changes nothing but
        // the work done (short edges end soon after they arrive).
        if settings.alpha + settings.beta - (t + prop.tau) <= work.cut.reward {
            break;
        }
    }
    Some(())
}

/// Per-step controls as segments, consecutive equal controls merged; `None`
/// when they need more segments than an edge holds.
pub(super) fn merge_steps<const NU: usize>(us: &[[Real; NU]]) -> Option<Controls<NU>> {
    let mut controls = Controls::new();
    for u in us {
        match controls.last_mut() {
            Some(s) if s.u == *u && s.steps < u16::MAX => s.steps += 1,
            _ => controls.push(Segment { u: *u, steps: 1 }).ok()?,
        }
    }
    Some(controls)
}
