//! A fixed-capacity spatial hash over the (x, y) plane for nearest-neighbour
//! and radius queries, without allocation.
//!
//! Items (tree nodes, witnesses) are `u16` handles bucketed in a `G x G`
//! grid over the world square; each bucket is a singly linked list threaded
//! through a `next` array indexed by handle. Queries scan rings of buckets
//! outward and stop once no unscanned bucket can hold anything closer: every
//! robot's metric is at least `lb` times the planar distance (`lb` = the
//! smaller x/y metric weight), which makes the ring bound exact.
//!
//! Written by hand because a k-d tree crate (kiddo, ...) allocates, and
//! items here are added and removed (SST pruning) in place.

use crate::map::{WORLD_MIN, WORLD_SIZE};
use crate::Real;

const NONE: u16 = u16::MAX;

/// Buckets per side of the spatial hash.
pub const GRID: usize = 32;

/// A spatial hash of at most `CAP` items.
#[derive(Clone, Debug)]
pub struct SpatialIndex<const CAP: usize> {
    head: [u16; GRID * GRID],
    next: [u16; CAP],
    bucket: [u16; CAP],
}

impl<const CAP: usize> Default for SpatialIndex<CAP> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const CAP: usize> SpatialIndex<CAP> {
    /// An empty index.
    pub const fn new() -> Self {
        Self {
            head: [NONE; GRID * GRID],
            next: [NONE; CAP],
            bucket: [NONE; CAP],
        }
    }

    /// Remove every item.
    pub fn clear(&mut self) {
        self.head = [NONE; GRID * GRID];
        self.bucket = [NONE; CAP];
    }

    fn cell_size() -> Real {
        WORLD_SIZE / GRID as Real
    }

    fn cell(x: Real, y: Real) -> (usize, usize) {
        let f = |v: Real| {
            let c = libm::floorf((v - WORLD_MIN) / Self::cell_size());
            if c.is_nan() || c < 0.0 {
                0
            } else if c >= GRID as Real {
                GRID - 1
            } else {
                c as usize
            }
        };
        (f(x), f(y))
    }

    /// Add item `id` at planar position (x, y). Ids at or beyond `CAP` are ignored.
    pub fn insert(&mut self, id: u16, x: Real, y: Real) {
        let i = id as usize;
        if i >= CAP {
            return;
        }
        if self.bucket[i] != NONE {
            self.remove(id);
        }
        let (cx, cy) = Self::cell(x, y);
        let b = cy * GRID + cx;
        self.next[i] = self.head[b];
        self.head[b] = id;
        self.bucket[i] = b as u16;
    }

    /// Remove item `id` (no-op if absent).
    pub fn remove(&mut self, id: u16) {
        let i = id as usize;
        if i >= CAP || self.bucket[i] == NONE {
            return;
        }
        let b = self.bucket[i] as usize;
        if self.head[b] == id {
            self.head[b] = self.next[i];
        } else {
            let mut c = self.head[b];
            while c != NONE {
                if self.next[c as usize] == id {
                    self.next[c as usize] = self.next[i];
                    break;
                }
                c = self.next[c as usize];
            }
        }
        self.bucket[i] = NONE;
        self.next[i] = NONE;
    }

    fn scan_ring(&self, cx: usize, cy: usize, r: usize, f: &mut impl FnMut(u16)) {
        let (cx, cy, r) = (cx as isize, cy as isize, r as isize);
        let g = GRID as isize;
        for y in (cy - r)..=(cy + r) {
            if !(0..g).contains(&y) {
                continue;
            }
            let on_edge_row = y == cy - r || y == cy + r;
            let mut x = cx - r;
            while x <= cx + r {
                if (0..g).contains(&x) {
                    let mut c = self.head[(y * g + x) as usize];
                    while c != NONE {
                        f(c);
                        c = self.next[c as usize];
                    }
                }
                // Interior rows of the ring only have their two end cells.
                x += if on_edge_row || r == 0 {
                    1
                } else {
                    2 * r.max(1)
                };
            }
        }
    }

