//! RRT* with a steering function, in the form of the paper's Figure "S3F-RRT*
//! Algorithm": no nearest-node extension (as in Kinodynamic RRT*, Webb and
//! Berg 2013); a sample is connected from the cheapest near node whose
//! steered trajectory is collision-free and ends within `r_error` of it;
//! then near nodes are rewired through the new one, and every rewired node's
//! subtree is re-propagated along its stored controls (PropagateRewiring),
//! dropping the branches that now collide.
//!
//! The steering function is a trait ([`Steer`]): S3F's learned policy
//! onboard, the collocation solver on the host (NLP-RRT*). Steering only
//! proposes controls; the planner integrates them itself, so every edge is
//! exactly what the dynamics do under those controls.
//!
//! Edges live in an [`EdgeStore`]: by default their control segments
//! ([`SegmentPool`]); on a chip, what regenerates them ([`RegenPool`]),
//! steered again whenever the planner needs the controls. Over a
//! deterministic steering function both grow the same tree. The large
//! buffers (two edges' controls, the best path and its candidate) are
//! fields, not locals, so that the planner's stack stays small and a
//! firmware can place all of it in a static.

use super::{EdgeVisitor, Planner, Problem, Stats, Step};
use crate::collision::{propagate_checked, state_valid};
#[cfg(doc)]
use crate::edge::RegenPool;
use crate::edge::{
    Controls, EdgeHandle, EdgeStore, Segment, SegmentPool, Steer, MAX_EDGE_SEGMENTS, NO_EDGE,
};
use crate::rng::Rng;
use crate::robot::{DimKind, Dynamics, Frame, Slack};
use crate::space::{distance, distance_sq};
use crate::spatial::SpatialIndex;
use crate::tree::{NodeId, Tree};
use crate::verify::{Leg, Path, MAX_LEGS};
use crate::{Error, Real};
use core::borrow::BorrowMut;

/// How NearTo orders the candidates it steers from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Near {
    /// By the state metric, closest first (how this project read the
    /// paper's NearTo before a time estimate existed).
    Metric,
    /// By cost-to-come plus the steering's estimated time to the sample
    /// ([`Steer::time_to`], the model's learned cost-to-go); a candidate it
    /// calls unreachable is not steered from. The paper's "near": the time
    /// of the optimal trajectory. A steering function without an estimate
    /// keeps the metric's order: ordered by the admissible
    /// [`Dynamics::min_time_bound`] instead, 10 problems per robot failed
    /// 17 of 30 against the metric's 14.
    Time,
}

/// Which near nodes NearFrom steers to for rewiring.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum NearFrom {
    /// Every node the index returns (the paper).
    All,
    /// Only nodes the admissible bound says could get cheaper through the
    /// new node: exact, it skips only steers that could never rewire.
    Bound,
    /// Only nodes the steering's time estimate says could get cheaper (the
    /// bound where it has none): a heuristic, it may skip a rewire.
    Estimate,
}

/// Settings of the steering RRT*.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RrtStarSettings {
    /// Candidates are nodes within this metric distance of the sample...
    pub near_radius: Real,
    /// ...at most this many, the closest first.
    pub max_near: usize,
    /// How NearTo orders the candidates.
    pub near: Near,
    /// NearTo steers from at most this many candidates, the first in its
    /// order; a candidate whose cost-to-come plus the admissible bound to
    /// the sample cannot beat an arrival already found is skipped (exact).
    pub steer_from: usize,
    /// Which near nodes NearFrom tries to rewire.
    pub near_from: NearFrom,
    /// Informed pruning once a solution exists: skip samples whose bound
    /// from the start plus bound to the goal reaches the best cost, and
    /// candidates whose cost-to-come plus bound to the goal does (both
    /// admissible: a state on a cheaper path is never skipped).
    pub prune: bool,
    /// The longest edge one steer call makes, in seconds (the rollout's
    /// step cap times tau; infinity: none known). A target the admissible
    /// bound puts farther is not steered to for an arrival or a rewire (no
    /// edge could arrive; exact); with `extend_partial` a sample is steered
    /// toward at any distance.
    pub steer_horizon: Real,
    /// Steer each new node to the goal when its estimated time there is
    /// within `steer_horizon`.
    pub connect_goal: bool,
    /// A steered trajectory must end within this metric distance of its target.
    pub r_error: Real,
    /// Probability of sampling the goal state.
    pub goal_bias: Real,
    /// Seed of the sampler.
    pub seed: u64,
    /// When no candidate arrives within `r_error` and this many iterations
    /// in a row added no node, keep the collision-free edge that got
    /// closest to the sample (if closer than its parent was): an RRT-style
    /// extension, toward samples at any distance (`None`: never). Not in
    /// the paper's algorithm: a learned steer lands within `r_error` of a
    /// random target on about one call in ten, so growing only by arrivals
    /// the tree stalls in cramped places. `Some(0)`, every iteration, by
    /// default: on 20 problems per robot (10 s) the car failed 1 against
    /// `Some(20)`'s 3, the trailer 10 against 14 (docs/planning.md,
    /// 2026-12-21). A robot that flies keeps `Some(20)`
    /// ([`RrtStarSettings::for_robot`]).
    pub partial_after: Option<u32>,
    /// Once a solution exists, every this many iterations try to shortcut
    /// the best path ([`SteerRrtStar::shortcut`]): re-parent one of its
    /// nodes, picked at random, under an earlier node of the path or a
    /// node near it, when a steer call arrives there more cheaply and the
    /// rest of the path still re-integrates into the goal (0: never).
    pub shortcut_every: u32,
    /// Once a solution exists, every this many iterations try to move a
    /// waypoint of the best path ([`SteerRrtStar::smooth`]): replace one
    /// of its nodes by a state drawn near it when the two steers through
    /// that state are cheaper and the rest of the path still re-integrates
    /// into the goal (0: never).
    pub smooth_every: u32,
    /// How far a moved waypoint is drawn from the one it replaces: a normal
    /// of this metric distance over the metric's weight in each dimension.
    pub smooth_sigma: Real,
}

impl Default for RrtStarSettings {
    fn default() -> Self {
        Self {
            near_radius: 3.0,
            max_near: 8,
            // Measured with the shipped models' learned cost-to-go on 10
            // problems per robot (`s3f bench`, 10 s; quadrotor 20 s): time
            // and estimate failed 6 of 30 against the metric and the bound's
            // 10, with cheaper paths (docs/planning.md).
            near: Near::Time,
            // 2 of 1, 2, 3 with partial extensions (20 problems per robot,
            // 10 s): the car 1 failure with each, best cost 0.59 / 0.68 /
            // 0.92 of SST's; the trailer 11 / 7 / 10 failures.
            steer_from: 2,
            near_from: NearFrom::Estimate,
            prune: true,
            steer_horizon: 4.0,
            connect_goal: true,
            r_error: 0.25,
            goal_bias: 0.05,
            seed: 0,
            partial_after: Some(0),
            // A robot that tows a trailer shortcuts and moves waypoints
            // ([`Self::for_robot`]).
            shortcut_every: 0,
            smooth_every: 0,
            smooth_sigma: 0.5,
        }
    }
}

impl RrtStarSettings {
    /// The defaults for robot `D`: [`Default`]'s for a ground robot; for
    /// one that flies (a spatial [`Frame`](crate::robot::Frame), the
    /// quadrotor) a partial extension only after 20 iterations without a
    /// node and steering from the best 3 candidates, the search before
    /// 2026-12-21: on 10 problems (20 s) it failed 1 in each of three runs,
    /// while partial extensions every iteration failed 1, 3 and 3 (steering
    /// from 3: 2) and steering from 2 failed 3 (docs/planning.md). A robot
    /// that tows a trailer also tries a best-path shortcut every iteration
    /// once it has a solution: on 20 BARN trailer problems (seed 4343, 10 s)
    /// best cost over SST's 0.835 without, 0.806 with, and on the
    /// evaluation's 25 (seed 2112) 0.89 -> 0.87; the car's paths came out
    /// no cheaper (0.993 and 1.010 of before's on its two evaluation sets)
    /// for a fifth fewer iterations, so it does not (docs/planning.md,
    /// 2026-12-22). The trailer also moves a best-path waypoint every
    /// iteration ([`RrtStarSettings::smooth_every`]): on the same 20 BARN
    /// problems best cost over SST's 0.806 -> 0.708 (docs/planning.md,
    /// 2026-12-22, waypoint moves); the car does not (its
    /// firmware mission was measured without it).
    pub fn for_robot<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>() -> Self {
        match D::FRAME {
            Some(f) if f.height().is_some() => Self {
                partial_after: Some(20),
                steer_from: 3,
                ..Self::default()
            },
            Some(Frame::Planar {
                trailer: Some(_), ..
            }) => Self {
                shortcut_every: 1,
                smooth_every: 1,
                ..Self::default()
            },
            _ => Self::default(),
        }
    }

    /// The paper's planner: metric NearTo steering from every candidate,
    /// NearFrom over every near node, no pruning, no goal connection, no
    /// shortcuts.
    pub fn paper() -> Self {
        Self {
            near: Near::Metric,
            steer_from: MAX_NEAR,
            near_from: NearFrom::All,
            prune: false,
            steer_horizon: Real::INFINITY,
            connect_goal: false,
            shortcut_every: 0,
            smooth_every: 0,
            ..Self::default()
        }
    }

