//! S3F steering (paper, "Steering Function Formulation"): roll a policy out
//! for `n` steps of `tau` from `x_a` toward `x_b`, then cut the controls at
//! the step that maximises the reward
//!
//! `R(t) = alpha (|x_a - x_b| - |G(t) - x_b|) / |x_a - x_b| - t + (beta if |G(t) - x_b| <= mu)`.
//!
//! Distances are the state metric ([`crate::space::distance`]: weighted,
//! angles the short way round), the paper's "Euclidean distance" made
//! consistent across dimensions of different units. Fixed-capacity buffers
//! only; the policy is a trait (the learned MLP, or anything else).

use crate::integrate::Propagator;
use crate::planner::{Controls, Segment, Steer, MAX_EDGE_SEGMENTS};
use crate::refine::{refine_rollout, RefineSettings, RefineWork};
use crate::robot::{DimKind, Dynamics, Symmetry};
use crate::space::{difference, distance, in_bounds, normalize};
use crate::{Error, Real};
use core::cmp::Ordering;

/// A feedback policy `pi(x, x_goal) -> u`, held constant for one `tau`.
pub trait Policy<const NX: usize, const NU: usize> {
    /// The control to apply at `x` on the way to `goal`.
    fn control(&mut self, x: &[Real; NX], goal: &[Real; NX]) -> [Real; NU];
}

/// Rollout settings (stored with a trained model).
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SteerSettings {
    /// Steps rolled out (`n tau` must exceed the longest optimal connection:
    /// 200 steps of 0.05 s are 10 s, beyond the longest dubins optimum over
    /// the full state space, 9.2 s in a 2500-pair dataset; the trailer, at
    /// most 1 m/s, needs about 22 s, so its model stores n = 480).
    pub steps: u16,
    /// Weight of the normalised progress term.
    pub alpha: Real,
    /// Bonus for ending within `mu` of the goal.
    pub beta: Real,
    /// Radius of the bonus, in the state metric.
    pub mu: Real,
    /// Hold the velocity and rate bounds by projecting the policy's control
    /// ([`bounded_step`]); a runtime choice, not stored in a model.
    pub bounded: bool,
    /// With `bounded`, the safety filter's look-ahead in steps
    /// ([`safe_step`]; 0: off). Used only by robots with a
    /// [`Dynamics::recovery`] controller (the quadrotor); a runtime choice,
    /// not stored in a model. 20 steps (1 s at tau = 0.05 s) measured best
    /// for the quadrotor: 10 and 15 see too little of the levelling, 30
    /// makes the steering slow.
    pub lookahead: u16,
    /// Aim-point corrections after the rollout (0: the paper's single
    /// rollout). While the best rollout's end is farther than `mu` from the
    /// goal, the policy is rolled out again toward an aim point moved by the
    /// last rollout's miss (`aim += goal - end`, angles the short way,
    /// clamped into the state bounds: a fixed-point iteration on the aim),
    /// and the rollout whose end has the best reward toward the real goal
    /// is kept. (Stepping by the best rollout's miss instead, so that a
    /// rejected correction is followed by a longer step the same way,
    /// measured worse: trailer all three 65.9 against 66.9 %, quadrotor
    /// 49.6 against 51.2 %.) A runtime choice, not stored in a model.
    pub retarget: u8,
    /// Also roll out the policy conjugated by each of the robot's
    /// time-preserving symmetries ([`Dynamics::SYMMETRIES`]: the car's and
    /// the trailer's mirror image, the quadrotor's half turn in yaw) and keep
    /// the rollout with the best reward (not in the paper). Why: a learned
    /// policy is not exactly equivariant, so its image under a symmetry is a
    /// second, different steering function of the same robot, and which of
    /// the two arrives varies from query to query; the reward, known
    /// onboard, picks. Costs one more rollout per symmetry, and pays for
    /// it (on by default since session 8): on 1500 queries trailer reach /
    /// cost 83.3 / 83.0 → 89.9 / 88.7 %, quadrotor 70.3 / 73.4 → 81.1 /
    /// 76.5 %, dubins 96.3 / 96.0 → 96.7 / 97.4 %; S3F-RRT* solved one more
    /// of 25 problems for each of the trailer and the quadrotor, at lower
    /// cost. `false`: the paper's single rollout. A runtime choice, not
    /// stored in a model.
    pub symmetric: bool,
    /// Also steer backwards in time through each time-reversing symmetry R
    /// (not in the paper): roll the policy out from `R x_b` toward `R x_a`,
    /// run the kept controls backwards (mapped by `R_u^-1`) from `x_a`, cut
    /// at the best reward toward `x_b`, and keep it if it beats the others.
    /// The image ends near `R x_a`, not on it, so the replay from `x_a`
    /// starts off that trajectory: its reward, computed on the replay, says
    /// how much that costs, and the replay ends where it leaves the state
    /// bounds (no projection holds them open loop). One more rollout per
    /// symmetry. A runtime choice, not stored in a model.
    pub reversed: bool,
}

impl Default for SteerSettings {
    fn default() -> Self {
        Self {
            steps: 200,
            alpha: 10.0,
            beta: 5.0,
            mu: 0.2,
            bounded: true,
            lookahead: 20,
            retarget: 0,
            symmetric: true,
            reversed: false,
        }
    }
}

impl SteerSettings {
    /// The reward R(t) of ending at distance `d` from the goal after `t`
    /// seconds, for a start at distance `ds`.
    pub fn reward(&self, ds: Real, d: Real, t: Real) -> Real {
        self.alpha * (ds - d) / ds - t + if d <= self.mu { self.beta } else { 0.0 }
    }

