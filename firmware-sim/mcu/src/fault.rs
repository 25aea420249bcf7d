//! Fault codes: every way the firmware can refuse to arm or fail its
//! mission, each with a number for the log (a panic is never one of them).

use firmware_sim::boot::BootError;
use s3f_core::model::ModelError;

/// Why the firmware stopped.
#[derive(Clone, Copy, Debug, PartialEq, defmt::Format)]
pub enum Fault {
    /// The flashed blob (truncated, corrupted, another robot, ...).
    Model(ModelError),
    /// The model was trained with another control period.
    WrongTau,
    /// The fixed-point kernel disagrees with the portable one (or with the
    /// host's forward pass).
    Kernel,
    /// The policy or its steering settings do not fit the robot.
    Policy(s3f_core::Error),
    /// The built-in problem or the planner's settings were refused.
    Problem(s3f_core::Error),
    /// No solution within the loop's planning budget.
    NoPlan,
    /// The planner refused the problem from where the robot stopped.
    Replan(s3f_core::Error),
    /// The loop replanned more often than its settings allow.
    TooManyReplans,
    /// The plant left the bounds or hit an obstacle (by the loop's
    /// monitor, or by the plant at a sub-step) by this tick.
    Unsafe {
        /// The loop's tick.
        tick: u32,
    },
    /// The mission ended outside the goal region.
    MissedGoal,
    /// The robot did not come to rest for a replan.
    CannotStop,
    /// The mission neither arrived nor failed within its ticks.
    Unfinished,
    /// The scheduled disturbance (an obstacle on the plan ahead) did not
    /// come, or forced no replan: the run did not show what it must.
    Undisturbed,
    /// The stack went deeper than the reserve the budget counts.
    Stack {
        /// Bytes at the deepest.
        bytes: usize,
    },
}

impl Fault {
    /// The fault's number: 0x1N for the blob (N its `ModelError`), 0x2N
    /// for the boot's other checks, 0x3N for planning and replanning, 0x4N for execution, 0x50 for the stack.
    pub fn code(&self) -> u8 {
        match self {
            Fault::Model(e) => {
                0x10 + match e {
                    ModelError::Truncated => 0,
                    ModelError::BadMagic => 1,
                    ModelError::UnsupportedVersion(_) => 2,
                    ModelError::Corrupted => 3,
                    ModelError::Malformed => 4,
                    ModelError::WrongRobot => 5,
                    ModelError::WrongSizes => 6,
                    ModelError::BufferTooSmall => 7,
                    ModelError::UnknownEncoding(_) => 8,
                    ModelError::UnknownQuantisation(_) => 9,
                    ModelError::InvalidTau => 10,
                    ModelError::InvalidSubsteps => 11,
                    ModelError::InvalidSteering(_) => 12,
                    ModelError::InvalidNormalisation(_) => 13,
                    ModelError::MalformedCost => 14,
                    ModelError::CostWrongSizes => 15,
                    ModelError::InvalidCostNormalisation => 16,
                }
            }
            Fault::WrongTau => 0x20,
            Fault::Policy(_) => 0x21,
            Fault::Kernel => 0x22,
            Fault::Problem(_) => 0x30,
            Fault::NoPlan => 0x31,
            Fault::Replan(_) => 0x32,
            Fault::TooManyReplans => 0x33,
            Fault::Unsafe { .. } => 0x40,
            Fault::MissedGoal => 0x41,
            Fault::CannotStop => 0x42,
            Fault::Unfinished => 0x43,
            Fault::Undisturbed => 0x44,
            Fault::Stack { .. } => 0x50,
        }
    }
}

impl From<BootError> for Fault {
    fn from(e: BootError) -> Self {
        match e {
            BootError::Model(e) => Fault::Model(e),
            BootError::Policy(e) => Fault::Policy(e),
            BootError::WrongTau => Fault::WrongTau,
        }
    }
}

impl From<firmware_sim::Fault> for Fault {
    fn from(f: firmware_sim::Fault) -> Self {
        match f {
            firmware_sim::Fault::NoPlan => Fault::NoPlan,
            firmware_sim::Fault::Unsafe => Fault::Unsafe { tick: 0 },
            firmware_sim::Fault::CannotStop => Fault::CannotStop,
            firmware_sim::Fault::Replan(e) => Fault::Replan(e),
            firmware_sim::Fault::TooManyReplans => Fault::TooManyReplans,
        }
    }
}
