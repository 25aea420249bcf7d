//! Boot: take the model blob from "flash" (a `&'static [u8]`), check it and
//! build S3F's steering function from it, without allocating. A bad blob is
//! a boot fault with the loader's reason, never a panic: the loader checks
//! the checksum, every length (with checked arithmetic), and the header's
//! numbers (tau and sub-steps finite and positive, steering settings in
//! range, a finite normalisation); boot adds the one check only the loop
//! can make, that the model's control period is the loop's.

use s3f_core::integrate::Propagator;
use s3f_core::model::{Model, ModelError};
use s3f_core::policy::{load_model, MlpPolicy};
use s3f_core::robot::Dynamics;
use s3f_core::steer::{PolicySteer, SteerSettings};

/// Why boot refused the flashed model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BootError {
    /// The blob itself (truncated, corrupted, wrong robot, ...).
    Model(ModelError),
    /// The blob loads but its policy does not fit the robot.
    Policy(s3f_core::Error),
    /// The model was trained with another control period (tau or RK4
    /// sub-steps) than the loop's.
    WrongTau,
}

impl From<ModelError> for BootError {
    fn from(e: ModelError) -> Self {
        BootError::Model(e)
    }
}

/// Check the flashed blob for robot `D`.
pub fn load<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    flash: &'static [u8],
) -> Result<Model<'static>, BootError> {
    Ok(load_model::<D, NX, NU>(flash)?)
}

/// [`load`] for a loop ticking at `prop`: a model of another control
/// period is refused here, before anything is built from it.
pub fn load_for<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    flash: &'static [u8],
    prop: Propagator,
) -> Result<Model<'static>, BootError> {
    let model = load::<D, NX, NU>(flash)?;
    if model.header.propagator() != prop {
        return Err(BootError::WrongTau);
    }
    Ok(model)
}

/// S3F's steering function over a loaded model, for a loop ticking at
/// `prop` (which must be the model's control period).
pub fn steer<'m, D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    model: &'m Model<'static>,
    prop: Propagator,
    fixed_point: bool,
) -> Result<PolicySteer<D, MlpPolicy<'m, 'static, D>, NX, NU>, BootError> {
    if model.header.propagator() != prop {
        return Err(BootError::WrongTau);
    }
    let policy = MlpPolicy::new(robot, model, fixed_point).map_err(BootError::Policy)?;
    let settings = model.header.steer_settings();
    PolicySteer::new(robot, policy, prop, settings).map_err(BootError::Policy)
}

/// [`steer`] with more flashed models compared beside the main one (an
/// ensemble, s3f-core's `PolicySteer::with_others`): each must be for the
/// same robot and control period; at most `MAX_ENSEMBLE` models in all.
pub fn steer_ensemble<'m, D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    robot: D,
    model: &'m Model<'static>,
    others: &'m [Model<'static>],
    prop: Propagator,
    fixed_point: bool,
) -> Result<PolicySteer<D, MlpPolicy<'m, 'static, D>, NX, NU>, BootError> {
    let mut steer = steer(robot, model, prop, fixed_point)?;
    for m in others {
        if m.header.propagator() != prop {
            return Err(BootError::WrongTau);
        }
        let p = MlpPolicy::new(robot, m, fixed_point).map_err(BootError::Policy)?;
        steer.add_other(p).map_err(BootError::Policy)?;
    }
    Ok(steer)
}

/// A model that passed every boot check, with what it was checked for.
#[derive(Clone, Debug)]
pub struct Armed<D> {
    /// The robot.
    pub robot: D,
    /// The flashed model.
    pub model: Model<'static>,
    /// The loop's control period (the model's).
    pub prop: Propagator,
    /// Whether the policy runs in fixed point.
    pub fixed_point: bool,
}

impl<D: Copy> Armed<D> {
    /// The armed model's policy.
    pub fn policy(&self) -> MlpPolicy<'_, 'static, D> {
        MlpPolicy {
            robot: self.robot,
            model: &self.model,
            fixed_point: self.fixed_point,
        }
    }

    /// S3F's steering function over the armed model, with the model's
    /// rollout settings (checked at boot), owning its scratch.
    pub fn steer<const NX: usize, const NU: usize>(
        &self,
    ) -> Result<PolicySteer<D, MlpPolicy<'_, 'static, D>, NX, NU>, s3f_core::Error>
    where
        D: Dynamics<NX, NU>,
    {
        self.steer_with(self.model.header.steer_settings())
    }

    /// The same with other rollout settings (a planner's cap on the steps,
    /// its reward radius); settings that cannot steer are refused.
    pub fn steer_with<const NX: usize, const NU: usize>(
        &self,
        settings: SteerSettings,
    ) -> Result<PolicySteer<D, MlpPolicy<'_, 'static, D>, NX, NU>, s3f_core::Error>
    where
        D: Dynamics<NX, NU>,
    {
        PolicySteer::new(self.robot, self.policy(), self.prop, settings)
    }

    /// The same over scratch memory `M` the caller lends (a firmware's
    /// static, so that no steering scratch is ever built on the stack),
    /// whose rollouts hold `STEPS` steps (at least the settings' steps).
    pub fn steer_in<M, const NX: usize, const NU: usize, const STEPS: usize>(
        &self,
        settings: SteerSettings,
        scratch: M,
    ) -> Result<PolicySteer<D, MlpPolicy<'_, 'static, D>, NX, NU, M, STEPS>, s3f_core::Error>
    where
        D: Dynamics<NX, NU>,
    {
        PolicySteer::with_scratch(self.robot, self.policy(), self.prop, settings, scratch)
    }
}

/// Everything boot can refuse, checked before the robot is armed: the blob
/// for robot `D` (checksum, version, robot, sizes), that its policy runs in
/// the chosen arithmetic (`fixed_point`, or f32 if the blob carries an f32
/// network), its steering settings, and that it was trained at the loop's
/// control period `prop`.
pub fn arm<D: Dynamics<NX, NU>, const NX: usize, const NU: usize>(
    flash: &'static [u8],
    robot: D,
    prop: Propagator,
    fixed_point: bool,
) -> Result<Armed<D>, BootError> {
    let model = load::<D, NX, NU>(flash)?;
    if model.header.propagator() != prop {
        return Err(BootError::WrongTau);
    }
    MlpPolicy::new(robot, &model, fixed_point).map_err(BootError::Policy)?;
    model
        .header
        .steer_settings()
        .validate()
        .map_err(BootError::Policy)?;
    Ok(Armed {
        robot,
        model,
        prop,
        fixed_point,
    })
}
