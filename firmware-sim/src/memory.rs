//! The firmware's memory, per robot: the exact planner and steering types
//! the Cortex-M4F firmware (`firmware-sim/mcu`) places in its statics, the
//! budget they must fit (a 1024-node S3F-RRT* with its steering scratch and
//! stack in 192 KiB for the car and the trailer and in 224 KiB for the
//! quadrotor, of the 256 KiB of an nRF52840), and a table of what each
//! part takes.
//!
//! Why here: the firmware binary, the host tests that fly the loop with
//! it and the test that checks the budget use the same declarations (and
//! [`planner`], which builds the planner the same way for all of them), so
//! the table cannot drift from what is flashed.

use crate::boot::Armed;
use crate::replan::Lent;
use core::cell::RefCell;
use s3f_core::edge::{Controls, Endpoint, Exact, RegenPool, Q11};
use s3f_core::planner::{Problem, RrtStarSettings, StarMemory, StarNode, SteerRrtStar};
use s3f_core::policy::MlpPolicy;
use s3f_core::robot::{Dubins, Dynamics, Quadrotor, Trailer};
use s3f_core::spatial::SpatialIndex;
use s3f_core::steer::refine::RefineWork;
use s3f_core::steer::{PolicySteer, SteerSettings, SteerWork};
use s3f_core::tree::Tree;
use s3f_core::verify::MAX_LEGS as LEGS;
use s3f_core::verify::{Path, MAX_LEGS};
use s3f_core::Error;

/// Tree nodes of the firmware's S3F-RRT* (the car, the trailer and the
/// quadrotor).
pub const NODES: usize = 1024;

/// RAM the planner, its steering and the stack may take for the car and
/// the trailer: 192 KiB of the chip's 256 KiB (the rest holds the loop,
/// the map and the firmware's own statics).
pub const BUDGET_2D: usize = 192 * 1024;

/// The same for the quadrotor (12 states): 224 KiB, which leaves its
/// loop's trajectory ring (`trajectory::QUADROTOR_CHIP_STEPS` steps of 12
/// states and a 4 x 12 gain) and the gains' scratch room beside it.
pub const BUDGET_QUADROTOR: usize = 224 * 1024;

/// Steps a firmware rollout holds: the planner's cap on a steering call
/// ([`SteerSettings::PLANNER_STEPS`]), so that the steering scratch holds
/// 80 steps, not 512 (the quadrotor's takes 10.6 KB instead of 67.6 KB).
pub const STEPS: usize = SteerSettings::PLANNER_STEPS as usize;

/// Stack the firmware reserves for the planner's call chain: the
/// high-water mark measured by stack painting on the emulated chip
/// (`firmware-sim/mcu` logs it and faults when it is exceeded), rounded up.
pub const STACK_RESERVE: usize = 28 * 1024;

/// The quadrotor's stack reserve: its 12-state rollouts, safety filter
/// and the control tick's 12-state frames on top of the planner's go
/// deeper (measured the same way: 41 332 B).
pub const STACK_RESERVE_QUADROTOR: usize = 42 * 1024;

/// The forward pass the firmware checks at boot (normalised Q12 inputs)
/// on the flashed `models/dubins-plan-fixed.s3f`...
pub const BOOT_CHECK_INPUT: [i16; 6] = [4096, -2048, 1000, 3000, -4000, 123];
/// ...and its outputs (Q12), from the portable kernel on the host: the chip
/// runs the DSP kernel and must agree bit for bit.
pub const BOOT_CHECK_OUTPUT: [i16; 2] = [-10384, -7249];

/// The rollouts' scratch memory of the firmware's steering, [`STEPS`]
/// steps long.
pub type FwWork<const NX: usize, const NU: usize> = SteerWork<NX, NU, STEPS>;

/// The forward pass the firmware checks at boot on the flashed
/// `models/quadrotor-fixed.s3f` (int8 weights; normalised Q12 inputs)...
pub const QUADROTOR_BOOT_CHECK_INPUT: [i16; 18] = [
    4096, -2048, 1000, 3000, -4000, 123, 0, 2500, -1500, 800, -800, 64, 4096, 0, -300, 300, 1200,
    -2200,
];
/// ...and its outputs (Q12), from the portable kernel on the host.
pub const QUADROTOR_BOOT_CHECK_OUTPUT: [i16; 4] = [-327, -5947, -6260, 464];

/// S3F's steering as the firmware holds it: `PolicySteer` over the
/// fixed-point policy, unrefined, its rollouts' scratch [`Lent`] from
/// [`Onboard`] (so the steering function itself is a few hundred bytes,
/// and no refinement scratch is held).
pub type FwSteer<'m, D, const NX: usize, const NU: usize> =
    PolicySteer<D, MlpPolicy<'m, 'static, D>, NX, NU, Lent<'m, FwWork<NX, NU>>, STEPS>;

