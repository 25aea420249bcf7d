//! Occupancy maps: a fixed-capacity grid of obstacle columns covering the
//! square world `[-5, 5] x [-5, 5]`, and a BARN-style cellular-automaton
//! generator (Perille et al., "Benchmarking Metric Ground Navigation", 2020).
//!
//! Row 0 is the top of the map (y near +5), column 0 the left (x near -5);
//! cells are square with side `10 / width`. A cell holds 0 (free), 1..=9 (a
//! column `digit x 0.5 m` tall) or [`FULL`] (full height). The 2D robots treat
//! every non-free cell as an obstacle. Outside the grid counts as obstacle.

use crate::rng::Rng;
use crate::{Error, Real};

/// Lower edge of the world on both axes, metres.
pub const WORLD_MIN: Real = -5.0;
/// Side of the square world, metres.
pub const WORLD_SIZE: Real = 10.0;
/// Cell value of an obstacle of full height.
pub const FULL: u8 = u8::MAX;
/// Height per digit of a column cell, metres.
pub const DIGIT_HEIGHT: Real = 0.5;

/// A borrowed, read-only view of a square grid (what collision checks take).
#[derive(Clone, Copy, Debug)]
pub struct MapRef<'a> {
    width: usize,
    cells: &'a [u8],
}

impl<'a> MapRef<'a> {
    /// View `cells` (row-major, `width * width` of them) as a map.
    pub fn new(width: usize, cells: &'a [u8]) -> Result<Self, Error> {
        // Checked: a width from input must not overflow (or, without
        // overflow checks, wrap into a small product that matches).
        if width == 0 || width.checked_mul(width) != Some(cells.len()) {
            return Err(Error::MapSize {
                width,
                height: cells.len().checked_div(width).unwrap_or(0),
            });
        }
        Ok(Self { width, cells })
    }

    /// Cells per side.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Side of one cell in metres.
    pub fn cell_size(&self) -> Real {
        WORLD_SIZE / self.width as Real
    }

    /// Raw value of cell (`col`, `row`); outside the grid is [`FULL`].
    pub fn get(&self, col: isize, row: isize) -> u8 {
        if col < 0 || row < 0 || col as usize >= self.width || row as usize >= self.width {
            FULL
        } else {
            self.cells[row as usize * self.width + col as usize]
        }
    }

    /// Whether cell (`col`, `row`) is an obstacle of any height.
    pub fn occupied(&self, col: isize, row: isize) -> bool {
        self.get(col, row) != 0
    }

    /// Height of the obstacle column in a cell: `None` when free, infinity at full height.
    pub fn height(&self, col: isize, row: isize) -> Option<Real> {
        match self.get(col, row) {
            0 => None,
            FULL => Some(Real::INFINITY),
            d => Some(d as Real * DIGIT_HEIGHT),
        }
    }

    /// World rectangle `(x0, y0, x1, y1)` of a cell.
    pub fn cell_rect(&self, col: usize, row: usize) -> (Real, Real, Real, Real) {
        let s = self.cell_size();
        let x0 = WORLD_MIN + col as Real * s;
        let y1 = WORLD_MIN + WORLD_SIZE - row as Real * s;
        (x0, y1 - s, x0 + s, y1)
    }

    /// The cell containing world point (x, y), possibly outside the grid.
    pub fn cell_of(&self, x: Real, y: Real) -> (isize, isize) {
        let s = self.cell_size();
        let col = libm::floorf((x - WORLD_MIN) / s) as isize;
        let row = libm::floorf((WORLD_MIN + WORLD_SIZE - y) / s) as isize;
        (col, row)
    }

    /// Centre of a cell in world coordinates.
    pub fn cell_center(&self, col: usize, row: usize) -> (Real, Real) {
        let (x0, y0, x1, y1) = self.cell_rect(col, row);
        (0.5 * (x0 + x1), 0.5 * (y0 + y1))
    }

    /// Number of obstacle cells.
    pub fn obstacle_count(&self) -> usize {
        self.cells.iter().filter(|&&c| c != 0).count()
    }

