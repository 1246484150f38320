//! Replays every fuzz target's seeds, its committed corpus (`fuzz/corpus/<target>/`, what AFL++ found
//! and `scripts/fuzz` minimised) and its regressions (`fuzz/regressions/<target>/`, inputs that once
//! crashed) under a plain `cargo test`: no panic, every target's properties, allocations bounded by the
//! input's size.

#[path = "../fuzz/src/targets.rs"]
mod targets;

use std::path::Path;

#[global_allocator]
static ALLOC: targets::TrackingAlloc = targets::TrackingAlloc;

/// Runs the target on its seeds and on every file of its corpus and regression folders; returns how
/// many corpus files there were.
fn replay(name: &str) -> usize {
    let target = targets::target(name).expect("a target of that name");
    for (file, bytes) in (target.seeds)() {
        eprintln!("{name}: seed {file}");
        targets::run_bounded(target, &bytes);
    }
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz");
    let mut corpus = 0;
    for folder in ["corpus", "regressions"] {
        let Ok(dir) = std::fs::read_dir(root.join(folder).join(name)) else {
            continue;
        };
        let mut files: Vec<_> = dir.map(|e| e.expect("a readable folder").path()).collect();
        files.sort();
        for f in files {
            eprintln!("{name}: {}", f.display());
            targets::run_bounded(target, &std::fs::read(&f).expect("a readable file"));
            corpus += usize::from(folder == "corpus");
        }
    }
    eprintln!("{name}: replayed {corpus} corpus files");
    corpus
}

#[test]
fn ply_corpus() {
    assert!(replay("ply") > 0, "no committed PLY corpus");
}

#[test]
fn pcd_corpus() {
    assert!(replay("pcd") > 0, "no committed PCD corpus");
}

#[test]
fn npy_corpus() {
    assert!(replay("npy") > 0, "no committed NPY corpus");
}

#[test]
fn text_corpus() {
    assert!(replay("text") > 0, "no committed text corpus");
}

#[test]
fn weights_corpus() {
    assert!(replay("weights") > 0, "no committed weights corpus");
}

#[test]
fn the_bound_catches_an_allocation_sized_by_a_declared_count() {
    // A parser that trusts a declared count of 10^6 points in a 64-byte file.
    let trusting = targets::Target {
        name: "trusting",
        check: |data| {
            let declared = 1_000_000 + data.len();
            let points: Vec<[f64; 3]> = Vec::with_capacity(declared);
            std::hint::black_box(points);
        },
        seeds: Vec::new,
    };
    let caught = std::panic::catch_unwind(|| targets::run_bounded(&trusting, &[0; 64]));
    assert!(caught.is_err(), "an allocation of 24 MB for 64 bytes passed the bound");
    for t in targets::TARGETS {
        assert!(!(t.seeds)().is_empty(), "{}: no seeds", t.name);
    }
}