/// The planner's large state: the tree of `N` nodes, its edges kept as
/// what regenerates them (their endpoints in the form `K`), the index,
/// the best path and two edges' controls, [`STEPS`] segments each (the
/// steering's cap: a 512-segment pair took 20.5 KB for the quadrotor).
pub type FwMemory<const NX: usize, const NU: usize, K = Exact<NX>, const N: usize = NODES> =
    StarMemory<NX, NU, N, RegenPool<NX, N, K>, LEGS, STEPS>;

/// One edge's controls in the firmware's planner.
pub type FwControls<const NU: usize> = Controls<NU, STEPS>;

/// The firmware's S3F-RRT* over memory lent from [`Onboard`], on a map of
/// lifetime `'a`.
pub type FwPlanner<
    'a,
    'm,
    D,
    const NX: usize,
    const NU: usize,
    K = Exact<NX>,
    const N: usize = NODES,
> = SteerRrtStar<
    'a,
    D,
    FwSteer<'m, D, NX, NU>,
    NX,
    NU,
    N,
    0,
    RegenPool<NX, N, K>,
    Lent<'m, FwMemory<NX, NU, K, N>>,
    LEGS,
    STEPS,
>;

/// The car's memory.
pub type CarMemory = FwMemory<4, 2>;
/// The car's planner.
pub type CarPlanner<'a, 'm> = FwPlanner<'a, 'm, Dubins, 4, 2>;
/// The trailer's memory.
pub type TrailerMemory = FwMemory<5, 2>;
/// The trailer's planner.
pub type TrailerPlanner<'a, 'm> = FwPlanner<'a, 'm, Trailer, 5, 2>;
/// The quadrotor's memory: its edges' endpoints in 16 bits a coordinate
/// ([`Q11`]: 52-byte edges instead of 100), for the 12 states to fit.
pub type QuadrotorMemory = FwMemory<12, 4, Q11<12>>;
/// The quadrotor's planner.
pub type QuadrotorPlanner<'a, 'm> = FwPlanner<'a, 'm, Quadrotor, 12, 4, Q11<12>>;
/// The quadrotor's onboard memory.
pub type QuadrotorOnboard = Onboard<12, 4, Q11<12>>;

/// Everything large the onboard planning holds, in cells: the loop's
/// planner borrows them ([`Lent`]) for as long as it lives, and a replan
/// (which drops the planner first) borrows them again. `const`, so that a
/// firmware places it in a static initialised at compile time: nothing of
/// its size is ever built on the stack.
pub struct Onboard<const NX: usize, const NU: usize, K = Exact<NX>, const N: usize = NODES> {
    /// The planner's memory.
    pub planner: RefCell<FwMemory<NX, NU, K, N>>,
    /// The rollouts' scratch.
    pub steer: RefCell<FwWork<NX, NU>>,
}

impl<const NX: usize, const NU: usize, K, const N: usize> Onboard<NX, NU, K, N> {
    /// Empty memory.
    pub const fn new() -> Self {
        Self {
            planner: RefCell::new(StarMemory::with_edges(RegenPool::new())),
            steer: RefCell::new(SteerWork::new()),
        }
    }
}

impl<const NX: usize, const NU: usize, K, const N: usize> Default for Onboard<NX, NU, K, N> {
    fn default() -> Self {
        Self::new()
    }
}

/// The firmware's planner for `problem`: S3F-RRT* steered by the armed
/// model under `steer`, in `memory` (refused while another planner holds
/// it: drop that one first).
pub fn planner<'a, 'm, D, K, const NX: usize, const NU: usize, const N: usize>(
    armed: &'m Armed<D>,
    problem: Problem<'a, D, NX, NU>,
    steer: SteerSettings,
    settings: RrtStarSettings,
    memory: &'m Onboard<NX, NU, K, N>,
) -> Result<FwPlanner<'a, 'm, D, NX, NU, K, N>, Error>
where
    D: Dynamics<NX, NU> + Copy,
    K: Endpoint<NX>,
{
    let steer = armed.steer_in(steer, Lent::new(&memory.steer)?)?;
    SteerRrtStar::with_memory(problem, steer, settings, Lent::new(&memory.planner)?)
}

