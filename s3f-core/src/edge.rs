//! Steered edges, the vocabulary shared by the planners and the steering
//! functions: the controls of one edge ([`Segment`], [`Controls`]), the
//! [`Steer`] trait that proposes them, and the stores a planner keeps its
//! edges in ([`EdgeStore`]: the controls themselves, [`SegmentPool`], or
//! what regenerates them, [`RegenPool`]).
//!
//! Why a module of its own: the S3F-RRT* consumes steered edges and the
//! steering functions produce them (S3F's policy in [`crate::steer`], the
//! host's collocation solver), and neither should depend on the other. Both
//! depend on this module only, so a steering function builds without a
//! planner and a planner without any steering.

use crate::Real;

/// Most control segments one steered edge may have.
pub const MAX_EDGE_SEGMENTS: usize = 512;

/// A constant control held for a number of propagator steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Segment<const NU: usize> {
    /// The control.
    pub u: [Real; NU],
    /// Steps of the propagator's `tau`.
    pub steps: u16,
}

/// Controls of one steered edge, at most `N` segments (by default
/// [`MAX_EDGE_SEGMENTS`]; a planner whose steering is capped at fewer
/// steps sizes its buffers to that cap).
pub type Controls<const NU: usize, const N: usize = MAX_EDGE_SEGMENTS> =
    heapless::Vec<Segment<NU>, N>;

/// [`Controls`] of any capacity, as a steering function fills them: a
/// `&mut Controls<NU, N>` coerces to it, so one steering function serves
/// buffers of every size (it fails the call, never truncates, when its
/// controls do not fit).
pub type ControlsView<const NU: usize> = heapless::vec::VecView<Segment<NU>>;

/// A steering function: controls that drive `from` toward `to`.
pub trait Steer<const NX: usize, const NU: usize> {
    /// Fill `out` with controls from `from` toward `to` (in steps of the
    /// problem's `tau`); `false` if no connection was found.
    fn steer(&mut self, from: &[Real; NX], to: &[Real; NX], out: &mut ControlsView<NU>) -> bool;

    /// Like [`Steer::steer`], but a steering function that produces its
    /// trajectory step by step may give up as soon as `valid` refuses a
    /// state on it (the planner would reject the edge anyway). The planner
    /// still checks every edge, continuously through every sub-step.
    fn steer_valid(
        &mut self,
        from: &[Real; NX],
        to: &[Real; NX],
        out: &mut ControlsView<NU>,
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    ) -> bool {
        let _ = valid;
        self.steer(from, to, out)
    }

    /// The estimated minimum time from `from` to `to` in seconds: the
    /// paper's measure of "near" for NearTo and NearFrom. `Real::INFINITY`
    /// when the estimate says this steering cannot connect them; `None` when
    /// the steering function has no estimate (the planner then ranks by the
    /// state metric).
    fn time_to(&mut self, from: &[Real; NX], to: &[Real; NX]) -> Option<Real> {
        let _ = (from, to);
        None
    }

    /// Most queries [`Steer::steer_batch`] may steer at once (1, the
    /// default: one call at a time).
    fn batch_capacity(&self) -> usize {
        1
    }

    /// Steer each query (`from`, `to`) as [`Steer::steer_valid`] would
    /// alone, together where that is cheaper (S3F: their rollouts in
    /// lockstep), the results kept for [`Steer::take_batch`] until the next
    /// steering call; `false` when this batch cannot be steered together
    /// (the caller then steers one call at a time; the default).
    fn steer_batch(
        &mut self,
        queries: &[([Real; NX], [Real; NX])],
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    ) -> bool {
        let _ = (queries, valid);
        false
    }

    /// The last batch's result for query `i` into `out`: what
    /// [`Steer::steer_valid`] would have given it.
    fn take_batch(&mut self, i: usize, out: &mut ControlsView<NU>) -> bool {
        let _ = (i, out);
        false
    }
}

/// A steering function borrowed mutably is a steering function: a planner
/// can steer with one that lives in a `static` (firmware) instead of owning it.
impl<S: Steer<NX, NU> + ?Sized, const NX: usize, const NU: usize> Steer<NX, NU> for &mut S {
    fn steer(&mut self, from: &[Real; NX], to: &[Real; NX], out: &mut ControlsView<NU>) -> bool {
        (**self).steer(from, to, out)
    }

