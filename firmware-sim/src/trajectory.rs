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

/// Control steps a trajectory ring holds on the host (32 s at the 50 ms
/// step): every plan of the host missions (10 to 25 s on BARN grids) is
/// computed whole when it is adopted.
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

impl<const NX: usize, const NU: usize> Point<NX, NU> {
    /// An empty slot (`const`, for the ring in a static).
    const EMPTY: Self = Self {
        x: [0.0; NX],
        u: [0.0; NU],
        gain: None,
        leg: 0,
        step: 0,
    };
}

/// The plan's steps as the tick follows them, in a ring of `S` slots that
/// the planner task fills ahead of the tick: step `i` sits in slot
/// `i % S`. The plan has [`Trajectory::steps`] control steps and one more
/// point, its end, with the gain of holding at rest there (its velocities
/// zero, [`Trajectory::rest`]).
///
/// Why a ring: a step of the quadrotor's (12 states, a 4 x 12 gain) is
/// 264 B, so a whole plan does not fit the chip beside a 1024-node tree;
/// the tick needs only the steps ahead of it. The task writes a step's
/// state first and its gain once the `horizon` states after it are in
/// ([`GainWork`]); the tick sees only steps with their gain
/// ([`Trajectory::get`]), and the task never overwrites a slot at or
/// after the tick's floor ([`Trajectory::set_floor`]), so the tick never
/// reads a gain not computed yet nor one of another step.
#[derive(Debug)]
pub struct Trajectory<const NX: usize, const NU: usize, const S: usize> {
    points: [Point<NX, NU>; S],
    /// Steps whose state is written (the next one to write).
    written: usize,
    /// Steps whose gain is computed too: what the tick may read.
    gained: usize,
    /// The plan's control steps: the index of its end point.
    total: usize,
    /// The lowest step the tick (or a request of its) still reads.
    floor: usize,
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
            points: [Point::EMPTY; S],
            written: 0,
            gained: 0,
            total: 0,
            floor: 0,
            rest: [0.0; NX],
        }
    }

    /// Forget the plan.
    pub fn clear(&mut self) {
        self.start(0, [0.0; NX]);
    }

    /// Start a plan of `total` control steps (`total + 1` points) that
    /// comes to rest at `rest`; the task writes it from step 0.
    pub fn start(&mut self, total: usize, rest: [Real; NX]) {
        (self.written, self.gained, self.total, self.floor) = (0, 0, total, 0);
        self.rest = rest;
    }

    /// Append the next step's state and control (its gain comes with
    /// [`Trajectory::set_gain`]); `false` when the plan is complete or
    /// the ring is full up to the tick's floor.
    pub fn push(&mut self, p: Point<NX, NU>) -> bool {
        if S == 0 || self.written > self.total || self.written >= self.floor + S {
            return false;
        }
        self.points[self.written % S] = p;
        self.written += 1;
        true
    }

    /// Whether [`Trajectory::push`] would take another step now.
    pub fn has_room(&self) -> bool {
        S > 0 && self.written <= self.total && self.written < self.floor + S
    }

    /// Whether the gains reach at least half the ring ahead of the tick's
    /// floor (or the plan's end).
    pub fn half_gained(&self) -> bool {
        self.gained > self.total || self.gained >= self.floor + S / 2
    }

    /// Steps whose state is written.
    pub fn written(&self) -> usize {
        self.written
    }

    /// Steps whose gain is computed: the tick may read `0..gained()`
    /// (those still in the ring).
    pub fn gained(&self) -> usize {
        self.gained
    }

    /// Whether every step, the end's too, has its gain.
    pub fn complete(&self) -> bool {
        self.gained > self.total
    }

    /// Control steps: the index of the end point.
    pub fn steps(&self) -> usize {
        self.total
    }

    /// Whether slot `i % S` still holds step `i`'s state.
    fn holds(&self, i: usize) -> bool {
        i < self.written && i + S >= self.written
    }

    /// Step `i` with its gain (`None` past the end, before its gain is
    /// computed, or once its slot is reused).
    pub fn get(&self, i: usize) -> Option<&Point<NX, NU>> {
        (i < self.gained && self.holds(i)).then(|| &self.points[i % S])
    }

    /// Step `i`, or the end past it (`None` where [`Trajectory::get`] is).
    pub fn at(&self, i: usize) -> Option<&Point<NX, NU>> {
        self.get(i.min(self.total))
    }

    /// Step `i`'s state and control as written, its gain computed or not
    /// (the task's view; `None` when not written or reused).
    pub fn state(&self, i: usize) -> Option<&Point<NX, NU>> {
        self.holds(i).then(|| &self.points[i % S])
    }

    /// Step `i`'s state (or the end's, past it) as written.
    pub fn state_at(&self, i: usize) -> Option<&Point<NX, NU>> {
        self.state(i.min(self.total))
    }

    /// Set the gain of step `gained()`, the next in order (written
    /// already); `false` otherwise.
    pub fn set_gain(&mut self, i: usize, gain: Option<Gain<NX, NU>>) -> bool {
        if i != self.gained || !self.holds(i) {
            return false;
        }
        self.points[i % S].gain = gain;
        self.gained += 1;
        true
    }

    /// The lowest step the tick still reads (its cursor, where it brakes
    /// along the plan, a stop search it asked for): the task writes at
    /// most `S` steps from it.
    pub fn set_floor(&mut self, floor: usize) {
        self.floor = floor;
    }

    /// Where the plan comes to rest: its end with velocities zero.
    pub fn rest(&self) -> &[Real; NX] {
        &self.rest
    }
}

