//! Stable Sparse RRT (Li, Littlefield and Bekris, "Asymptotically optimal
//! sampling-based kinodynamic planning", IJRR 2016).
//!
//! Each iteration selects, among active nodes within `selection_radius`
//! (delta_BN) of a random sample, the one of least cost (the nearest active
//! node if none is that close), propagates a random control from it, and
//! keeps the new node only if it is the cheapest near its witness (the
//! witness set is a `pruning_radius` (delta_s) net of the states reached).
//! The witness' previous representative becomes inactive, and inactive
//! leaves are removed, walking up the tree, so storage is returned: unlike
//! OMPL's control SST (1.5.2 and later, whose line marking a node inactive
//! sits in a loop that only runs for nodes already inactive), dominated
//! nodes really are retired.

use super::{
    offer_goal, visit_edges, EdgeVisitor, Planner, Problem, PropNode, Propagation, Stats, Step,
};
use crate::rng::Rng;
use crate::robot::Dynamics;
use crate::space::distance_sq;
use crate::spatial::SpatialIndex;
use crate::tree::{NodeId, Tree};
use crate::verify::{Path, MAX_LEGS};
use crate::{Error, Real};

/// SST settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SstSettings {
    /// Random propagation.
    pub propagation: Propagation,
    /// delta_BN: radius (state metric) of the best-near selection. Larger
    /// favours cheap nodes over nearby ones.
    pub selection_radius: Real,
    /// delta_s: radius of the witness net. Larger prunes harder and keeps
    /// the tree sparser; smaller approaches plain RRT.
    pub pruning_radius: Real,
    /// Seed of the planner's random numbers.
    pub seed: u64,
}

impl Default for SstSettings {
    fn default() -> Self {
        Self {
            propagation: Propagation::default(),
            selection_radius: 0.5,
            pruning_radius: 0.2,
            seed: 0,
        }
    }
}

impl SstSettings {
    /// Refuse non-positive radii and bad propagation settings.
    pub fn validate(&self) -> Result<(), Error> {
        self.propagation.validate()?;
        if !(self.selection_radius.is_finite() && self.selection_radius > 0.0) {
            return Err(Error::InvalidSetting("selection_radius"));
        }
        if !(self.pruning_radius.is_finite() && self.pruning_radius > 0.0) {
            return Err(Error::InvalidSetting("pruning_radius"));
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug)]
struct Witness<const NX: usize> {
    state: [Real; NX],
    rep: Option<NodeId>,
}

/// SST over a tree of at most `CAP` nodes and `W` witnesses.
pub struct Sst<'a, D, const NX: usize, const NU: usize, const CAP: usize, const W: usize> {
    problem: Problem<'a, D, NX, NU>,
    settings: SstSettings,
    tree: Tree<PropNode<NX, NU>, CAP>,
    witnesses: heapless::Vec<Witness<NX>, W>,
    active_index: SpatialIndex<CAP>,
    witness_index: SpatialIndex<W>,
    rng: Rng,
    best: Option<Path<NX, NU, MAX_LEGS>>,
    stats: Stats,
    pruned: u64,
    inserted: u64,
}