    /// Refuse radii that are not positive, biases outside [0, 1], candidate
    /// counts outside 1..=[`MAX_NEAR`] and negative horizons.
    pub fn validate(&self) -> Result<(), Error> {
        if !(self.near_radius.is_finite() && self.near_radius > 0.0) {
            return Err(Error::InvalidSetting("near_radius"));
        }
        if !(self.r_error.is_finite() && self.r_error > 0.0) {
            return Err(Error::InvalidSetting("r_error"));
        }
        if self.max_near == 0 || self.max_near > MAX_NEAR {
            return Err(Error::InvalidSetting("max_near"));
        }
        if !(0.0..=1.0).contains(&self.goal_bias) {
            return Err(Error::InvalidSetting("goal_bias"));
        }
        if self.steer_from == 0 || self.steer_from > MAX_NEAR {
            return Err(Error::InvalidSetting("steer_from"));
        }
        if self.steer_horizon.is_nan() || self.steer_horizon <= 0.0 {
            return Err(Error::InvalidSetting("steer_horizon"));
        }
        if !(self.smooth_sigma.is_finite() && self.smooth_sigma > 0.0) {
            return Err(Error::InvalidSetting("smooth_sigma"));
        }
        Ok(())
    }
}

/// Upper bound of `max_near`.
pub const MAX_NEAR: usize = 32;

/// Most NearTo candidates steered in one batch ([`Steer::steer_batch`]).
const MAX_STEER_BATCH: usize = 8;

/// Most best-path nodes a shortcut looks at (the goal's end of a longer path).
const MAX_SHORTCUT_CHAIN: usize = 128;

/// Slots of the table of shortcut steers already made (a steer between the
/// same two nodes is not repeated while its slot holds it).
const SHORTCUT_TRIED: usize = 256;

/// Where a run's iterations and steer calls went: what explains a search
/// that stalls (samples pruned or out of reach, steers that miss
/// `r_error`, edges that collide) without a debugger.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SearchCounts {
    /// Samples skipped by informed pruning.
    pub samples_pruned: u64,
    /// Iterations whose candidates were all pruned or beyond the horizon
    /// (no steer call toward the sample).
    pub unreachable_samples: u64,
    /// NearTo steer calls (toward a sample).
    pub steers_to: u64,
    /// ...that returned no edge.
    pub steers_empty: u64,
    /// ...whose edge collided when re-integrated.
    pub collided: u64,
    /// ...that ended within `r_error` of the sample.
    pub arrived: u64,
    /// Iterations that added a node by a partial extension (a miss).
    pub partial_nodes: u64,
    /// Iterations that added a node by an arrival.
    pub arrival_nodes: u64,
    /// Rewiring steer calls (the rewires they made: [`SteerRrtStar::rewired`]).
    pub rewire_steers: u64,
    /// Goal-connection steer calls.
    pub goal_steers: u64,
    /// Goal connections that ended in the goal region.
    pub goal_arrivals: u64,
    /// Nodes in the goal cheaper than the best solution whose path could
    /// not be kept (longer than a path holds, or refused by verification).
    pub goals_lost: u64,
    /// Shortcut steer calls (toward a node of the best path, or the goal).
    pub shortcut_steers: u64,
    /// Best-path nodes re-parented by a shortcut.
    pub shortcuts: u64,
    /// Shortcut calls that steered nothing (no candidate left: every one
    /// dearer by the bounds or the estimate, beyond the horizon, or steered
    /// before).
    pub shortcut_idle: u64,
    /// Shortcut steers that returned no edge.
    pub shortcut_empty: u64,
    /// ...whose edge was not cheaper than the node's cost.
    pub shortcut_dearer: u64,
    /// ...whose edge collided when re-integrated.
    pub shortcut_collided: u64,
    /// ...that ended beyond `r_error` of the node (or outside the goal region).
    pub shortcut_missed: u64,
    /// ...that arrived, but the rest of the path did not re-integrate into
    /// the goal region collision-free.
    pub shortcut_tail: u64,
    /// Waypoint moves tried ([`SteerRrtStar::smooth`]) that steered.
    pub smooth_steers: u64,
    /// Waypoint moves kept.
    pub smooths: u64,
}

/// Node payload: state, cost from the root, and the incoming edge's
/// handle in the planner's [`EdgeStore`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StarNode<const NX: usize> {
    /// State at the node.
    pub state: [Real; NX],
    /// Duration from the root, seconds.
    pub cost: Real,
    /// The incoming edge in the store (`u32::MAX`: none, the root).
    pub head: EdgeHandle,
}

/// The planner's large state: the tree, its edges, the spatial index, the
/// best path, and two edges' controls. Its own type so a
/// firmware can place it in a static initialised at compile time
/// ([`StarMemory::with_edges`] is `const`) and lend it to the planner
/// ([`SteerRrtStar::with_memory`]): nothing of this size is ever built on
/// the stack.
pub struct StarMemory<
    const NX: usize,
    const NU: usize,
    const CAP: usize,
    E,
    const LEGS: usize = MAX_LEGS,
    const SEG: usize = MAX_EDGE_SEGMENTS,
> {
    tree: Tree<StarNode<NX>, CAP>,
    edges: E,
    index: SpatialIndex<CAP>,
    /// The best solution, when `has_best`: the path to `best_node` (as it
    /// was extracted). A candidate is extracted in its place (one path of
    /// memory, not two: 34.8 KB for the quadrotor); one that does not come
    /// out (more legs than a path holds, or refused by the verifier) has
    /// the previous best node's path extracted again.
    best: Path<NX, NU, LEGS>,
    has_best: bool,
    best_node: NodeId,
    /// Controls of the edge being steered (or regenerated), at most `SEG`
    /// segments: the steering's cap on a call (80 steps onboard, where
    /// 512-segment buffers took 20.5 KB for the quadrotor).
    ctl: Controls<NU, SEG>,
    /// Controls of the best candidate edge of an iteration.
    keep: Controls<NU, SEG>,
    /// Shortcut steers made, `from << 16 | to` (node ids), by hash slot
    /// (`u32::MAX`: empty).
    tried: [u32; SHORTCUT_TRIED],
}

impl<
        const NX: usize,
        const NU: usize,
        const CAP: usize,
        E,
        const LEGS: usize,
        const SEG: usize,
    > StarMemory<NX, NU, CAP, E, LEGS, SEG>
{
    /// Empty memory over an empty edge store.
    pub const fn with_edges(edges: E) -> Self {
        // A placeholder: `SteerRrtStar::with_memory` sets start and tau.
        const fn empty<const NX: usize, const NU: usize, const L: usize>() -> Path<NX, NU, L> {
            Path {
                start: [0.0; NX],
                legs: heapless::Vec::new(),
                tau: 0.0,
            }
        }
        Self {
            tree: Tree::new(),
            edges,
            index: SpatialIndex::new(),
            best: empty(),
            has_best: false,
            best_node: NodeId(0),
            ctl: Controls::new(),
            keep: Controls::new(),
            tried: [u32::MAX; SHORTCUT_TRIED],
        }
    }

    /// The steered edge's controls (`ctl`) kept as the candidate's (`keep`).
    fn keep_ctl(&mut self) {
        self.keep.clear();
        // Cannot fail: both hold SEG.
        let _ = self.keep.extend_from_slice(&self.ctl);
    }

    /// The kept controls (`keep`) back into `ctl`.
    fn restore_ctl(&mut self) {
        self.ctl.clear();
        // Cannot fail: both hold SEG.
        let _ = self.ctl.extend_from_slice(&self.keep);
    }
}

impl<
        const NX: usize,
        const NU: usize,
        const CAP: usize,
        E: EdgeStore<NX, NU>,
        const LEGS: usize,
        const SEG: usize,
    > Default for StarMemory<NX, NU, CAP, E, LEGS, SEG>
{
    fn default() -> Self {
        Self::with_edges(E::empty())
    }
}

/// RRT* with steering over `CAP` nodes, keeping its edges in `E` (by
/// default `POOL` control segments, [`SegmentPool`]) and its large state in
/// `M`: owned by default, or a [`StarMemory`] borrowed from a static.
pub struct SteerRrtStar<
    'a,
    D,
    S,
    const NX: usize,
    const NU: usize,
    const CAP: usize,
    const POOL: usize,
    E = SegmentPool<NU, POOL>,
    M = StarMemory<NX, NU, CAP, E>,
    const LEGS: usize = MAX_LEGS,
    const SEG: usize = MAX_EDGE_SEGMENTS,
> {
    problem: Problem<'a, D, NX, NU>,
    steer: S,
    settings: RrtStarSettings,
    mem: M,
    rng: Rng,
    stats: Stats,
    steer_calls: u64,
    rewired: u64,
    counts: SearchCounts,
    /// Iterations in a row without a new node.
    stalled: u32,
    _edges: core::marker::PhantomData<E>,
}

/// Integrate controls from `x` with every sub-step checked.
fn integrate<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    p: &Problem<'_, D, NX, NU>,
    x: &[Real; NX],
    segs: impl Iterator<Item = Segment<NU>>,
) -> Option<[Real; NX]> {
    let mut s = *x;
    for seg in segs {
        s = propagate_checked(&p.robot, &p.map, &p.prop, &s, &seg.u, seg.steps as u32).ok()?;
    }
    Some(s)
}

/// The best candidate of an iteration (its controls are the planner's `keep`).
#[derive(Clone, Copy)]
struct Kept<const NX: usize> {
    cost: Real,
    parent: NodeId,
    end: [Real; NX],
    /// Distance to the target of a miss (`None`: it arrived within `r_error`).
    miss: Option<Real>,
}

impl<
        'a,
        D,
        S,
        const NX: usize,
        const NU: usize,
        const CAP: usize,
        const POOL: usize,
        E,
        const LEGS: usize,
        const SEG: usize,
    > SteerRrtStar<'a, D, S, NX, NU, CAP, POOL, E, StarMemory<NX, NU, CAP, E, LEGS, SEG>, LEGS, SEG>
where
    D: Dynamics<NX, NU>,
    S: Steer<NX, NU>,
    E: EdgeStore<NX, NU>,
{
    /// A planner rooted at the problem's start, owning its memory.
    pub fn new(
        problem: Problem<'a, D, NX, NU>,
        steer: S,
        settings: RrtStarSettings,
    ) -> Result<Self, Error> {
        Self::with_memory(problem, steer, settings, StarMemory::default())
    }
}

