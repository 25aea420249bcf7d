//! The plant the loop drives: what it measures and what its actuators do.
//!
//! [`Plant`] is the loop's whole view of the robot, so the same loop runs
//! against hardware, an onboard model or [`SimPlant`]: the robot's dynamics
//! integrated with RK4 at the planner's propagator, disturbed the way a real
//! robot is (seeded, so every run repeats): process noise on every velocity
//! and rate, an actuator gain error fixed per run plus noise per step, and
//! an occasional push. It also keeps the ground truth the tests judge the
//! loop by: whether the robot ever touched an obstacle (at every RK4
//! sub-step) and its smallest clearance.

use s3f_core::collision::footprint_collides;
use s3f_core::integrate::{rk4_step, Propagator};
use s3f_core::map::{MapRef, WORLD_MIN, WORLD_SIZE};
use s3f_core::rng::Rng;
use s3f_core::robot::{DimKind, Dynamics, Footprint};
use s3f_core::space::normalize;
use s3f_core::{Error, Real};

/// What the loop reads and drives.
pub trait Plant<const NX: usize, const NU: usize> {
    /// The measured state.
    fn state(&self) -> [Real; NX];
    /// Hold `u` for one control period.
    fn apply(&mut self, u: &[Real; NU]);
}

/// How [`SimPlant`] departs from the model. `Default`: not at all.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Disturbance {
    /// Seed of every random draw.
    pub seed: u64,
    /// Standard deviation of the white noise added to each velocity (m/s)
    /// and each angular rate (rad/s) after every control period.
    pub process: Real,
    /// Standard deviation of each actuator's gain error, drawn once per run
    /// (0.05: a motor 5 % weaker or stronger than the model says).
    pub gain: Real,
    /// Standard deviation of each actuator's additive noise per period, as
    /// a fraction of its range.
    pub actuator: Real,
    /// Probability per control period of a push.
    pub push_probability: Real,
    /// Speed a push adds (m/s), in a random direction over the velocity
    /// dimensions (along the heading, either way, for the car-likes).
    pub push: Real,
}

impl Default for Disturbance {
    fn default() -> Self {
        Self {
            seed: 0,
            process: 0.0,
            gain: 0.0,
            actuator: 0.0,
            push_probability: 0.0,
            push: 0.0,
        }
    }
}

impl Disturbance {
    /// Refuse negative or non-finite sizes and probabilities outside [0, 1].
    pub fn validate(&self) -> Result<(), Error> {
        for (v, name) in [
            (self.process, "process noise"),
            (self.gain, "actuator gain error"),
            (self.actuator, "actuator noise"),
            (self.push, "push"),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::InvalidSetting(name));
            }
        }
        if !(0.0..=1.0).contains(&self.push_probability) {
            return Err(Error::InvalidSetting("push_probability"));
        }
        Ok(())
    }
}

/// A simulated robot: the model's dynamics with [`Disturbance`]s, checked
/// against the world's map at every RK4 sub-step.
#[derive(Clone, Debug)]
pub struct SimPlant<'m, D, const NX: usize, const NU: usize> {
    robot: D,
    prop: Propagator,
    world: MapRef<'m>,
    x: [Real; NX],
    rng: Rng,
    settings: Disturbance,
    gain: [Real; NU],
    pushes: u32,
    collided: bool,
    min_clearance: Real,
    periods: u32,
}

/// Clearances are looked for this far (m); farther counts as this far.
pub const CLEARANCE_REACH: Real = 2.0;

impl<'m, D: Dynamics<NX, NU>, const NX: usize, const NU: usize> SimPlant<'m, D, NX, NU> {
    /// A plant at `x0` in `world`.
    pub fn new(
        robot: D,
        prop: Propagator,
        world: MapRef<'m>,
        x0: [Real; NX],
        settings: Disturbance,
    ) -> Result<Self, Error> {
        settings.validate()?;
        prop.validate()?;
        let mut rng = Rng::new(settings.seed);
        let gain = core::array::from_fn(|_| 1.0 + settings.gain * rng.normal());
        let min_clearance = clearance(&world, &robot.footprint(&x0));
        Ok(Self {
            robot,
            prop,
            world,
            x: x0,
            rng,
            settings,
            gain,
            pushes: 0,
            collided: min_clearance < 0.0,
            min_clearance,
            periods: 0,
        })
    }

