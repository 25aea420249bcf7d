//! Anytime kinodynamic planners behind one interface.
//!
//! A planner owns its tree and does bounded work per [`Planner::step`] call,
//! so a control loop can run it in its slack; the caller owns the budget
//! (iterations, or its own clock via [`Planner::solve_until`]). The best
//! solution only improves, and is verified before it is kept.

mod rrt;
mod rrt_star;
mod sst;

pub use rrt::{Rrt, RrtSettings};
pub use rrt_star::{
    Near, NearFrom, RrtStarSettings, SearchCounts, StarMemory, StarNode, SteerRrtStar, MAX_NEAR,
};
pub use sst::{Sst, SstSettings};

use crate::collision::{propagate_checked, state_valid};
use crate::integrate::Propagator;
use crate::map::MapRef;
use crate::rng::Rng;
use crate::robot::Dynamics;
use crate::space::distance_sq;
use crate::space::{validate_state, GoalRegion};
use crate::tree::{NodeId, Tree};
use crate::verify::{verify_path, Leg, Path, MAX_LEGS};
use crate::{Error, Real};

/// What one [`Planner::step`] call achieved.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Step {
    /// Still searching; no better solution in this call.
    Searching,
    /// A better (verified) solution was found; its cost in seconds.
    Improved {
        /// Duration of the new best solution.
        cost: Real,
    },
    /// The tree is full: the planner keeps going within capacity, but this
    /// call could not add every node it wanted to.
    TreeFull,
}

/// Counters a planner reports.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Stats {
    /// Iterations run so far.
    pub iterations: u64,
    /// Live tree nodes.
    pub nodes: usize,
    /// Tree capacity.
    pub capacity: usize,
    /// Times an insertion was refused for lack of room.
    pub full_events: u64,
}

/// A planning problem: robot, map, start, goal region, propagation.
#[derive(Clone, Copy, Debug)]
pub struct Problem<'a, D, const NX: usize, const NU: usize> {
    /// The robot.
    pub robot: D,
    /// The obstacle map.
    pub map: MapRef<'a>,
    /// The start state (validated, angles wrapped).
    pub start: [Real; NX],
    /// Where the robot must end.
    pub goal: GoalRegion<NX>,
    /// How controls are integrated and trajectories checked.
    pub prop: Propagator,
}

impl<'a, D: Dynamics<NX, NU>, const NX: usize, const NU: usize> Problem<'a, D, NX, NU> {
    /// Check and build a problem: finite, in-bounds, collision-free start and
    /// goal, and a valid propagator.
    pub fn new(
        robot: D,
        map: MapRef<'a>,
        start: [Real; NX],
        goal: GoalRegion<NX>,
        prop: Propagator,
    ) -> Result<Self, Error> {
        prop.validate()?;
        let start = validate_state(&robot, &start)?;
        if !state_valid(&robot, &map, &start) {
            return Err(Error::StartInCollision);
        }
        let g = validate_state(&robot, &goal.state)?;
        if !state_valid(&robot, &map, &g) {
            return Err(Error::GoalInCollision);
        }
        let tol = goal.tol;
        if ![tol.position, tol.angle, tol.velocity, tol.rate]
            .iter()
            .all(|t| t.is_finite() && *t >= 0.0)
        {
            return Err(Error::InvalidSetting("goal tolerance"));
        }
        Ok(Self {
            robot,
            map,
            start,
            goal: GoalRegion { state: g, tol },
            prop,
        })
    }

    /// Verify a path against this problem; returns its duration.
    pub fn verify<const MAX: usize>(&self, path: &Path<NX, NU, MAX>) -> Result<Real, Error> {
        Ok(verify_path(
            &self.robot,
            &self.map,
            &self.prop,
            &self.goal,
            path,
        )?)
    }
}

/// A callback over tree edges: parent state, the edge's constant control,
/// its number of control steps, child state.
pub type EdgeVisitor<'f, const NX: usize, const NU: usize> =
    dyn FnMut(&[Real; NX], &[Real; NU], u16, &[Real; NX]) + 'f;

