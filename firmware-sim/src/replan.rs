//! What the loop needs of its planner beyond [`Planner`]: to start over
//! from the robot's current state, on the map it knows now.
//!
//! Why a trait of the loop's and not of s3f-core's planners: a planner's
//! tree is rooted at its problem's start and borrows its map, so replanning
//! means a new tree for a new problem. How that is best done depends on
//! where the planner lives: on the host, building a fresh one into the same
//! place ([`Rebuild`]); on a chip, a reset in place of a planner in a
//! `static`. The loop only asks for [`Replan::restart`].

use core::borrow::{Borrow, BorrowMut};
use core::cell::{RefCell, RefMut};
use s3f_core::planner::{EdgeVisitor, Planner, Problem, Stats, Step};
use s3f_core::steer::{SteerMemory, SteerParts};
use s3f_core::verify::{Path, MAX_LEGS};
use s3f_core::Error;

/// A planner the loop can restart.
pub trait Replan<'a, D, const NX: usize, const NU: usize>: Planner<NX, NU> {
    /// Forget the tree and plan `problem` from scratch.
    fn restart(&mut self, problem: Problem<'a, D, NX, NU>) -> Result<(), Error>;
}

/// A planner restarted by building a new one in its place: `make` gets the
/// new problem and the number of builds so far, this one included (to vary
/// the seed, so that a restart after a full tree does not grow the same
/// tree again). The old planner is dropped before the new one is built, so
/// memory it borrowed (a [`Lent`] static) is free to lend again; nothing is
/// allocated. Empty until the loop's first restart
/// ([`crate::Firmware::new`] makes it).
pub struct Rebuild<P, F> {
    planner: Option<P>,
    make: F,
    builds: u64,
}

impl<P, F> Rebuild<P, F> {
    /// A planner built by `make` for each problem the loop plans.
    pub fn new(make: F) -> Self {
        Self {
            planner: None,
            make,
            builds: 0,
        }
    }

    /// The planner as it is now (`None` before the first build, or after
    /// a build that failed).
    pub fn get(&self) -> Option<&P> {
        self.planner.as_ref()
    }

    /// Planners built so far.
    pub fn builds(&self) -> u64 {
        self.builds
    }
}

impl<P: Planner<NX, NU>, F, const NX: usize, const NU: usize> Planner<NX, NU> for Rebuild<P, F> {
    fn step(&mut self, iterations: u32) -> Step {
        match &mut self.planner {
            Some(p) => p.step(iterations),
            None => Step::Searching,
        }
    }
    fn best(&self) -> Option<&Path<NX, NU, MAX_LEGS>> {
        self.planner.as_ref()?.best()
    }
    fn stats(&self) -> Stats {
        self.planner.as_ref().map(|p| p.stats()).unwrap_or_default()
    }
    fn for_each_edge(&self, f: &mut EdgeVisitor<'_, NX, NU>) {
        if let Some(p) = &self.planner {
            p.for_each_edge(f)
        }
    }
}

impl<'a, D, P, F, const NX: usize, const NU: usize> Replan<'a, D, NX, NU> for Rebuild<P, F>
where
    P: Planner<NX, NU>,
    F: FnMut(Problem<'a, D, NX, NU>, u64) -> Result<P, Error>,
{
    fn restart(&mut self, problem: Problem<'a, D, NX, NU>) -> Result<(), Error> {
        self.planner = None;
        self.builds += 1;
        self.planner = Some((self.make)(problem, self.builds)?);
        Ok(())
    }
}

/// Memory lent to a planner or a steering function for as long as it
/// lives, out of a `RefCell` the firmware keeps (in a static on the chip):
/// when [`Rebuild`] drops the planner, the memory returns to the cell and
/// the next planner borrows it again. Nothing of its size moves.
pub struct Lent<'m, T>(RefMut<'m, T>);

impl<'m, T> Lent<'m, T> {
    /// Borrow `cell` exclusively; refused while something else holds it.
    pub fn new(cell: &'m RefCell<T>) -> Result<Self, Error> {
        cell.try_borrow_mut()
            .map(Lent)
            .map_err(|_| Error::InvalidSetting("memory already lent"))
    }
}

impl<T> Borrow<T> for Lent<'_, T> {
    fn borrow(&self) -> &T {
        &self.0
    }
}

impl<T> BorrowMut<T> for Lent<'_, T> {
    fn borrow_mut(&mut self) -> &mut T {
        &mut self.0
    }
}

impl<T, const NX: usize, const NU: usize, const STEPS: usize> SteerMemory<NX, NU, STEPS>
    for Lent<'_, T>
where
    T: SteerMemory<NX, NU, STEPS>,
{
    fn parts(&mut self) -> SteerParts<'_, NX, NU, STEPS> {
        self.0.parts()
    }
}