    /// The world changes (an obstacle appears): collisions are judged
    /// against `world` from now on.
    pub fn set_world(&mut self, world: MapRef<'m>) {
        self.world = world;
    }

    /// Pushes so far.
    pub fn pushes(&self) -> u32 {
        self.pushes
    }

    /// Whether the footprint ever overlapped an obstacle.
    pub fn collided(&self) -> bool {
        self.collided
    }

    /// The smallest clearance seen (m; negative: overlap), at the end of
    /// each period.
    pub fn min_clearance(&self) -> Real {
        self.min_clearance
    }

    /// Control periods simulated.
    pub fn periods(&self) -> u32 {
        self.periods
    }

    /// The actuators' gain errors of this run.
    pub fn gains(&self) -> &[Real; NU] {
        &self.gain
    }

    fn disturb_control(&mut self, u: &[Real; NU]) -> [Real; NU] {
        let b = self.robot.control_bounds();
        core::array::from_fn(|j| {
            let noise = self.settings.actuator * (b[j].1 - b[j].0) * self.rng.normal();
            (self.gain[j] * u[j] + noise).clamp(b[j].0, b[j].1)
        })
    }

    fn disturb_state(&mut self) {
        let bounds = self.robot.state_bounds();
        for i in 0..NX {
            if matches!(D::KINDS[i], DimKind::Velocity | DimKind::Rate) {
                self.x[i] += self.settings.process * self.rng.normal();
            }
        }
        if self.settings.push > 0.0 && self.rng.unit() < self.settings.push_probability {
            self.push(self.settings.push);
        }
        // A motor saturates: velocities and rates stay within the robot's bounds.
        for (i, (lo, hi)) in bounds.iter().enumerate() {
            if matches!(D::KINDS[i], DimKind::Velocity | DimKind::Rate) {
                self.x[i] = self.x[i].clamp(*lo, *hi);
            }
        }
    }

    /// Push the robot now: add `speed` (m/s) in a random direction over the
    /// velocity dimensions (a scenario's scheduled push; random ones come
    /// from [`Disturbance`]). Velocities stay within the robot's bounds.
    pub fn push(&mut self, speed: Real) {
        self.pushes += 1;
        let mut dir = [0.0 as Real; NX];
        let mut norm = 0.0;
        for (i, d) in dir.iter_mut().enumerate() {
            if D::KINDS[i] == DimKind::Velocity {
                *d = self.rng.normal();
                norm += *d * *d;
            }
        }
        let norm = libm::sqrtf(norm);
        let bounds = self.robot.state_bounds();
        if norm > 0.0 {
            for i in 0..NX {
                if D::KINDS[i] == DimKind::Velocity {
                    self.x[i] = (self.x[i] + speed * dir[i] / norm).clamp(bounds[i].0, bounds[i].1);
                }
            }
        }
    }
}

impl<D: Dynamics<NX, NU>, const NX: usize, const NU: usize> Plant<NX, NU>
    for SimPlant<'_, D, NX, NU>
{
    fn state(&self) -> [Real; NX] {
        self.x
    }

    fn apply(&mut self, u: &[Real; NU]) {
        let u = self.disturb_control(u);
        let h = self.prop.h();
        for _ in 0..self.prop.substeps {
            self.x = rk4_step(&self.robot, &self.x, &u, h);
            normalize::<D, NX, NU>(&mut self.x);
            if footprint_collides(&self.world, &self.robot.footprint(&self.x)) {
                self.collided = true;
            }
        }
        self.disturb_state();
        let c = clearance(&self.world, &self.robot.footprint(&self.x));
        self.collided |= c < 0.0;
        self.min_clearance = self.min_clearance.min(c);
        self.periods += 1;
    }
}

/// Distance from a footprint to the nearest obstacle (m), up to
/// [`CLEARANCE_REACH`]; negative when they overlap (by how far the nearest
/// obstacle reaches inside the radius). Cells outside the grid are
/// obstacles, as for collision checking; the quadrotor's sphere is measured
/// to the obstacle columns in 3-D.
pub fn clearance(map: &MapRef<'_>, fp: &Footprint) -> Real {
    match *fp {
        Footprint::Discs {
            centers,
            count,
            radius,
        } => centers
            .iter()
            .take(count)
            .map(|c| nearest(map, c[0], c[1], None) - radius)
            .fold(CLEARANCE_REACH, Real::min),
        Footprint::Sphere { center, radius } => {
            nearest(map, center[0], center[1], Some(center[2])) - radius
        }
    }
}

