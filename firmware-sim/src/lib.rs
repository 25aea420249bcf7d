//! # firmware-sim
//!
//! The onboard loop of an s3f robot: `no_std` and allocation-free, so the
//! same code runs in `cargo test` on the host and on a Cortex-M4F
//! (`cargo build -p firmware-sim --no-default-features --target
//! thumbv7em-none-eabihf`).
//!
//! The loop is two tasks over one [`Link`] (requests, replies and the
//! trajectory, behind a critical section): the **control tick**
//! ([`Control::tick`], once per control period: on the chip in the SysTick
//! interrupt) and the **planner task** ([`PlannerTask::step`], bounded
//! units of work: on the chip in thread mode, preempted by the tick).
//! [`Firmware`] runs both in one thread, the host's way. What they do:
//! - **boots** from the flashed model blob ([`boot::arm`]: checksum,
//!   robot, sizes, control period; every refusal a [`boot::BootError`],
//!   never a panic);
//! - **plans with a fixed budget**, in the task: a fixed number of planner
//!   iterations per step (never "until the time is up", so a run does the
//!   same work on any chip); a full tree is reported (and restarts the
//!   planner if it holds no solution), never fatal;
//! - **meets the tick's deadline**: the tick only looks up the stored
//!   [`trajectory::Trajectory`] (each step's nominal, control and
//!   time-varying LQR gain, computed once per plan by the task) and
//!   applies a gain, or holds with a gain computed once per rest point, or
//!   brakes; the caller's [`Clock`] times its work against the deadline
//!   and overruns are reported in the [`TickReport`] and counted in
//!   [`LoopStats`];
//! - **tracks the plan closed loop** ([`track`]): noise, actuator error
//!   and pushes are corrected instead of accumulated;
//! - **replans** when the tracking error leaves its tolerance (or the
//!   plan's margin), when a map update ([`Firmware::post_map`], adopted
//!   between two ticks) puts an obstacle on what is left of the plan, or
//!   when the
//!   plan ends outside the goal region. It plans with the footprint grown
//!   by a margin, so that tracking errors do not touch obstacles. The task
//!   decides where and how to stop (simulated stops by the model): the
//!   robot keeps to the free part of the plan up to a slow point and comes
//!   to rest there with the tracker, or else brakes with the robot's own
//!   law ([`stop::SafeStop`]: the car-likes decelerate with the plan's
//!   steering, the quadrotor flies its recovery law) once a simulated stop
//!   from there is clear; at rest, the task plans again from where it
//!   stopped ([`replan::Replan`]);
//! - **monitors** every measured state against the map it knows: a state
//!   out of bounds or in collision ends the mission ([`Fault::Unsafe`]).
//!
//! The loop is generic over the planner (any s3f-core planner behind
//! [`replan::Replan`]), the robot (any [`stop::SafeStop`]) and the plant
//! ([`plant::Plant`]). The firmware's own planner is
//! [`memory::planner`]: S3F-RRT* of 1024 nodes whose edges are kept as
//! what regenerates them, its memory and its steering scratch
//! [`replan::Lent`] from one [`memory::Onboard`] (a static on the chip),
//! rebuilt in place on each replan by [`replan::Rebuild`]; the Cortex-M4F
//! binary in `firmware-sim/mcu` runs this loop with it, and so does the
//! host's zero-heap test. [`plant::SimPlant`] is a plant for the host (and an
//! onboard model for the chip): the robot's dynamics with seeded process
//! noise, actuator gain error and noise, and occasional pushes, judged at
//! every RK4 sub-step against the world's map. [`MockClock`] makes tests
//! deterministic; [`StdClock`] (feature `std`, on by default) is the
//! host's clock.
#![cfg_attr(not(any(feature = "std", test)), no_std)]
#![deny(missing_docs)]

pub mod boot;
pub mod clock;
pub mod control;
pub mod firmware;
pub mod link;
pub mod mailbox;
pub mod memory;
pub mod plant;
pub mod replan;
pub mod stop;
pub mod task;
pub mod track;
pub mod trajectory;

#[cfg(feature = "std")]
pub use clock::StdClock;
pub use clock::{Clock, MockClock};
pub use control::Control;
pub use firmware::{Cause, Fault, Firmware, FirmwareSettings, LoopStats, Phase, TickReport};
pub use link::{Link, Shared};
pub use mailbox::Mailbox;
pub use task::{PlannerTask, StepReport, TaskStats};

#[cfg(test)]
mod tests;