    /// Whether an in-grid cell is free with every in-grid cell within
    /// `inflate` (Chebyshev distance) free too. Cells beyond the grid do not
    /// count here, so the left and right edges stay open, as in BARN's test.
    pub fn free_inflated(&self, col: isize, row: isize, inflate: isize) -> bool {
        let w = self.width as isize;
        // Beyond the width every in-grid cell is in range already, and a
        // negative margin checks nothing: clamping keeps the answer and
        // bounds the work (and `-inflate` cannot overflow).
        let inflate = inflate.clamp(-1, w);
        let inside = |c: isize, r: isize| (0..w).contains(&c) && (0..w).contains(&r);
        inside(col, row)
            && (-inflate..=inflate).all(|dr| {
                (-inflate..=inflate)
                    .all(|dc| !inside(col + dc, row + dr) || !self.occupied(col + dc, row + dr))
            })
    }
}

/// A square occupancy grid of at most `CELLS` cells, stored inline.
#[derive(Clone, Debug)]
pub struct Grid<const CELLS: usize> {
    width: usize,
    cells: [u8; CELLS],
}

impl<const CELLS: usize> Grid<CELLS> {
    /// An empty (all free) `width x width` grid.
    pub fn new(width: usize) -> Result<Self, Error> {
        match width.checked_mul(width) {
            Some(n) if width > 0 && n <= CELLS => Ok(Self {
                width,
                cells: [0; CELLS],
            }),
            _ => Err(Error::MapSize {
                width,
                height: width,
            }),
        }
    }

    /// Fill from row-major cell values (`width * width` of them).
    pub fn from_cells(width: usize, cells: &[u8]) -> Result<Self, Error> {
        let mut g = Self::new(width)?;
        if cells.len() != width * width {
            return Err(Error::MapSize {
                width,
                height: cells.len() / width,
            });
        }
        g.cells[..cells.len()].copy_from_slice(cells);
        Ok(g)
    }

    /// The read-only view used by collision checks.
    pub fn view(&self) -> MapRef<'_> {
        MapRef {
            width: self.width,
            cells: &self.cells[..self.width * self.width],
        }
    }

    /// Cells per side.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Row-major cell values.
    pub fn cells(&self) -> &[u8] {
        &self.cells[..self.width * self.width]
    }

    /// Set cell (`col`, `row`); out-of-range indices are refused.
    pub fn set(&mut self, col: usize, row: usize, value: u8) -> Result<(), Error> {
        if col >= self.width || row >= self.width {
            return Err(Error::MapSize {
                width: col.saturating_add(1),
                height: row.saturating_add(1),
            });
        }
        self.cells[row * self.width + col] = value;
        Ok(())
    }

    /// Generate a BARN-style map: see [`CaSettings`]. Deterministic for a seed.
    pub fn generate(settings: &CaSettings, seed: u64) -> Result<Self, Error> {
        settings.validate()?;
        let mut g = Self::new(settings.width)?;
        let mut rng = Rng::new(seed);
        let w = settings.width;
        for _ in 0..settings.attempts {
            // Random fill; top and bottom rows are walls.
            for row in 0..w {
                for col in 0..w {
                    let wall = row == 0 || row == w - 1;
                    g.cells[row * w + col] = (wall || rng.unit() < settings.fill) as u8 * FULL;
                }
            }
            let mut next = [0u8; CELLS];
            for _ in 0..settings.smoothing {
                for row in 0..w {
                    for col in 0..w {
                        let i = row * w + col;
                        next[i] = g.cells[i];
                        if row == 0 || row == w - 1 {
                            continue;
                        }
                        let n = filled_neighbours(&g.view(), col, row);
                        if n >= 5 {
                            next[i] = FULL;
                        } else if n <= 1 {
                            next[i] = 0;
                        }
                    }
                }
                g.cells[..w * w].copy_from_slice(&next[..w * w]);
            }
            if connects_left_right::<CELLS>(&g.view(), settings.inflate)? {
                return Ok(g);
            }
        }
        Err(Error::NoConnectedMap)
    }
}