    fn steer_valid(
        &mut self,
        from: &[Real; NX],
        to: &[Real; NX],
        out: &mut ControlsView<NU>,
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    ) -> bool {
        (**self).steer_valid(from, to, out, valid)
    }

    fn time_to(&mut self, from: &[Real; NX], to: &[Real; NX]) -> Option<Real> {
        (**self).time_to(from, to)
    }

    fn batch_capacity(&self) -> usize {
        (**self).batch_capacity()
    }

    fn steer_batch(
        &mut self,
        queries: &[([Real; NX], [Real; NX])],
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
    ) -> bool {
        (**self).steer_batch(queries, valid)
    }

    fn take_batch(&mut self, i: usize, out: &mut ControlsView<NU>) -> bool {
        (**self).take_batch(i, out)
    }
}

/// Handle of a stored edge (`NO_EDGE`: none, the root's).
pub type EdgeHandle = u32;
/// The handle of no edge.
pub const NO_EDGE: EdgeHandle = u32::MAX;

/// Where a planner keeps the controls of its tree's edges.
///
/// Why a trait: 16-byte segments are what the host can afford for every
/// edge (a car edge is about 40 one-step segments, so 1024 nodes take
/// about 650 KB), while a chip of 256 KiB stores what regenerates an edge
/// instead (its endpoints, 36 bytes for the car) and steers again when it
/// needs the controls; a planner works the same over either.
pub trait EdgeStore<const NX: usize, const NU: usize> {
    /// Whether [`EdgeStore::controls`] steers again (so it needs the
    /// steering function, and [`EdgeStore::segments`] has nothing to give).
    const REGENERATES: bool;

    /// An empty store.
    fn empty() -> Self;

    /// `x` as this store keeps a steering call's endpoint: the planner
    /// steers between these, so that what a regenerating store keeps steers
    /// again to exactly the same controls. The state itself for a store that
    /// keeps it whole (the default).
    fn key(x: &[Real; NX]) -> [Real; NX] {
        *x
    }

    /// Forget every edge.
    fn clear(&mut self);

    /// Keep the edge `controls` that the steering function gave from `from`
    /// toward `to`; its handle, or `None` (and nothing kept) when full.
    fn store(
        &mut self,
        from: &[Real; NX],
        to: &[Real; NX],
        controls: &[Segment<NU>],
    ) -> Option<EdgeHandle>;

    /// Forget an edge (`NO_EDGE` is ignored).
    fn release(&mut self, edge: EdgeHandle);

    /// The edge's controls into `out`: copied, or steered again with
    /// `steer` under `valid` (the same check as when it was stored). `false`
    /// when the edge is unknown or comes out differently (a regenerated edge
    /// whose states `valid` now refuses: the map changed under it).
    fn controls<S: Steer<NX, NU>>(
        &self,
        edge: EdgeHandle,
        steer: &mut S,
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
        out: &mut ControlsView<NU>,
    ) -> bool;

    /// The stored segments of an edge, without steering (empty for a
    /// regenerating store); for drawing trees.
    fn segments(&self, edge: EdgeHandle) -> impl Iterator<Item = Segment<NU>> + '_;

    /// Control steps of an edge (0 for an unknown one).
    fn steps(&self, edge: EdgeHandle) -> u32;
}

#[derive(Clone, Copy, Debug)]
struct PoolSeg<const NU: usize> {
    seg: Segment<NU>,
    next: u32,
}

/// Edges as their control segments, in singly linked chains through a
/// fixed pool of `P` segments with a free list (16 bytes a segment for two
/// controls).
pub struct SegmentPool<const NU: usize, const P: usize> {
    segs: heapless::Vec<PoolSeg<NU>, P>,
    free: u32,
    used: usize,
}

impl<const NU: usize, const P: usize> SegmentPool<NU, P> {
    /// An empty pool.
    pub const fn new() -> Self {
        Self {
            segs: heapless::Vec::new(),
            free: NO_EDGE,
            used: 0,
        }
    }

