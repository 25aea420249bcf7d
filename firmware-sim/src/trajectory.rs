//! A plan as the control tick follows it: every control step's nominal
//! state, control and feedback gain, computed once by the planner task
//! when the plan is adopted and stored in fixed memory.
//!
//! Why: the tick used to linearise `horizon` steps of the nominal (RK4 by
//! central differences, 180 one-step propagations for the car) and run a
//! Riccati pass every tick, 4.1 M instructions on the Cortex-M4F, over the
//! 40 ms deadline at 64 MHz on its own. Each step of a plan is now
//! linearised once, the gain of every window of `horizon` steps comes out
//! of the stored linearisations, and the tick only looks the step up: the
//! gains are the ones the tick computed before (the same windows, the
//! same arithmetic), at a fraction of the work, and off the tick.

use crate::track::{window_gain, zero_linear, Gain, Linear, TrackSettings, MAX_HORIZON};
use s3f_core::robot::Dynamics;
use s3f_core::Real;

/// Control steps a trajectory holds by default (32 s at the 50 ms step):
/// the car's and the trailer's plans on BARN grids take 10 to 25 s.
pub const DEFAULT_STEPS: usize = 640;

/// One control step of the plan.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Point<const NX: usize, const NU: usize> {
    /// The nominal state at the step's start.
    pub x: [Real; NX],
    /// The plan's control over the step (the hold control at the end).
    pub u: [Real; NU],
    /// The feedback gain on the error from `x` (`None` where the Riccati
    /// pass broke down: the nominal control unchanged).
    pub gain: Option<Gain<NX, NU>>,
    /// Where the step is in the plan: leg and step within it.
    pub leg: u16,
    /// Step within `leg`.
    pub step: u16,
}

/// The plan's steps, one more than its controls: the last is the plan's
/// end, with the gain of holding at rest there (its velocities zero,
/// [`Trajectory::rest`]).
#[derive(Debug)]
pub struct Trajectory<const NX: usize, const NU: usize, const S: usize> {
    points: heapless::Vec<Point<NX, NU>, S>,
    rest: [Real; NX],
}

impl<const NX: usize, const NU: usize, const S: usize> Default for Trajectory<NX, NU, S> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const NX: usize, const NU: usize, const S: usize> Trajectory<NX, NU, S> {
    /// An empty trajectory (`const`: it lives in a static on the chip).
    pub const fn new() -> Self {
        Self {
            points: heapless::Vec::new(),
            rest: [0.0; NX],
        }
    }

    /// Forget the plan.
    pub fn clear(&mut self) {
        self.points.clear();
    }

    /// Append a step; `false` when full.
    pub fn push(&mut self, p: Point<NX, NU>) -> bool {
        self.points.push(p).is_ok()
    }

    /// Control steps: the index of the end point.
    pub fn steps(&self) -> usize {
        self.points.len().saturating_sub(1)
    }

    /// Step `i` (`None` past the end).
    pub fn get(&self, i: usize) -> Option<&Point<NX, NU>> {
        self.points.get(i)
    }

    /// Step `i`, or the end past it (`None` when empty).
    pub fn at(&self, i: usize) -> Option<&Point<NX, NU>> {
        self.points.get(i.min(self.steps()))
    }

    /// Set step `i`'s gain.
    pub fn set_gain(&mut self, i: usize, gain: Option<Gain<NX, NU>>) {
        if let Some(p) = self.points.get_mut(i) {
            p.gain = gain;
        }
    }

    /// Where the plan comes to rest: its end with velocities zero.
    pub fn rest(&self) -> &[Real; NX] {
        &self.rest
    }

    /// Set the rest point.
    pub fn set_rest(&mut self, rest: [Real; NX]) {
        self.rest = rest;
    }
}

/// The planner task's scratch for computing a trajectory's gains: the
/// linearisations of the last `horizon` steps. `const`, for a static on
/// the chip (the trailer's is 4.5 KB, more than the stack can spare).
pub struct GainWork<const NX: usize, const NU: usize> {
    ring: [Linear<NX, NU>; MAX_HORIZON],
    /// Steps linearised so far.
    have: usize,
    /// Of which the first past the end (hold at rest), kept once.
    tail: Option<Linear<NX, NU>>,
    /// Gains computed so far.
    done: usize,
}

impl<const NX: usize, const NU: usize> Default for GainWork<NX, NU> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const NX: usize, const NU: usize> GainWork<NX, NU> {
    /// Empty scratch.
    pub const fn new() -> Self {
        Self {
            ring: [zero_linear(); MAX_HORIZON],
            have: 0,
            tail: None,
            done: 0,
        }
    }

    /// Start a new trajectory's gains.
    pub fn reset(&mut self) {
        (self.have, self.tail, self.done) = (0, None, 0);
    }

    /// Gains computed so far.
    pub fn done(&self) -> usize {
        self.done
    }

