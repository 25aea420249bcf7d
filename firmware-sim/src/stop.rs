//! Holding the robot safe while there is no plan to follow: each robot's
//! braking law, and what "at rest" means.
//!
//! Why per robot: which control brakes is the robot's business (the car's
//! acceleration, the quadrotor's four thrusts through its attitude), so the
//! loop asks [`SafeStop`] instead of guessing from the state's layout.

use s3f_core::integrate::Propagator;
use s3f_core::robot::{DimKind, Dubins, Dynamics, Quadrotor, Trailer};
use s3f_core::Real;

/// A robot the loop can stop.
pub trait SafeStop<const NX: usize, const NU: usize>: Dynamics<NX, NU> {
    /// A control for one step from `x` that brings the robot toward rest.
    /// `along` is the plan's control where the robot is on it (the last
    /// control applied when there is no plan): a robot that steers
    /// geometrically brakes along the plan's path with its steering.
    fn brake(&self, x: &[Real; NX], along: &[Real; NU], prop: &Propagator) -> [Real; NU];

    /// The same robot with its footprint grown by `margin` metres: what the
    /// loop plans with, so that a tracking error smaller than the margin
    /// never touches an obstacle.
    fn inflated(&self, margin: Real) -> Self;
}

/// Whether every velocity of `x` is within `speed` (m/s) and every angular
/// rate within `rate` (rad/s).
pub fn at_rest<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    x: &[Real; NX],
    speed: Real,
    rate: Real,
) -> bool {
    x.iter().zip(D::KINDS).all(|(v, k)| match k {
        DimKind::Velocity => v.abs() <= speed,
        DimKind::Rate => v.abs() <= rate,
        _ => true,
    })
}

/// The robot's speed: the Euclidean norm of its linear velocities (the
/// car's and the trailer's signed speed, the quadrotor's velocity in
/// space), read through [`Dynamics::KINDS`], not a state index.
pub fn speed<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(x: &[Real; NX]) -> Real {
    let sq: Real = x
        .iter()
        .zip(D::KINDS)
        .filter(|(_, k)| *k == DimKind::Velocity)
        .map(|(v, _)| v * v)
        .sum();
    libm::sqrtf(sq)
}

/// The car-likes' brake: the largest deceleration that does not reverse
/// within the step, with the plan's steering where the robot is (its
/// curvature does not depend on the speed, so braking keeps to the plan's
/// path, up to the error the robot has from it).
fn car_brake(v: Real, a_max: Real, steering: Real, prop: &Propagator) -> [Real; 2] {
    [(-v / prop.tau).clamp(-a_max, a_max), steering]
}

impl SafeStop<4, 2> for Dubins {
    fn brake(&self, x: &[Real; 4], along: &[Real; 2], prop: &Propagator) -> [Real; 2] {
        let (k_lo, k_hi) = self.control_bounds()[1];
        car_brake(
            x[3],
            self.control_bounds()[0].1,
            along[1].clamp(k_lo, k_hi),
            prop,
        )
    }

    fn inflated(&self, margin: Real) -> Self {
        Self {
            radius: self.radius + margin,
        }
    }
}

impl SafeStop<5, 2> for Trailer {
    fn brake(&self, x: &[Real; 5], along: &[Real; 2], prop: &Propagator) -> [Real; 2] {
        let (p_lo, p_hi) = self.control_bounds()[1];
        car_brake(
            x[3],
            self.control_bounds()[0].1,
            along[1].clamp(p_lo, p_hi),
            prop,
        )
    }

    fn inflated(&self, margin: Real) -> Self {
        Self {
            radius: self.radius + margin,
            ..*self
        }
    }
}

impl SafeStop<12, 4> for Quadrotor {
    /// The quadrotor's own recovery law: stop, level, hold altitude. Out
    /// of a banked climb it needs seconds and metres (its torque is small
    /// next to hover thrust), which is why the loop stops it at a slow
    /// point of the plan when it can (see `FirmwareSettings::slow`).
    fn brake(&self, x: &[Real; 12], _along: &[Real; 4], _prop: &Propagator) -> [Real; 4] {
        self.recovery(x).unwrap_or_else(|| self.hold_control())
    }

    fn inflated(&self, margin: Real) -> Self {
        Self {
            radius: self.radius + margin,
            ..*self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stop<D: SafeStop<NX, NU>, const NX: usize, const NU: usize>(
        robot: &D,
        mut x: [Real; NX],
        steps: usize,
    ) -> [Real; NX] {
        let prop = Propagator::default();
        let mut u = robot.hold_control();
        for _ in 0..steps {
            u = robot.brake(&x, &u, &prop);
            x = prop.propagate(robot, &x, &u, 1);
        }
        x
    }

    #[test]
    fn every_robot_comes_to_rest() {
        let x = stop(&Dubins::default(), [0.0, 0.0, 0.5, -2.5], 60);
        assert!(at_rest::<Dubins, 4, 2>(&x, 1e-4, 1e-4), "{x:?}");
        let x = stop(&Trailer::default(), [0.0, 0.0, 0.5, 0.9, 0.4], 30);
        assert!(at_rest::<Trailer, 5, 2>(&x, 1e-4, 1e-4), "{x:?}");
        let mut q = [0.0; 12];
        (q[2], q[3], q[4], q[7]) = (2.0, 2.0, -1.0, 0.2);
        let x = stop(&Quadrotor::default(), q, 100);
        assert!(at_rest::<Quadrotor, 12, 4>(&x, 0.05, 0.05), "{x:?}");
        assert!(!at_rest::<Quadrotor, 12, 4>(&q, 0.05, 0.05));
    }
}
