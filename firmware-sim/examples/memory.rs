//! The firmware's memory table per robot (`firmware_sim::memory`): what
//! each part of a 1024-node S3F-RRT* with its steering takes, against the
//! budget. `cargo run -p firmware-sim --example memory`.

use firmware_sim::memory::MemoryTable;

fn main() {
    println!(
        "| robot | tree | edges | index | edge buffers | paths | planner memory | planner | steering scratch | refinement scratch | stack (reserve) | total | budget | fits |"
    );
    println!(
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"
    );
    for t in MemoryTable::all() {
        println!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            t.robot,
            t.tree,
            t.edges,
            t.index,
            t.edge_buffers,
            t.paths,
            t.memory,
            t.planner,
            t.steering_scratch,
            t.refinement_scratch,
            t.stack,
            t.total,
            t.budget,
            if t.fits() { "yes" } else { "NO" }
        );
    }
}
