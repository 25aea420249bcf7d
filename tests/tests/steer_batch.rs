//! S3F-RRT*'s NearTo candidates steered in a batch (their policies'
//! rollouts in lockstep, then the images of those that want one: a
//! `PolicySteer` over a `SteerScratch`) grow the same tree as one steering
//! call at a time (over a bare `SteerWork`, which has no lockstep tracks):
//! every call's controls are what it gives alone. The shipped planning
//! models in fixed point, a generated map per robot.

use host_tools::io::problems::{generate, GenSettings};
use host_tools::robot::RobotKind;
use host_tools::run::S3F_CAP;
use host_tools::steering;
use s3f_core::edge::{ControlsView, Steer};
use s3f_core::planner::{Planner, Problem, RrtStarSettings, SteerRrtStar};
use s3f_core::policy::MlpPolicy;
use s3f_core::robot::{Dubins, Dynamics, Quadrotor, Trailer};
use s3f_core::space::GoalRegion;
use s3f_core::steer::{PolicySteer, SteerSettings, SteerWork};
use s3f_core::Real;

/// A steering function counting the batches it steered.
struct Counting<S> {
    inner: S,
    batches: u64,
}

impl<S: Steer<NX, NU>, const NX: usize, const NU: usize> Steer<NX, NU> for Counting<S> {
    fn steer(&mut self, from: &[Real; NX], to: &[Real; NX], out: &mut ControlsView<NU>) -> bool {
        self.inner.steer(from, to, out)
    }
    fn steer_valid(
        &mut self,
        from: &[Real; NX],
        to: &[Real; NX],
        out: &mut ControlsView<NU>,
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    ) -> bool {
        self.inner.steer_valid(from, to, out, valid)
    }
    fn time_to(&mut self, from: &[Real; NX], to: &[Real; NX]) -> Option<Real> {
        self.inner.time_to(from, to)
    }
    fn batch_capacity(&self) -> usize {
        self.inner.batch_capacity()
    }
    fn steer_batch(
        &mut self,
        queries: &[([Real; NX], [Real; NX])],
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    ) -> bool {
        let ok = self.inner.steer_batch(queries, valid);
        self.batches += ok as u64;
        ok
    }
    fn take_batch(&mut self, i: usize, out: &mut ControlsView<NU>) -> bool {
        self.inner.take_batch(i, out)
    }
}

fn same_tree<D: Dynamics<NX, NU> + Default + Send + Sync, const NX: usize, const NU: usize>(
    kind: RobotKind,
    blob: &[u8],
    rounds: u32,
) {
    let m = steering::load::<D, NX, NU>(blob).unwrap();
    let gen = GenSettings {
        count: 1,
        maps: 1,
        seed: 4242,
        ..GenSettings::default()
    };
    let (maps, probs) = generate(kind, &gen).unwrap();
    let g = &probs[0];
    let start = <[Real; NX]>::try_from(&g.start[..]).unwrap();
    let goal = <[Real; NX]>::try_from(&g.goal[..]).unwrap();
    let robot = D::default();
    let prop = m.header.propagator();
    let pr = Problem::new(robot, maps[0].view(), start, GoalRegion::new(goal), prop).unwrap();
    let settings = RrtStarSettings {
        seed: 3,
        ..RrtStarSettings::for_robot::<D, NX, NU>()
    };
    let st = m
        .header
        .steer_settings()
        .for_planner(settings.r_error, SteerSettings::PLANNER_STEPS);
    let settings = RrtStarSettings {
        steer_horizon: st.steps as Real * prop.tau,
        ..settings
    };
    let policy = || MlpPolicy::new(robot, &m, true).unwrap();
    let batched = Counting {
        inner: PolicySteer::new(robot, policy(), prop, st).unwrap(),
        batches: 0,
    };
    let single = Counting {
        inner: PolicySteer::with_scratch(robot, policy(), prop, st, SteerWork::<NX, NU>::new())
            .unwrap(),
        batches: 0,
    };
    host_tools::run::with_big_stack(|| {
        let mut a = Box::new(
            SteerRrtStar::<_, _, NX, NU, S3F_CAP, { S3F_CAP * 48 }>::new(pr, batched, settings)
                .unwrap(),
        );
        let mut b = Box::new(
            SteerRrtStar::<_, _, NX, NU, S3F_CAP, { S3F_CAP * 48 }>::new(pr, single, settings)
                .unwrap(),
        );
        for _ in 0..rounds {
            a.step(10);
            b.step(10);
            assert_eq!(a.stats(), b.stats(), "{}", D::NAME);
            assert_eq!(a.counts(), b.counts(), "{}", D::NAME);
            assert_eq!(a.best(), b.best(), "{}", D::NAME);
        }
        let xa: Vec<_> = a.tree().iter().map(|(_, n)| n.state).collect();
        let xb: Vec<_> = b.tree().iter().map(|(_, n)| n.state).collect();
        assert_eq!(xa, xb, "{}", D::NAME);
        // Batches ran, and only over the lockstep tracks (a batch may
        // steer a candidate the search then skips, so its calls are at
        // least the single calls).
        assert!(a.steering().batches > 0, "{}", D::NAME);
        assert_eq!(b.steering().batches, 0, "{}", D::NAME);
        assert!(a.steer_calls() >= b.steer_calls(), "{}", D::NAME);
        assert!(a.counts().steers_to > 0, "{}", D::NAME);
    });
}

#[test]
fn batched_steer_calls_grow_the_same_tree_as_single_ones() {
    same_tree::<Dubins, 4, 2>(
        RobotKind::Dubins,
        include_bytes!("../../models/dubins-plan.s3f"),
        30,
    );
    same_tree::<Trailer, 5, 2>(
        RobotKind::Trailer,
        include_bytes!("../../models/trailer.s3f"),
        20,
    );
    same_tree::<Quadrotor, 12, 4>(
        RobotKind::Quadrotor,
        include_bytes!("../../models/quadrotor.s3f"),
        8,
    );
}