    /// Refuse settings the rollout cannot honour.
    pub fn validate(&self) -> Result<(), Error> {
        if self.steps == 0 || self.steps as usize > MAX_EDGE_SEGMENTS {
            return Err(Error::InvalidSetting("steps"));
        }
        for (v, name) in [(self.alpha, "alpha"), (self.beta, "beta"), (self.mu, "mu")] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidSetting(name));
            }
        }
        Ok(())
    }
}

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
    best: Rollout<NX, NU>,
    /// Whether `best` holds a candidate of this call.
    has_best: bool,
    /// The current rollout's states, one per step.
    states: heapless::Vec<[Real; NX], MAX_EDGE_SEGMENTS>,
    /// The current rollout's controls, one per step.
    us: heapless::Vec<[Real; NU], MAX_EDGE_SEGMENTS>,
    /// Steps of the current rollout up to its best reward (0: none yet).
    best_k: usize,
    /// That reward.
    best_r: Real,
}

impl<const NX: usize, const NU: usize> SteerWork<NX, NU> {
    /// Empty scratch memory.
    pub const fn new() -> Self {
        Self {
            best: Rollout::new(),
            has_best: false,
            states: heapless::Vec::new(),
            us: heapless::Vec::new(),
            best_k: 0,
            best_r: Real::NEG_INFINITY,
        }
    }

    /// Start a rollout.
    fn start(&mut self) {
        self.us.clear();
        self.restart_cut();
    }

    /// Forget the current rollout's states and cut, keeping its controls
    /// (the backwards replay reuses them).
    fn restart_cut(&mut self) {
        self.states.clear();
        self.best_k = 0;
        self.best_r = Real::NEG_INFINITY;
    }

    /// Record a step to `x` under `u` whose end has reward `r`; `None` when
    /// an edge cannot hold another step.
    fn push(&mut self, x: [Real; NX], u: [Real; NU], r: Real) -> Option<()> {
        self.us.push(u).ok()?;
        self.push_state(x, r)
    }

    /// Record the state and reward of a step whose control is already in
    /// `us` (the backwards replay).
    fn push_state(&mut self, x: [Real; NX], r: Real) -> Option<()> {
        self.states.push(x).ok()?;
        if r > self.best_r {
            self.best_r = r;
            self.best_k = self.states.len();
        }
        Some(())
    }

    /// The call's best rollout, if any candidate was kept.
    fn result(&mut self) -> Option<&mut Rollout<NX, NU>> {
        if self.has_best {
            Some(&mut self.best)
        } else {
            None
        }
    }

    /// Where the current rollout's cut ends, if it has a step.
    fn cut_end(&self) -> Option<[Real; NX]> {
        self.best_k.checked_sub(1).map(|k| self.states[k])
    }

    /// Offer the current rollout, cut at its best reward, as the result:
    /// kept if it is the call's first or beats the best reward so far (ties
    /// keep the earlier). `None` when its controls do not fit an edge.
    fn offer(&mut self, tau: Real) -> Option<()> {
        let better = self.best_r.partial_cmp(&self.best.reward) == Some(Ordering::Greater);
        if self.has_best && !better {
            return Some(());
        }
        let k = self.best_k;
        self.best.controls = merge_steps(&self.us[..k])?;
        self.best.states.clear();
        // Cannot fail: both hold MAX_EDGE_SEGMENTS.
        self.best.states.extend_from_slice(&self.states[..k]).ok()?;
        self.best.duration = k as Real * tau;
        self.best.reward = self.best_r;
        self.has_best = true;
        Some(())
    }
}

impl<const NX: usize, const NU: usize> Default for SteerWork<NX, NU> {
    fn default() -> Self {
        Self::new()
    }
}

/// Roll `policy` out from `xa` toward `xb` and cut at the best reward.
/// Returns `None` when `xa` already equals `xb` (nothing to steer) or the
/// rollout leaves the finite numbers. Holds a [`SteerWork`] on the stack
/// and returns a copy of its result: a convenience for the host; onboard,
/// call [`rollout_in`] with a `SteerWork` of your own.
pub fn rollout<D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policy: &mut P,
    settings: &SteerSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
) -> Option<Rollout<NX, NU>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let mut work = SteerWork::new();
    rollout_in(
        robot,
        prop,
        policy,
        settings,
        xa,
        xb,
        &mut |_| true,
        &mut work,
    )
    .cloned()
}

/// [`rollout`] that stops at the first step whose state `valid` refuses (a
/// planner's collision check) and cuts among the steps before it, so a
/// rollout into an obstacle costs only the steps up to it. With
/// `settings.retarget`, the aim-point corrections described there; with
/// `settings.symmetric`, the same for the policy's symmetric images, the
/// best reward kept (ties keep the policy's own rollout); with
/// `settings.reversed`, the backwards candidates too. All in `work`, whose
/// best rollout is returned.
#[allow(clippy::too_many_arguments)]
pub fn rollout_in<'w, D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policy: &mut P,
    settings: &SteerSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &'w mut SteerWork<NX, NU>,
) -> Option<&'w mut Rollout<NX, NU>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let one = core::slice::from_mut(policy);
    rollout_ensemble_in(robot, prop, one, settings, xa, xb, valid, work)
}

/// Most policies an ensemble ([`rollout_ensemble_in`], [`PolicySteer`])
/// compares: six, the quadrotor's best measured ensemble (each member costs
/// its rollouts' time and its blob's flash, not RAM: candidates share one
/// [`SteerWork`]).
pub const MAX_ENSEMBLE: usize = 6;

/// [`rollout_in`] over several policies, an ensemble of models (not in the
/// paper): each policy's candidates in turn (its rollout, corrections,
/// images, backwards candidates), all cut and compared by `settings`'
/// reward, the best kept (ties keep the earlier policy's). Why: like a
/// policy's symmetric images, a second network trained for the same robot
/// misses on other queries, and the reward, known onboard, picks. The
/// policies must share `prop` (one model's integration step).
#[allow(clippy::too_many_arguments)]
pub fn rollout_ensemble_in<'w, D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policies: &mut [P],
    settings: &SteerSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &'w mut SteerWork<NX, NU>,
) -> Option<&'w mut Rollout<NX, NU>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    each_policy(
        robot,
        prop,
        policies.iter_mut(),
        settings,
        xa,
        xb,
        valid,
        work,
    )
}

