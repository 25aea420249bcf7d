//! The robots by name: one enum for the command line, generic code below it.

use s3f_core::robot::{Dubins, Dynamics, Quadrotor, Trailer};
use std::fmt;
use std::str::FromStr;

/// A robot selectable on the command line and in problem files.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum RobotKind {
    /// Dubins car with acceleration (4 states, 2 controls).
    Dubins,
    /// Tractor trailer (5 states, 2 controls).
    Trailer,
    /// Quadrotor (12 states, 4 controls).
    Quadrotor,
}

impl RobotKind {
    /// Every robot, in a fixed order.
    pub const ALL: [RobotKind; 3] = [RobotKind::Dubins, RobotKind::Trailer, RobotKind::Quadrotor];

    /// The name used in files.
    pub fn name(self) -> &'static str {
        match self {
            RobotKind::Dubins => Dubins::NAME,
            RobotKind::Trailer => Trailer::NAME,
            RobotKind::Quadrotor => Quadrotor::NAME,
        }
    }

    /// State dimension.
    pub fn nx(self) -> usize {
        match self {
            RobotKind::Dubins => 4,
            RobotKind::Trailer => 5,
            RobotKind::Quadrotor => 12,
        }
    }

    /// State names, in order.
    pub fn state_names(self) -> &'static [&'static str] {
        match self {
            RobotKind::Dubins => &Dubins::STATE_NAMES,
            RobotKind::Trailer => &Trailer::STATE_NAMES,
            RobotKind::Quadrotor => &Quadrotor::STATE_NAMES,
        }
    }

    /// Control names, in order.
    pub fn control_names(self) -> &'static [&'static str] {
        match self {
            RobotKind::Dubins => &Dubins::CONTROL_NAMES,
            RobotKind::Trailer => &Trailer::CONTROL_NAMES,
            RobotKind::Quadrotor => &Quadrotor::CONTROL_NAMES,
        }
    }
}

impl fmt::Display for RobotKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for RobotKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        RobotKind::ALL
            .into_iter()
            .find(|r| r.name() == s)
            .ok_or_else(|| format!("unknown robot `{s}` (expected dubins, trailer or quadrotor)"))
    }
}

/// Run `$body` with `$r` bound to the default robot of `$kind`, so generic
/// code is written once: `with_robot!(kind, |r| plan(r, ...))`.
#[macro_export]
macro_rules! with_robot {
    ($kind:expr, |$r:ident| $body:expr) => {
        match $kind {
            $crate::robot::RobotKind::Dubins => {
                let $r = s3f_core::robot::Dubins::default();
                $body
            }
            $crate::robot::RobotKind::Trailer => {
                let $r = s3f_core::robot::Trailer::default();
                $body
            }
            $crate::robot::RobotKind::Quadrotor => {
                let $r = s3f_core::robot::Quadrotor::default();
                $body
            }
        }
    };
}