/// The interface shared by RRT, SST and the RRT* variants.
///
/// A solution holds at most `LEGS` legs (constant-control segments): one
/// per control step of a learned steering's edge, so 512 legs of 0.05 s
/// are 25.6 s of motion, shorter than many of the trailer's solutions; a
/// host planner holds more ([`SteerRrtStar`]'s last parameter).
pub trait Planner<const NX: usize, const NU: usize, const LEGS: usize = MAX_LEGS> {
    /// Run at most `iterations` iterations.
    fn step(&mut self, iterations: u32) -> Step;

    /// The best verified solution so far.
    fn best(&self) -> Option<&Path<NX, NU, LEGS>>;

    /// Counters.
    fn stats(&self) -> Stats;

    /// Visit every tree edge as its constant-control segments, in order:
    /// segment start state, control, number of control steps, end state
    /// (RRT and SST edges are one segment; a steered edge is a chain).
    fn for_each_edge(&self, f: &mut EdgeVisitor<'_, NX, NU>);

    /// Cost (duration, s) of the best solution.
    fn best_cost(&self) -> Option<Real> {
        self.best().map(|p| p.duration())
    }

    /// Step in batches of `batch` iterations until `stop` says so (given the
    /// planner, e.g. to read a clock or check a cost). Returns the best cost.
    fn solve_until(&mut self, batch: u32, mut stop: impl FnMut(&Self) -> bool) -> Option<Real>
    where
        Self: Sized,
    {
        while !stop(self) {
            self.step(batch);
        }
        self.best_cost()
    }
}

/// A planner borrowed mutably is a planner (lets a loop drive one that
/// lives in a `static` or a box).
impl<P: Planner<NX, NU, LEGS> + ?Sized, const NX: usize, const NU: usize, const LEGS: usize>
    Planner<NX, NU, LEGS> for &mut P
{
    fn step(&mut self, iterations: u32) -> Step {
        (**self).step(iterations)
    }
    fn best(&self) -> Option<&Path<NX, NU, LEGS>> {
        (**self).best()
    }
    fn stats(&self) -> Stats {
        (**self).stats()
    }
    fn for_each_edge(&self, f: &mut EdgeVisitor<'_, NX, NU>) {
        (**self).for_each_edge(f)
    }
}

/// Node payload of the propagation-based planners (RRT, SST).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PropNode<const NX: usize, const NU: usize> {
    /// State at the node.
    pub state: [Real; NX],
    /// Duration from the root, seconds.
    pub cost: Real,
    /// Control of the edge from the parent.
    pub u: [Real; NU],
    /// Control steps of that edge.
    pub steps: u16,
    /// SST: whether the node is a witness' representative (RRT: always).
    pub active: bool,
}

/// Walk from `node` to the root and copy the legs into a fresh path.
pub(crate) fn extract_path<const NX: usize, const NU: usize, const CAP: usize>(
    tree: &Tree<PropNode<NX, NU>, CAP>,
    node: NodeId,
    tau: Real,
) -> Result<Path<NX, NU, MAX_LEGS>, Error> {
    let root = tree.root().ok_or(Error::CapacityExceeded("tree"))?;
    let start = tree.get(root).ok_or(Error::CapacityExceeded("tree"))?.state;
    let mut path = Path::new(start, tau);
    let mut n = node;
    while let Some(p) = tree.parent(n) {
        let d = tree.get(n).ok_or(Error::CapacityExceeded("tree"))?;
        path.legs
            .push(Leg {
                u: d.u,
                steps: d.steps,
                end: d.state,
            })
            .map_err(|_| Error::CapacityExceeded("path legs"))?;
        n = p;
    }
    path.legs.reverse();
    Ok(path)
}

/// If `id` (just inserted with `cost`) is in the goal region and beats
/// `best`, extract and verify its path and keep it; returns the new cost.
pub(crate) fn offer_goal<
    D: Dynamics<NX, NU>,
    const NX: usize,
    const NU: usize,
    const CAP: usize,