/// The candidates of every policy of `policies`, in order, into `work`;
/// its best rollout.
#[allow(clippy::too_many_arguments)]
fn each_policy<'w, 'p, D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policies: impl Iterator<Item = &'p mut P>,
    settings: &SteerSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &'w mut SteerWork<NX, NU>,
) -> Option<&'w mut Rollout<NX, NU>>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU> + 'p,
{
    work.has_best = false;
    for policy in policies {
        candidates(robot, prop, policy, settings, xa, xb, valid, work);
    }
    work.result()
}

/// Every candidate of one policy, offered to `work` in order.
#[allow(clippy::too_many_arguments)]
fn candidates<D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policy: &mut P,
    settings: &SteerSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &mut SteerWork<NX, NU>,
) where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    rollout_corrected(robot, prop, policy, settings, xa, xb, valid, work);
    // Backwards-in-time candidates first, then the images.
    let (back, images) = (D::SYMMETRIES.iter(), D::SYMMETRIES.iter());
    let order = back
        .filter(|s| s.reverses_time)
        .chain(images.filter(|s| !s.reverses_time));
    for sym in order {
        if sym.reverses_time && settings.reversed {
            rollout_reversed(robot, prop, policy, settings, sym, xa, xb, valid, work);
        } else if !sym.reverses_time && settings.symmetric {
            let mut image = Conjugate::<D, P, NX, NU>::new(policy, sym);
            rollout_corrected(robot, prop, &mut image, settings, xa, xb, valid, work);
        }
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
/// symmetry `sym` (see [`SteerSettings::reversed`]): the policy's rollout
/// from `R xb` toward `R xa`, its controls mapped and replayed in reverse
/// order from `xa`, cut at the best reward toward `xb`, offered to `work`.
#[allow(clippy::too_many_arguments)]
fn rollout_reversed<D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policy: &mut P,
    settings: &SteerSettings,
    sym: &Symmetry<NX, NU>,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &mut SteerWork<NX, NU>,
) -> Option<()>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let ds = distance(robot, xa, xb);
    if !(ds.is_finite() && ds > 0.0) {
        return None;
    }
    let (mut ya, mut yb) = (sym.state(xb), sym.state(xa));
    normalize::<D, NX, NU>(&mut ya);
    normalize::<D, NX, NU>(&mut yb);
    // Obstacles are the original robot's: the replay below is checked.
    rollout_aimed(
        robot,
        prop,
        policy,
        settings,
        &ya,
        &yb,
        &yb,
        &mut |_| true,
        work,
    )?;
    // The image's kept controls, mapped and in reverse order, in place:
    // the replay's controls.
    let k = work.best_k;
    work.us.truncate(k);
    work.us.reverse();
    for u in work.us.iter_mut() {
        *u = sym.control_inverse(u);
    }
    work.restart_cut();
    let mut x = *xa;
    for j in 0..k {
        x = prop.propagate(robot, &x, &work.us[j], 1);
        normalize::<D, NX, NU>(&mut x);
        // The replay is open loop from off the image's trajectory, so no
        // step projection holds its bounds: it ends where it leaves them.
        if !in_bounds(robot, &x) || !valid(&x) {
            break;
        }
        let r = settings.reward(ds, distance(robot, &x, xb), (j + 1) as Real * prop.tau);
        work.push_state(x, r)?;
    }
    if work.best_k == 0 {
        return None;
    }
    work.offer(prop.tau)
}

/// The aim-point corrected rollouts of one policy (see
/// [`SteerSettings::retarget`]), each offered to `work`.
#[allow(clippy::too_many_arguments)]
fn rollout_corrected<D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policy: &mut P,
    settings: &SteerSettings,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &mut SteerWork<NX, NU>,
) -> Option<()>
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    rollout_aimed(robot, prop, policy, settings, xa, xb, xb, valid, work)?;
    work.offer(prop.tau)?;
    // This policy's best so far: its reward and where its cut ends.
    let (mut best_r, mut best_end) = (work.best_r, work.cut_end());
    let mut last_end = best_end;
    let mut aim = *xb;
    for _ in 0..settings.retarget {
        let (Some(end), Some(kept)) = (last_end, best_end) else {
            break;
        };
        if distance(robot, &kept, xb) <= settings.mu {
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
        if rollout_aimed(robot, prop, policy, settings, xa, &aim, xb, valid, work).is_none() {
            break;
        }
        work.offer(prop.tau)?;
        last_end = work.cut_end();
        if work.best_r > best_r {
            (best_r, best_end) = (work.best_r, last_end);
        }
    }
    Some(())
}

/// One rollout whose policy aims at `aim`, cut by the reward toward `xb`,
/// into `work`'s current rollout; `None` when there is nothing to steer,
/// the states leave the finite numbers or an edge cannot hold the steps.
#[allow(clippy::too_many_arguments)]
fn rollout_aimed<D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policy: &mut P,
    settings: &SteerSettings,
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
    let ds = distance(robot, xa, xb);
    if !(ds.is_finite() && ds > 0.0) {
        return None;
    }
    work.start();
    let mut x = *xa;
    for k in 0..settings.steps as usize {
        let u;
        (x, u) = policy_step(robot, prop, policy, settings, &x, aim);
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
        if settings.alpha + settings.beta - (t + prop.tau) <= work.best_r {
            break;
        }
    }
    Some(())
}

/// Per-step controls as segments, consecutive equal controls merged; `None`
/// when they need more segments than an edge holds.
pub(crate) fn merge_steps<const NU: usize>(us: &[[Real; NU]]) -> Option<Controls<NU>> {
    let mut controls = Controls::new();
    for u in us {
        match controls.last_mut() {
            Some(s) if s.u == *u && s.steps < u16::MAX => s.steps += 1,
            _ => controls.push(Segment { u: *u, steps: 1 }).ok()?,
        }
    }
    Some(controls)
}

