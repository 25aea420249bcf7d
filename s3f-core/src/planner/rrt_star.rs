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

use super::{EdgeVisitor, Planner, Problem, Stats, Step};
use crate::collision::{propagate_checked, state_valid};
use crate::edge::{Controls, Segment, Steer};
use crate::rng::Rng;
use crate::robot::Dynamics;
use crate::space::{distance, distance_sq};
use crate::spatial::SpatialIndex;
use crate::tree::{NodeId, Tree};
use crate::verify::{Leg, Path, MAX_LEGS};
use crate::{Error, Real};

/// Iterations without a new node before [`RrtStarSettings::extend_partial`]
/// accepts a miss.
pub const STALL_ITERATIONS: u32 = 20;

/// Settings of the steering RRT*.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RrtStarSettings {
    /// Candidates are nodes within this metric distance of the sample...
    pub near_radius: Real,
    /// ...at most this many, the closest first.
    pub max_near: usize,
    /// A steered trajectory must end within this metric distance of its target.
    pub r_error: Real,
    /// Probability of sampling the goal state.
    pub goal_bias: Real,
    /// Seed of the sampler.
    pub seed: u64,
    /// After `STALL_ITERATIONS` iterations in a row added nothing, keep the
    /// collision-free edge that got closest to the sample (if closer than
    /// its parent was) even though it misses `r_error`: an RRT-style
    /// extension. Not in the paper's algorithm: from a cramped start a
    /// learned steer rarely lands within `r_error` of a random target, and
    /// without this the tree can stall there for good.
    pub extend_partial: bool,
}

impl Default for RrtStarSettings {
    fn default() -> Self {
        Self {
            near_radius: 3.0,
            max_near: 8,
            r_error: 0.25,
            goal_bias: 0.05,
            seed: 0,
            extend_partial: true,
        }
    }
}

impl RrtStarSettings {
    /// Refuse radii that are not positive and biases outside [0, 1].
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
        Ok(())
    }
}

/// Upper bound of `max_near`.
pub const MAX_NEAR: usize = 32;

/// Node payload: state, cost from the root, and the edge's controls as a
/// chain in the segment pool.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StarNode<const NX: usize> {
    /// State at the node.
    pub state: [Real; NX],
    /// Duration from the root, seconds.
    pub cost: Real,
    /// First segment of the incoming edge in the pool (`u32::MAX`: none).
    pub head: u32,
}

#[derive(Clone, Copy, Debug)]
struct PoolSeg<const NU: usize> {
    seg: Segment<NU>,
    next: u32,
}

const NIL: u32 = u32::MAX;

/// Fixed-capacity storage of edge controls: singly linked chains with a free list.
struct SegPool<const NU: usize, const P: usize> {
    segs: heapless::Vec<PoolSeg<NU>, P>,
    free: u32,
    used: usize,
}

impl<const NU: usize, const P: usize> SegPool<NU, P> {
    const fn new() -> Self {
        Self {
            segs: heapless::Vec::new(),
            free: NIL,
            used: 0,
        }
    }

    fn alloc(&mut self, s: Segment<NU>, next: u32) -> Option<u32> {
        let item = PoolSeg { seg: s, next };
        if self.free != NIL {
            let i = self.free;
            self.free = self.segs[i as usize].next;
            self.segs[i as usize] = item;
            self.used += 1;
            Some(i)
        } else {
            self.segs.push(item).ok()?;
            self.used += 1;
            Some(self.segs.len() as u32 - 1)
        }
    }

    /// Store `c` as a chain; `None` (and nothing stored) if the pool is full.
    fn store(&mut self, c: &Controls<NU>) -> Option<u32> {
        if P - self.used < c.len() {
            return None;
        }
        let mut head = NIL;
        for s in c.iter().rev() {
            head = self.alloc(*s, head)?;
        }
        Some(head)
    }

    fn release(&mut self, mut head: u32) {
        while head != NIL {
            let next = self.segs[head as usize].next;
            self.segs[head as usize].next = self.free;
            self.free = head;
            self.used -= 1;
            head = next;
        }
    }

    fn chain(&self, head: u32) -> Chain<'_, NU, P> {
        Chain {
            pool: self,
            at: head,
        }
    }
}

struct Chain<'a, const NU: usize, const P: usize> {
    pool: &'a SegPool<NU, P>,
    at: u32,
}

impl<const NU: usize, const P: usize> Iterator for Chain<'_, NU, P> {
    type Item = Segment<NU>;
    fn next(&mut self) -> Option<Segment<NU>> {
        if self.at == NIL {
            return None;
        }
        let s = self.pool.segs[self.at as usize];
        self.at = s.next;
        Some(s.seg)
    }
}