>(
    problem: &Problem<'_, D, NX, NU>,
    tree: &Tree<PropNode<NX, NU>, CAP>,
    id: NodeId,
    best: &mut Option<Path<NX, NU, MAX_LEGS>>,
) -> Option<Real> {
    let n = tree.get(id)?;
    if !problem.goal.contains::<D, NU>(&n.state)
        || best.as_ref().is_some_and(|b| n.cost >= b.duration())
    {
        return None;
    }
    let path = extract_path(tree, id, problem.prop.tau).ok()?;
    problem.verify(&path).ok()?;
    *best = Some(path);
    Some(n.cost)
}

/// Visit the edges of a propagation tree (shared by RRT and SST).
pub(crate) fn visit_edges<const NX: usize, const NU: usize, const CAP: usize>(
    tree: &Tree<PropNode<NX, NU>, CAP>,
    f: &mut EdgeVisitor<'_, NX, NU>,
) {
    for (id, d) in tree.iter() {
        if let Some(p) = tree.parent(id).and_then(|p| tree.get(p)) {
            f(&p.state, &d.u, d.steps, &d.state);
        }
    }
}

/// Control-step counts for random propagation.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Propagation {
    /// Fewest control steps per random edge.
    pub min_steps: u16,
    /// Most control steps per random edge.
    pub max_steps: u16,
    /// Probability of sampling the goal state instead of a uniform state.
    pub goal_bias: Real,
    /// Random (control, duration) pairs tried per extension; the valid one
    /// ending nearest the sample is kept (OMPL's directed control sampler).
    /// 1 is plain random propagation.
    pub control_samples: u16,
}

impl Default for Propagation {
    /// 1 to 10 steps of `tau` (OMPL 1.5.2's defaults, see docs/experiments.md), a 5 % goal
    /// bias, and the best of 4 random controls (on 12 BARN-style dubins
    /// problems, 3 s each: RRT fails 25 % with 4 against 33 % with 1, SST
    /// 33 % against 67 %).
    fn default() -> Self {
        Self {
            min_steps: 1,
            max_steps: 10,
            goal_bias: 0.05,
            control_samples: 4,
        }
    }
}

impl Propagation {
    /// Refuse empty or inverted step ranges and biases outside [0, 1].
    pub fn validate(&self) -> Result<(), Error> {
        if self.min_steps == 0 || self.max_steps < self.min_steps {
            return Err(Error::InvalidSetting("min_steps/max_steps"));
        }
        if !(0.0..=1.0).contains(&self.goal_bias) {
            return Err(Error::InvalidSetting("goal_bias"));
        }
        if self.control_samples == 0 {
            return Err(Error::InvalidSetting("control_samples"));
        }
        Ok(())
    }