/// Settings of the cellular-automaton map generator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CaSettings {
    /// Cells per side (30 as in BARN).
    pub width: usize,
    /// Probability that an interior cell starts filled (BARN: 0.15 to 0.30).
    pub fill: Real,
    /// Smoothing passes: a cell with >= 5 of 8 filled neighbours fills, one
    /// with <= 1 empties (BARN: 2 to 4).
    pub smoothing: u32,
    /// Obstacle inflation, in cells, for the connectivity test.
    pub inflate: isize,
    /// Fresh random fills tried before giving up.
    pub attempts: u32,
}

impl Default for CaSettings {
    /// 30x30, 25 % initial fill (final obstacle fill about 0.2 to 0.3, BARN's
    /// mean is 0.2), 3 smoothing passes, connectivity with one cell of
    /// inflation (0.33 m, more than the 0.15 m footprints) so that the car's
    /// 1 m turning radius has room.
    fn default() -> Self {
        Self {
            width: 30,
            fill: 0.25,
            smoothing: 3,
            inflate: 1,
            attempts: 200,
        }
    }
}

impl CaSettings {
    /// Refuse settings the generator cannot honour.
    pub fn validate(&self) -> Result<(), Error> {
        if self.width < 3 {
            return Err(Error::InvalidSetting("width"));
        }
        if !(0.0..=1.0).contains(&self.fill) {
            return Err(Error::InvalidSetting("fill"));
        }
        if !(0..=3).contains(&self.inflate) {
            return Err(Error::InvalidSetting("inflate"));
        }
        if self.attempts == 0 {
            return Err(Error::InvalidSetting("attempts"));
        }
        Ok(())
    }
}

/// Breadth-first search over 4-connected cells that are free with `inflate`
/// cells of margin. `seed(col,row)` picks start cells, `target(col,row)` ends
/// the search. Uses a queue and a visited set of the map's size on the stack.
fn bfs(
    map: &MapRef<'_>,
    inflate: isize,
    seed: impl Fn(usize, usize) -> bool,
    target: impl Fn(usize, usize) -> bool,
    visited: &mut [bool],
    queue: &mut [u32],
) -> bool {
    let w = map.width();
    let ok = |c: usize, r: usize| map.free_inflated(c as isize, r as isize, inflate);
    let (mut head, mut tail) = (0, 0);
    for r in 0..w {
        for c in 0..w {
            if seed(c, r) && ok(c, r) {
                visited[r * w + c] = true;
                queue[tail] = (r * w + c) as u32;
                tail += 1;
            }
        }
    }
    while head < tail {
        let i = queue[head] as usize;
        head += 1;
        let (c, r) = (i % w, i / w);
        if target(c, r) {
            return true;
        }
        let nbrs = [
            (c.wrapping_sub(1), r),
            (c + 1, r),
            (c, r.wrapping_sub(1)),
            (c, r + 1),
        ];
        for (nc, nr) in nbrs {
            if nc < w && nr < w && !visited[nr * w + nc] && ok(nc, nr) {
                visited[nr * w + nc] = true;
                queue[tail] = (nr * w + nc) as u32;
                tail += 1;
            }
        }
    }
    false
}

/// Whether the left edge connects to the right edge through free cells
/// inflated by `inflate` (BARN's acceptance test). `N` sizes the search's
/// scratch (kept on the stack): at least the map's cell count.
pub fn connects_left_right<const N: usize>(
    map: &MapRef<'_>,
    inflate: isize,
) -> Result<bool, Error> {
    let w = map.width();
    let (mut visited, mut queue) = scratch::<N>(map)?;
    Ok(bfs(
        map,
        inflate,
        |c, _| c == 0,
        |c, _| c == w - 1,
        &mut visited,
        &mut queue,
    ))
}