/// One policy step from `x` toward `goal`: the policy's control (NaN to the
/// lower bound, clamped into the bounds) held for one `tau`, angles wrapped;
/// with `settings.bounded`, through [`safe_step`] (the safety filter when
/// the robot has a recovery controller and `settings.lookahead > 0`, else
/// [`bounded_step`]). Returns the new state and the control applied.
pub fn policy_step<D, P, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    policy: &mut P,
    settings: &SteerSettings,
    x: &[Real; NX],
    goal: &[Real; NX],
) -> ([Real; NX], [Real; NU])
where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let mut u = policy.control(x, goal);
    for (ui, (lo, hi)) in u.iter_mut().zip(robot.control_bounds()) {
        *ui = if ui.is_nan() { lo } else { ui.clamp(lo, hi) };
    }
    if settings.bounded {
        return safe_step(robot, prop, x, u, settings.lookahead);
    }
    let mut y = prop.propagate(robot, x, &u, 1);
    normalize::<D, NX, NU>(&mut y);
    (y, u)
}

/// Whether the dimensions a step can influence (velocities, rates and the
/// bounded angles) are within their bounds.
fn held_in_bounds<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    x: &[Real; NX],
) -> bool {
    let b = robot.state_bounds();
    (0..NX).all(|i| {
        let held = matches!(
            D::KINDS[i],
            DimKind::Velocity | DimKind::Rate | DimKind::Angle { wrap: false }
        );
        !held || (x[i].is_finite() && (b[i].0..=b[i].1).contains(&x[i]))
    })
}

/// A safety filter over [`bounded_step`]: the policy's control `u` is kept
/// when the robot's recovery controller ([`Dynamics::recovery`]), run for
/// `lookahead` steps from the state it reaches, keeps the velocities, rates
/// and bounded angles within their bounds; otherwise the control becomes the
/// blend `u + l (u_r - u)` toward the recovery control `u_r` with the
/// smallest `l` (bisected, 4 halvings) that passes the same test. When not
/// even `u_r` passes, no way back is certified and the policy's step stands.
/// Every candidate goes through [`bounded_step`]. Without a recovery
/// controller, with `lookahead` 0, or from a state already past those
/// bounds, this is [`bounded_step`].
///
/// Why: a one-step projection cannot hold bounds that take several steps to
/// approach safely. The quadrotor reaches its 3 m/s bound tilted, where
/// even minimum thrust keeps accelerating past it while it levels; the
/// look-ahead sees that coming while there is still room to level.
pub fn safe_step<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x: &[Real; NX],
    u: [Real; NU],
    lookahead: u16,
) -> ([Real; NX], [Real; NU]) {
    let first = bounded_step(robot, prop, x, u);
    let ur = match robot.recovery(x) {
        Some(ur) if lookahead > 0 && held_in_bounds(robot, x) => ur,
        _ => return first,
    };
    let recoverable = |y: &[Real; NX]| -> bool {
        let mut z = *y;
        for _ in 0..lookahead {
            if !held_in_bounds(robot, &z) {
                return false;
            }
            let Some(v) = robot.recovery(&z) else {
                return true;
            };
            z = prop.propagate(robot, &z, &v, 1);
            normalize::<D, NX, NU>(&mut z);
        }
        held_in_bounds(robot, &z)
    };
    if recoverable(&first.0) {
        return first;
    }
    let last = bounded_step(robot, prop, x, ur);
    if !recoverable(&last.0) {
        // No way back is certified either way: keep the policy's step
        // rather than hand its progress to the backup (measured: handing it
        // over halved the queries meeting all three criteria).
        return first;
    }
    let (mut lo, mut hi, mut best) = (0.0 as Real, 1.0 as Real, last);
    for _ in 0..4 {
        let mid = 0.5 * (lo + hi);
        let c = bounded_step(
            robot,
            prop,
            x,
            core::array::from_fn(|j| u[j] + mid * (ur[j] - u[j])),
        );
        if recoverable(&c.0) {
            (hi, best) = (mid, c);
        } else {
            lo = mid;
        }
    }
    best
}