    /// The gain of the next step: the window of `horizon` steps from it
    /// (past the plan's end, the hold at rest), linearised by `lin` (given
    /// a step's index, the end's included), each step once. `None` when
    /// every step, the end's too, has its gain.
    ///
    /// The windows are the ones the tick built every tick before: the
    /// steps `k..k + horizon`, the end state under the hold control, then
    /// the rest point under it; the end's own gain is the hold's at rest.
    pub fn next_gain<D: Dynamics<NX, NU>>(
        &mut self,
        robot: &D,
        settings: &TrackSettings,
        steps: usize,
        mut lin: impl FnMut(usize) -> Linear<NX, NU>,
    ) -> Option<Option<Gain<NX, NU>>> {
        let h = settings.horizon as usize;
        let k = self.done;
        if k > steps || h == 0 || h > MAX_HORIZON {
            return None;
        }
        if k == steps {
            // The end: the hold at rest, every step of the window alike.
            let tail = *self.tail.get_or_insert_with(|| lin(steps + 1));
            self.done += 1;
            return Some(window_gain(robot, settings, (0..h).map(|_| &tail)));
        }
        while self.have < k + h {
            let j = self.have;
            let l = if j > steps {
                *self.tail.get_or_insert_with(|| lin(steps + 1))
            } else {
                lin(j)
            };
            self.ring[j % h] = l;
            self.have += 1;
        }
        self.done += 1;
        let ring = &self.ring;
        Some(window_gain(
            robot,
            settings,
            (k..k + h).rev().map(|j| &ring[j % h]),
        ))
    }
}

/// Control steps the chip's trajectory holds (25.6 s at the 50 ms step):
/// what its RAM leaves beside the planner's budget.
pub const CHIP_STEPS: usize = 512;

/// Control steps the quadrotor's chip trajectory holds (9.6 s): what its
/// RAM leaves beside its 170 KiB planner budget, a step of 12 states and
/// a 4 x 12 gain being 264 B (its plans on BARN grid 97's crossing on the
/// chip took 62 to 148 steps).
pub const QUADROTOR_CHIP_STEPS: usize = 192;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::link::Link;
    use crate::memory::{BUDGET_2D, BUDGET_QUADROTOR};
    use crate::track::{linearise, lqr_gain, nominal_step, Reference};
    use core::mem::size_of;
    use s3f_core::integrate::Propagator;
    use s3f_core::robot::{Dubins, Quadrotor, Trailer};

    /// The gains from stored linearisations are the ones the tick computed
    /// every tick before: each step's window of `horizon` nominal steps,
    /// then the end under the hold control, then rest.
    #[test]
    fn stored_gains_are_the_per_tick_gains() {
        let d = Dubins::default();
        let prop = Propagator::default();
        let settings = TrackSettings::default();
        let h = settings.horizon as usize;
        let us: [[Real; 2]; 40] =
            core::array::from_fn(|k| if k < 20 { [1.0, 0.4] } else { [-0.5, -0.3] });
        let mut xs = [[0.0 as Real; 4]; 41];
        for k in 0..40 {
            xs[k + 1] = nominal_step(&d, &prop, &xs[k], &us[k]);
        }
        let n = us.len();
        let hold = d.hold_control();
        let end = xs[n];
        let rest = [end[0], end[1], end[2], 0.0];
        let mut work = GainWork::<4, 2>::new();
        for k in 0..=n {
            let lin = |j: usize| match j {
                j if j < n => linearise(&d, &prop, &xs[j], &us[j]),
                j if j == n => linearise(&d, &prop, &end, &hold),
                _ => linearise(&d, &prop, &rest, &hold),
            };
            let stored = work.next_gain(&d, &settings, n, lin).unwrap();
            // The tick's reference at step k, as it was built.
            let mut r = Reference::new();
            if k < n {
                r.reset(xs[k]);
                for j in k..k + h {
                    let (u, y) = if j < n {
                        (us[j], xs[j + 1])
                    } else {
                        (hold, rest)
                    };
                    r.push(u, y);
                }
            } else {
                r.hold(rest, hold, h);
            }
            assert_eq!(stored, lqr_gain(&d, &prop, &settings, &r), "step {k}");
            assert!(stored.is_some());
        }
        assert!(work
            .next_gain(&d, &settings, n, |_| unreachable!())
            .is_none());
    }

    /// The loop's shared state and the gains' scratch fit the RAM the chip
    /// leaves beside the planner's budget, with the map and the map update
    /// (`--nocapture` prints the sizes for docs/firmware.md).
    #[test]
    fn the_chips_loop_fits_beside_the_planner() {
        fn check<D, const NX: usize, const NU: usize, const S: usize>(name: &str, budget: usize) {
            let room = 256 * 1024 - budget;
            let (point, trajectory) = (
                size_of::<Point<NX, NU>>(),
                size_of::<Trajectory<NX, NU, S>>(),
            );
            let (link, gains) = (
                size_of::<Link<'static, D, NX, NU, S>>(),
                size_of::<GainWork<NX, NU>>(),
            );
            eprintln!(
                "{name}: {S} steps of {point} B, trajectory {trajectory} B, link {link} B, gains' scratch {gains} B, with the maps {} of {room} B",
                link + gains + 2 * 900
            );
            assert!(
                link + gains + 2 * 900 <= room,
                "{name}: {} of {room}",
                link + gains
            );
        }
        check::<Dubins, 4, 2, CHIP_STEPS>("car", BUDGET_2D);
        check::<Trailer, 5, 2, CHIP_STEPS>("trailer", BUDGET_2D);
        check::<Quadrotor, 12, 4, QUADROTOR_CHIP_STEPS>("quadrotor", BUDGET_QUADROTOR);
    }
}