/// Whether cell `a` reaches cell `b` (col, row) through free cells inflated
/// by `inflate`. `N` as in [`connects_left_right`].
pub fn cells_connected<const N: usize>(
    map: &MapRef<'_>,
    a: (usize, usize),
    b: (usize, usize),
    inflate: isize,
) -> Result<bool, Error> {
    let (mut visited, mut queue) = scratch::<N>(map)?;
    Ok(bfs(
        map,
        inflate,
        |c, r| (c, r) == a,
        |c, r| (c, r) == b,
        &mut visited,
        &mut queue,
    ))
}

fn scratch<const N: usize>(map: &MapRef<'_>) -> Result<([bool; N], [u32; N]), Error> {
    let w = map.width();
    if w * w > N {
        return Err(Error::CapacityExceeded("map search scratch"));
    }
    Ok(([false; N], [0; N]))
}

/// Filled cells among the 8 neighbours of an interior cell. Beyond the top
/// and bottom rows counts as filled (BARN); beyond the sides does not, so
/// the left and right edges stay open.
fn filled_neighbours(map: &MapRef<'_>, col: usize, row: usize) -> usize {
    let w = map.width() as isize;
    let mut n = 0;
    for dr in -1..=1isize {
        for dc in -1..=1isize {
            if (dr, dc) == (0, 0) {
                continue;
            }
            let (r, c) = (row as isize + dr, col as isize + dc);
            if r < 0 || r >= w || ((0..w).contains(&c) && map.occupied(c, r)) {
                n += 1;
            }
        }
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometry() {
        let g = Grid::<900>::new(30).unwrap();
        let v = g.view();
        assert!((v.cell_size() - 1.0 / 3.0).abs() < 1e-6);
        let (x0, y0, x1, y1) = v.cell_rect(0, 0);
        assert!((x0 + 5.0).abs() < 1e-6 && (y1 - 5.0).abs() < 1e-6);
        assert!((x1 - x0 - 1.0 / 3.0).abs() < 1e-6 && y0 < y1);
        assert_eq!(v.cell_of(-4.9, 4.9), (0, 0));
        assert_eq!(v.cell_of(4.9, -4.9), (29, 29));
        assert_eq!(v.cell_of(-5.1, 0.0).0, -1);
        assert!(v.occupied(-1, 3) && v.occupied(30, 3) && !v.occupied(3, 3));
    }

    #[test]
    fn capacity_is_checked() {
        assert!(Grid::<100>::new(11).is_err());
        assert!(Grid::<100>::new(0).is_err());
        assert!(Grid::<100>::from_cells(10, &[0; 99]).is_err());
        // Sizes from input: a product that overflows, an index at the end
        // of the integers (both panicked before they were checked).
        assert!(MapRef::new(usize::MAX, &[0; 1]).is_err());
        assert!(MapRef::new(1 << (usize::BITS / 2), &[]).is_err());
        let mut g = Grid::<100>::new(10).unwrap();
        assert!(g.set(usize::MAX, usize::MAX, 1).is_err());
        // Margins at the ends of the integers: none checks nothing, the
        // widest sees the obstacle next door.
        g.set(4, 3, FULL).unwrap();
        assert!(g.view().free_inflated(3, 3, isize::MIN));
        assert!(!g.view().free_inflated(3, 3, isize::MAX));
    }

    #[test]
    fn generator_is_deterministic_and_connected() {
        let s = CaSettings::default();
        let a = Grid::<900>::generate(&s, 11).unwrap();
        let b = Grid::<900>::generate(&s, 11).unwrap();
        assert_eq!(a.cells(), b.cells());
        let c = Grid::<900>::generate(&s, 12).unwrap();
        assert_ne!(a.cells(), c.cells());
        let v = a.view();
        assert!(connects_left_right::<900>(&v, 1).unwrap());
        for col in 0..30 {
            assert!(v.occupied(col, 0) && v.occupied(col, 29));
        }
        let fill = v.obstacle_count() as f32 / 900.0;
        assert!(fill > 0.066 && fill < 0.5, "fill {fill}");
    }

    #[test]
    fn blocked_map_is_refused() {
        let s = CaSettings {
            fill: 0.9,
            attempts: 3,
            ..CaSettings::default()
        };
        assert_eq!(
            Grid::<900>::generate(&s, 1).unwrap_err(),
            Error::NoConnectedMap
        );
    }

    #[test]
    fn connectivity_of_cells() {
        let mut g = Grid::<100>::new(10).unwrap();
        for r in 0..10 {
            g.set(5, r, FULL).unwrap();
        }
        let v = g.view();
        assert!(!cells_connected::<100>(&v, (1, 1), (8, 8), 0).unwrap());
        assert!(cells_connected::<100>(&v, (1, 1), (1, 8), 0).unwrap());
        g.set(5, 4, 0).unwrap();
        assert!(cells_connected::<100>(&g.view(), (1, 1), (8, 8), 0).unwrap());
        assert!(!cells_connected::<100>(&g.view(), (1, 1), (8, 8), 1).unwrap());
    }
}

/// Hostile sizes and indices: widths up to `usize::MAX` (a product that
/// overflows), cell buffers of any length, queries anywhere. Property: a
/// typed error, or a map whose every query answers.
#[cfg(test)]
mod fuzz {
    use super::*;
    use proptest::prelude::*;

    fn width() -> impl Strategy<Value = usize> {
        prop_oneof![
            0usize..40,
            Just(usize::MAX),
            Just(1usize << (usize::BITS / 2)),
            any::<usize>()
        ]
    }

    proptest! {
        #![proptest_config(crate::fuzz::config(512))]

        #[test]
        fn views_of_any_size(w in width(), cells in prop::collection::vec(any::<u8>(), 0..1600)) {
            match MapRef::new(w, &cells) {
                Ok(m) => prop_assert_eq!(m.width() * m.width(), cells.len()),
                Err(e) => prop_assert!(matches!(e, Error::MapSize { .. }), "{:?}", e),
            }
            let _ = Grid::<900>::from_cells(w, &cells);
            let _ = Grid::<900>::new(w);
        }

        #[test]
        fn queries_anywhere(
            w in 1usize..31,
            seed in prop::collection::vec(prop_oneof![Just(0u8), Just(FULL), 1u8..10], 900),
            (c, r, inflate) in (any::<isize>(), any::<isize>(), prop_oneof![-3isize..5, any::<isize>()]),
            (x, y) in (any::<f32>(), any::<f32>()),
            (a, b) in ((any::<usize>(), any::<usize>()), (0usize..31, 0usize..31)),
            (sc, sr, v) in (any::<usize>(), any::<usize>(), any::<u8>()),
        ) {
            let mut g = Grid::<900>::from_cells(w, &seed[..w * w]).unwrap();
            let m = g.view();
            let _ = (m.get(c, r), m.occupied(c, r), m.height(c, r));
            let _ = m.free_inflated(c, r, inflate);
            let _ = m.cell_of(x, y);
            let _ = connects_left_right::<900>(&m, inflate);
            let _ = cells_connected::<900>(&m, a, b, inflate);
            prop_assert_eq!(cells_connected::<100>(&m, a, b, 0).is_ok(), w * w <= 100);
            let set = g.set(sc, sr, v);
            prop_assert_eq!(set.is_ok(), sc < w && sr < w);
        }

        /// Clamping the margin keeps the answer of the plain definition.
        #[test]
        fn inflation_margin_is_clamped_without_changing_the_answer(
            w in 1usize..8,
            seed in prop::collection::vec(prop_oneof![Just(0u8), Just(FULL)], 64),
            (c, r) in (-2isize..10, -2isize..10),
            inflate in -3isize..12,
        ) {
            let g = Grid::<64>::from_cells(w, &seed[..w * w]).unwrap();
            let m = g.view();
            let wi = w as isize;
            let inside = |c: isize, r: isize| (0..wi).contains(&c) && (0..wi).contains(&r);
            let plain = inside(c, r)
                && (-inflate..=inflate).all(|dr| {
                    (-inflate..=inflate)
                        .all(|dc| !inside(c + dc, r + dr) || !m.occupied(c + dc, r + dr))
                });
            prop_assert_eq!(m.free_inflated(c, r, inflate), plain);
        }
    }
}
