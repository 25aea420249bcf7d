//! # s3f-core
//!
//! The allocation-free, `no_std` heart of s3f: robot dynamics written once and
//! generic over the scalar type, RK4 propagation, state spaces with a metric and
//! goal regions, occupancy maps with exact footprint collision, a fixed-capacity
//! planning tree, and anytime kinodynamic planners (RRT, SST) that a control
//! loop can step within its slack.
//!
//! Nothing in this crate allocates or reads a clock: storage capacities are
//! const generics and time budgets come from the caller. Bad input is answered
//! with an [`Error`], never a panic.
#![cfg_attr(not(test), no_std)]
#![deny(missing_docs)]

pub mod collision;
pub mod cost;
pub mod edge;
pub mod error;
pub mod float;
#[cfg(test)]
mod fuzz;
pub mod integrate;
pub mod map;
pub mod mlp;
pub mod mlp_dsp;
#[cfg(target_arch = "x86_64")]
pub mod mlp_x86;
pub mod model;
pub mod planner;
pub mod policy;
pub mod rng;
pub mod robot;
pub mod space;
pub mod spatial;
pub mod steer;
pub mod tree;
pub mod trig;
pub mod verify;

pub use error::Error;
pub use robot::Dynamics;

/// The scalar used by planners and onboard: single precision, as a Cortex-M4F
/// FPU computes it. Dynamics themselves are generic over any [`robot::Scalar`].
pub type Real = f32;