/// One step from `x` under `u`; when a velocity or rate would leave its
/// bounds, under the control nearest `u` (controls scaled by their
/// half-ranges) that keeps every velocity and rate within them, to first
/// order, inside the control bounds: the projection onto a polytope of
/// linearised constraints (Dykstra's alternating projections), re-linearised
/// up to three times. The result is never worse than `u` by the largest
/// violation. Returns the new state (angles wrapped) and the control applied.
///
/// Why: time-optimal connections ride the speed bounds, and a learned policy
/// overshoots them (measured before this existed: 97.5 % of trailer
/// rollouts left the bounds, nearly all by driving over 1 m/s; quadrotor
/// climbs reached 1.28 m/s against 1 m/s), which makes the trajectory
/// inadmissible and a planner's bounds check cuts the edge there. Positions
/// and angles past their bounds cannot be pulled back within a step; they
/// are left for the caller's check.
pub fn bounded_step<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: &D,
    prop: &Propagator,
    x: &[Real; NX],
    u: [Real; NU],
) -> ([Real; NX], [Real; NU]) {
    let step = |u: &[Real; NU]| {
        let mut y = prop.propagate(robot, x, u, 1);
        normalize::<D, NX, NU>(&mut y);
        y
    };
    let (sb, cb) = (robot.state_bounds(), robot.control_bounds());
    let held = |i: usize| matches!(D::KINDS[i], DimKind::Velocity | DimKind::Rate);
    // The largest relative excess over a held bound (0: admissible).
    let excess = |y: &[Real; NX]| -> Real {
        (0..NX).filter(|&i| held(i)).fold(0.0, |m, i| {
            let (lo, hi) = sb[i];
            let e = if y[i].is_nan() {
                Real::INFINITY
            } else {
                (y[i] - hi).max(lo - y[i]) / (hi - lo)
            };
            m.max(e)
        })
    };
    let y0 = step(&u);
    let e0 = excess(&y0);
    if e0 <= 0.0 {
        return (y0, u);
    }
    let half: [Real; NU] = core::array::from_fn(|j| 0.5 * (cb[j].1 - cb[j].0));
    let (mut best, mut cur) = ((y0, u, e0), (y0, u));
    for _ in 0..3 {
        let (y, uc) = cur;
        // Sensitivities of the held dimensions to each scaled control.
        let mut jac = [[0.0 as Real; NU]; NX];
        for j in 0..NU {
            let mut up = uc;
            let h = if uc[j] + 1e-3 * half[j] > cb[j].1 {
                -1e-3
            } else {
                1e-3
            };
            up[j] += h * half[j];
            let yp = step(&up);
            for (i, row) in jac.iter_mut().enumerate() {
                if held(i) {
                    row[j] = (yp[i] - y[i]) / h;
                }
            }
        }
        // Project dz = 0 onto {lo + m <= y + J dz <= hi - m} and the control
        // box, in scaled controls: Dykstra over the half-spaces and the box.
        let lo_z: [Real; NU] = core::array::from_fn(|j| (cb[j].0 - uc[j]) / half[j]);
        let hi_z: [Real; NU] = core::array::from_fn(|j| (cb[j].1 - uc[j]) / half[j]);
        let mut z = [0.0 as Real; NU];
        // Dykstra's corrections: one per half-space (upper, lower per
        // dimension) and one for the box.
        let mut pr = [[[0.0 as Real; NU]; 2]; NX];
        let mut pb = [0.0 as Real; NU];
        for _ in 0..60 {
            for i in (0..NX).filter(|&i| held(i)) {
                let (lo, hi) = sb[i];
                let m = 1e-4 * (hi - lo);
                for (side, p) in pr[i].iter_mut().enumerate() {
                    // a . v <= b with a = +-J_i.
                    let (sign, b) = if side == 0 {
                        (1.0, hi - m - y[i])
                    } else {
                        (-1.0, y[i] - (lo + m))
                    };
                    let v: [Real; NU] = core::array::from_fn(|j| z[j] + p[j]);
                    let (mut av, mut aa) = (0.0, 0.0);
                    for j in 0..NU {
                        av += sign * jac[i][j] * v[j];
                        aa += jac[i][j] * jac[i][j];
                    }
                    let out: [Real; NU] = if av <= b || aa <= 1e-12 {
                        v
                    } else {
                        core::array::from_fn(|j| v[j] - (av - b) / aa * sign * jac[i][j])
                    };
                    *p = core::array::from_fn(|j| v[j] - out[j]);
                    z = out;
                }
            }
            let v: [Real; NU] = core::array::from_fn(|j| z[j] + pb[j]);
            let out: [Real; NU] = core::array::from_fn(|j| v[j].clamp(lo_z[j], hi_z[j]));
            pb = core::array::from_fn(|j| v[j] - out[j]);
            z = out;
        }
        let un: [Real; NU] =
            core::array::from_fn(|j| (uc[j] + z[j] * half[j]).clamp(cb[j].0, cb[j].1));
        let yn = step(&un);
        let en = excess(&yn);
        if en < best.2 {
            best = (yn, un, en);
        }
        if en <= 0.0 {
            break;
        }
        cur = (yn, un);
    }
    (best.0, best.1)
}

/// A [`Steer`] from a policy: S3F's steering function for the RRT*, with
/// optional terminal refinement ([`crate::refine`]).
pub struct PolicySteer<D, P, const NX: usize, const NU: usize> {
    /// The robot.
    pub robot: D,
    /// The policy.
    pub policy: P,
    /// More policies whose candidates are compared with the policy's (an
    /// ensemble of models, see [`rollout_ensemble_in`]; empty by default).
    pub others: heapless::Vec<P, { MAX_ENSEMBLE - 1 }>,
    /// Integration (must be the planner's).
    pub prop: Propagator,
    /// Rollout settings.
    pub settings: SteerSettings,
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
            robot,
            policy,
            others: heapless::Vec::new(),
            prop,
            settings,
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
        let best = each_policy(
            &self.robot,
            &self.prop,
            policies,
            &self.settings,
            from,
            to,
            valid,
            &mut self.steer_work,
        );
        match best {
            Some(r) if !r.controls.is_empty() => {
                if self.refine_only_toward.is_none_or(|g| g == *to) {
                    refine_rollout(
                        &self.robot,
                        &self.prop,
                        &self.settings,
                        &self.refine,
                        from,
                        to,
                        r,
                        &mut self.work,
                    );
                }
                out.clone_from(&r.controls);
                true
            }
            _ => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::Dubins;
    use crate::space::in_bounds;

    /// Along the x axis: full throttle until braking distance, then brake.
    struct BangBang;
    impl Policy<4, 2> for BangBang {
        fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
            let d = g[0] - x[0];
            let v = x[3];
            let a = if d > v * v / 2.0 + 0.05 * v.abs() {
                1.0
            } else {
                -1.0
            };
            [
                if d.abs() < 0.02 && v.abs() < 0.05 {
                    0.0
                } else {
                    a
                },
                0.0,
            ]
        }
    }