/// RRT* with steering over `CAP` nodes and `POOL` control segments.
pub struct SteerRrtStar<
    'a,
    D,
    S,
    const NX: usize,
    const NU: usize,
    const CAP: usize,
    const POOL: usize,
> {
    problem: Problem<'a, D, NX, NU>,
    steer: S,
    settings: RrtStarSettings,
    tree: Tree<StarNode<NX>, CAP>,
    pool: SegPool<NU, POOL>,
    index: SpatialIndex<CAP>,
    rng: Rng,
    best: Option<Path<NX, NU, MAX_LEGS>>,
    stats: Stats,
    steer_calls: u64,
    rewired: u64,
    stalled: u32,
}

impl<'a, D, S, const NX: usize, const NU: usize, const CAP: usize, const POOL: usize>
    SteerRrtStar<'a, D, S, NX, NU, CAP, POOL>
where
    D: Dynamics<NX, NU>,
    S: Steer<NX, NU>,
{
    /// A planner rooted at the problem's start.
    pub fn new(
        problem: Problem<'a, D, NX, NU>,
        steer: S,
        settings: RrtStarSettings,
    ) -> Result<Self, Error> {
        settings.validate()?;
        let mut tree = Tree::new();
        let root = tree
            .set_root(StarNode {
                state: problem.start,
                cost: 0.0,
                head: NIL,
            })
            .map_err(|_| Error::CapacityExceeded("tree"))?;
        let mut index = SpatialIndex::new();
        index.insert(root.0, problem.start[0], problem.start[1]);
        let best = problem
            .goal
            .contains::<D, NU>(&problem.start)
            .then(|| Path::new(problem.start, problem.prop.tau));
        Ok(Self {
            problem,
            steer,
            settings,
            tree,
            pool: SegPool::new(),
            index,
            rng: Rng::new(settings.seed),
            best,
            stats: Stats {
                capacity: CAP,
                nodes: 1,
                ..Stats::default()
            },
            steer_calls: 0,
            rewired: 0,
            stalled: 0,
        })
    }

    /// The tree, for inspection and plots.
    pub fn tree(&self) -> &Tree<StarNode<NX>, CAP> {
        &self.tree
    }

    /// Steering calls so far.
    pub fn steer_calls(&self) -> u64 {
        self.steer_calls
    }

    /// Nodes moved by rewiring so far.
    pub fn rewired(&self) -> u64 {
        self.rewired
    }

    /// The steering function.
    pub fn steering(&self) -> &S {
        &self.steer
    }

    fn duration(&self, c: &Controls<NU>) -> Real {
        c.iter().map(|s| s.steps as Real).sum::<Real>() * self.problem.prop.tau
    }

    /// Integrate controls from `x` with every sub-step checked.
    fn integrate(
        &self,
        x: &[Real; NX],
        segs: impl Iterator<Item = Segment<NU>>,
    ) -> Option<[Real; NX]> {
        let p = &self.problem;
        let mut s = *x;
        for seg in segs {
            s = propagate_checked(&p.robot, &p.map, &p.prop, &s, &seg.u, seg.steps as u32).ok()?;
        }
        Some(s)
    }

    /// Up to `max_near` nodes within `near_radius` of `x`, closest first;
    /// with `fallback`, the nearest node when none is that close.
    fn near(&self, x: &[Real; NX], fallback: bool) -> heapless::Vec<(Real, NodeId), MAX_NEAR> {
        let r = self.settings.near_radius;
        let w = self.problem.robot.metric_weights();
        let mut out: heapless::Vec<(Real, NodeId), MAX_NEAR> = heapless::Vec::new();
        let k = self.settings.max_near;
        self.index
            .for_each_near(x[0], x[1], r, w[0].min(w[1]), |id| {
                let Some(n) = self.tree.get(NodeId(id)) else {
                    return;
                };
                let d = distance_sq(&self.problem.robot, &n.state, x);
                if d > r * r {
                    return;
                }
                if out.len() == k {
                    match out.last() {
                        Some(&(worst, _)) if d < worst => {
                            out.pop();
                        }
                        _ => return,
                    }
                }
                let pos = out.iter().position(|&(e, _)| d < e).unwrap_or(out.len());
                let _ = out.insert(pos, (d, NodeId(id)));
            });
        if out.is_empty() && fallback {
            let (tree, robot) = (&self.tree, &self.problem.robot);
            if let Some((d, id)) = self.index.nearest(x[0], x[1], w[0].min(w[1]), |id| {
                tree.get(NodeId(id))
                    .map_or(Real::INFINITY, |n| distance_sq(robot, &n.state, x))
            }) {
                let _ = out.push((d, NodeId(id)));
            }
        }
        out
    }

    /// Record `node` as the best solution if it is in the goal and cheaper.
    fn consider_goal(&mut self, node: NodeId) -> Option<Real> {
        let n = *self.tree.get(node)?;
        if !self.problem.goal.contains::<D, NU>(&n.state)
            || self.best.as_ref().is_some_and(|b| n.cost >= b.duration())
        {
            return None;
        }
        let path = self.extract(node)?;
        let cost = self.problem.verify(&path).ok()?;
        self.best = Some(path);
        Some(cost)
    }

    fn extract(&self, node: NodeId) -> Option<Path<NX, NU, MAX_LEGS>> {
        let root = self.tree.root()?;
        let mut path = Path::new(self.tree.get(root)?.state, self.problem.prop.tau);
        // Walk up collecting node ids, then replay the edges forward so the
        // recorded leg end states are exactly the integrated ones.
        let mut chain: heapless::Vec<NodeId, MAX_LEGS> = heapless::Vec::new();
        let mut n = node;
        while let Some(p) = self.tree.parent(n) {
            chain.push(n).ok()?;
            n = p;
        }
        let p = &self.problem;
        let mut x = path.start;
        for id in chain.iter().rev() {
            let head = self.tree.get(*id)?.head;
            for seg in self.pool.chain(head) {
                x = propagate_checked(&p.robot, &p.map, &p.prop, &x, &seg.u, seg.steps as u32)
                    .ok()?;
                path.legs
                    .push(Leg {
                        u: seg.u,
                        steps: seg.steps,
                        end: x,
                    })
                    .ok()?;
            }
        }
        Some(path)
    }

    fn remove_subtree(&mut self, id: NodeId) {
        let (pool, index) = (&mut self.pool, &mut self.index);
        self.tree.remove_subtree(id, |nid, n| {
            pool.release(n.head);
            index.remove(nid.0);
        });
    }

    /// PropagateRewiring: `moved` has a new state and cost; re-integrate each
    /// descendant's stored controls from its parent's new state, deleting
    /// the subtrees that now collide. Iterative (explicit fixed stack).
    fn propagate_rewiring(&mut self, moved: NodeId, improved: &mut Option<Real>) {
        let mut stack: heapless::Vec<NodeId, 256> = heapless::Vec::new();
        let _ = stack.push(moved);
        while let Some(parent) = stack.pop() {
            let Some(pn) = self.tree.get(parent).copied() else {
                continue;
            };
            let kids: heapless::Vec<NodeId, 64> = self.tree.children(parent).take(64).collect();
            for kid in kids {
                let Some(k) = self.tree.get(kid).copied() else {
                    continue;
                };
                let dur: Real = self
                    .pool
                    .chain(k.head)
                    .map(|s| s.steps as Real)
                    .sum::<Real>()
                    * self.problem.prop.tau;
                match self.integrate(&pn.state, self.pool.chain(k.head)) {
                    Some(end) => {
                        if let Some(n) = self.tree.get_mut(kid) {
                            n.state = end;
                            n.cost = pn.cost + dur;
                        }
                        self.index.insert(kid.0, end[0], end[1]);
                        if let Some(c) = self.consider_goal(kid) {
                            *improved = Some(c);
                        }
                        if stack.push(kid).is_err() {
                            // Deeper than the stack: drop the branch rather
                            // than leave stale states in the tree.
                            self.remove_subtree(kid);
                        }
                    }
                    None => self.remove_subtree(kid),
                }
            }
        }
    }

    fn iterate(&mut self, improved: &mut Option<Real>) -> bool {
        let p = self.problem;
        // SampleFree.
        let target = if self.rng.unit() < self.settings.goal_bias {
            p.goal.state
        } else {
            let mut x = p.robot.sample_state(&mut self.rng);
            let mut tries = 0;
            while !state_valid(&p.robot, &p.map, &x) && tries < 100 {
                x = p.robot.sample_state(&mut self.rng);
                tries += 1;
            }
            x
        };
        let mut best: Option<(Real, NodeId, Controls<NU>, [Real; NX])> = None;
        // The closest miss: (distance to the target, cost, parent, controls, end).
        let mut miss: Option<(Real, Real, NodeId, Controls<NU>, [Real; NX])> = None;
        let mut ctl = Controls::new();
        for &(_, id) in self.near(&target, true).iter() {
            let Some(n) = self.tree.get(id).copied() else {
                continue;
            };
            ctl.clear();
            self.steer_calls += 1;
            let mut valid = |x: &[Real; NX]| state_valid(&p.robot, &p.map, x);
            if !self
                .steer
                .steer_valid(&n.state, &target, &mut ctl, &mut valid)
                || ctl.is_empty()
            {
                continue;
            }
            let c = n.cost + self.duration(&ctl);
            if best.as_ref().is_some_and(|b| c >= b.0) {
                continue;
            }
            if let Some(end) = self.integrate(&n.state, ctl.iter().copied()) {
                let d = distance(&p.robot, &end, &target);
                if d < self.settings.r_error {
                    best = Some((c, id, ctl.clone(), end));
                } else if self.settings.extend_partial
                    && best.is_none()
                    && self.stalled >= STALL_ITERATIONS
                    && d < distance(&p.robot, &n.state, &target)
                    && miss.as_ref().is_none_or(|m| d < m.0)
                {
                    miss = Some((d, c, id, ctl.clone(), end));
                }
            }
        }
        let best = best.or_else(|| miss.map(|(_, c, id, ctl, end)| (c, id, ctl, end)));
        let Some((cost, parent, controls, end)) = best else {
            self.stalled = self.stalled.saturating_add(1);
            return true;
        };
        self.stalled = 0;
        let Some(head) = self.pool.store(&controls) else {
            self.stats.full_events += 1;
            return false;
        };
        let new = match self.tree.insert(
            parent,
            StarNode {
                state: end,
                cost,
                head,
            },
        ) {
            Ok(id) => id,
            Err(_) => {
                self.pool.release(head);
                self.stats.full_events += 1;
                return false;
            }
        };
        self.index.insert(new.0, end[0], end[1]);
        if let Some(c) = self.consider_goal(new) {
            *improved = Some(c);
        }
        // Rewire: try to reach each near node more cheaply through `new`.
        for &(_, id) in self.near(&end, false).iter() {
            if id == new || !self.tree.contains(id) || self.tree.root() == Some(id) {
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
                a = self.tree.parent(x);
            }
            if is_ancestor {
                continue;
            }
            let Some(target) = self.tree.get(id).copied() else {
                continue;
            };
            ctl.clear();
            self.steer_calls += 1;
            let mut valid = |x: &[Real; NX]| state_valid(&p.robot, &p.map, x);
            if !self
                .steer
                .steer_valid(&end, &target.state, &mut ctl, &mut valid)
                || ctl.is_empty()
            {
                continue;
            }
            let c = cost + self.duration(&ctl);
            if c >= target.cost {
                continue;
            }
            let Some(x_new) = self.integrate(&end, ctl.iter().copied()) else {
                continue;
            };
            if distance(&p.robot, &x_new, &target.state) >= self.settings.r_error {
                continue;
            }
            let Some(head) = self.pool.store(&ctl) else {
                self.stats.full_events += 1;
                continue;
            };
            if !self.tree.reparent(id, new) {
                self.pool.release(head);
                continue;
            }
            self.pool.release(target.head);
            if let Some(n) = self.tree.get_mut(id) {
                n.state = x_new;
                n.cost = c;
                n.head = head;
            }
            self.index.insert(id.0, x_new[0], x_new[1]);
            self.rewired += 1;
            if let Some(cst) = self.consider_goal(id) {
                *improved = Some(cst);
            }
            self.propagate_rewiring(id, improved);
        }
        true
    }
}

