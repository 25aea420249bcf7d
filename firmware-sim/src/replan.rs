//! What the loop needs of its planner beyond [`Planner`]: to start over
//! from the robot's current state, on the map it knows now.
//!
//! Why a trait of the loop's and not of s3f-core's planners: a planner's
//! tree is rooted at its problem's start and borrows its map, so replanning
//! means a new tree for a new problem. How that is best done depends on
//! where the planner lives: on the host, building a fresh one into the same
//! place ([`Rebuild`]); on a chip, a reset in place of a planner in a
//! `static`. The loop only asks for [`Replan::restart`].

use s3f_core::planner::{EdgeVisitor, Planner, Problem, Stats, Step};
use s3f_core::verify::{Path, MAX_LEGS};
use s3f_core::Error;

/// A planner the loop can restart.
pub trait Replan<'a, D, const NX: usize, const NU: usize>: Planner<NX, NU> {
    /// Forget the tree and plan `problem` from scratch.
    fn restart(&mut self, problem: Problem<'a, D, NX, NU>) -> Result<(), Error>;
}

/// A planner restarted by building a new one into its place: `make` gets
/// the new problem and the number of restarts so far (to vary the seed, so
/// that a restart after a full tree does not grow the same tree again).
/// Nothing is allocated: the planner is overwritten where it lives.
pub struct Rebuild<'p, P, F> {
    planner: &'p mut P,
    make: F,
    restarts: u64,
}

impl<'p, P, F> Rebuild<'p, P, F> {
    /// Drive `planner` (already built for the first problem), rebuilding
    /// it with `make` on each restart.
    pub fn new(planner: &'p mut P, make: F) -> Self {
        Self {
            planner,
            make,
            restarts: 0,
        }
    }

    /// The planner as it is now.
    pub fn get(&self) -> &P {
        self.planner
    }

    /// Restarts so far.
    pub fn restarts(&self) -> u64 {
        self.restarts
    }
}

impl<P: Planner<NX, NU>, F, const NX: usize, const NU: usize> Planner<NX, NU>
    for Rebuild<'_, P, F>
{
    fn step(&mut self, iterations: u32) -> Step {
        self.planner.step(iterations)
    }
    fn best(&self) -> Option<&Path<NX, NU, MAX_LEGS>> {
        self.planner.best()
    }
    fn stats(&self) -> Stats {
        self.planner.stats()
    }
    fn for_each_edge(&self, f: &mut EdgeVisitor<'_, NX, NU>) {
        self.planner.for_each_edge(f)
    }
}

impl<'a, D, P, F, const NX: usize, const NU: usize> Replan<'a, D, NX, NU> for Rebuild<'_, P, F>
where
    P: Planner<NX, NU>,
    F: FnMut(Problem<'a, D, NX, NU>, u64) -> Result<P, Error>,
{
    fn restart(&mut self, problem: Problem<'a, D, NX, NU>) -> Result<(), Error> {
        self.restarts += 1;
        *self.planner = (self.make)(problem, self.restarts)?;
        Ok(())
    }
}
