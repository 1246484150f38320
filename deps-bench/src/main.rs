//! Side-by-side measurements behind docs/DEPENDENCIES.md: the project's readers and nearest-neighbour grid
//! against the third-party crates that could replace them, on the real files in `../shared/data`.
//!
//!     cargo run --release --manifest-path deps-bench/Cargo.toml -- ply   [reps]   PLY: ours vs ply-rs-bw
//!     cargo run --release --manifest-path deps-bench/Cargo.toml -- alloc          a header declaring 4e9 vertices
//!     cargo run --release --manifest-path deps-bench/Cargo.toml -- knn   [reps]   ICP/verification NN: grid vs kiddo
//!     cargo run --release --manifest-path deps-bench/Cargo.toml -- npy   [reps]   NPY: ours vs npyz
//!     cargo run --release --manifest-path deps-bench/Cargo.toml -- pcd   [reps]   PCD: ours vs pcd-rs
//!
//! Every comparison first checks that both sides give bit-identical results, then prints the best of `reps`
//! timings (a shared machine only ever slows a run down), one thread.

mod alloc;
mod knn;
mod ply_rs;
mod readers;

#[global_allocator]
static ALLOC: alloc::TrackingAlloc = alloc::TrackingAlloc;

use std::path::{Path, PathBuf};
use std::time::Instant;

/// `../shared/data` next to the repository, or None (then every table says it skipped).
pub fn data_dir() -> Option<PathBuf> {
    let d = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data");
    d.is_dir().then_some(d)
}

/// Best of `reps` runs of `f`, in milliseconds.
pub fn best_ms(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

/// Whether two clouds are the same bit for bit.
pub fn same_bits(a: &[[f64; 3]], b: &[[f64; 3]]) -> bool {
    a.len() == b.len() && a.iter().zip(b).all(|(p, q)| p.map(f64::to_bits) == q.map(f64::to_bits))
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let reps = |d: usize| args.get(1).and_then(|s| s.parse().ok()).unwrap_or(d);
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("a pool");
    match args.first().map(String::as_str) {
        Some("ply") => one.install(|| readers::ply_table(reps(5))),
        Some("alloc") => readers::huge_count(),
        Some("knn") => knn::table(reps(5)),
        Some("npy") => one.install(|| readers::npy_table(reps(5))),
        Some("pcd") => one.install(|| readers::pcd_table(reps(5))),
        _ => {
            eprintln!("usage: biequi-deps-bench ply|alloc|knn|npy|pcd [reps]");
            std::process::exit(2)
        }
    }
}