impl<D, S, const NX: usize, const NU: usize, const CAP: usize, const POOL: usize> Planner<NX, NU>
    for SteerRrtStar<'_, D, S, NX, NU, CAP, POOL>
where
    D: Dynamics<NX, NU>,
    S: Steer<NX, NU>,
{
    fn step(&mut self, iterations: u32) -> Step {
        let mut improved = None;
        let mut full = false;
        for _ in 0..iterations {
            self.stats.iterations += 1;
            if !self.iterate(&mut improved) {
                full = true;
            }
        }
        self.stats.nodes = self.tree.len();
        match (improved, full) {
            (Some(_), _) => Step::Improved {
                cost: self.best.as_ref().map_or(0.0, |b| b.duration()),
            },
            (None, true) => Step::TreeFull,
            _ => Step::Searching,
        }
    }

    fn best(&self) -> Option<&Path<NX, NU, MAX_LEGS>> {
        self.best.as_ref()
    }

    fn stats(&self) -> Stats {
        self.stats
    }

    fn for_each_edge(&self, f: &mut EdgeVisitor<'_, NX, NU>) {
        for (id, n) in self.tree.iter() {
            let Some(parent) = self.tree.parent(id).and_then(|p| self.tree.get(p)) else {
                continue;
            };
            // One visit per control segment (a steered edge is a curve of
            // many), re-integrated from the parent; the last ends at the node.
            let p = &self.problem;
            let mut x = parent.state;
            let mut segs = self.pool.chain(n.head).peekable();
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
    use crate::integrate::Propagator;
    use crate::map::Grid;
    use crate::robot::Dubins;
    use crate::space::GoalRegion;

    /// A crude steering function for tests: accelerate toward the target's
    /// bearing, then brake (bang-bang on a straight line, curvature toward it).
    struct Greedy;

    impl Steer<4, 2> for Greedy {
        fn steer(&mut self, from: &[Real; 4], to: &[Real; 4], out: &mut Controls<2>) -> bool {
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
}