    /// The item minimising `dist_sq(id)` (a squared metric that is at least
    /// `(lb * planar distance)^2`), or `None` if the index is empty or every
    /// item is filtered out (`dist_sq` returning infinity).
    pub fn nearest(
        &self,
        x: Real,
        y: Real,
        lb: Real,
        mut dist_sq: impl FnMut(u16) -> Real,
    ) -> Option<(Real, u16)> {
        let (cx, cy) = Self::cell(x, y);
        let mut best: Option<(Real, u16)> = None;
        let cs = Self::cell_size();
        for r in 0..GRID {
            // Any bucket in ring r is at least (r - 1) cells away in the plane
            // (the query can sit anywhere in its own cell).
            if let Some((d, _)) = best {
                let gap = lb * cs * (r as Real - 1.0);
                if gap > 0.0 && gap * gap > d {
                    break;
                }
            }
            self.scan_ring(cx, cy, r, &mut |id| {
                let d = dist_sq(id);
                if d.is_finite() && best.is_none_or(|(bd, _)| d < bd) {
                    best = Some((d, id));
                }
            });
        }
        best
    }

    /// Visit every item whose planar position may lie within `radius / lb`
    /// of (x, y) (a superset: the caller filters by its metric), ring by
    /// ring outward; [`SpatialIndex::for_each_near_bounded`] with a bound
    /// that stays at `radius`.
    pub fn for_each_near(&self, x: Real, y: Real, radius: Real, lb: Real, mut f: impl FnMut(u16)) {
        self.for_each_near_bounded(x, y, radius, lb, |id| {
            f(id);
            radius * radius
        });
    }