    /// Sample a target: the goal with probability `goal_bias`, else the
    /// robot's [`Dynamics::sample_state`].
    pub(crate) fn target<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
        &self,
        p: &Problem<'_, D, NX, NU>,
        rng: &mut Rng,
    ) -> [Real; NX] {
        if rng.unit() < self.goal_bias {
            p.goal.state
        } else {
            p.robot.sample_state(rng)
        }
    }

    /// Propagate `control_samples` random controls from `from` and keep the
    /// valid end state nearest `target`: (control, steps, end state).
    pub(crate) fn extend<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
        &self,
        p: &Problem<'_, D, NX, NU>,
        rng: &mut Rng,
        from: &[Real; NX],
        target: &[Real; NX],
    ) -> Option<([Real; NU], u16, [Real; NX])> {
        let mut best: Option<(Real, [Real; NU], u16, [Real; NX])> = None;
        for _ in 0..self.control_samples {
            let u = p.robot.sample_control(rng);
            let steps = rng.range_inclusive(self.min_steps as u32, self.max_steps as u32);
            if let Ok(end) = propagate_checked(&p.robot, &p.map, &p.prop, from, &u, steps) {
                let d = if self.control_samples > 1 {
                    distance_sq(&p.robot, &end, target)
                } else {
                    0.0
                };
                if best.is_none_or(|b| d < b.0) {
                    best = Some((d, u, steps as u16, end));
                }
            }
        }
        best.map(|(_, u, s, e)| (u, s, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::map::Grid;
    use crate::robot::{Dubins, Quadrotor, Trailer};

    fn solve<P: Planner<NX, NU>, const NX: usize, const NU: usize>(
        p: &mut P,
        max_iter: u32,
    ) -> Real {
        let mut it = 0;
        while p.best().is_none() && it < max_iter {
            p.step(100);
            it += 100;
        }
        p.best_cost().expect("no solution")
    }

    /// Seeds (of 5) on which `make(seed)` solves within `max_iter`; every
    /// solution must verify.
    fn successes<P: Planner<4, 2>>(
        pr: &Problem<'_, Dubins, 4, 2>,
        max_iter: u32,
        mut make: impl FnMut(u64) -> std::boxed::Box<P>,
    ) -> usize {
        (0..5)
            .filter(|&seed| {
                let mut boxed = make(seed);
                let p = boxed.as_mut();
                let mut it = 0;
                while p.best().is_none() && it < max_iter {
                    p.step(500);
                    it += 500;
                }
                p.best()
                    .is_some_and(|b| pr.verify(b).is_ok_and(|c| c >= 2.0))
            })
            .count()
    }

    #[test]
    fn rrt_and_sst_solve_an_empty_map_for_the_car() {
        let g = Grid::<900>::new(30).unwrap();
        let goal = GoalRegion::new([1.0, 0.0, 0.0, 0.0]);
        let pr = Problem::new(
            Dubins::default(),
            g.view(),
            [-1.0, 0.0, 0.0, 0.0],
            goal,
            Propagator::default(),
        )
        .unwrap();
        let rrt = successes(&pr, 30_000, |seed| {
            Box::new(
                Rrt::<_, 4, 2, 20000>::new(
                    pr,
                    RrtSettings {
                        seed,
                        ..RrtSettings::default()
                    },
                )
                .unwrap(),
            )
        });
        // Iteration budgets and no clock: the count is exact, run to run.
        assert_eq!(rrt, 4, "RRT solved {rrt} of 5");
        let sst = successes(&pr, 30_000, |seed| {
            Box::new(
                Sst::<_, 4, 2, 20000, 20000>::new(
                    pr,
                    SstSettings {
                        seed,
                        ..SstSettings::default()
                    },
                )
                .unwrap(),
            )
        });
        assert_eq!(sst, 4, "SST solved {sst} of 5");
    }

    fn inserted<
        D: Dynamics<NX, NU>,
        const NX: usize,
        const NU: usize,
        const C: usize,
        const W: usize,
    >(
        s: &Sst<'_, D, NX, NU, C, W>,
    ) -> u64 {
        s.inserted()
    }

    #[test]
    fn sst_retires_dominated_nodes_and_improves() {
        let g = Grid::<900>::new(30).unwrap();
        let goal = GoalRegion::new([1.0, 0.0, 0.0, 0.0]);
        let pr = Problem::new(
            Dubins::default(),
            g.view(),
            [-1.0, 0.0, 0.0, 0.0],
            goal,
            Propagator::default(),
        )
        .unwrap();
        let mut sst = Sst::<_, 4, 2, 8000, 8000>::new(pr, SstSettings::default()).unwrap();
        let first = solve(&mut sst, 20000);
        sst.step(20000);
        assert!(sst.pruned() > 0, "SST never pruned");
        // Dominated nodes are retired: no inactive node is left as a leaf
        // (OMPL's control SST, 1.5.2 and later, keeps them all: its line that
        // marks a node inactive runs only for nodes inactive already).
        let t = sst.tree();
        for (id, n) in t.iter() {
            assert!(n.active || !t.is_leaf(id), "inactive leaf {id:?} kept");
        }
        assert_eq!(t.len() as u64 + sst.pruned(), 1 + inserted(&sst));
        let later = sst.best_cost().unwrap();
        assert!(later <= first);
        // Every active node is the representative of exactly one witness.
        let active = sst.tree().iter().filter(|(_, n)| n.active).count();
        let reps = sst.witness_reps().filter(|w| w.is_some()).count();
        assert_eq!(active, reps);
        for r in sst.witness_reps().flatten() {
            assert!(sst.tree().get(r).is_some_and(|n| n.active));
        }
    }

    #[test]
    fn full_rrt_reports_and_keeps_its_solution() {
        let g = Grid::<900>::new(30).unwrap();
        let goal = GoalRegion::new([-1.5, 0.0, 0.0, 0.0]);
        let pr = Problem::new(
            Dubins::default(),
            g.view(),
            [-2.0, 0.0, 0.0, 0.0],
            goal,
            Propagator::default(),
        )
        .unwrap();
        let mut rrt = Rrt::<_, 4, 2, 64>::new(pr, RrtSettings::default()).unwrap();
        let (mut full_calls, mut found) = (0, None);
        for _ in 0..100 {
            match rrt.step(50) {
                Step::TreeFull => full_calls += 1,
                Step::Improved { cost } => found = Some(cost),
                Step::Searching => {}
            }
        }
        // The goal is 0.5 m away: found before the 64 nodes ran out, and
        // kept (same cost, still verified) through every later call that
        // could not grow the tree.
        let cost = found.expect("no solution before the tree filled");
        assert!(full_calls >= 90, "{full_calls} calls reported a full tree");
        assert_eq!(rrt.stats().nodes, 64);
        assert_eq!(rrt.best_cost(), Some(cost));
        let kept = rrt.best().expect("the solution was dropped");
        assert_eq!(pr.verify(kept).unwrap(), cost);
    }

    #[test]
    fn bad_problems_are_refused() {
        let mut g = Grid::<900>::new(30).unwrap();
        let (c, r) = g.view().cell_of(0.0, 0.0);
        g.set(c as usize, r as usize, crate::map::FULL).unwrap();
        let d = Dubins::default();
        let p = Propagator::default();
        let ok_goal = GoalRegion::new([2.0, 2.0, 0.0, 0.0]);
        assert_eq!(
            Problem::new(d, g.view(), [0.0, 0.0, 0.0, 0.0], ok_goal, p).err(),
            Some(Error::StartInCollision)
        );
        assert_eq!(
            Problem::new(
                d,
                g.view(),
                [1.0, 1.0, 0.0, 0.0],
                GoalRegion::new([0.0, 0.0, 0.0, 0.0]),
                p
            )
            .err(),
            Some(Error::GoalInCollision)
        );
        assert_eq!(
            Problem::new(d, g.view(), [f32::NAN, 1.0, 0.0, 0.0], ok_goal, p).err(),
            Some(Error::NonFiniteState(0))
        );
        assert_eq!(
            Problem::new(
                d,
                g.view(),
                [1.0, 1.0, 0.0, 0.0],
                ok_goal,
                Propagator {
                    tau: 0.0,
                    substeps: 1
                }
            )
            .err(),
            Some(Error::InvalidSetting("tau"))
        );
        let t = Trailer::default();
        let pt = Problem::new(
            t,
            g.view(),
            [1.0, 1.0, 0.0, 0.0, 0.0],
            GoalRegion::new([3.0, 3.0, 0.0, 0.0, 0.0]),
            p,
        )
        .unwrap();
        let bad = RrtSettings {
            propagation: Propagation {
                min_steps: 0,
                ..Propagation::default()
            },
            seed: 0,
        };
        assert!(Rrt::<_, 5, 2, 16>::new(pt, bad).is_err());
        let q = Quadrotor::default();
        let mut s = [0.0; 12];
        s[2] = 6.0;
        assert_eq!(
            Problem::new(q, g.view(), s, GoalRegion::new([0.0; 12]), p).err(),
            Some(Error::OutOfBounds(2))
        );
    }
}
