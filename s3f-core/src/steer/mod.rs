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
//!
//! The parts, each depending only on those listed before it:
//! - `settings`: what a steering call is given: [`Steering`] (the robot,
//!   its integration step, the settings) and [`SteerSettings`], the paper's
//!   rollout length and reward and the runtime switches of every addition;
//! - `step`: one policy step ([`policy_step`]) and the step filters that
//!   hold the velocity and rate bounds ([`bounded_step`], [`safe_step`]);
//! - `stop`: when a rollout may stop without changing its cut
//!   ([`may_improve`]: the reward's time term and the robot's admissible
//!   time bound);
//! - `rollout`: the paper's rollout and its reward cut ([`RewardCut`],
//!   [`cut`]), into caller-owned scratch memory ([`Rollout`], [`SteerWork`]);
//! - [`refine`]: terminal refinement of a rollout by iterative LQR (not in
//!   the paper, off by default);
//! - `candidates`: the steering call's candidates compared by the reward
//!   (not in the paper): aim-point corrections, symmetric images
//!   ([`Conjugate`]), backwards-in-time candidates, ensembles of models
//!   ([`rollout`], [`rollout_in`], [`rollout_ensemble_in`]);
//! - `policy_steer`: one steering call ([`steer_policies`], into a
//!   [`SteerScratch`]), and [`PolicySteer`], all of it behind the planners'
//!   [`crate::edge::Steer`] trait.

mod candidates;
mod policy_steer;
pub mod refine;
mod rollout;
mod settings;
mod step;
mod stop;

pub use candidates::{
    rollout, rollout_ensemble_in, rollout_in, rollout_lockstep_in, Conjugate, MAX_ENSEMBLE,
};
pub use policy_steer::{
    steer_policies, PolicySteer, SteerMemory, SteerParts, SteerScratch, LOCKSTEP, STEER_BATCH,
};
pub use rollout::{cut, RewardCut, Rollout, SteerWork, Track};
pub use settings::{SteerSettings, Steering};
pub use step::{bounded_step, policy_step, safe_step, Policy};
pub use stop::{may_improve, metric_slack};

#[cfg(test)]
mod tests;
