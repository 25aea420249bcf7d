//! Build script: puts `memory.x` (the chip's budget) on the linker's search
//! path, and turns a real BARN grid from the repository's `maps/barn/` into
//! a static byte array with its reference path's first and last cells, so
//! the firmware reads no file at run time.

use std::env;
use std::fmt::Write as _;
use std::fs;
use std::path::{Path, PathBuf};

/// The BARN grid planned on (its reference path crosses from the left edge
/// to the right edge): 5 for the car, 0 for the trailer, 97 for the
/// quadrotor; `S3F_MCU_GRID=<i>` picks another at build time.
const GRID: usize = 5;
const GRID_TRAILER: usize = 0;
const GRID_QUADROTOR: usize = 97;
/// The quadrotor flies the host missions' crossing (`tests/tests/
/// firmware_scenarios.rs`): the middle row, from column 2 to column 27,
/// hovering at 1.5 m over the grid's extruded obstacles.
const QUADROTOR_CELLS: ((usize, usize), (usize, usize)) = ((15, 2), (15, 27));
/// Columns the robot starts and ends inside the grid's edges (beyond the
/// grid counts as an obstacle): the car one, so that its disc is not 2 cm
/// from the edge while the noisy onboard plant holds it at rest; the
/// trailer two, as its hitched trailer reaches behind the tractor.
const CAR_MARGIN: usize = 1;
const TRAILER_MARGIN: usize = 2;

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let manifest = PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets it"));

    fs::copy(manifest.join("memory.x"), out.join("memory.x")).expect("copy memory.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=memory.x");

    println!("cargo:rerun-if-env-changed=S3F_MCU_GRID");
    let trailer = env::var_os("CARGO_FEATURE_TRAILER").is_some();
    let quadrotor = env::var_os("CARGO_FEATURE_QUADROTOR").is_some();
    let grid = match env::var("S3F_MCU_GRID") {
        Ok(v) => v.parse().expect("S3F_MCU_GRID: a BARN grid index"),
        Err(_) if trailer => GRID_TRAILER,
        Err(_) if quadrotor => GRID_QUADROTOR,
        Err(_) => GRID,
    };
    let margin = if trailer { TRAILER_MARGIN } else { CAR_MARGIN };
    let barn = manifest.join("../../maps/barn");
    let cells = read_grid(&barn.join(format!("grid_{grid}.txt")));
    let path = read_path(&barn.join(format!("path_files/path_{grid}.npy")));
    // The reference path's first cell `margin` columns in from the left
    // edge, and its last `margin` columns in from the right: free cells.
    let inside = |&&(_, c): &&(usize, usize)| c >= margin && c + margin < 30;
    let (first, last) = if quadrotor {
        let (a, b) = QUADROTOR_CELLS;
        for (r, c) in [a, b] {
            assert_eq!(
                cells[r * 30 + c],
                0,
                "grid {grid}: cell ({r}, {c}) is not free"
            );
        }
        (a, b)
    } else {
        let first = *path
            .iter()
            .find(inside)
            .expect("a path cell inside the margin");
        let last = *path
            .iter()
            .rev()
            .find(inside)
            .expect("a path cell inside the margin");
        (first, last)
    };

    let mut src = String::new();
    writeln!(
        src,
        "/// Index of the BARN grid (`maps/barn/grid_{grid}.txt`)."
    )
    .unwrap();
    writeln!(src, "pub const GRID_INDEX: usize = {grid};").unwrap();
    writeln!(src, "/// Cells per side.").unwrap();
    writeln!(src, "pub const WIDTH: usize = 30;").unwrap();
    writeln!(src, "/// Row-major cells, 0 free, 255 an obstacle.").unwrap();
    writeln!(
        src,
        "pub static CELLS: [u8; {}] = {:?};",
        cells.len(),
        cells
    )
    .unwrap();
    writeln!(
        src,
        "/// (row, col) of the start: the reference path's first cell {margin} columns in from the left edge (the quadrotor: its missions' start)."
    )
    .unwrap();
    writeln!(src, "pub const START_CELL: (usize, usize) = {first:?};").unwrap();
    writeln!(
        src,
        "/// (row, col) of the goal: the reference path's last cell {margin} columns in from the right edge (the quadrotor: its missions' goal)."
    )
    .unwrap();
    writeln!(src, "pub const GOAL_CELL: (usize, usize) = {last:?};").unwrap();
    fs::write(out.join("barn.rs"), src).expect("write barn.rs");
    println!("cargo:rerun-if-changed={}", barn.display());
}

/// A BARN `grid_<i>.txt`: 30 rows of 30 space-separated 0/1.
fn read_grid(p: &Path) -> Vec<u8> {
    let text = fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let mut cells = Vec::new();
    for line in text.lines().filter(|l| !l.trim().is_empty()) {
        let row: Vec<u8> = line
            .split_whitespace()
            .map(|t| match t {
                "0" => 0,
                "1" => u8::MAX,
                _ => panic!("{}: cell {t:?} is not 0 or 1", p.display()),
            })
            .collect();
        assert_eq!(
            row.len(),
            30,
            "{}: a row of {} cells",
            p.display(),
            row.len()
        );
        cells.extend(row);
    }
    assert_eq!(cells.len(), 900, "{}: not 30 x 30", p.display());
    cells
}

/// BARN's reference path `path_<i>.npy`: an int64 n x 2 array of (row, col).
fn read_path(p: &Path) -> Vec<(usize, usize)> {
    let b = fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    assert!(b.starts_with(b"\x93NUMPY"), "{}: not .npy", p.display());
    let (hlen, start) = match b[6] {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10),
        _ => (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12),
    };
    let header = std::str::from_utf8(&b[start..start + hlen]).expect("npy header");
    assert!(
        header.contains("'<i8'") && header.contains("False"),
        "{}: expected little-endian int64 in C order: {header}",
        p.display()
    );
    b[start + hlen..]
        .chunks_exact(16)
        .map(|c| {
            let v = |o: usize| i64::from_le_bytes(c[o..o + 8].try_into().unwrap()) as usize;
            (v(0), v(8))
        })
        .collect()
}