/// Bytes each part of one robot's planning takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MemoryTable {
    /// The robot.
    pub robot: &'static str,
    /// The tree's nodes (state, cost, edge handle, links).
    pub tree: usize,
    /// The edges (what regenerates each).
    pub edges: usize,
    /// The spatial index over the nodes.
    pub index: usize,
    /// Two edges' controls (the one steered, the best of an iteration).
    pub edge_buffers: usize,
    /// The best path (a candidate is extracted in its place).
    pub paths: usize,
    /// The planner's memory (the parts above).
    pub memory: usize,
    /// The planner itself (problem, steering function, counters).
    pub planner: usize,
    /// Of which the steering function (`PolicySteer` without its scratch).
    pub steer: usize,
    /// The rollouts' scratch memory.
    pub steering_scratch: usize,
    /// Refinement's scratch memory: none, refinement is off onboard
    /// (`RefineWork` would take [`MemoryTable::refine_work`]).
    pub refinement_scratch: usize,
    /// What refinement's scratch would take if configured.
    pub refine_work: usize,
    /// Stack reserved ([`STACK_RESERVE`], [`STACK_RESERVE_QUADROTOR`]).
    pub stack: usize,
    /// What must fit the budget: memory, planner, steering scratch, stack.
    pub total: usize,
    /// The budget.
    pub budget: usize,
}

impl MemoryTable {
    /// The table of robot `D` under the firmware's types, with `stack`
    /// reserved.
    pub fn of<D, K, const NX: usize, const NU: usize, const N: usize>(
        budget: usize,
        stack: usize,
    ) -> Self
    where
        D: Dynamics<NX, NU> + 'static,
        K: Endpoint<NX> + 'static,
    {
        use core::mem::size_of;
        let memory = size_of::<FwMemory<NX, NU, K, N>>();
        let planner = size_of::<FwPlanner<'static, 'static, D, NX, NU, K, N>>();
        let steering_scratch = size_of::<FwWork<NX, NU>>();
        Self {
            robot: D::NAME,
            tree: size_of::<Tree<StarNode<NX>, N>>(),
            edges: size_of::<RegenPool<NX, N, K>>(),
            index: size_of::<SpatialIndex<N>>(),
            edge_buffers: 2 * size_of::<FwControls<NU>>(),
            paths: size_of::<Path<NX, NU, MAX_LEGS>>(),
            memory,
            planner,
            steer: size_of::<FwSteer<'static, D, NX, NU>>(),
            steering_scratch,
            refinement_scratch: 0,
            refine_work: size_of::<RefineWork<NX, NU>>(),
            stack,
            total: memory + planner + steering_scratch + stack,
            budget,
        }
    }

    /// The tables of the robots the firmware plans for.
    pub fn all() -> [Self; 3] {
        [
            Self::of::<Dubins, Exact<4>, 4, 2, NODES>(BUDGET_2D, STACK_RESERVE),
            Self::of::<Trailer, Exact<5>, 5, 2, NODES>(BUDGET_2D, STACK_RESERVE),
            Self::of::<Quadrotor, Q11<12>, 12, 4, NODES>(BUDGET_QUADROTOR, STACK_RESERVE_QUADROTOR),
        ]
    }

    /// Whether the total fits the budget.
    pub fn fits(&self) -> bool {
        self.total <= self.budget
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_boot_check_is_the_portable_kernels_forward_pass() {
        #[repr(C, align(4))]
        struct Flash<T: ?Sized>(T);
        static BLOB: &Flash<[u8]> = &Flash(*include_bytes!("../../models/dubins-plan-fixed.s3f"));
        let m = s3f_core::policy::load_model::<Dubins, 4, 2>(&BLOB.0).unwrap();
        assert!(m.mlp.is_none(), "the firmware's blob is fixed-point only");
        let mut y = [0i16; 2];
        m.mlp_q.forward(&BOOT_CHECK_INPUT, &mut y).unwrap();
        assert_eq!(y, BOOT_CHECK_OUTPUT);
    }

    #[test]
    fn the_quadrotor_boot_check_is_the_portable_kernels_forward_pass() {
        #[repr(C, align(4))]
        struct Flash<T: ?Sized>(T);
        static BLOB: &Flash<[u8]> = &Flash(*include_bytes!("../../models/quadrotor-fixed.s3f"));
        let m = s3f_core::policy::load_model::<Quadrotor, 12, 4>(&BLOB.0).unwrap();
        assert!(m.mlp.is_none(), "the firmware's blob is fixed-point only");
        assert_eq!(m.header.q_bits, 8, "int8 weights: 256 KiB of flash");
        assert!(BLOB.0.len() <= 256 * 1024, "{} bytes", BLOB.0.len());
        let mut y = [0i16; 4];
        m.mlp_q
            .forward(&QUADROTOR_BOOT_CHECK_INPUT, &mut y)
            .unwrap();
        assert_eq!(y, QUADROTOR_BOOT_CHECK_OUTPUT);
    }

    #[test]
    fn the_firmware_fits_its_budget() {
        for t in MemoryTable::all() {
            assert!(t.fits(), "{t:?}");
            // The parts are the planner's and the steering's own.
            assert!(t.tree + t.edges + t.index + t.edge_buffers + t.paths <= t.memory);
            assert!(t.steer < t.planner && t.planner < 2048, "{t:?}");
        }
    }
}