    /// Visit the items whose planar position may lie within `radius / lb`
    /// of (x, y), ring by ring outward (the order of [`SpatialIndex::nearest`]'s
    /// scan), where `f(id)` returns, after each item, the squared metric
    /// (at least `(lb * planar distance)^2`) above which the caller rejects
    /// every item from then on: `radius^2` while it takes any item within
    /// `radius`, less once it holds enough closer ones (the `k` nearest
    /// so far). The cells wholly farther than that from (x, y) are skipped
    /// (a query of radius 3 m visits 23 x 23 cells of 31 cm for a disc of
    /// about 290, and fewer once the bound shrinks), with a margin far
    /// above the rounding of the cells and of the metric's sums; the cells
    /// on the world's border are always visited (they also hold the items
    /// clamped into them from outside, and those at non-finite positions).
    /// Skipping drops only items the caller rejects: the others are
    /// visited in the same order as without it.
    pub fn for_each_near_bounded(
        &self,
        x: Real,
        y: Real,
        radius: Real,
        lb: Real,
        mut f: impl FnMut(u16) -> Real,
    ) {
        let (cx, cy) = Self::cell(x, y);
        let cs = Self::cell_size();
        let rings = libm::ceilf(radius / (lb * cs)) as usize + 1;
        // The planar reach of a bound, squared, widened by a relative 1e-4
        // and a thousandth of a cell: an item of an interior cell lies in
        // that cell's square up to the rounding of `cell` (about 1e-6 m),
        // and the metric's sums round by a few ulp. NaN (a NaN bound, a
        // non-positive `lb`) skips nothing: the comparison below is false.
        let reach_sq = |bound: Real| {
            if lb.is_nan() || lb <= 0.0 {
                return Real::NAN;
            }
            let r = crate::float::sqrt(bound) / lb * (1.0 + 1.0e-4) + cs * 1.0e-3;
            r * r
        };
        let mut bound = radius * radius;
        let mut reach = reach_sq(bound);
        // Distance from the query to cell `c`'s extent along one axis.
        let gap = |c: isize, q: Real| {
            let lo = WORLD_MIN + c as Real * cs;
            let hi = lo + cs;
            if q < lo {
                lo - q
            } else if q > hi {
                q - hi
            } else {
                0.0
            }
        };
        let interior = |c: isize| c > 0 && c < GRID as isize - 1;
        let (cx, cy) = (cx as isize, cy as isize);
        let g = GRID as isize;
        // The rings and cells of `scan_ring`, in its order.
        for r in 0..=rings.min(GRID) as isize {
            for yy in (cy - r)..=(cy + r) {
                if !(0..g).contains(&yy) {
                    continue;
                }
                let on_edge_row = yy == cy - r || yy == cy + r;
                let gy = gap(yy, y);
                let mut xx = cx - r;
                while xx <= cx + r {
                    if (0..g).contains(&xx) {
                        let far = interior(xx) && interior(yy) && {
                            let gx = gap(xx, x);
                            gx * gx + gy * gy > reach
                        };
                        if !far {
                            let mut c = self.head[(yy * g + xx) as usize];
                            while c != NONE {
                                let b = f(c);
                                if b.to_bits() != bound.to_bits() {
                                    bound = b;
                                    reach = reach_sq(b);
                                }
                                c = self.next[c as usize];
                            }
                        }
                    }
                    // Interior rows of the ring only have their two end cells.
                    xx += if on_edge_row || r == 0 {
                        1
                    } else {
                        2 * r.max(1)
                    };
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use proptest::prelude::*;

    proptest! {
        /// The index agrees with a brute-force scan, also after removals.
        #[test]
        fn nearest_matches_brute_force(seed in 0u64..1000, n in 1usize..300, removals in 0usize..100) {
            let mut rng = Rng::new(seed);
            let pts: std::vec::Vec<(Real, Real)> = (0..n).map(|_| (rng.uniform(-5.0, 5.0), rng.uniform(-5.0, 5.0))).collect();
            let mut idx = SpatialIndex::<300>::new();
            for (i, p) in pts.iter().enumerate() { idx.insert(i as u16, p.0, p.1); }
            let mut alive = std::vec![true; n];
            for _ in 0..removals.min(n - 1) {
                let k = rng.below(n as u32) as usize;
                idx.remove(k as u16);
                alive[k] = false;
            }
            for _ in 0..20 {
                let q = (rng.uniform(-6.0, 6.0), rng.uniform(-6.0, 6.0));
                let d = |i: u16| { let p = pts[i as usize]; (p.0 - q.0).powi(2) + (p.1 - q.1).powi(2) };
                let brute = (0..n).filter(|&i| alive[i]).map(|i| d(i as u16)).fold(Real::INFINITY, Real::min);
                let got = idx.nearest(q.0, q.1, 1.0, d).map(|(d, _)| d);
                prop_assert_eq!(got, brute.is_finite().then_some(brute));
                let mut within = 0;
                idx.for_each_near(q.0, q.1, 1.5, 1.0, |i| if d(i) <= 2.25 { within += 1 });
                let brute_within = (0..n).filter(|&i| alive[i] && d(i as u16) <= 2.25).count();
                prop_assert_eq!(within, brute_within);
                // The k nearest within a radius, the bound shrinking to the
                // k-th so far (as RRT*'s near set keeps them): those of a
                // brute-force sort.
                for (k, radius) in [(1usize, 3.0), (8, 3.0), (8, 0.7), (40, 10.0)] {
                    let mut kept: std::vec::Vec<(Real, u16)> = std::vec::Vec::new();
                    idx.for_each_near_bounded(q.0, q.1, radius, 1.0, |i| {
                        let di = d(i);
                        if di <= radius * radius
                            && (kept.len() < k || kept.last().is_some_and(|&(w, _)| di < w))
                        {
                            if kept.len() == k {
                                kept.pop();
                            }
                            let at = kept.iter().position(|&(e, _)| di < e).unwrap_or(kept.len());
                            kept.insert(at, (di, i));
                        }
                        match kept.last() {
                            Some(&(w, _)) if kept.len() == k => w,
                            _ => radius * radius,
                        }
                    });
                    let mut brute: std::vec::Vec<(Real, u16)> = (0..n)
                        .filter(|&i| alive[i] && d(i as u16) <= radius * radius)
                        .map(|i| (d(i as u16), i as u16))
                        .collect();
                    brute.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                    brute.truncate(k);
                    let dists = |v: &[(Real, u16)]| v.iter().map(|e| e.0).collect::<std::vec::Vec<_>>();
                    prop_assert_eq!(dists(&kept), dists(&brute));
                }
            }
        }
    }
}
