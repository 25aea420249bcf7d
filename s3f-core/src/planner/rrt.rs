//! Kinodynamic RRT (LaValle and Kuffner 2001): sample a state, take the
//! nearest node by the metric, propagate a random control for a random
//! number of steps, keep the edge if it is valid.

use super::{
    offer_goal, visit_edges, EdgeVisitor, Planner, Problem, PropNode, Propagation, Stats, Step,
};
use crate::rng::Rng;
use crate::robot::Dynamics;
use crate::space::distance_sq;
use crate::spatial::SpatialIndex;
use crate::tree::{NodeId, Tree};
use crate::verify::{Path, MAX_LEGS};
use crate::Error;

/// RRT settings.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct RrtSettings {
    /// Random propagation.
    pub propagation: Propagation,
    /// Seed of the planner's random numbers.
    pub seed: u64,
}

/// Kinodynamic RRT over a tree of at most `CAP` nodes.
pub struct Rrt<'a, D, const NX: usize, const NU: usize, const CAP: usize> {
    problem: Problem<'a, D, NX, NU>,
    settings: RrtSettings,
    tree: Tree<PropNode<NX, NU>, CAP>,
    index: SpatialIndex<CAP>,
    rng: Rng,
    best: Option<Path<NX, NU, MAX_LEGS>>,
    stats: Stats,
}

impl<'a, D: Dynamics<NX, NU>, const NX: usize, const NU: usize, const CAP: usize>
    Rrt<'a, D, NX, NU, CAP>
{
    /// A planner rooted at the problem's start.
    pub fn new(problem: Problem<'a, D, NX, NU>, settings: RrtSettings) -> Result<Self, Error> {
        settings.propagation.validate()?;
        let mut tree = Tree::new();
        let root = tree
            .set_root(PropNode {
                state: problem.start,
                cost: 0.0,
                u: [0.0; NU],
                steps: 0,
                active: true,
            })
            .map_err(|_| Error::CapacityExceeded("tree"))?;
        let mut index = SpatialIndex::new();
        index.insert(root.0, problem.start[0], problem.start[1]);
        let mut s = Self {
            problem,
            settings,
            tree,
            index,
            rng: Rng::new(settings.seed),
            best: None,
            stats: Stats {
                capacity: CAP,
                nodes: 1,
                ..Stats::default()
            },
        };
        if problem.goal.contains::<D, NU>(&problem.start) {
            s.best = Some(Path::new(problem.start, problem.prop.tau));
        }
        Ok(s)
    }

    /// The tree, for inspection and plots.
    pub fn tree(&self) -> &Tree<PropNode<NX, NU>, CAP> {
        &self.tree
    }

    fn nearest(&self, x: &[f32; NX]) -> NodeId {
        let w = self.problem.robot.metric_weights();
        let lb = w[0].min(w[1]);
        let tree = &self.tree;
        let robot = &self.problem.robot;
        self.index
            .nearest(x[0], x[1], lb, |id| {
                tree.get(NodeId(id))
                    .map_or(f32::INFINITY, |n| distance_sq(robot, &n.state, x))
            })
            .map_or(NodeId(0), |(_, id)| NodeId(id))
    }
}

impl<D: Dynamics<NX, NU>, const NX: usize, const NU: usize, const CAP: usize> Planner<NX, NU>
    for Rrt<'_, D, NX, NU, CAP>
{
    fn step(&mut self, iterations: u32) -> Step {
        let mut result = Step::Searching;
        let p = self.problem;
        let prop = self.settings.propagation;
        for _ in 0..iterations {
            if self.tree.is_full() {
                self.stats.full_events += 1;
                if result == Step::Searching {
                    result = Step::TreeFull;
                }
                // A full RRT cannot grow: the remaining budget is moot.
                break;
            }
            self.stats.iterations += 1;
            let target = prop.target(&p, &mut self.rng);
            let near = self.nearest(&target);
            let Some(from) = self.tree.get(near).copied() else {
                continue;
            };
            let Some((u, steps, end)) = prop.extend(&p, &mut self.rng, &from.state, &target) else {
                continue;
            };
            let cost = from.cost + steps as f32 * p.prop.tau;
            let node = PropNode {
                state: end,
                cost,
                u,
                steps,
                active: true,
            };
            let Ok(id) = self.tree.insert(near, node) else {
                continue;
            };
            self.index.insert(id.0, end[0], end[1]);
            if let Some(cost) = offer_goal(&p, &self.tree, id, &mut self.best) {
                result = Step::Improved { cost };
            }
        }
        self.stats.nodes = self.tree.len();
        result
    }

    fn best(&self) -> Option<&Path<NX, NU, MAX_LEGS>> {
        self.best.as_ref()
    }

    fn stats(&self) -> Stats {
        self.stats
    }

    fn for_each_edge(&self, f: &mut EdgeVisitor<'_, NX, NU>) {
        visit_edges(&self.tree, f)
    }
}