/// The planner task's scratch for computing a trajectory's gains: the
/// linearisations of the last `horizon` steps, `H` of them at most (the
/// tracker's `horizon` must not exceed it). `const`, for a static on the
/// chip (the trailer's is 4.5 KB, more than the stack can spare).
pub struct GainWork<const NX: usize, const NU: usize, const H: usize = MAX_HORIZON> {
    ring: [Linear<NX, NU>; H],
    /// Steps linearised so far.
    have: usize,
    /// Of which the first past the end (hold at rest), kept once.
    tail: Option<Linear<NX, NU>>,
    /// Gains computed so far.
    done: usize,
}

impl<const NX: usize, const NU: usize, const H: usize> Default for GainWork<NX, NU, H> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const NX: usize, const NU: usize, const H: usize> GainWork<NX, NU, H> {
    /// Empty scratch.
    pub const fn new() -> Self {
        Self {
            ring: [zero_linear(); H],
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

    /// Whether a window of `settings.horizon` steps fits the scratch.
    pub fn holds(settings: &TrackSettings) -> bool {
        let h = settings.horizon as usize;
        h > 0 && h <= H && h <= MAX_HORIZON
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
        if k > steps || !Self::holds(settings) {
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

/// Control steps the car's and the trailer's chip trajectory ring holds
/// (25.6 s at the 50 ms step: their BARN plans whole, 10 to 25 s).
pub const CHIP_STEPS: usize = 512;

/// Control steps the quadrotor's chip trajectory ring holds: 64 steps
/// (3.2 s) of 12 states and a 4 x 12 gain, 264 B each, beside its
/// 1024-node tree; the task keeps up to 64 - `horizon` gains ahead of the
/// tick, however long the plan.
pub const QUADROTOR_CHIP_STEPS: usize = 64;

/// Linearisations the chip's gains' scratch holds: the tracker's default
/// 15-step horizon, and one more (the trailer's scratch was 4.6 KB with
/// [`MAX_HORIZON`], the quadrotor's 25.4 KB).
pub const CHIP_HORIZON: usize = 16;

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

    fn point(i: usize) -> Point<4, 2> {
        Point {
            x: [i as Real, 0.0, 0.0, 0.0],
            leg: i as u16,
            ..Point::EMPTY
        }
    }

    /// The ring: the tick sees only steps with their gain, the task writes
    /// at most `S` steps from the tick's floor, and a reused slot is never
    /// taken for the step it held.
    #[test]
    fn the_ring_shows_only_gained_steps_and_keeps_the_floor() {
        let mut t = Trajectory::<4, 2, 8>::new();
        t.start(20, [9.0; 4]);
        for i in 0..8 {
            assert!(t.push(point(i)), "{i}");
        }
        // Full up to the floor (0): nothing more until the tick moves on.
        assert!(!t.has_room() && !t.push(point(8)));
        assert!(t.get(0).is_none(), "no gain yet");
        assert_eq!(t.state(3).map(|p| p.leg), Some(3));
        // Gains in order only.
        assert!(!t.set_gain(1, None));
        for i in 0..5 {
            assert!(t.set_gain(i, None));
        }
        assert_eq!(t.gained(), 5);
        assert_eq!(t.get(4).map(|p| p.leg), Some(4));
        assert!(t.get(5).is_none());
        // The tick at step 3: slots of steps 0 to 2 are free again.
        t.set_floor(3);
        for i in 8..11 {
            assert!(t.push(point(i)), "{i}");
        }
        assert!(!t.push(point(11)));
        assert_eq!(t.written(), 11);
        // Steps 0 to 2 are gone (their slots hold 8 to 10), 3 and 4 stay.
        assert!(t.get(2).is_none() && t.state(2).is_none());
        assert_eq!(t.get(3).map(|p| p.leg), Some(3));
        assert_eq!(t.state(10).map(|p| p.leg), Some(10));
        // On to the end, the tick's floor following the gains.
        for i in 5..11 {
            assert!(t.set_gain(i, None));
        }
        t.set_floor(11);
        for i in 11..19 {
            assert!(t.push(point(i)), "{i}");
        }
        for i in 11..19 {
            assert!(t.set_gain(i, None));
        }
        assert!(!t.complete());
        t.set_floor(19);
        for i in 19..=20 {
            assert!(t.push(point(i)), "{i}");
        }
        assert!(!t.push(point(21)), "the plan is complete");
        assert!(t.set_gain(19, None) && t.set_gain(20, None));
        assert!(t.complete());
        assert_eq!(t.at(25).map(|p| p.leg), Some(20));
        assert_eq!(t.rest(), &[9.0; 4]);
    }

    /// Filled a window at a time, with the tick's floor moving, the ring
    /// holds the gains a whole plan's trajectory holds, step for step.
    #[test]
    fn windowed_gains_are_the_whole_plans_gains() {
        let d = Dubins::default();
        let prop = Propagator::default();
        let settings = TrackSettings::default();
        let n = 60;
        let us: [[Real; 2]; 60] =
            core::array::from_fn(|k| if k < 30 { [1.0, 0.4] } else { [-0.5, -0.3] });
        let mut xs = [[0.0 as Real; 4]; 61];
        for k in 0..n {
            xs[k + 1] = nominal_step(&d, &prop, &xs[k], &us[k]);
        }
        let hold = d.hold_control();
        let rest = [xs[n][0], xs[n][1], xs[n][2], 0.0];
        let state = |j: usize| if j < n { (xs[j], us[j]) } else { (xs[n], hold) };
        // The whole plan's gains.
        let mut work = GainWork::<4, 2>::new();
        let whole: heapless::Vec<_, 61> = (0..=n)
            .map(|_| {
                let lin = |j: usize| {
                    let (x, u) = if j <= n { state(j) } else { (rest, hold) };
                    linearise(&d, &prop, &x, &u)
                };
                work.next_gain(&d, &settings, n, lin).unwrap()
            })
            .collect();
        // A ring of 24, as the task fills it, the tick one step a round.
        let mut t = Trajectory::<4, 2, 24>::new();
        t.start(n, rest);
        let mut work = GainWork::<4, 2, CHIP_HORIZON>::new();
        let h = settings.horizon as usize;
        for tick in 0..=n {
            loop {
                if t.complete() {
                    break;
                }
                let k = t.gained();
                if t.written() >= (k + h).min(n + 1) {
                    let lin = |j: usize| {
                        let (x, u) = match t.state(j) {
                            Some(p) if j <= n => (p.x, p.u),
                            _ => (rest, hold),
                        };
                        linearise(&d, &prop, &x, &u)
                    };
                    let g = work.next_gain(&d, &settings, n, lin).unwrap();
                    assert!(t.set_gain(k, g));
                    continue;
                }
                let j = t.written();
                let (x, u) = state(j);
                if !t.push(Point {
                    x,
                    u,
                    ..Point::EMPTY
                }) {
                    break;
                }
            }
            let p = t.at(tick).expect("the window is ahead of the tick");
            assert_eq!(p.gain, whole[tick], "step {tick}");
            t.set_floor(tick + 1);
        }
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
                size_of::<GainWork<NX, NU, CHIP_HORIZON>>(),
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
