//! Every candidate of a steering call, compared by the reward (not in the
//! paper): the policy's own rollout, its aim-point corrections, its images
//! under the robot's symmetries ([`Conjugate`]), the backwards-in-time
//! candidates, and the same for each member of an ensemble of models.

use super::rollout::rollout_aimed;
use super::{Policy, Rollout, SteerWork, Steering};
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
    let mut work = SteerWork::new();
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
pub fn rollout_in<'w, D, P, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &'w mut SteerWork<NX, NU>,
) -> Option<&'w mut Rollout<NX, NU>>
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
pub fn rollout_ensemble_in<'w, 'p, D, P, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    policies: impl IntoIterator<Item = &'p mut P>,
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
        candidates(steering, policy, xa, xb, valid, work);
    }
    work.result()
}

/// Every candidate of one policy, offered to `work` in order.
fn candidates<D, P, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    xa: &[Real; NX],
    xb: &[Real; NX],
    valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    work: &mut SteerWork<NX, NU>,
) where
    D: Dynamics<NX, NU>,
    P: Policy<NX, NU>,
{
    let settings = &steering.settings;
    rollout_corrected(steering, policy, xa, xb, valid, work);
    // Backwards-in-time candidates first, then the images.
    let (back, images) = (D::SYMMETRIES.iter(), D::SYMMETRIES.iter());
    let order = back
        .filter(|s| s.reverses_time)
        .chain(images.filter(|s| !s.reverses_time));
    for sym in order {
        if sym.reverses_time && settings.reversed {
            rollout_reversed(steering, policy, sym, xa, xb, valid, work);
        } else if !sym.reverses_time && settings.symmetric {
            let mut image = Conjugate::<D, P, NX, NU>::new(policy, sym);
            rollout_corrected(steering, &mut image, xa, xb, valid, work);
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
/// symmetry `sym` (see [`SteerSettings::reversed`](super::SteerSettings::reversed)): the policy's rollout
/// from `R xb` toward `R xa`, its controls mapped and replayed in reverse
/// order from `xa`, cut at the best reward toward `xb`, offered to `work`.
fn rollout_reversed<D, P, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    policy: &mut P,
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
    let Steering {
        robot,
        prop,
        settings,
    } = steering;
    let ds = distance(robot, xa, xb);
    if !(ds.is_finite() && ds > 0.0) {
        return None;
    }
    let (mut ya, mut yb) = (sym.state(xb), sym.state(xa));
    normalize::<D, NX, NU>(&mut ya);
    normalize::<D, NX, NU>(&mut yb);
    // Obstacles are the original robot's: the replay below is checked.
    rollout_aimed(steering, policy, &ya, &yb, &yb, &mut |_| true, work)?;
    // The image's kept controls, mapped and in reverse order, in place:
    // the replay's controls.
    let k = work.cut.steps;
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
    if work.cut.steps == 0 {
        return None;
    }
    work.offer(prop.tau)
}

/// The aim-point corrected rollouts of one policy (see
/// [`SteerSettings::retarget`](super::SteerSettings::retarget)), each offered to `work`.
fn rollout_corrected<D, P, const NX: usize, const NU: usize>(
    steering: &Steering<D>,
    policy: &mut P,
    xa: &[Real; NX],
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
    rollout_aimed(steering, policy, xa, xb, xb, valid, work)?;
    work.offer(prop.tau)?;
    // This policy's best so far: its reward and where its cut ends.
    let (mut best_r, mut best_end) = (work.cut.reward, work.cut_end());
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
        if rollout_aimed(steering, policy, xa, &aim, xb, valid, work).is_none() {
            break;
        }
        work.offer(prop.tau)?;
        last_end = work.cut_end();
        if work.cut.reward > best_r {
            (best_r, best_end) = (work.cut.reward, last_end);
        }
    }
    Some(())
}
