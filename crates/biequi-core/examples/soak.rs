//! A soak: N registrations in one process, resident memory at the start, after warm-up and at the end.
//!
//!     cargo run --release -p biequi-core --example soak -- N [WEIGHTS] [--max-growth PERCENT] [--malloc-defaults]
//!
//! Registers 16 synthetic room pairs (different sizes and poses, made once up front) in turn with the
//! shipped model (or WEIGHTS), each call with `threads = 2` (the registrar's kept 2-thread pool). RSS is
//! read from /proc/self/status after every call, and shown after the model and the pairs are loaded
//! ("start"), after the warm-up (the first tenth of the calls, at least 16, so that every pair and every
//! allocator size class has been seen) and at the end, with the bytes the process has allocated and not
//! freed (a counting global allocator): a leak grows those, the allocator's own fragmentation and caching
//! grow only RSS. Like any long-running process it first calls `memory::limit_retained_memory`
//! (`--malloc-defaults` skips that, to show the drift the crate's `memory` docs describe). Exits 1 when the
//! mean RSS over the last cycle of the 16 pairs exceeds the mean over the first cycle after the warm-up by
//! more than PERCENT (default 5).

use std::time::Instant;

use biequi_core::nalgebra::{Rotation3, Vector3};
use biequi_core::{memory, synthetic, Point, RegisterOptions, Registrar, Rigid, SplitMix64};

// deps-bench's tracking allocator: the bytes live after each call show a leak, where RSS also grows with
// the allocator's own fragmentation and caching.
#[path = "../../../deps-bench/src/alloc.rs"]
#[allow(dead_code)] // `measure` serves deps-bench
mod alloc;

#[global_allocator]
static ALLOCATOR: alloc::TrackingAlloc = alloc::TrackingAlloc;

/// Bytes allocated and not yet freed, MB.
fn live_mb() -> f64 {
    alloc::live() as f64 / (1024.0 * 1024.0)
}

/// `VmRSS` and `VmHWM` (peak) of this process, MB.
fn rss_mb() -> (f64, f64, f64) {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |key: &str| {
        status
            .lines()
            .find(|l| l.starts_with(key))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|kb| kb.parse::<f64>().ok())
            .map_or(f64::NAN, |kb| kb / 1024.0)
    };
    (field("VmRSS:"), field("VmHWM:"), live_mb())
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut max_growth = 5.0;
    let mut malloc_defaults = false;
    let mut positional = Vec::new();
    let mut it = args.iter();
    while let Some(a) = it.next() {
        if a == "--max-growth" {
            max_growth = it.next().and_then(|v| v.parse().ok()).expect("--max-growth PERCENT");
        } else if a == "--malloc-defaults" {
            malloc_defaults = true;
        } else {
            positional.push(a.as_str());
        }
    }
    let n: usize = positional
        .first()
        .and_then(|v| v.parse().ok())
        .expect("usage: soak N [WEIGHTS] [--max-growth PERCENT] [--malloc-defaults]");
    let limited = !malloc_defaults && memory::limit_retained_memory();
    let default_weights = concat!(env!("CARGO_MANIFEST_DIR"), "/../../models/biequi-small.safetensors");
    let weights = positional.get(1).copied().unwrap_or(default_weights);
    let reg = Registrar::from_file(weights).unwrap_or_else(|e| panic!("{weights}: {e}"));

    let mut rng = SplitMix64::new(2026);
    let pairs: Vec<(Vec<Point>, Vec<Point>)> = (0..16)
        .map(|k| {
            let (x, y) = synthetic::room_pair(6_000 + 1_000 * k, 100 + k as u64);
            let axis = Vector3::new(rng.normal(), rng.normal(), rng.normal());
            let pose = Rigid {
                r: *Rotation3::from_scaled_axis(axis.normalize() * rng.uniform() * 3.0).matrix(),
                t: Vector3::new(rng.uniform(), rng.uniform(), rng.uniform()),
            };
            (x, y.iter().map(|p| pose.apply(p)).collect())
        })
        .collect();
    let options = RegisterOptions::default().with_threads(2);
    let warm_up = (n / 10).max(16).min(n);

    let start = rss_mb();
    let mut after_warm_up = start;
    let mut rss_after_call = Vec::with_capacity(n);
    let clock = Instant::now();
    let (mut registered, mut failed) = (0usize, 0usize);
    for call in 0..n {
        let (x, y) = &pairs[call % pairs.len()];
        match reg.register_with(x, y, &options) {
            Ok(_) => registered += 1,
            Err(_) => failed += 1,
        }
        let sample = rss_mb();
        rss_after_call.push(sample.0);
        if call + 1 == warm_up {
            after_warm_up = sample;
        }
        if (call + 1) % (n / 10).max(1) == 0 {
            let (rss, peak, live) = sample;
            eprintln!(
                "after {:>6} calls: RSS {rss:.1} MB, peak {peak:.1} MB, live heap {live:.2} MB",
                call + 1
            );
        }
    }
    let end = rss_mb();
    // One sample moves by up to ~15 % with the allocator's state at that moment, so the growth compares the
    // mean RSS over a cycle of the 16 pairs after the warm-up with the mean over the last cycle.
    let cycle = pairs.len().min(n - warm_up).max(1);
    let cycle_mean = |from: usize| rss_after_call[from..from + cycle].iter().sum::<f64>() / cycle as f64;
    let (first, last) = (cycle_mean(warm_up.min(n - cycle)), cycle_mean(n - cycle));
    let growth = 100.0 * (last - first) / first;
    println!(
        "soak: {n} registrations ({registered} registered, {failed} without correspondences) in {:.0} s, {}",
        clock.elapsed().as_secs_f64(),
        if limited {
            "malloc thresholds fixed (memory::limit_retained_memory)"
        } else {
            "malloc as the environment sets it"
        }
    );
    println!("{:<28} {:>9} {:>9} {:>13}", "", "RSS MB", "peak MB", "live heap MB");
    for (label, (rss, peak, live)) in [
        ("start (model and pairs)".to_string(), start),
        (format!("after warm-up ({warm_up} calls)"), after_warm_up),
        (format!("end ({n} calls)"), end),
    ] {
        println!("{label:<28} {rss:>9.1} {peak:>9.1} {live:>13.2}");
    }
    println!(
        "mean RSS over a cycle of {cycle} calls, after warm-up → last: {first:.1} → {last:.1} MB: growth {growth:+.2} % (limit {max_growth} %)"
    );
    if growth > max_growth {
        std::process::exit(1);
    }
}
