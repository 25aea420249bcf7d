//! Errors returned by s3f-core. Every public function that can fail on input
//! returns one of these; none of them panics.

use core::fmt;

/// Why an operation of s3f-core refused its input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[non_exhaustive]
pub enum Error {
    /// A state value is NaN or infinite (dimension index).
    NonFiniteState(usize),
    /// A state value lies outside the robot's bounds (dimension index).
    OutOfBounds(usize),
    /// A control value is NaN, infinite or outside the control bounds (index).
    InvalidControl(usize),
    /// The start state's footprint overlaps an obstacle.
    StartInCollision,
    /// The goal state's footprint overlaps an obstacle.
    GoalInCollision,
    /// A map has a size this storage cannot hold, or zero cells.
    MapSize {
        /// Width in cells that was asked for.
        width: usize,
        /// Height in cells that was asked for.
        height: usize,
    },
    /// A settings value is out of its range (the field's name).
    InvalidSetting(&'static str),
    /// A fixed-capacity buffer is full (which buffer).
    CapacityExceeded(&'static str),
    /// The map generator found no connected map within its attempts.
    NoConnectedMap,
    /// A path failed verification: see [`crate::verify::VerifyError`].
    Verify(crate::verify::VerifyError),
    /// f32 inference asked of a fixed-point-only model blob.
    NoF32Network,
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::NonFiniteState(i) => write!(f, "state dimension {i} is not a finite number"),
            Error::OutOfBounds(i) => write!(f, "state dimension {i} is outside the robot's bounds"),
            Error::InvalidControl(i) => {
                write!(f, "control {i} is not finite or outside the control bounds")
            }
            Error::StartInCollision => write!(f, "the start state is in collision"),
            Error::GoalInCollision => write!(f, "the goal state is in collision"),
            Error::MapSize { width, height } => {
                write!(
                    f,
                    "a {width}x{height} map does not fit this grid's capacity"
                )
            }
            Error::InvalidSetting(name) => write!(f, "setting `{name}` is out of range"),
            Error::CapacityExceeded(what) => write!(f, "{what} is full"),
            Error::NoConnectedMap => write!(f, "no connected map found within the attempts"),
            Error::Verify(e) => write!(f, "verification failed: {e}"),
            Error::NoF32Network => write!(
                f,
                "the model is fixed-point only (no f32 network): run it in fixed point"
            ),
        }
    }
}

impl From<crate::verify::VerifyError> for Error {
    fn from(e: crate::verify::VerifyError) -> Self {
        Error::Verify(e)
    }
}

impl core::error::Error for Error {}