impl<
        'a,
        D: Dynamics<NX, NU>,
        const NX: usize,
        const NU: usize,
        const CAP: usize,
        const W: usize,
    > Sst<'a, D, NX, NU, CAP, W>
{
    /// A planner rooted at the problem's start.
    pub fn new(problem: Problem<'a, D, NX, NU>, settings: SstSettings) -> Result<Self, Error> {
        settings.validate()?;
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
        let mut witnesses = heapless::Vec::new();
        witnesses
            .push(Witness {
                state: problem.start,
                rep: Some(root),
            })
            .map_err(|_| Error::CapacityExceeded("witnesses"))?;
        let mut active_index = SpatialIndex::new();
        active_index.insert(root.0, problem.start[0], problem.start[1]);
        let mut witness_index = SpatialIndex::new();
        witness_index.insert(0, problem.start[0], problem.start[1]);
        let best = problem
            .goal
            .contains::<D, NU>(&problem.start)
            .then(|| Path::new(problem.start, problem.prop.tau));
        Ok(Self {
            problem,
            settings,
            tree,
            witnesses,
            active_index,
            witness_index,
            rng: Rng::new(settings.seed),
            best,
            stats: Stats {
                capacity: CAP,
                nodes: 1,
                ..Stats::default()
            },
            pruned: 0,
            inserted: 0,
        })
    }

    /// The tree, for inspection and plots.
    pub fn tree(&self) -> &Tree<PropNode<NX, NU>, CAP> {
        &self.tree
    }

    /// Number of witnesses.
    pub fn witness_count(&self) -> usize {
        self.witnesses.len()
    }

    /// Each witness' representative node, if it has one.
    pub fn witness_reps(&self) -> impl Iterator<Item = Option<NodeId>> + '_ {
        self.witnesses.iter().map(|w| w.rep)
    }

    /// Nodes inserted so far (the root excluded).
    pub fn inserted(&self) -> u64 {
        self.inserted
    }

    /// Nodes retired by pruning so far.
    pub fn pruned(&self) -> u64 {
        self.pruned
    }

    fn lb(&self) -> Real {
        let w = self.problem.robot.metric_weights();
        w[0].min(w[1])
    }

    fn best_near(&self, x: &[Real; NX]) -> Option<NodeId> {
        let r = self.settings.selection_radius;
        let (tree, robot, lb) = (&self.tree, &self.problem.robot, self.lb());
        let mut best_cost: Option<(Real, NodeId)> = None;
        self.active_index.for_each_near(x[0], x[1], r, lb, |id| {
            if let Some(n) = tree.get(NodeId(id)) {
                if distance_sq(robot, &n.state, x) <= r * r
                    && best_cost.is_none_or(|(c, _)| n.cost < c)
                {
                    best_cost = Some((n.cost, NodeId(id)));
                }
            }
        });
        best_cost.map(|(_, id)| id).or_else(|| {
            self.active_index
                .nearest(x[0], x[1], lb, |id| {
                    tree.get(NodeId(id))
                        .map_or(Real::INFINITY, |n| distance_sq(robot, &n.state, x))
                })
                .map(|(_, id)| NodeId(id))
        })
    }

    fn nearest_witness(&self, x: &[Real; NX]) -> Option<(Real, usize)> {
        let (ws, robot) = (&self.witnesses, &self.problem.robot);
        self.witness_index
            .nearest(x[0], x[1], self.lb(), |i| {
                ws.get(i as usize)
                    .map_or(Real::INFINITY, |w| distance_sq(robot, &w.state, x))
            })
            .map(|(d, i)| (d, i as usize))
    }

    /// Retire `old` and remove inactive leaves upward from it.
    fn retire(&mut self, old: NodeId) {
        if let Some(n) = self.tree.get_mut(old) {
            n.active = false;
        }
        self.active_index.remove(old.0);
        let mut n = old;
        while self.tree.is_leaf(n) && self.tree.get(n).is_some_and(|d| !d.active) {
            let parent = self.tree.parent(n);
            if !self.tree.remove_leaf(n) {
                break;
            }
            self.pruned += 1;
            match parent {
                Some(p) => n = p,
                None => break,
            }
        }
    }
}

impl<D: Dynamics<NX, NU>, const NX: usize, const NU: usize, const CAP: usize, const W: usize>
    Planner<NX, NU> for Sst<'_, D, NX, NU, CAP, W>
{
    fn step(&mut self, iterations: u32) -> Step {
        let mut result = Step::Searching;
        let p = self.problem;
        let prop = self.settings.propagation;
        let ds2 = self.settings.pruning_radius * self.settings.pruning_radius;
        for _ in 0..iterations {
            self.stats.iterations += 1;
            let target = prop.target(&p, &mut self.rng);
            let Some(near) = self.best_near(&target) else {
                continue;
            };
            let Some(from) = self.tree.get(near).copied() else {
                continue;
            };
            let Some((u, steps, end)) = prop.extend(&p, &mut self.rng, &from.state, &target) else {
                continue;
            };
            let cost = from.cost + steps as Real * p.prop.tau;
            // Locally best: the cheapest node near its witness.
            let w = match self.nearest_witness(&end) {
                Some((d, i)) if d <= ds2 => i,
                nearest => {
                    let fresh = Witness {
                        state: end,
                        rep: None,
                    };
                    match self.witnesses.push(fresh) {
                        Ok(()) => {
                            let i = self.witnesses.len() - 1;
                            self.witness_index.insert(i as u16, end[0], end[1]);
                            i
                        }
                        // A full witness set degrades to the nearest witness.
                        Err(_) => match nearest {
                            Some((_, i)) => i,
                            None => continue,
                        },
                    }
                }
            };
            let old = self.witnesses[w].rep;
            if let Some(rep) = old.and_then(|r| self.tree.get(r)) {
                if rep.cost <= cost {
                    continue;
                }
            }
            let node = PropNode {
                state: end,
                cost,
                u,
                steps,
                active: true,
            };
            let id = match self.tree.insert(near, node) {
                Ok(id) => id,
                Err(_) => {
                    self.stats.full_events += 1;
                    if result == Step::Searching {
                        result = Step::TreeFull;
                    }
                    continue;
                }
            };
            self.inserted += 1;
            self.witnesses[w].rep = Some(id);
            self.active_index.insert(id.0, end[0], end[1]);
            if let Some(old) = old {
                self.retire(old);
            }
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