    fn alloc(&mut self, s: Segment<NU>, next: u32) -> Option<u32> {
        let item = PoolSeg { seg: s, next };
        if self.free != NO_EDGE {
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

    /// Segments in use.
    pub fn used(&self) -> usize {
        self.used
    }

    fn chain(&self, head: u32) -> Chain<'_, NU, P> {
        Chain {
            pool: self,
            at: head,
        }
    }
}

impl<const NU: usize, const P: usize> Default for SegmentPool<NU, P> {
    fn default() -> Self {
        Self::new()
    }
}

struct Chain<'a, const NU: usize, const P: usize> {
    pool: &'a SegmentPool<NU, P>,
    at: u32,
}

impl<const NU: usize, const P: usize> Iterator for Chain<'_, NU, P> {
    type Item = Segment<NU>;
    fn next(&mut self) -> Option<Segment<NU>> {
        let s = *self.pool.segs.get(self.at as usize)?;
        self.at = s.next;
        Some(s.seg)
    }
}

impl<const NX: usize, const NU: usize, const P: usize> EdgeStore<NX, NU> for SegmentPool<NU, P> {
    const REGENERATES: bool = false;

    fn empty() -> Self {
        Self::new()
    }

    fn clear(&mut self) {
        self.segs.clear();
        self.free = NO_EDGE;
        self.used = 0;
    }

    fn store(
        &mut self,
        _from: &[Real; NX],
        _to: &[Real; NX],
        c: &[Segment<NU>],
    ) -> Option<EdgeHandle> {
        if P - self.used < c.len() {
            return None;
        }
        let mut head = NO_EDGE;
        for s in c.iter().rev() {
            head = self.alloc(*s, head)?;
        }
        Some(head)
    }

    fn release(&mut self, mut head: EdgeHandle) {
        while let Some(s) = self.segs.get_mut(head as usize) {
            let next = s.next;
            s.next = self.free;
            self.free = head;
            self.used -= 1;
            head = next;
        }
    }

    fn controls<S: Steer<NX, NU>>(
        &self,
        edge: EdgeHandle,
        _steer: &mut S,
        _valid: &mut dyn FnMut(&[Real; NX]) -> bool,
        out: &mut ControlsView<NU>,
    ) -> bool {
        out.clear();
        for s in self.chain(edge) {
            if out.push(s).is_err() {
                return false;
            }
        }
        true
    }

    fn segments(&self, edge: EdgeHandle) -> impl Iterator<Item = Segment<NU>> + '_ {
        self.chain(edge)
    }

    fn steps(&self, edge: EdgeHandle) -> u32 {
        self.chain(edge).map(|s| s.steps as u32).sum()
    }
}

/// How a regenerating store keeps a steering call's endpoint.
///
/// Why a choice: the endpoints are most of an edge's entry (`8 NX` of
/// `8 NX + 4` bytes), and 12-state robots need them smaller to fit a
/// chip. [`Exact`] keeps the state; [`Q11`] keeps it in 16 bits a
/// coordinate. The planner steers from and to the kept form
/// ([`EdgeStore::key`]), so regeneration is exact either way.
pub trait Endpoint<const NX: usize>: Copy {
    /// The kept form of `x`.
    fn pack(x: &[Real; NX]) -> Self;
    /// The state it stands for.
    fn unpack(&self) -> [Real; NX];
}

/// An endpoint kept whole (`4 NX` bytes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Exact<const NX: usize>([Real; NX]);

impl<const NX: usize> Endpoint<NX> for Exact<NX> {
    fn pack(x: &[Real; NX]) -> Self {
        Self(*x)
    }
    fn unpack(&self) -> [Real; NX] {
        self.0
    }
}

/// An endpoint in signed Q11 fixed point, 16 bits a coordinate (`2 NX`
/// bytes): steps of 1/2048 (0.5 mm, 0.5 mrad) over [-16, 16), saturated
/// outside (every state bound of the robots here is within it; a
/// saturated coordinate is still kept exactly as steered). A steering call
/// from and toward the rounded states moves its start by at most 0.25 mm
/// a coordinate: far below the planner's `r_error`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Q11<const NX: usize>([i16; NX]);

impl<const NX: usize> Q11<NX> {
    /// Steps per unit.
    const ONE: Real = 2048.0;
}

