//! A fuzz target for ply-rs-bw, the PLY crate considered in docs/DEPENDENCIES.md: its two read paths, the
//! typed one (a struct filled through `PropertyAccess`) and the plain one (`read_ply` into `DefaultElement`
//! maps), on the same inputs as the `ply` target. Only run by AFL (`scripts/fuzz plyrs SECONDS`), not
//! replayed by `cargo test`: it is a measurement of the crate, not a property of this project. It checks no
//! panic and no hang; no allocation bound (ply-rs-bw's response to declared counts is measured with
//! `deps-bench -- alloc`), so AFL runs it under a memory limit instead.

// The adapter deps-bench measures, compiled here too: the code fuzzed is the code measured.
#[path = "../../deps-bench/src/ply_rs.rs"]
mod ply_rs;

use crate::targets::{target, Target};

/// The target: the `ply` target's seeds; scripts/fuzz adds the committed `ply` corpus.
pub const TARGET: Target = Target {
    name: "plyrs",
    check: check,
    seeds: seeds,
};

fn seeds() -> Vec<(String, Vec<u8>)> {
    (target("ply").expect("the ply target").seeds)()
}

fn check(data: &[u8]) {
    drop(std::hint::black_box(ply_rs::ply_rs_typed(data)));
    drop(std::hint::black_box(ply_rs::ply_rs_default(data)));
}
