//! NLP-RRT*'s steering function: the collocation solver, its trajectory
//! turned into the planner's piecewise-constant controls.

use crate::collocation::{solve, Settings};
use s3f_core::edge::{ControlsView, Segment, Steer};
use s3f_core::robot::Dynamics;
use s3f_core::Real;

/// Steering by direct collocation (host only: it allocates and is slow,
/// which is the paper's point about NLP-RRT*).
pub struct NlpSteer<D> {
    robot: D,
    settings: Settings,
    tau: Real,
    /// Solves attempted.
    pub calls: u64,
    /// Solves that returned no optimum.
    pub failures: u64,
}

impl<D> NlpSteer<D> {
    /// Steering with collocation `settings`, emitting controls in steps of `tau`.
    pub fn new(robot: D, settings: Settings, tau: Real) -> Self {
        Self {
            robot,
            settings,
            tau,
            calls: 0,
            failures: 0,
        }
    }

    /// Collocation settings for steering inside a planner: a coarse grid,
    /// the structured guesses only, no 2N re-solve (the planner re-integrates
    /// and checks every edge itself).
    pub fn fast_settings() -> Settings {
        Settings {
            nodes: 20,
            coarse_nodes: 12,
            noisy_guesses: 0,
            refine: 1,
            refine_check: false,
            ..Settings::default()
        }
    }
}

impl<D: Dynamics<NX, NU>, const NX: usize, const NU: usize> Steer<NX, NU> for NlpSteer<D> {
    fn steer(&mut self, from: &[Real; NX], to: &[Real; NX], out: &mut ControlsView<NU>) -> bool {
        self.calls += 1;
        let a = from.map(|v| v as f64);
        let b = to.map(|v| v as f64);
        let Ok(o) = solve(&self.robot, &a, &b, &self.settings) else {
            self.failures += 1;
            return false;
        };
        let tau = self.tau as f64;
        let steps = (o.traj.tf / tau).ceil().max(1.0) as usize;
        // Group steps so an edge fits the planner's segment budget.
        let per = steps.div_ceil(out.capacity().max(1));
        let cb = self.robot.control_bounds();
        let scale = o.traj.tf / (steps as f64 * tau);
        let mut j = 0;
        while j < steps {
            let k = per.min(steps - j);
            // The trajectory is time-scaled onto whole steps of tau; sample
            // its control at the middle of the group.
            let t = (j as f64 + 0.5 * k as f64) * tau * scale;
            let u = o.traj.control_at(t);
            let u: [Real; NU] = core::array::from_fn(|i| (u[i] as Real).clamp(cb[i].0, cb[i].1));
            if out.push(Segment { u, steps: k as u16 }).is_err() {
                return false;
            }
            j += k;
        }
        true
    }
}