impl<const NX: usize> Endpoint<NX> for Q11<NX> {
    fn pack(x: &[Real; NX]) -> Self {
        // NaN packs to 0 (`as` saturates and maps NaN to 0): the planner
        // never steers from a state that is not finite.
        Self(core::array::from_fn(|i| {
            libm::roundf(x[i] * Self::ONE) as i16
        }))
    }
    fn unpack(&self) -> [Real; NX] {
        // Exact: every i16 / 2048 is an f32.
        core::array::from_fn(|i| self.0[i] as Real / Self::ONE)
    }
}

/// What regenerates one edge: the steering call's endpoints (in the
/// store's form `K`), and the step count and a checksum of the controls it
/// gave (`NO_ENTRY` while free: a Fletcher-16 sum of bytes mod 255 never
/// reaches it).
#[derive(Clone, Copy, Debug)]
struct Regen<K> {
    from: K,
    to: K,
    /// Control steps (while free: the next free entry).
    steps: u16,
    /// [`checksum`] of the controls.
    check: u16,
}

/// Edges as what regenerates them: the endpoints of the steering call that
/// gave them, steered again when the planner needs the controls (a
/// deterministic steering function, such as S3F's fixed-point policy, gives
/// the same controls again). `E` entries of `8 NX + 4` bytes with [`Exact`]
/// endpoints (36 for the car, 44 for the trailer, 100 for the quadrotor),
/// `4 NX + 4` with [`Q11`] ones (52 for the quadrotor).
///
/// The step count and a 16-bit checksum of the controls are kept to tell a
/// regenerated edge that comes out differently (when the map changed under
/// it) from the one stored.
pub struct RegenPool<const NX: usize, const E: usize, K = Exact<NX>> {
    entries: heapless::Vec<Regen<K>, E>,
    free: u16,
    used: usize,
}

const NO_ENTRY: u16 = u16::MAX;

impl<const NX: usize, const E: usize, K> RegenPool<NX, E, K> {
    const CAP_OK: () = assert!(E < NO_ENTRY as usize, "RegenPool capacity must fit a u16");

    /// An empty store.
    pub const fn new() -> Self {
        #[allow(clippy::let_unit_value)]
        let () = Self::CAP_OK;
        Self {
            entries: heapless::Vec::new(),
            free: NO_ENTRY,
            used: 0,
        }
    }

    /// Edges kept.
    pub fn used(&self) -> usize {
        self.used
    }
}

impl<const NX: usize, const E: usize, K> Default for RegenPool<NX, E, K> {
    fn default() -> Self {
        Self::new()
    }
}

/// A 16-bit Fletcher checksum over the controls' bits and step counts.
fn checksum<const NU: usize>(c: &[Segment<NU>]) -> u16 {
    let (mut a, mut b) = (0u32, 0u32);
    let mut add = |w: u32| {
        for half in [w & 0xffff, w >> 16] {
            a = (a + half) % 255;
            b = (b + a) % 255;
        }
    };
    for s in c {
        for u in s.u {
            add(u.to_bits());
        }
        add(s.steps as u32);
    }
    ((b << 8) | a) as u16
}

fn total_steps<const NU: usize>(c: &[Segment<NU>]) -> u32 {
    c.iter().map(|s| s.steps as u32).sum()
}