impl<
        'a,
        D,
        S,
        const NX: usize,
        const NU: usize,
        const CAP: usize,
        const POOL: usize,
        E,
        M,
        const LEGS: usize,
        const SEG: usize,
    > SteerRrtStar<'a, D, S, NX, NU, CAP, POOL, E, M, LEGS, SEG>
where
    D: Dynamics<NX, NU>,
    S: Steer<NX, NU>,
    E: EdgeStore<NX, NU>,
    M: BorrowMut<StarMemory<NX, NU, CAP, E, LEGS, SEG>>,
{
    /// A planner rooted at the problem's start in `memory` (cleared first):
    /// a firmware lends it a [`StarMemory`] from a static.
    pub fn with_memory(
        problem: Problem<'a, D, NX, NU>,
        steer: S,
        settings: RrtStarSettings,
        mut memory: M,
    ) -> Result<Self, Error> {
        settings.validate()?;
        let m = memory.borrow_mut();
        m.tree.clear();
        m.edges.clear();
        m.index.clear();
        m.ctl.clear();
        m.keep.clear();
        m.tried = [u32::MAX; SHORTCUT_TRIED];
        m.best.start = problem.start;
        m.best.tau = problem.prop.tau;
        m.best.legs.clear();
        let root = m
            .tree
            .set_root(StarNode {
                state: problem.start,
                cost: 0.0,
                head: NO_EDGE,
            })
            .map_err(|_| Error::CapacityExceeded("tree"))?;
        m.index.insert(root.0, problem.start[0], problem.start[1]);
        m.has_best = problem.goal.contains::<D, NU>(&problem.start);
        m.best_node = root;
        Ok(Self {
            problem,
            steer,
            settings,
            mem: memory,
            rng: Rng::new(settings.seed),
            stats: Stats {
                capacity: CAP,
                nodes: 1,
                ..Stats::default()
            },
            steer_calls: 0,
            rewired: 0,
            counts: SearchCounts::default(),
            stalled: 0,
            _edges: core::marker::PhantomData,
        })
    }

    fn m(&self) -> &StarMemory<NX, NU, CAP, E, LEGS, SEG> {
        self.mem.borrow()
    }

    fn mm(&mut self) -> &mut StarMemory<NX, NU, CAP, E, LEGS, SEG> {
        self.mem.borrow_mut()
    }

    /// The tree, for inspection and plots.
    pub fn tree(&self) -> &Tree<StarNode<NX>, CAP> {
        &self.m().tree
    }

    /// The edge store.
    pub fn edges(&self) -> &E {
        &self.m().edges
    }

    /// Steering calls so far (regenerating an edge is not one).
    pub fn steer_calls(&self) -> u64 {
        self.steer_calls
    }

    /// Where the iterations and steer calls went so far.
    pub fn counts(&self) -> SearchCounts {
        self.counts
    }

    /// Nodes moved by rewiring so far.
    pub fn rewired(&self) -> u64 {
        self.rewired
    }

    /// The steering function.
    pub fn steering(&self) -> &S {
        &self.steer
    }

    fn duration(&self, c: &[Segment<NU>]) -> Real {
        c.iter().map(|s| s.steps as Real).sum::<Real>() * self.problem.prop.tau
    }

    /// The controls of `edge` into `ctl` (copied or regenerated).
    fn load_edge(&mut self, edge: EdgeHandle) -> bool {
        let p = &self.problem;
        let m = self.mem.borrow_mut();
        let mut valid = |x: &[Real; NX]| state_valid(&p.robot, &p.map, x);
        m.edges
            .controls(edge, &mut self.steer, &mut valid, &mut m.ctl)
    }

    /// Up to `max_near` nodes within `near_radius` of `x`, closest first;
    /// with `fallback`, the nearest node when none is that close.
    fn near(&self, x: &[Real; NX], fallback: bool) -> heapless::Vec<(Real, NodeId), MAX_NEAR> {
        let r = self.settings.near_radius;
        let w = self.problem.robot.metric_weights();
        let mut out: heapless::Vec<(Real, NodeId), MAX_NEAR> = heapless::Vec::new();
        let k = self.settings.max_near;
        // The index skips the cells beyond what the list still takes: within
        // `r` until it holds `k`, then closer than its worst.
        self.m()
            .index
            .for_each_near_bounded(x[0], x[1], r, w[0].min(w[1]), |id| {
                'visit: {
                    let Some(n) = self.m().tree.get(NodeId(id)) else {
                        break 'visit;
                    };
                    let d = distance_sq(&self.problem.robot, &n.state, x);
                    if d > r * r {
                        break 'visit;
                    }
                    if out.len() == k {
                        match out.last() {
                            Some(&(worst, _)) if d < worst => {
                                out.pop();
                            }
                            _ => break 'visit,
                        }
                    }
                    let pos = out.iter().position(|&(e, _)| d < e).unwrap_or(out.len());
                    let _ = out.insert(pos, (d, NodeId(id)));
                }
                match out.last() {
                    Some(&(worst, _)) if out.len() == k => worst,
                    _ => r * r,
                }
            });
        if out.is_empty() && fallback {
            let (tree, robot) = (&self.m().tree, &self.problem.robot);
            if let Some((d, id)) = self.m().index.nearest(x[0], x[1], w[0].min(w[1]), |id| {
                tree.get(NodeId(id))
                    .map_or(Real::INFINITY, |n| distance_sq(robot, &n.state, x))
            }) {
                let _ = out.push((d, NodeId(id)));
            }
        }
        out
    }

    /// The cost of the best solution, if any.
    fn best_duration(&self) -> Option<Real> {
        let m = self.m();
        m.has_best.then(|| m.best.duration())
    }

    /// How far an arrival may end from its target: within `r_error` in the
    /// metric, so within `r_error` over the smallest weight in position
    /// and in each angle, at any speed.
    fn arrival_slack(&self) -> Slack {
        let w = self.problem.robot.metric_weights();
        let smallest = |f: fn(DimKind) -> bool| {
            (0..NX)
                .filter(|&i| f(D::KINDS[i]))
                .map(|i| w[i])
                .fold(Real::INFINITY, Real::min)
        };
        let r = self.settings.r_error;
        Slack {
            position: r / smallest(|k| k == DimKind::Position),
            angle: r / smallest(|k| matches!(k, DimKind::Angle { .. })),
            free_velocity: true,
        }
    }

    /// How far from the goal state an arrival in the goal region may end:
    /// the region's tolerances, at any speed.
    fn goal_slack(&self) -> Slack {
        let g = &self.problem.goal;
        Slack {
            position: g.tol.position,
            angle: g.tol.angle,
            free_velocity: true,
        }
    }

    /// The admissible bound from `x` into the goal region.
    fn bound_to_goal(&self, x: &[Real; NX]) -> Real {
        let g = &self.problem.goal;
        self.problem
            .robot
            .min_time_bound(x, &g.state, self.goal_slack())
    }

    /// What a best-path operation steers toward to re-reach the path's
    /// node `j` (counted from the goal end) at state `x`: the goal state
    /// with the goal's slack when that node is the path's end inside the
    /// goal region, else `x` with the arrival slack; and whether it is the
    /// goal.
    fn path_target(&self, j: usize, x: &[Real; NX]) -> ([Real; NX], Slack, bool) {
        let g = &self.problem.goal;
        if j == 0 && g.contains::<D, NU>(x) {
            (g.state, self.goal_slack(), true)
        } else {
            (*x, self.arrival_slack(), false)
        }
    }

    /// Whether `x_new` re-reaches a [`Self::path_target`]: inside the goal
    /// region for the goal, within `r_error` of `target` otherwise.
    fn reaches_target(&self, into_goal: bool, target: &[Real; NX], x_new: &[Real; NX]) -> bool {
        if into_goal {
            self.problem.goal.contains::<D, NU>(x_new)
        } else {
            distance(&self.problem.robot, x_new, target) < self.settings.r_error
        }
    }

    /// The steering's estimate from `a` to `b` where it has one, else the
    /// admissible bound within `slack`.
    fn estimate(&mut self, a: &[Real; NX], b: &[Real; NX], slack: Slack) -> Real {
        match self.steer.time_to(a, b) {
            Some(t) => t,
            None => self.problem.robot.min_time_bound(a, b, slack),
        }
    }

    /// Whether informed pruning skips the sample `x`: no path through it
    /// can beat the best solution, by the admissible bounds.
    fn outside_informed(&self, x: &[Real; NX]) -> bool {
        let Some(best) = self.best_duration().filter(|_| self.settings.prune) else {
            return false;
        };
        let p = &self.problem;
        p.robot.min_time_bound(&p.start, x, Slack::EXACT) + self.bound_to_goal(x) >= best
    }

    /// Steer from `node` to the goal when the estimate says one steer call
    /// may reach it, keeping the edge if it ends in the goal region.
    fn connect_goal(&mut self, node: NodeId, improved: &mut Option<Real>) {
        let p = self.problem;
        let Some(n) = self.m().tree.get(node).copied() else {
            return;
        };
        if p.goal.contains::<D, NU>(&n.state) {
            return;
        }
        let best = self.best_duration();
        if best.is_some_and(|b| n.cost + self.bound_to_goal(&n.state) >= b) {
            return;
        }
        let est = match self.steer.time_to(&n.state, &p.goal.state) {
            Some(t) => t,
            None => self.bound_to_goal(&n.state),
        };
        // A NaN estimate connects nothing.
        let within = est <= self.settings.steer_horizon;
        if !within {
            return;
        }
        self.counts.goal_steers += 1;
        if !self.steer_into_ctl(&n.state, &p.goal.state) {
            return;
        }
        let cost = n.cost + self.duration(&self.m().ctl);
        if best.is_some_and(|b| cost >= b) {
            return;
        }
        let Some(end) = integrate(&p, &n.state, self.m().ctl.iter().copied()) else {
            return;
        };
        if !p.goal.contains::<D, NU>(&end) {
            return;
        }
        self.counts.goal_arrivals += 1;
        self.mm().keep_ctl();
        match self.add_child(node, &n.state, &p.goal.state, end, cost) {
            Some(id) => {
                if let Some(c) = self.consider_goal(id) {
                    *improved = Some(c);
                }
            }
            None => self.stats.full_events += 1,
        }
    }

    /// Record `node` as the best solution if it is in the goal and cheaper.
    fn consider_goal(&mut self, node: NodeId) -> Option<Real> {
        let n = *self.m().tree.get(node)?;
        if !self.problem.goal.contains::<D, NU>(&n.state)
            || (self.m().has_best && n.cost >= self.m().best.duration())
        {
            return None;
        }
        let previous = self.m().has_best.then_some(self.m().best_node);
        if let Some(cost) = self.extract_verified(node) {
            return Some(cost);
        }
        self.counts.goals_lost += 1;
        // Rare (a path longer than `LEGS`): the previous best again,
        // if its node is still there and its path still comes out.
        if let Some(prev) = previous.filter(|&p| self.m().tree.contains(p)) {
            self.extract_verified(prev);
        }
        None
    }

    /// The path to `node` as the best, verified; its cost, or `None` (and
    /// no best) if it does not come out or the verifier refuses it.
    fn extract_verified(&mut self, node: NodeId) -> Option<Real> {
        self.mm().has_best = false;
        self.extract(node)?;
        let cost = self.problem.verify(&self.m().best).ok()?;
        let m = self.mm();
        (m.has_best, m.best_node) = (true, node);
        Some(cost)
    }

    /// The path from the root to `node` into `best`.
    fn extract(&mut self, node: NodeId) -> Option<()> {
        let root = self.m().tree.root()?;
        let start = self.m().tree.get(root)?.state;
        let tau = self.problem.prop.tau;
        let best = &mut self.mm().best;
        best.start = start;
        best.tau = tau;
        best.legs.clear();
        // Walk up collecting node ids, then replay the edges forward so the
        // recorded leg end states are exactly the integrated ones.
        let mut chain: heapless::Vec<NodeId, LEGS> = heapless::Vec::new();
        let mut n = node;
        while let Some(p) = self.m().tree.parent(n) {
            chain.push(n).ok()?;
            n = p;
        }
        let mut x = start;
        for id in chain.iter().rev() {
            let head = self.m().tree.get(*id)?.head;
            if !self.load_edge(head) {
                return None;
            }
            let p = &self.problem;
            let m = self.mem.borrow_mut();
            for seg in m.ctl.iter() {
                x = propagate_checked(&p.robot, &p.map, &p.prop, &x, &seg.u, seg.steps as u32)
                    .ok()?;
                m.best
                    .legs
                    .push(Leg {
                        u: seg.u,
                        steps: seg.steps,
                        end: x,
                    })
                    .ok()?;
            }
        }
        Some(())
    }

    fn remove_subtree(&mut self, id: NodeId) {
        let m = self.mem.borrow_mut();
        let (edges, index) = (&mut m.edges, &mut m.index);
        m.tree.remove_subtree(id, |nid, n| {
            edges.release(n.head);
            index.remove(nid.0);
        });
    }

    /// PropagateRewiring: `moved` has a new state and cost; re-integrate each
    /// descendant's stored controls from its parent's new state, deleting
    /// the subtrees that now collide. Every descendant is visited: a
    /// pre-order walk through the tree's own links (parents before their
    /// children), so no stack or child list can overflow and cut it short.
    fn propagate_rewiring(&mut self, moved: NodeId, improved: &mut Option<Real>) {
        let mut at = self.m().tree.first_child(moved);
        while let Some(kid) = at {
            let tree = &self.m().tree;
            let (Some(k), Some(pn)) = (
                tree.get(kid).copied(),
                tree.parent(kid).and_then(|p| tree.get(p)).copied(),
            ) else {
                // Unreachable: the walk only yields live non-root nodes.
                return;
            };
            let dur = self.m().edges.steps(k.head) as Real * self.problem.prop.tau;
            let end = if self.load_edge(k.head) {
                integrate(&self.problem, &pn.state, self.m().ctl.iter().copied())
            } else {
                None
            };
            match end {
                Some(end) => {
                    if let Some(n) = self.mm().tree.get_mut(kid) {
                        n.state = end;
                        n.cost = pn.cost + dur;
                    }
                    self.mm().index.insert(kid.0, end[0], end[1]);
                    if let Some(c) = self.consider_goal(kid) {
                        *improved = Some(c);
                    }
                    at = self.m().tree.next_in_subtree(kid, moved, true);
                }
                None => {
                    at = self.m().tree.next_in_subtree(kid, moved, false);
                    self.remove_subtree(kid);
                }
            }
        }
    }

    /// Steer from node state `from` toward `to` into `ctl` (both as the
    /// edge store keeps them, [`EdgeStore::key`], so that a stored edge
    /// regenerates exactly); `false` if no edge came out.
    fn steer_into_ctl(&mut self, from: &[Real; NX], to: &[Real; NX]) -> bool {
        let p = &self.problem;
        let ctl = &mut self.mem.borrow_mut().ctl;
        ctl.clear();
        self.steer_calls += 1;
        let mut valid = |x: &[Real; NX]| state_valid(&p.robot, &p.map, x);
        let (from, to) = (E::key(from), E::key(to));
        self.steer.steer_valid(&from, &to, ctl, &mut valid) && !ctl.is_empty()
    }

    /// Steer from each candidate's state toward `to` in one batch
    /// ([`Steer::steer_batch`], between the store's keys as
    /// [`Self::steer_into_ctl`] steers); `false` when the steering cannot
    /// (nothing steered: steer them one at a time).
    fn steer_batch(&mut self, cands: &[(NodeId, StarNode<NX>, Real)], to: &[Real; NX]) -> bool {
        let p = &self.problem;
        let mut queries: heapless::Vec<([Real; NX], [Real; NX]), MAX_STEER_BATCH> =
            heapless::Vec::new();
        for (_, n, _) in cands {
            if queries.push((E::key(&n.state), E::key(to))).is_err() {
                return false;
            }
        }
        let mut valid = |x: &[Real; NX]| state_valid(&p.robot, &p.map, x);
        let ok = self.steer.steer_batch(&queries, &mut valid);
        if ok {
            self.steer_calls += queries.len() as u64;
        }
        ok
    }

    /// The last batch's controls for its `i`-th query into `ctl`; `false`
    /// if none came out.
    fn take_into_ctl(&mut self, i: usize) -> bool {
        let ctl = &mut self.mem.borrow_mut().ctl;
        ctl.clear();
        self.steer.take_batch(i, ctl) && !ctl.is_empty()
    }

    fn iterate(&mut self, improved: &mut Option<Real>) -> bool {
        let p = self.problem;
        // SampleFree.
        let target = if self.rng.unit() < self.settings.goal_bias {
            p.goal.state
        } else {
            let mut x = p.robot.sample_state(&mut self.rng);
            let mut tries = 0;
            while (!state_valid(&p.robot, &p.map, &x) || self.outside_informed(&x)) && tries < 100 {
                x = p.robot.sample_state(&mut self.rng);
                tries += 1;
            }
            if self.outside_informed(&x) {
                self.counts.samples_pruned += 1;
                return true;
            }
            x
        };
        let arrive = self.arrival_slack();
        let best = self.best_duration();
        // NearTo: the candidates in the settings' order.
        let mut order: heapless::Vec<(Real, NodeId), MAX_NEAR> = heapless::Vec::new();
        for &(d, id) in self.near(&target, true).iter() {
            let Some(n) = self.m().tree.get(id).copied() else {
                continue;
            };
            if self.settings.prune
                && best.is_some_and(|b| n.cost + self.bound_to_goal(&n.state) >= b)
            {
                continue;
            }
            let key = match self.settings.near {
                Near::Metric => d,
                Near::Time => match self.steer.time_to(&n.state, &target) {
                    Some(t) => n.cost + t,
                    None => d,
                },
            };
            if key.is_finite() {
                // Cannot fail: at most MAX_NEAR candidates.
                let _ = order.push((key, id));
            }
        }
        if self.settings.near == Near::Time {
            order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        }
        // The cheapest arrival, else the closest miss; its controls in `keep`.
        let mut kept: Option<Kept<NX>> = None;
        let partial = self
            .settings
            .partial_after
            .is_some_and(|n| self.stalled >= n);
        let horizon = if partial {
            Real::INFINITY
        } else {
            self.settings.steer_horizon
        };
        // The candidates within the horizon, steered a batch at a time
        // where the steering can (the same controls as one call each).
        let mut cands: heapless::Vec<(NodeId, StarNode<NX>, Real), MAX_NEAR> = heapless::Vec::new();
        for &(_, id) in order.iter().take(self.settings.steer_from) {
            let Some(n) = self.m().tree.get(id).copied() else {
                continue;
            };
            let lb = p.robot.min_time_bound(&n.state, &target, arrive);
            if lb <= horizon {
                // Cannot fail: at most MAX_NEAR candidates.
                let _ = cands.push((id, n, lb));
            }
        }
        let width = self.steer.batch_capacity().clamp(1, MAX_STEER_BATCH);
        let mut steered = false;
        for chunk in cands.chunks(width) {
            let batched = chunk.len() > 1 && self.steer_batch(chunk, &target);
            for (j, &(id, n, lb)) in chunk.iter().enumerate() {
                // No arrival from here can beat the one kept (exact).
                if kept.is_some_and(|k| k.miss.is_none() && n.cost + lb >= k.cost) {
                    continue;
                }
                steered = true;
                self.counts.steers_to += 1;
                let got = if batched {
                    self.take_into_ctl(j)
                } else {
                    self.steer_into_ctl(&n.state, &target)
                };
                if !got {
                    self.counts.steers_empty += 1;
                    continue;
                }
                let c = n.cost + self.duration(&self.m().ctl);
                let arrived = kept.is_some_and(|k| k.miss.is_none());
                if arrived && kept.is_some_and(|k| c >= k.cost) {
                    continue;
                }
                let Some(end) = integrate(&p, &n.state, self.m().ctl.iter().copied()) else {
                    self.counts.collided += 1;
                    continue;
                };
                let d = distance(&p.robot, &end, &target);
                let take = if d < self.settings.r_error {
                    self.counts.arrived += 1;
                    Some(None)
                } else if partial
                    && !arrived
                    && d < distance(&p.robot, &n.state, &target)
                    && kept.and_then(|k| k.miss).is_none_or(|m| d < m)
                {
                    Some(Some(d))
                } else {
                    None
                };
                if let Some(miss) = take {
                    kept = Some(Kept {
                        cost: c,
                        parent: id,
                        end,
                        miss,
                    });
                    self.mm().keep_ctl();
                }
            }
        }
        if !steered {
            self.counts.unreachable_samples += 1;
        }
        let Some(Kept {
            cost,
            parent,
            end,
            miss,
        }) = kept
        else {
            self.stalled = self.stalled.saturating_add(1);
            return true;
        };
        self.stalled = 0;
        if miss.is_some() {
            self.counts.partial_nodes += 1;
        } else {
            self.counts.arrival_nodes += 1;
        }
        let from = match self.m().tree.get(parent) {
            Some(n) => n.state,
            None => return true,
        };
        let Some(new) = self.add_child(parent, &from, &target, end, cost) else {
            self.stats.full_events += 1;
            return false;
        };
        if let Some(c) = self.consider_goal(new) {
            *improved = Some(c);
        }
        // Rewire: try to reach each near node more cheaply through `new`.
        for &(_, id) in self.near(&end, false).iter() {
            if id == new || !self.m().tree.contains(id) || self.m().tree.root() == Some(id) {
                continue;
            }
            let Some(old) = self.m().tree.get(id).copied() else {
                continue;
            };
            let lb = p.robot.min_time_bound(&end, &old.state, arrive);
            let skip = lb > self.settings.steer_horizon
                || match self.settings.near_from {
                    NearFrom::All => false,
                    NearFrom::Bound => cost + lb >= old.cost,
                    NearFrom::Estimate => {
                        cost + self.estimate(&end, &old.state, arrive) >= old.cost
                    }
                };
            if skip {
                continue;
            }
            // Never rewire an ancestor of `new` under it.
            let mut a = Some(new);
            let mut is_ancestor = false;
            while let Some(x) = a {
                if x == id {
                    is_ancestor = true;
                    break;
                }
                a = self.m().tree.parent(x);
            }
            if is_ancestor {
                continue;
            }
            let Some(target) = self.m().tree.get(id).copied() else {
                continue;
            };
            self.counts.rewire_steers += 1;
            if !self.steer_into_ctl(&end, &target.state) {
                continue;
            }
            let c = cost + self.duration(&self.m().ctl);
            if c >= target.cost {
                continue;
            }
            let Some(x_new) = integrate(&p, &end, self.m().ctl.iter().copied()) else {
                continue;
            };
            if distance(&p.robot, &x_new, &target.state) >= self.settings.r_error {
                continue;
            }
            self.adopt(id, new, &target.state, x_new, c, improved);
        }
        if self.settings.connect_goal {
            self.connect_goal(new, improved);
        }
        true
    }

    /// The best path's nodes from its goal end up (at most
    /// `MAX_SHORTCUT_CHAIN` of them), for the best-path operations; `None`
    /// without a best node in the tree or with fewer than three nodes.
    fn best_chain(&self) -> Option<heapless::Vec<NodeId, MAX_SHORTCUT_CHAIN>> {
        let best_node = self.m().best_node;
        if !self.m().tree.contains(best_node) {
            return None;
        }
        let mut chain: heapless::Vec<NodeId, MAX_SHORTCUT_CHAIN> = heapless::Vec::new();
        let mut at = Some(best_node);
        while let Some(n) = at {
            if chain.push(n).is_err() {
                break;
            }
            at = self.m().tree.parent(n);
        }
        (chain.len() >= 3).then_some(chain)
    }

    /// Shortcut the best path: pick one of its nodes at random (not the
    /// root nor the root's child) and steer to it from the candidates that
    /// could reach it more cheaply, the earlier nodes of the path and the
    /// nodes near it (not in its own subtree), in the order of cost-to-come
    /// plus the steering's estimate (the admissible bound where it has
    /// none); the first `steer_from` are steered. An arrival within
    /// `r_error` that is cheaper re-parents the node ([`Self::adopt`], its
    /// subtree re-propagated) if the rest of the best path, re-integrated
    /// from where the arrival ends, stays collision-free and ends in the
    /// goal region. The path's goal node is steered to the goal state and
    /// must end in the goal region. Returns whether a node was re-parented.
    pub fn shortcut(&mut self, improved: &mut Option<Real>) -> bool {
        let p = self.problem;
        let Some(best) = self.best_duration() else {
            return false;
        };
        let Some(chain) = self.best_chain() else {
            return false;
        };
        let j = self.rng.below(chain.len() as u32 - 2) as usize;
        let id = chain[j];
        let Some(node) = self.m().tree.get(id).copied() else {
            return false;
        };
        let (target, slack, into_goal) = self.path_target(j, &node.state);
        // The candidates: the path's earlier nodes (not the parent), then
        // the near nodes outside the node's subtree.
        let mut pool: heapless::Vec<NodeId, { 2 * MAX_NEAR }> = heapless::Vec::new();
        for &c in chain.iter().skip(j + 2) {
            if pool.push(c).is_err() {
                break;
            }
        }
        for &(_, c) in self.near(&target, false).iter() {
            if pool.len() == pool.capacity() {
                break;
            }
            if c == id || chain.get(j + 1) == Some(&c) || pool.contains(&c) {
                continue;
            }
            // In the node's subtree: its ancestors reach `id`.
            let mut up = Some(c);
            let mut below = false;
            while let Some(x) = up {
                if x == id {
                    below = true;
                    break;
                }
                up = self.m().tree.parent(x);
            }
            if !below {
                let _ = pool.push(c);
            }
        }
        let mut order: heapless::Vec<(Real, NodeId), { 2 * MAX_NEAR }> = heapless::Vec::new();
        for &c in pool.iter() {
            let Some(n) = self.m().tree.get(c).copied() else {
                continue;
            };
            let lb = p.robot.min_time_bound(&n.state, &target, slack);
            if lb > self.settings.steer_horizon || n.cost + lb >= node.cost {
                continue;
            }
            if self.settings.prune && n.cost + self.bound_to_goal(&n.state) >= best {
                continue;
            }
            let key = n.cost + self.estimate(&n.state, &target, slack);
            if key.is_finite() && key < node.cost {
                // Cannot fail: at most as many as the pool.
                let _ = order.push((key, c));
            }
        }
        order.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut steered = false;
        for &(_, c) in order.iter().take(self.settings.steer_from) {
            let Some(from) = self.m().tree.get(c).copied() else {
                continue;
            };
            // A steer between these two nodes was made: the steering is
            // deterministic, so it would come out the same.
            let key = (c.0 as u32) << 16 | id.0 as u32;
            let slot = (key.wrapping_mul(0x9E37_79B9) >> 24) as usize % SHORTCUT_TRIED;
            if self.m().tried[slot] == key {
                continue;
            }
            self.mm().tried[slot] = key;
            self.counts.shortcut_steers += 1;
            steered = true;
            if !self.steer_into_ctl(&from.state, &target) {
                self.counts.shortcut_empty += 1;
                continue;
            }
            let cost = from.cost + self.duration(&self.m().ctl);
            if cost >= node.cost {
                self.counts.shortcut_dearer += 1;
                continue;
            }
            let Some(x_new) = integrate(&p, &from.state, self.m().ctl.iter().copied()) else {
                self.counts.shortcut_collided += 1;
                continue;
            };
            if !self.reaches_target(into_goal, &target, &x_new) {
                self.counts.shortcut_missed += 1;
                continue;
            }
            if !into_goal && !self.path_holds_from(&chain[..j], x_new) {
                self.counts.shortcut_tail += 1;
                continue;
            }
            if self.adopt(id, c, &target, x_new, cost, improved) {
                self.counts.shortcuts += 1;
                return true;
            }
        }
        if !steered {
            self.counts.shortcut_idle += 1;
        }
        false
    }

    /// Move a waypoint of the best path: for three of its nodes in a row,
    /// `a`, `b` and `c` (`b` not the root; `c` may be the path's goal node),
    /// draw a state `w` near `b` ([`RrtStarSettings::smooth_sigma`]) and,
    /// when the steering's estimates say `a` to `w` to `c` may be cheaper
    /// than through `b`, steer from `a` toward `w` (a collision-free edge,
    /// wherever it ends: a new node `w'`) and from `w'` to `c` (an arrival
    /// within `r_error`, or in the goal region for the goal node). When that
    /// is cheaper and the rest of the path re-integrates into the goal
    /// region, `c` is re-parented under `w'` ([`Self::adopt`]); else `w'` is
    /// removed. `b` stays in the tree. Returns whether `c` moved.
    pub fn smooth(&mut self, improved: &mut Option<Real>) -> bool {
        let p = self.problem;
        if self.best_duration().is_none() {
            return false;
        }
        let Some(chain) = self.best_chain() else {
            return false;
        };
        let j = self.rng.below(chain.len() as u32 - 2) as usize;
        let tree = &self.m().tree;
        let (Some(c), Some(b), Some(a)) = (
            tree.get(chain[j]).copied(),
            tree.get(chain[j + 1]).copied(),
            tree.get(chain[j + 2]).copied(),
        ) else {
            return false;
        };
        let (ida, idc) = (chain[j + 2], chain[j]);
        let (target, slack, into_goal) = self.path_target(j, &c.state);
        // The waypoint: `b` moved by a normal in each dimension.
        let weights = p.robot.metric_weights();
        let bounds = p.robot.state_bounds();
        let mut w = b.state;
        for i in 0..NX {
            let v = w[i] + self.settings.smooth_sigma / weights[i] * self.rng.normal();
            w[i] = match D::KINDS[i] {
                DimKind::Angle { wrap: true } => crate::space::wrap_angle(v),
                _ => v.clamp(bounds[i].0, bounds[i].1),
            };
        }
        if !state_valid(&p.robot, &p.map, &w) {
            return false;
        }
        let via =
            a.cost + self.estimate(&a.state, &w, Slack::EXACT) + self.estimate(&w, &target, slack);
        if via.is_nan() || via >= c.cost {
            return false;
        }
        self.counts.smooth_steers += 1;
        if !self.steer_into_ctl(&a.state, &w) {
            return false;
        }
        let cost_w = a.cost + self.duration(&self.m().ctl);
        let Some(xw) = integrate(&p, &a.state, self.m().ctl.iter().copied()) else {
            return false;
        };
        if cost_w + p.robot.min_time_bound(&xw, &target, slack) >= c.cost {
            return false;
        }
        self.mm().keep_ctl();
        let Some(wid) = self.add_child(ida, &a.state, &w, xw, cost_w) else {
            self.stats.full_events += 1;
            return false;
        };
        let moved = self.steer_into_ctl(&xw, &target) && {
            let cost = cost_w + self.duration(&self.m().ctl);
            cost < c.cost
                && match integrate(&p, &xw, self.m().ctl.iter().copied()) {
                    Some(x_new) => {
                        let arrived = self.reaches_target(into_goal, &target, &x_new)
                            && (into_goal || self.path_holds_from(&chain[..j], x_new));
                        arrived && self.adopt(idc, wid, &target, x_new, cost, improved)
                    }
                    None => false,
                }
        };
        if moved {
            self.counts.smooths += 1;
        } else {
            self.remove_subtree(wid);
        }
        moved
    }

    /// Whether the edges of `rest` (the path below a node, its goal end
    /// first) re-integrate collision-free from `x` into the goal region.
    /// Keeps `ctl` (in `keep` meanwhile).
    fn path_holds_from(&mut self, rest: &[NodeId], x: [Real; NX]) -> bool {
        self.mm().keep_ctl();
        let mut end = Some(x);
        for &k in rest.iter().rev() {
            let Some(head) = self.m().tree.get(k).map(|n| n.head) else {
                end = None;
                break;
            };
            end = match end {
                Some(s) if self.load_edge(head) => {
                    integrate(&self.problem, &s, self.m().ctl.iter().copied())
                }
                _ => None,
            };
            if end.is_none() {
                break;
            }
        }
        self.mm().restore_ctl();
        end.is_some_and(|e| self.problem.goal.contains::<D, NU>(&e))
    }

    /// Store the edge in `keep` (steered from `from` toward `to`) and add its
    /// end `end` at `cost` under `parent`; `None` (nothing kept) when the
    /// store or the tree is full.
    fn add_child(
        &mut self,
        parent: NodeId,
        from: &[Real; NX],
        to: &[Real; NX],
        end: [Real; NX],
        cost: Real,
    ) -> Option<NodeId> {
        let m = self.mm();
        let head = m.edges.store(from, to, &m.keep)?;
        let node = StarNode {
            state: end,
            cost,
            head,
        };
        let Ok(new) = m.tree.insert(parent, node) else {
            m.edges.release(head);
            return None;
        };
        m.index.insert(new.0, end[0], end[1]);
        Some(new)
    }

    /// Rewire `id` under `new` along the edge in `ctl` (steered from `new`
    /// toward `to`, ending at `x_new` at `cost`), then re-propagate its
    /// subtree. Refused (nothing changed) when the store is full or `new`
    /// lies in `id`'s subtree.
    fn adopt(
        &mut self,
        id: NodeId,
        new: NodeId,
        to: &[Real; NX],
        x_new: [Real; NX],
        cost: Real,
        improved: &mut Option<Real>,
    ) -> bool {
        let Some(from) = self.m().tree.get(new).map(|n| n.state) else {
            return false;
        };
        let Some(old) = self.m().tree.get(id).map(|n| n.head) else {
            return false;
        };
        let m = self.mm();
        let Some(head) = m.edges.store(&from, to, &m.ctl) else {
            self.stats.full_events += 1;
            return false;
        };
        if !self.mm().tree.reparent(id, new) {
            self.mm().edges.release(head);
            return false;
        }
        self.mm().edges.release(old);
        if let Some(n) = self.mm().tree.get_mut(id) {
            n.state = x_new;
            n.cost = cost;
            n.head = head;
        }
        self.mm().index.insert(id.0, x_new[0], x_new[1]);
        self.rewired += 1;
        if let Some(c) = self.consider_goal(id) {
            *improved = Some(c);
        }
        self.propagate_rewiring(id, improved);
        true
    }
}