    /// [`BangBang`] that stops `short` metres before its goal, counting its
    /// calls.
    struct Short {
        short: Real,
        calls: usize,
    }
    impl Policy<4, 2> for Short {
        fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
            self.calls += 1;
            let mut g = *g;
            g[0] -= self.short;
            BangBang.control(x, &g)
        }
    }

    #[test]
    fn retargeting_corrects_a_systematic_miss() {
        let (d, p) = (Dubins::default(), Propagator::default());
        let goal = [4.0, 0.0, 0.0, 0.0];
        let run = |short: Real, retarget: u8| {
            let st = SteerSettings {
                retarget,
                ..SteerSettings::default()
            };
            let mut pol = Short { short, calls: 0 };
            let r = rollout(&d, &p, &mut pol, &st, &[0.0; 4], &goal).unwrap();
            let miss = distance(&d, r.states.last().unwrap(), &goal);
            (r, miss, pol.calls)
        };
        // Stopping 0.8 m short: one rollout misses by about that; moving
        // the aim by the miss lands within mu, and the reward says so.
        let (r0, miss0, _) = run(0.8, 0);
        let (r2, miss2, _) = run(0.8, 2);
        assert!(miss0 > 0.6, "{miss0}");
        assert!(miss2 < 0.2, "{miss2}");
        assert!(r2.reward > r0.reward);
        // The kept controls replay onto the kept end.
        let mut x = [0.0; 4];
        for s in &r2.controls {
            x = p.propagate(&d, &x, &s.u, s.steps as u32);
        }
        assert!(distance(&d, &x, r2.states.last().unwrap()) < 1e-4);
        // A rollout that arrives (within mu) is not rolled out again.
        let (a0, _, calls0) = run(0.0, 0);
        let (a3, _, calls3) = run(0.0, 3);
        assert_eq!((a0, calls0), (a3, calls3));
    }

    /// [`BangBang`], but 0.8 m short when its goal lies to its left: not
    /// mirror-equivariant.
    struct Lopsided;
    impl Policy<4, 2> for Lopsided {
        fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
            let short = if g[1] > x[1] { 0.8 } else { 0.0 };
            Short { short, calls: 0 }.control(x, g)
        }
    }

    #[test]
    fn symmetric_images_steer_where_the_policy_misses() {
        let (d, p) = (Dubins::default(), Propagator::default());
        let run = |pol: &mut dyn Policy<4, 2>, symmetric: bool, goal: &[Real; 4]| {
            let st = SteerSettings {
                symmetric,
                ..SteerSettings::default()
            };
            struct Dyn<'a>(&'a mut dyn Policy<4, 2>);
            impl Policy<4, 2> for Dyn<'_> {
                fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
                    self.0.control(x, g)
                }
            }
            rollout(&d, &p, &mut Dyn(pol), &st, &[0.0; 4], goal).unwrap()
        };
        // The goal a hair to the left: the policy stops short, its mirror
        // image (which sees the goal to its right) arrives, and is kept.
        let goal = [4.0, 0.001, 0.0, 0.0];
        let plain = run(&mut Lopsided, false, &goal);
        let sym = run(&mut Lopsided, true, &goal);
        let miss = |r: &Rollout<4, 2>| distance(&d, r.states.last().unwrap(), &goal);
        assert!(miss(&plain) > 0.6, "{}", miss(&plain));
        assert!(miss(&sym) < 0.2, "{}", miss(&sym));
        assert!(sym.reward > plain.reward);
        // Its controls drive the robot itself (not its image) to the end.
        let mut x = [0.0; 4];
        for s in &sym.controls {
            x = p.propagate(&d, &x, &s.u, s.steps as u32);
        }
        assert!(distance(&d, &x, sym.states.last().unwrap()) < 1e-4);
        // Mirrored, the query is the policy's good side: nothing to gain,
        // and an equivariant policy's image ties and the rollout stands.
        let right = [4.0, -0.001, 0.0, 0.0];
        assert_eq!(
            run(&mut Lopsided, true, &right),
            run(&mut Lopsided, false, &right)
        );
        assert_eq!(
            run(&mut BangBang, true, &goal),
            run(&mut BangBang, false, &goal)
        );
    }

    /// One `SteerWork` reused across queries (corrections, images and the
    /// backwards candidates all on) gives each query's fresh result, and a
    /// query with nothing to steer returns `None`, not the last result.
    #[test]
    fn steer_work_is_reused_without_leftovers() {
        let (d, p) = (Dubins::default(), Propagator::default());
        let st = SteerSettings {
            retarget: 2,
            reversed: true,
            ..SteerSettings::default()
        };
        let goals = [
            [4.0, 0.001, 0.0, 0.0],
            [-3.0, 0.5, 0.0, 0.0],
            [1.0, -0.2, 0.3, 0.5],
        ];
        let mut work = SteerWork::<4, 2>::new();
        for g in &goals {
            let fresh = rollout(&d, &p, &mut Lopsided, &st, &[0.0; 4], g).unwrap();
            let reused = rollout_in(
                &d,
                &p,
                &mut Lopsided,
                &st,
                &[0.0; 4],
                g,
                &mut |_| true,
                &mut work,
            );
            assert_eq!(reused.map(|r| r.clone()), Some(fresh));
        }
        let none = rollout_in(
            &d,
            &p,
            &mut Lopsided,
            &st,
            &[0.0; 4],
            &[0.0; 4],
            &mut |_| true,
            &mut work,
        );
        assert!(none.is_none());
    }

    /// An ensemble keeps the best reward over its members' candidates; a
    /// one-member ensemble is the policy alone;
    /// `PolicySteer` refuses more than `MAX_ENSEMBLE` members.
    #[test]
    fn an_ensemble_keeps_its_best_members_rollout() {
        let (d, p) = (Dubins::default(), Propagator::default());
        let st = SteerSettings {
            symmetric: false,
            ..SteerSettings::default()
        };
        // Two policies as one type: each stops `short` before the goal.
        let goal = [4.0, 0.0, 0.0, 0.0];
        let mut work = SteerWork::<4, 2>::new();
        let mut run = |members: &mut [Short]| {
            rollout_ensemble_in(
                &d,
                &p,
                members,
                &st,
                &[0.0; 4],
                &goal,
                &mut |_| true,
                &mut work,
            )
            .map(|r| r.clone())
            .unwrap()
        };
        let alone = |short: Real| {
            rollout(
                &d,
                &p,
                &mut Short { short, calls: 0 },
                &st,
                &[0.0; 4],
                &goal,
            )
            .unwrap()
        };
        let (far, near) = (alone(0.8), alone(0.0));
        assert!(near.reward > far.reward);
        assert_eq!(
            run(&mut [Short {
                short: 0.8,
                calls: 0
            }]),
            far
        );
        // The better member wins in either order.
        let both = [
            Short {
                short: 0.8,
                calls: 0,
            },
            Short {
                short: 0.0,
                calls: 0,
            },
        ];
        let mut ab = both.map(|s| Short { calls: 0, ..s });
        assert_eq!(run(&mut ab), near);
        assert!(ab.iter().all(|s| s.calls > 0), "every member rolled out");
        ab.reverse();
        assert_eq!(run(&mut ab), near);
        let steer = PolicySteer::<_, _, 4, 2>::new(
            d,
            Short {
                short: 0.8,
                calls: 0,
            },
            p,
            st,
        );
        let many = (0..MAX_ENSEMBLE).map(|_| Short {
            short: 0.0,
            calls: 0,
        });
        assert!(steer.with_others(many).is_err());
        let steer = PolicySteer::<_, _, 4, 2>::new(
            d,
            Short {
                short: 0.8,
                calls: 0,
            },
            p,
            st,
        );
        let mut steer = steer
            .with_others([Short {
                short: 0.0,
                calls: 0,
            }])
            .unwrap();
        let mut out = Controls::new();
        assert!(steer.steer(&[0.0; 4], &goal, &mut out));
        assert_eq!(out, near.controls);
    }

    /// Bang-bang along x both ways, 0.8 m short of goals ahead (+x).
    struct ShortAhead;
    impl Policy<4, 2> for ShortAhead {
        fn control(&mut self, x: &[Real; 4], g: &[Real; 4]) -> [Real; 2] {
            let d = g[0] - x[0] - if g[0] > x[0] { 0.8 } else { 0.0 };
            let v = x[3];
            let a = if d.abs() > v * v / 2.0 + 0.05 * v.abs() {
                d.signum()
            } else {
                -v.signum()
            };
            [
                if d.abs() < 0.02 && v.abs() < 0.05 {
                    0.0
                } else {
                    a
                },
                0.0,
            ]
        }
    }

    #[test]
    fn steering_backwards_in_time_replays_from_the_start() {
        let (d, p) = (Dubins::default(), Propagator::default());
        let goal = [4.0, 0.0, 0.0, 0.0];
        let run = |reversed: bool| {
            let st = SteerSettings {
                symmetric: false,
                reversed,
                ..SteerSettings::default()
            };
            rollout(&d, &p, &mut ShortAhead, &st, &[0.0; 4], &goal).unwrap()
        };
        // Forward the policy stops short; the reversed query (from the
        // goal back to the start, driven in reverse) it drives exactly, and
        // that rollout run backwards from the start arrives.
        let (fwd, rev) = (run(false), run(true));
        let miss = |r: &Rollout<4, 2>| distance(&d, r.states.last().unwrap(), &goal);
        assert!(miss(&fwd) > 0.6, "{}", miss(&fwd));
        assert!(miss(&rev) < 0.2, "{}", miss(&rev));
        assert!(rev.reward > fwd.reward);
        assert!(rev.states.iter().all(|x| x[3] >= -1e-3), "driven forwards");
        let mut x = [0.0; 4];
        for s in &rev.controls {
            x = p.propagate(&d, &x, &s.u, s.steps as u32);
        }
        assert!(distance(&d, &x, rev.states.last().unwrap()) < 1e-4);
        assert_eq!(
            rev.controls.iter().map(|s| s.steps as usize).sum::<usize>(),
            rev.states.len()
        );
    }

    #[test]
    fn rollout_stops_at_the_goal() {
        let d = Dubins::default();
        let p = Propagator::default();
        let r = rollout(
            &d,
            &p,
            &mut BangBang,
            &SteerSettings::default(),
            &[0.0; 4],
            &[4.0, 0.0, 0.0, 0.0],
        )
        .unwrap();
        // Bang-bang rest to rest over 4 m takes 4 s; the reward cuts the
        // rollout (10 s long) near there instead of running on.
        assert!((r.duration - 4.0).abs() < 0.3, "{}", r.duration);
        let end = r.states.last().unwrap();
        assert!(distance(&d, end, &[4.0, 0.0, 0.0, 0.0]) < 0.2, "{end:?}");
        assert_eq!(
            r.controls.iter().map(|s| s.steps as usize).sum::<usize>(),
            r.states.len()
        );
        // Replaying the controls lands on the recorded end state.
        let mut x = [0.0; 4];
        for s in &r.controls {
            x = p.propagate(&d, &x, &s.u, s.steps as u32);
        }
        assert!(distance(&d, &x, end) < 1e-4);
    }

    #[test]
    fn bounded_step_holds_speed_bounds() {
        use crate::robot::{Quadrotor, Trailer};
        let p = Propagator::default();
        // Trailer at 0.99 m/s, full throttle and some steering: the speed
        // stops at its bound; the steering moves only a little (it keeps
        // the heading where the policy's control would have put it).
        let t = Trailer::default();
        let x = [0.0, 0.0, 0.3, 0.99, 0.2];
        let (y, u) = bounded_step(&t, &p, &x, [1.0, 0.15]);
        assert!(in_bounds(&t, &y) && y[3] > 0.995, "{y:?}");
        assert!(u[0] < 0.3 && (u[1] - 0.15).abs() < 0.05, "{u:?}");
        // A step that stays inside is not touched.
        let (y2, u2) = bounded_step(&t, &p, &x, [-1.0, 0.15]);
        assert_eq!(u2, [-1.0, 0.15]);
        assert_eq!(y2, {
            let mut y = p.propagate(&t, &x, &[-1.0, 0.15], 1);
            normalize::<Trailer, 5, 2>(&mut y);
            y
        });
        // Quadrotor climbing at 0.99 m/s on full thrust: the climb rate stops
        // at 1 m/s and, the thrusts being equal, no torque appears.
        let q = Quadrotor::default();
        let mut x = [0.0; 12];
        x[2] = 2.0;
        x[5] = 0.99;
        let (y, u) = bounded_step(&q, &p, &x, [10.0; 4]);
        assert!(in_bounds(&q, &y) && y[5] > 0.99, "{y:?}");
        assert!(
            u.iter().all(|&v| (v - u[0]).abs() < 1e-3 && v < 10.0),
            "{u:?}"
        );
        assert!(y[9].abs() < 1e-4 && y[10].abs() < 1e-4 && y[11].abs() < 1e-4);
        // Three motors already at their minimum (an aggressive turn while
        // climbing, met in a rollout): only the fourth can give, and does.
        let x = [
            1.68, -3.22, 1.45, 2.27, 0.38, 0.9998, 0.015, 0.344, 0.303, -0.157, -1.49, -0.313,
        ];
        let lo = q.control_bounds()[0].0;
        let (y, u) = bounded_step(&q, &p, &x, [lo, lo, lo, 7.04]);
        assert!(in_bounds(&q, &y), "{y:?}");
        assert!(u[..3].iter().all(|&v| v == lo) && u[3] < 7.04, "{u:?}");
    }

    /// Pitch hard and keep climbing: the kind of control that takes a
    /// quadrotor past its bounds a few steps later, not in the next one.
    struct Reckless;
    impl Policy<12, 4> for Reckless {
        fn control(&mut self, _x: &[Real; 12], _g: &[Real; 12]) -> [Real; 4] {
            [4.2, 3.3, 2.6, 3.3]
        }
    }

    #[test]
    fn safety_filter_keeps_a_reckless_quadrotor_within_bounds() {
        use crate::robot::Quadrotor;
        let (q, p) = (Quadrotor::default(), Propagator::default());
        let mut hover = [0.0; 12];
        hover[2] = 2.5;
        let goal = hover;
        let held = |x: &[Real; 12]| held_in_bounds(&q, x);
        // The one-step projection alone lets it leave the bounds ...
        let mut onestep = SteerSettings {
            lookahead: 0,
            ..Default::default()
        };
        let mut x = hover;
        let mut left = false;
        for _ in 0..100 {
            x = policy_step(&q, &p, &mut Reckless, &onestep, &x, &goal).0;
            left |= !held(&x);
        }
        assert!(left, "{x:?}");
        // ... the filter keeps every state of the same 100 steps within
        // them, and lets the policy act on some steps (it is not the
        // backup controller throughout).
        onestep.lookahead = 60;
        let mut x = hover;
        let mut untouched = 0;
        for _ in 0..100 {
            let (y, u) = policy_step(&q, &p, &mut Reckless, &onestep, &x, &goal);
            assert!(held(&y), "{y:?}");
            untouched += (u == Reckless.control(&x, &goal)) as usize;
            x = y;
        }
        assert!(untouched > 5, "{untouched}");
    }

    #[test]
    fn safety_filter_is_the_projection_without_a_recovery_or_danger() {
        use crate::robot::{Quadrotor, Trailer};
        let p = Propagator::default();
        // No recovery controller (the trailer): exactly bounded_step.
        let t = Trailer::default();
        let x = [0.0, 0.0, 0.3, 0.99, 0.2];
        assert_eq!(
            safe_step(&t, &p, &x, [1.0, 0.15], 20),
            bounded_step(&t, &p, &x, [1.0, 0.15])
        );
        // A gentle step from hover: untouched.
        let q = Quadrotor::default();
        let mut x = [0.0; 12];
        x[2] = 2.0;
        let u = [3.0, 2.95, 2.9, 2.95];
        assert_eq!(safe_step(&q, &p, &x, u, 20), bounded_step(&q, &p, &x, u));
        // Look-ahead 0: the projection.
        let u = [4.2, 3.3, 2.6, 3.3];
        assert_eq!(safe_step(&q, &p, &x, u, 0), bounded_step(&q, &p, &x, u));
    }

    #[test]
    fn degenerate_queries_and_settings() {
        let d = Dubins::default();
        let p = Propagator::default();
        assert!(rollout(
            &d,
            &p,
            &mut BangBang,
            &SteerSettings::default(),
            &[1.0; 4],
            &[1.0; 4]
        )
        .is_none());
        let bad = SteerSettings {
            steps: 0,
            ..SteerSettings::default()
        };
        assert!(bad.validate().is_err());
        let bad = SteerSettings {
            mu: f32::NAN,
            ..SteerSettings::default()
        };
        assert!(bad.validate().is_err());
    }

    /// `refining_only_toward` refines the steer calls toward its state (the
    /// planner's goal) and leaves the others as the rollout made them.
    #[test]
    fn refinement_only_toward_the_goal() {
        use crate::planner::{Controls, Steer};
        let (d, p) = (Dubins::default(), Propagator::default());
        let (goal, other) = ([4.0, 0.0, 0.0, 0.0], [3.0, 0.0, 0.0, 0.0]);
        let refine = RefineSettings {
            iterations: 10,
            tolerance: 0.01,
            shorten: 0,
        };
        // 0: unrefined, 1: every call refined, 2: only toward the goal.
        let miss = |to: &[Real; 4], mode: u8| {
            let pol = Short {
                short: 0.5,
                calls: 0,
            };
            let mut s = PolicySteer::new(d, pol, p, SteerSettings::default());
            if mode > 0 {
                s = s.with_refine(refine);
            }
            if mode == 2 {
                s = s.refining_only_toward(goal);
            }
            let mut out = Controls::new();
            assert!(s.steer(&[0.0; 4], to, &mut out));
            let mut x = [0.0; 4];
            for seg in &out {
                x = p.propagate(&d, &x, &seg.u, seg.steps as u32);
            }
            distance(&d, &x, to)
        };
        for to in [goal, other] {
            assert!(miss(&to, 1) < 0.8 * miss(&to, 0), "{to:?}");
        }
        assert_eq!(miss(&goal, 2), miss(&goal, 1));
        assert_eq!(miss(&other, 2), miss(&other, 0));
    }
}