impl<const NX: usize, const NU: usize, const E: usize, K: Endpoint<NX>> EdgeStore<NX, NU>
    for RegenPool<NX, E, K>
{
    const REGENERATES: bool = true;

    fn empty() -> Self {
        Self::new()
    }

    fn key(x: &[Real; NX]) -> [Real; NX] {
        K::pack(x).unpack()
    }

    fn clear(&mut self) {
        self.entries.clear();
        self.free = NO_ENTRY;
        self.used = 0;
    }

    fn store(
        &mut self,
        from: &[Real; NX],
        to: &[Real; NX],
        c: &[Segment<NU>],
    ) -> Option<EdgeHandle> {
        let steps = u16::try_from(total_steps(c)).ok()?;
        let entry = Regen {
            from: K::pack(from),
            to: K::pack(to),
            steps,
            check: checksum(c),
        };
        let i = if self.free != NO_ENTRY {
            let i = self.free;
            self.free = self.entries[i as usize].steps;
            self.entries[i as usize] = entry;
            i
        } else {
            self.entries.push(entry).ok()?;
            self.entries.len() as u16 - 1
        };
        self.used += 1;
        Some(i as EdgeHandle)
    }

    fn release(&mut self, edge: EdgeHandle) {
        if let Some(e) = self
            .entries
            .get_mut(edge as usize)
            .filter(|e| e.check != NO_ENTRY)
        {
            e.steps = self.free;
            e.check = NO_ENTRY;
            self.free = edge as u16;
            self.used -= 1;
        }
    }

    fn controls<S: Steer<NX, NU>>(
        &self,
        edge: EdgeHandle,
        steer: &mut S,
        valid: &mut dyn FnMut(&[Real; NX]) -> bool,
        out: &mut ControlsView<NU>,
    ) -> bool {
        let Some(e) = self
            .entries
            .get(edge as usize)
            .filter(|e| e.check != NO_ENTRY)
        else {
            return false;
        };
        out.clear();
        steer.steer_valid(&e.from.unpack(), &e.to.unpack(), out, valid)
            && total_steps(out) == e.steps as u32
            && checksum(out) == e.check
    }

    fn segments(&self, _edge: EdgeHandle) -> impl Iterator<Item = Segment<NU>> + '_ {
        core::iter::empty()
    }

    fn steps(&self, edge: EdgeHandle) -> u32 {
        self.entries
            .get(edge as usize)
            .filter(|e| e.check != NO_ENTRY)
            .map_or(0, |e| e.steps as u32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A steering function whose controls depend on every bit of its
    /// endpoints, counting its calls.
    struct Exacting(u32);

    impl Steer<2, 1> for Exacting {
        fn steer(&mut self, from: &[Real; 2], to: &[Real; 2], out: &mut ControlsView<1>) -> bool {
            self.0 += 1;
            out.clear();
            let u = from[0] * 3.0 - from[1] + to[0] * 0.5 + to[1];
            out.push(Segment { u: [u], steps: 3 }).is_ok()
        }
    }

    #[test]
    fn q11_keeps_a_state_within_a_quarter_step_and_is_idempotent() {
        let x = [1.234_567, -4.999_9];
        let k = <RegenPool<2, 4, Q11<2>> as EdgeStore<2, 1>>::key(&x);
        for i in 0..2 {
            assert!((k[i] - x[i]).abs() <= 0.5 / 2048.0, "{k:?}");
        }
        assert_eq!(Q11::<2>::pack(&k).unpack(), k);
        // Saturated outside [-16, 16), and NaN to 0.
        assert_eq!(
            Q11::<2>::pack(&[40.0, Real::NAN]).unpack(),
            [32767.0 / 2048.0, 0.0]
        );
        // The exact store's key is the state itself.
        assert_eq!(<RegenPool<2, 4> as EdgeStore<2, 1>>::key(&x), x);
    }

    #[test]
    fn a_q11_edge_regenerates_exactly_when_steered_between_keys() {
        type Pool = RegenPool<2, 4, Q11<2>>;
        let (from, to) = ([0.123_456, 2.5], [-3.333_33, 0.777_77]);
        let (kf, kt) = (
            <Pool as EdgeStore<2, 1>>::key(&from),
            <Pool as EdgeStore<2, 1>>::key(&to),
        );
        let mut steer = Exacting(0);
        let mut c: Controls<1> = Controls::new();
        assert!(steer.steer(&kf, &kt, &mut c));
        let mut pool = Pool::new();
        let h = EdgeStore::<2, 1>::store(&mut pool, &from, &to, &c).unwrap();
        let mut again: Controls<1> = Controls::new();
        assert!(pool.controls(h, &mut steer, &mut |_| true, &mut again));
        assert_eq!(again, c);
        assert_eq!(EdgeStore::<2, 1>::steps(&pool, h), 3);
        // Steered between the unrounded states, the controls differ: the
        // checksum tells.
        let mut raw: Controls<1> = Controls::new();
        assert!(steer.steer(&from, &to, &mut raw));
        assert_ne!(raw, c);
        let h = EdgeStore::<2, 1>::store(&mut pool, &from, &to, &raw).unwrap();
        assert!(!pool.controls(h, &mut steer, &mut |_| true, &mut again));
        assert_eq!(core::mem::size_of::<Regen<Q11<12>>>(), 52);
        assert_eq!(core::mem::size_of::<Regen<Exact<12>>>(), 100);
    }
}