impl<
        D,
        S,
        const NX: usize,
        const NU: usize,
        const CAP: usize,
        const POOL: usize,
        E,
        M,
        const LEGS: usize,
        const SEG: usize,
    > Planner<NX, NU, LEGS> for SteerRrtStar<'_, D, S, NX, NU, CAP, POOL, E, M, LEGS, SEG>
where
    D: Dynamics<NX, NU>,
    S: Steer<NX, NU>,
    E: EdgeStore<NX, NU>,
    M: BorrowMut<StarMemory<NX, NU, CAP, E, LEGS, SEG>>,
{
    fn step(&mut self, iterations: u32) -> Step {
        let mut improved = None;
        let mut full = false;
        for _ in 0..iterations {
            self.stats.iterations += 1;
            if !self.iterate(&mut improved) {
                full = true;
            }
            let every = self.settings.shortcut_every as u64;
            if every > 0 && self.stats.iterations.is_multiple_of(every) && self.m().has_best {
                self.shortcut(&mut improved);
            }
            let every = self.settings.smooth_every as u64;
            if every > 0 && self.stats.iterations.is_multiple_of(every) && self.m().has_best {
                self.smooth(&mut improved);
            }
        }
        self.stats.nodes = self.m().tree.len();
        match (improved, full) {
            (Some(_), _) => Step::Improved {
                cost: self.best().map_or(0.0, |b| b.duration()),
            },
            (None, true) => Step::TreeFull,
            _ => Step::Searching,
        }
    }

    fn best(&self) -> Option<&Path<NX, NU, LEGS>> {
        let m = self.m();
        m.has_best.then_some(&m.best)
    }

    fn stats(&self) -> Stats {
        self.stats
    }

    /// With a regenerating store ([`EdgeStore::REGENERATES`]) the controls
    /// are not at hand (steering needs `&mut`): each edge is visited once,
    /// from the parent's state to the node's, with NaN controls and the
    /// edge's step count.
    fn for_each_edge(&self, f: &mut EdgeVisitor<'_, NX, NU>) {
        for (id, n) in self.m().tree.iter() {
            let Some(parent) = self.m().tree.parent(id).and_then(|p| self.m().tree.get(p)) else {
                continue;
            };
            if E::REGENERATES {
                let steps = self.m().edges.steps(n.head).min(u16::MAX as u32) as u16;
                f(&parent.state, &[Real::NAN; NU], steps, &n.state);
                continue;
            }
            // One visit per control segment (a steered edge is a curve of
            // many), re-integrated from the parent; the last ends at the node.
            let p = &self.problem;
            let mut x = parent.state;
            let mut segs = self.m().edges.segments(n.head).peekable();
            while let Some(seg) = segs.next() {
                let y = if segs.peek().is_none() {
                    n.state
                } else {
                    p.prop.propagate(&p.robot, &x, &seg.u, seg.steps as u32)
                };
                f(&x, &seg.u, seg.steps, &y);
                x = y;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::edge::ControlsView;
    use crate::integrate::Propagator;
    use crate::map::Grid;
    use crate::robot::Dubins;
    use crate::space::GoalRegion;

    /// A crude steering function for tests: accelerate toward the target's
    /// bearing, then brake (bang-bang on a straight line, curvature toward it).
    struct Greedy;

    impl Steer<4, 2> for Greedy {
        fn steer(&mut self, from: &[Real; 4], to: &[Real; 4], out: &mut ControlsView<2>) -> bool {
            let d = libm::sqrtf((to[0] - from[0]).powi(2) + (to[1] - from[1]).powi(2));
            if d < 1e-3 || from[3].abs() > 0.05 {
                return false;
            }
            let bearing = libm::atan2f(to[1] - from[1], to[0] - from[0]);
            if crate::space::wrap_angle(bearing - from[2]).abs() > 0.05 || to[3].abs() > 0.05 {
                return false;
            }
            // Rest to rest along the heading: t = 2 sqrt(d).
            let half = (libm::sqrtf(d) / 0.05).round() as u16;
            out.push(Segment {
                u: [1.0, 0.0],
                steps: half,
            })
            .is_ok()
                && out
                    .push(Segment {
                        u: [-1.0, 0.0],
                        steps: half,
                    })
                    .is_ok()
        }
    }

    #[test]
    fn connects_and_rewires_along_a_line() {
        let g = Grid::<900>::new(30).unwrap();
        let goal = GoalRegion::new([2.0, 0.0, 0.0, 0.0]);
        let pr = Problem::new(
            Dubins::default(),
            g.view(),
            [-2.0, 0.0, 0.0, 0.0],
            goal,
            Propagator::default(),
        )
        .unwrap();
        let settings = RrtStarSettings {
            goal_bias: 0.3,
            ..RrtStarSettings::default()
        };
        let mut p = std::boxed::Box::new(
            SteerRrtStar::<_, _, 4, 2, 256, 1024>::new(pr, Greedy, settings).unwrap(),
        );
        for _ in 0..50 {
            p.step(10);
        }
        let best = p.best().expect("the line is easy");
        let cost = pr.verify(best).unwrap();
        // 4 m rest to rest at 1 m/s^2: 4 s (quantised to 0.05 s steps).
        assert!((cost - 4.0).abs() < 0.15, "{cost}");
        assert!(p.steer_calls() > 0);
    }

    /// The car gets the defaults, the trailer shortcuts, one that flies the
    /// search it kept.
    #[test]
    fn robots_that_fly_keep_partial_extensions_after_a_stall() {
        use crate::robot::{Quadrotor, Trailer};
        assert_eq!(
            RrtStarSettings::for_robot::<Dubins, 4, 2>(),
            RrtStarSettings::default()
        );
        assert_eq!(
            RrtStarSettings::for_robot::<Trailer, 5, 2>(),
            RrtStarSettings {
                shortcut_every: 1,
                smooth_every: 1,
                ..RrtStarSettings::default()
            }
        );
        let q = RrtStarSettings::for_robot::<Quadrotor, 12, 4>();
        assert_eq!(
            (
                q.partial_after,
                q.steer_from,
                q.shortcut_every,
                q.smooth_every
            ),
            (Some(20), 3, 0, 0)
        );
        q.validate().unwrap();
    }

    /// A solution longer than the planner's path holds is counted lost, not
    /// kept; with room for its legs the same search keeps it.
    #[test]
    fn a_path_longer_than_its_legs_is_lost_and_counted() {
        let g = Grid::<900>::new(30).unwrap();
        let goal = GoalRegion::new([2.0, 0.0, 0.0, 0.0]);
        let pr = Problem::new(
            Dubins::default(),
            g.view(),
            [-2.0, 0.0, 0.0, 0.0],
            goal,
            Propagator::default(),
        )
        .unwrap();
        let settings = RrtStarSettings {
            goal_bias: 0.3,
            ..RrtStarSettings::default()
        };
        type Pool = SegmentPool<2, 1024>;
        // Every Greedy edge is two legs: one leg holds no solution.
        let mut short = std::boxed::Box::new(
            SteerRrtStar::<_, _, 4, 2, 256, 1024, Pool, StarMemory<4, 2, 256, Pool, 1>, 1>::new(
                pr, Greedy, settings,
            )
            .unwrap(),
        );
        let mut long = std::boxed::Box::new(
            SteerRrtStar::<_, _, 4, 2, 256, 1024>::new(pr, Greedy, settings).unwrap(),
        );
        for _ in 0..50 {
            short.step(10);
            long.step(10);
        }
        assert!(short.best().is_none());
        assert!(short.counts().goals_lost > 0);
        assert!(long.best().is_some());
        assert_eq!(long.counts().goals_lost, 0);
    }

    /// A cheap deterministic steering function that always answers: turn
    /// toward the target's bearing while speeding up, then ease off. Its
    /// edges rarely arrive, so the tests below accept any end (a huge
    /// `r_error`): what they check is the tree, not the steering.
    struct Drift;

    impl Steer<4, 2> for Drift {
        fn steer(&mut self, from: &[Real; 4], to: &[Real; 4], out: &mut ControlsView<2>) -> bool {
            let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
            let bearing = libm::atan2f(dy, dx);
            let turn = crate::space::wrap_angle(bearing - from[2]).clamp(-1.0, 1.0);
            let a = if from[3] < 1.0 { 1.0 } else { -0.5 };
            let steps = 2 + (libm::sqrtf(dx * dx + dy * dy) * 4.0) as u16 % 30;
            out.push(Segment {
                u: [a, turn],
                steps,
            })
            .is_ok()
                && out
                    .push(Segment {
                        u: [-0.5 * a, -0.5 * turn],
                        steps: steps / 2 + 1,
                    })
                    .is_ok()
        }
    }

    type Star<'a> = SteerRrtStar<'a, Dubins, Drift, 4, 2, 512, 16384>;

    /// The paper's planner, or (`informed`) the default with time-ranked
    /// NearTo, bounded NearFrom, pruning and goal connections.
    fn accept_all(seed: u64, informed: bool) -> RrtStarSettings {
        let base = if informed {
            RrtStarSettings::default()
        } else {
            RrtStarSettings::paper()
        };
        RrtStarSettings {
            near_radius: 2.0,
            max_near: MAX_NEAR,
            r_error: 100.0,
            goal_bias: 0.1,
            seed,
            partial_after: None,
            ..base
        }
    }

    /// Steer from node `at` toward `to` and add the edge's end as its child
    /// (a hand-built path for the shortcut and waypoint-move tests).
    fn grow<S: Steer<4, 2>>(
        p: &mut SteerRrtStar<'_, Dubins, S, 4, 2, 512, 16384>,
        at: NodeId,
        to: [Real; 4],
    ) -> NodeId {
        let n = *p.m().tree.get(at).unwrap();
        assert!(p.steer_into_ctl(&n.state, &to));
        p.mm().keep_ctl();
        let end = integrate(&p.problem, &n.state, p.m().keep.iter().copied()).unwrap();
        let cost = n.cost + p.duration(&p.m().keep);
        p.add_child(at, &n.state, &to, end, cost).unwrap()
    }

    /// What every edit of the tree must keep: each node's cost is its
    /// parent's plus its edge's duration, its stored edge re-integrates
    /// (collision-free) from its parent's state to exactly its state, every
    /// node reaches the root (no cycle), and the spatial index holds
    /// exactly the live nodes, each in the bucket of its state.
    fn check_tree<S: Steer<4, 2>>(
        p: &SteerRrtStar<'_, Dubins, S, 4, 2, 512, 16384>,
    ) -> Result<(), std::string::String> {
        let m = p.m();
        let tree = &m.tree;
        let root = tree.root().ok_or("no root")?;
        let tau = p.problem.prop.tau;
        for (id, n) in tree.iter() {
            let mut up = id;
            for _ in 0..tree.len() {
                match tree.parent(up) {
                    Some(a) => up = a,
                    None => break,
                }
            }
            if up != root {
                return Err(std::format!("{id:?} does not reach the root"));
            }
            let mut here = false;
            m.index
                .for_each_near(n.state[0], n.state[1], 0.0, 1.0, |i| {
                    here |= i == id.0;
                });
            if !here {
                return Err(std::format!("{id:?} is not indexed at its state"));
            }
            let Some(parent) = tree.parent(id).and_then(|q| tree.get(q)) else {
                continue;
            };
            let dur = EdgeStore::<4, 2>::steps(&m.edges, n.head) as Real * tau;
            if (n.cost - (parent.cost + dur)).abs() > 1e-3 {
                return Err(std::format!(
                    "{id:?}: cost {} but parent {} + edge {dur}",
                    n.cost,
                    parent.cost
                ));
            }
            let end = integrate(
                &p.problem,
                &parent.state,
                EdgeStore::<4, 2>::segments(&m.edges, n.head),
            );
            if end != Some(n.state) {
                return Err(std::format!(
                    "{id:?}: edge ends at {end:?}, not {:?}",
                    n.state
                ));
            }
        }
        let mut indexed = std::collections::BTreeSet::new();
        m.index.for_each_near(0.0, 0.0, 100.0, 1.0, |i| {
            indexed.insert(i);
        });
        let live: std::collections::BTreeSet<u16> = tree.iter().map(|(id, _)| id.0).collect();
        if indexed != live {
            return Err(std::format!("index {indexed:?} != tree {live:?}"));
        }
        Ok(())
    }

    fn obstacle_map(cells: &[(usize, usize)]) -> Grid<900> {
        let mut g = Grid::<900>::new(30).unwrap();
        for &(c, r) in cells {
            // Keep the cells around the start and the goal free.
            let near = |c0: usize| c.abs_diff(c0) <= 1 && (13..=16).contains(&r);
            if !near(6) && !near(24) {
                g.set(c, r, crate::map::FULL).unwrap();
            }
        }
        g
    }

    fn problem(g: &Grid<900>) -> Problem<'_, Dubins, 4, 2> {
        Problem::new(
            Dubins::default(),
            g.view(),
            [-3.0, 0.0, 0.0, 0.0],
            GoalRegion::new([3.0, 0.0, 0.0, 0.0]),
            Propagator::default(),
        )
        .unwrap()
    }

    /// A random edge of the test's steering kind into `keep` and `ctl`.
    fn set_edge(p: &mut Star<'_>, a: Real, k: Real, steps: u16) {
        let m = p.mm();
        m.keep.clear();
        m.ctl.clear();
        let seg = Segment { u: [a, k], steps };
        let _ = m.keep.push(seg);
        let _ = m.ctl.push(seg);
    }

    /// Add a child under `parent` along (a, k) held `steps` steps, if the
    /// edge is collision-free (what the planner's insertion does).
    fn insert(p: &mut Star<'_>, parent: NodeId, a: Real, k: Real, steps: u16) -> Option<NodeId> {
        let n = *p.m().tree.get(parent)?;
        set_edge(p, a, k, steps);
        let end = integrate(&p.problem, &n.state, p.m().keep.iter().copied())?;
        let cost = n.cost + steps as Real * p.problem.prop.tau;
        p.add_child(parent, &n.state, &end, end, cost)
    }

    /// Rewire `id` under `parent` along (a, k) (what the planner's rewiring
    /// does, cost or not), if that edge is collision-free.
    fn rewire(p: &mut Star<'_>, id: NodeId, parent: NodeId, a: Real, k: Real, steps: u16) -> bool {
        let Some(n) = p.m().tree.get(parent).copied() else {
            return false;
        };
        if p.m().tree.root() == Some(id) || !p.m().tree.contains(id) {
            return false;
        }
        set_edge(p, a, k, steps);
        let Some(end) = integrate(&p.problem, &n.state, p.m().ctl.iter().copied()) else {
            return false;
        };
        let cost = n.cost + steps as Real * p.problem.prop.tau;
        p.adopt(id, parent, &end, end, cost, &mut None)
    }

    /// The regression of the 64-children cut: a rewired node with 100
    /// children re-propagates every one of them, and a chain deeper than
    /// any fixed stack stays whole.
    #[test]
    fn rewiring_reaches_every_descendant() {
        let g = obstacle_map(&[]);
        let mut p =
            std::boxed::Box::new(Star::new(problem(&g), Drift, accept_all(1, false)).unwrap());
        let root = p.m().tree.root().unwrap();
        let hub = insert(&mut p, root, 0.5, 0.0, 10).unwrap();
        for i in 0..100 {
            let k = -1.0 + 0.02 * i as Real;
            insert(&mut p, hub, 0.2, k, 5).unwrap();
        }
        let mut tip = hub;
        for _ in 0..300 {
            tip = insert(&mut p, tip, 0.0, 0.0, 1).unwrap();
        }
        check_tree(&p).unwrap();
        // Rewire the hub under a sibling: every descendant moves.
        let other = insert(&mut p, root, 0.2, 0.3, 8).unwrap();
        assert!(rewire(&mut p, hub, other, 0.4, -0.2, 9));
        assert_eq!(p.m().tree.len(), 403);
        check_tree(&p).unwrap();
        assert_eq!(p.m().tree.depth(tip), Some(302));
    }

    /// A best path of four 1 m rest-to-rest hops (8 s): shortcuts re-parent
    /// its nodes under earlier ones (one 2 m hop takes 2.83 s, one of 4 m
    /// 4 s), the best cost drops and verifies, and the tree stays whole.
    #[test]
    fn shortcuts_reparent_best_path_nodes_and_keep_the_tree() {
        let g = obstacle_map(&[]);
        let pr = Problem::new(
            Dubins::default(),
            g.view(),
            [-2.0, 0.0, 0.0, 0.0],
            GoalRegion::new([2.0, 0.0, 0.0, 0.0]),
            Propagator::default(),
        )
        .unwrap();
        let settings = RrtStarSettings {
            shortcut_every: 0,
            ..RrtStarSettings::default()
        };
        let mut p = std::boxed::Box::new(
            SteerRrtStar::<_, _, 4, 2, 512, 16384>::new(pr, Greedy, settings).unwrap(),
        );
        let mut at = p.m().tree.root().unwrap();
        for k in 1..=4 {
            at = grow(&mut p, at, [-2.0 + k as Real, 0.0, 0.0, 0.0]);
        }
        assert!(p.consider_goal(at).is_some());
        check_tree(&p).unwrap();
        let before = p.best().unwrap().duration();
        assert!((before - 8.0).abs() < 0.05, "{before}");
        let mut improved = None;
        let mut moved = 0;
        for _ in 0..40 {
            moved += p.shortcut(&mut improved) as u32;
            check_tree(&p).unwrap();
        }
        assert!(moved > 0);
        assert_eq!(p.counts().shortcuts, moved as u64);
        let after = p.best().unwrap().duration();
        assert!(after < before - 1.0, "{before} -> {after}");
        assert_eq!(improved, Some(after));
        assert!((pr.verify(p.best().unwrap()).unwrap() - after).abs() < 1e-3);
        // Without a solution there is nothing to shortcut.
        let mut q = std::boxed::Box::new(
            SteerRrtStar::<_, _, 4, 2, 512, 16384>::new(pr, Greedy, settings).unwrap(),
        );
        assert!(!q.shortcut(&mut None));
    }

    /// Waypoint moves on a solved tree: every kept move lowers the best
    /// cost, which verifies, a move that is not kept leaves no node behind,
    /// and the tree stays whole; without a solution nothing moves.
    #[test]
    fn waypoint_moves_lower_the_best_cost_and_keep_the_tree() {
        let g = obstacle_map(&[]);
        // A wide goal region, so that the crude steering gets there.
        let mut pr = problem(&g);
        pr.goal.tol.position = 1.5;
        pr.goal.tol.velocity = 2.0;
        pr.goal.tol.angle = core::f32::consts::PI;
        let settings = RrtStarSettings {
            smooth_sigma: 1.0,
            ..accept_all(7, true)
        };
        let mut p = std::boxed::Box::new(Star::new(pr, Drift, settings).unwrap());
        assert!(!p.smooth(&mut None), "no solution yet");
        // A zigzag best path: Drift's edges get dearer with the distance.
        let mut at = p.m().tree.root().unwrap();
        let zigzag = [[-2.0, 2.0], [-1.0, -2.0], [0.0, 2.0], [1.0, -2.0]];
        for to in zigzag.into_iter().chain([[3.0, 0.0]; 6]) {
            let n = *p.m().tree.get(at).unwrap();
            if pr.goal.contains::<Dubins, 2>(&n.state) {
                break;
            }
            at = grow(&mut p, at, [to[0], to[1], 0.0, 0.0]);
        }
        assert!(p.consider_goal(at).is_some());
        check_tree(&p).unwrap();
        let mut cost = p.best().unwrap().duration();
        let before = cost;
        let (mut moved, mut improved) = (0, None);
        for _ in 0..400 {
            let nodes = p.m().tree.len();
            if p.smooth(&mut improved) {
                moved += 1;
                let now = p.best().unwrap().duration();
                assert!(now < cost, "{cost} -> {now}");
                cost = now;
            } else {
                assert_eq!(p.m().tree.len(), nodes, "a move not kept adds no node");
            }
            check_tree(&p).unwrap();
        }
        assert!(moved > 0, "{:?}", p.counts());
        assert_eq!(p.counts().smooths, moved);
        assert!(cost < before);
        assert!((pr.verify(p.best().unwrap()).unwrap() - cost).abs() < 1e-3);
    }

    #[derive(Clone, Debug)]
    enum Op {
        /// Planner iterations (its own inserts and rewires).
        Iterate(u8),
        /// A child of the node at this index (modulo the live count).
        Insert(u16, i8, i8, u8),
        /// Many children of one node (a wide fan-out).
        Fan(u16, u8),
        /// Rewire the first node under the second.
        Rewire(u16, u16, i8, i8, u8),
        /// Best-path shortcut attempts (none without a solution).
        Shortcut(u8),
        /// Best-path waypoint moves (none without a solution).
        Smooth(u8),
    }

    fn op() -> impl Strategy<Value = Op> {
        prop_oneof![
            (1u8..20).prop_map(Op::Iterate),
            (any::<u16>(), any::<i8>(), any::<i8>(), 1u8..40)
                .prop_map(|(a, b, c, d)| Op::Insert(a, b, c, d)),
            (any::<u16>(), 50u8..120).prop_map(|(a, n)| Op::Fan(a, n)),
            (
                any::<u16>(),
                any::<u16>(),
                any::<i8>(),
                any::<i8>(),
                1u8..40
            )
                .prop_map(|(a, b, c, d, e)| Op::Rewire(a, b, c, d, e)),
            (1u8..10).prop_map(Op::Shortcut),
            (1u8..10).prop_map(Op::Smooth),
        ]
    }

    fn nth(p: &Star<'_>, i: u16) -> Option<NodeId> {
        let n = p.m().tree.len();
        p.m()
            .tree
            .iter()
            .nth(i as usize % n.max(1))
            .map(|(id, _)| id)
    }

    use proptest::prelude::*;

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]
        /// After any sequence of inserts, rewires (with the deletions their
        /// re-propagation makes among obstacles) and planner iterations,
        /// the tree keeps [`check_tree`]'s invariants.
        #[test]
        fn tree_stays_consistent(
            seed in 0u64..1000,
            informed in any::<bool>(),
            cells in prop::collection::vec((0usize..30, 0usize..30), 0..120),
            ops in prop::collection::vec(op(), 1..40),
        ) {
            let g = obstacle_map(&cells);
            let mut p = std::boxed::Box::new(Star::new(problem(&g), Drift, accept_all(seed, informed)).unwrap());
            let unit = |v: i8| v as Real / 128.0;
            for op in ops {
                match op {
                    Op::Iterate(n) => { p.step(n as u32); }
                    Op::Insert(i, a, k, steps) => {
                        if let Some(at) = nth(&p, i) {
                            insert(&mut p, at, unit(a), unit(k), steps as u16);
                        }
                    }
                    Op::Fan(i, n) => {
                        if let Some(at) = nth(&p, i) {
                            for j in 0..n {
                                let k = -1.0 + 2.0 * j as Real / n as Real;
                                insert(&mut p, at, 0.3, k, 3 + j as u16 % 7);
                            }
                        }
                    }
                    Op::Rewire(i, j, a, k, steps) => {
                        if let (Some(id), Some(to)) = (nth(&p, i), nth(&p, j)) {
                            rewire(&mut p, id, to, unit(a), unit(k), steps as u16);
                        }
                    }
                    Op::Shortcut(n) => {
                        for _ in 0..n {
                            p.shortcut(&mut None);
                        }
                    }
                    Op::Smooth(n) => {
                        for _ in 0..n {
                            p.smooth(&mut None);
                        }
                    }
                }
                prop_assert!(check_tree(&p).is_ok(), "{:?}", check_tree(&p));
            }
        }
    }
}