/// Distance from (x, y) (at height `z` for columns) to the nearest occupied
/// cell within reach.
fn nearest(map: &MapRef<'_>, x: Real, y: Real, z: Option<Real>) -> Real {
    let r = CLEARANCE_REACH;
    let (c0, r1) = map.cell_of(x - r, y - r);
    let (c1, r0) = map.cell_of(x + r, y + r);
    let s = map.cell_size();
    let mut best = r * r;
    for row in r0..=r1 {
        for col in c0..=c1 {
            let Some(h) = map.height(col, row) else {
                continue;
            };
            let x0 = WORLD_MIN + col as Real * s;
            let y1 = WORLD_MIN + WORLD_SIZE - row as Real * s;
            let dx = (x0 - x).max(0.0).max(x - (x0 + s));
            let dy = ((y1 - s) - y).max(0.0).max(y - y1);
            let dz = z.map_or(0.0, |z| (z - h).max(0.0));
            best = best.min(dx * dx + dy * dy + dz * dz);
        }
    }
    libm::sqrtf(best)
}

#[cfg(test)]
mod tests {
    use super::*;
    use s3f_core::map::{Grid, FULL};
    use s3f_core::robot::{Dubins, Quadrotor};

    #[test]
    fn clearance_measures_to_the_nearest_cell() {
        // 10 x 10 map of 1 m cells; cell (5, 4) spans x in [0, 1], y in [0, 1].
        let mut g = Grid::<100>::new(10).unwrap();
        g.set(5, 4, FULL).unwrap();
        let d = Dubins::default();
        let c = clearance(&g.view(), &d.footprint(&[-1.0, 0.5, 0.0, 0.0]));
        assert!((c - 0.85).abs() < 1e-5, "{c}");
        let c = clearance(&g.view(), &d.footprint(&[-0.1, 0.5, 0.0, 0.0]));
        assert!((c + 0.05).abs() < 1e-5, "{c}");
        // Far from everything: the reach. The grid's edge is an obstacle.
        let g = Grid::<100>::new(10).unwrap();
        let c = clearance(&g.view(), &d.footprint(&[0.0, 0.0, 0.0, 0.0]));
        assert_eq!(c, CLEARANCE_REACH - 0.15);
        let c = clearance(&g.view(), &d.footprint(&[4.5, 0.0, 0.0, 0.0]));
        assert!((c - 0.35).abs() < 1e-5, "{c}");
    }

    #[test]
    fn a_low_column_is_cleared_from_above() {
        let mut g = Grid::<100>::new(10).unwrap();
        g.set(5, 4, 2).unwrap(); // 1 m high
        let q = Quadrotor::default();
        let mut x = [0.0; 12];
        (x[0], x[1], x[2]) = (0.5, 0.5, 1.5);
        let c = clearance(&g.view(), &q.footprint(&x));
        assert!((c - 0.35).abs() < 1e-5, "{c}");
    }

    #[test]
    fn an_undisturbed_plant_is_the_model_and_a_seeded_one_repeats() {
        let g = Grid::<900>::new(30).unwrap();
        let d = Dubins::default();
        let p = Propagator::default();
        let x0 = [0.0, 0.0, 0.0, 0.0];
        let mut exact = SimPlant::new(d, p, g.view(), x0, Disturbance::default()).unwrap();
        let mut x = x0;
        for _ in 0..40 {
            exact.apply(&[1.0, 0.3]);
            x = crate::track::nominal_step(&d, &p, &x, &[1.0, 0.3]);
        }
        assert_eq!(exact.state(), x);
        let noisy = Disturbance {
            seed: 3,
            process: 0.02,
            gain: 0.05,
            actuator: 0.02,
            push_probability: 0.1,
            push: 0.5,
        };
        let run = || {
            let mut s = SimPlant::new(d, p, g.view(), x0, noisy).unwrap();
            for _ in 0..40 {
                s.apply(&[1.0, 0.3]);
            }
            (s.state(), s.pushes())
        };
        let (a, pushes) = run();
        assert_eq!(run(), (a, pushes));
        assert!(pushes > 0 && a != x, "{pushes} {a:?}");
        assert!(Disturbance {
            push_probability: 1.5,
            ..noisy
        }
        .validate()
        .is_err());
    }
}
