//! Large inputs, end to end, with the shipped model and default options: per-stage medians of
//! `Registration::timings` for a cold call, `prepare_with` of the reference, and a call against the
//! prepared reference, plus the input thinning as it was (tests/common/thin_reference.rs) on the same
//! reference, all in one run. Scenarios: a generated raw pair of ~300k + 300k points, the first
//! BIEQUI_BENCH_PAIRS (default 8) pairs of ../shared/data/3dmatch-val (preprocessed ~20k-point
//! fragments; skipped when absent), and a generated 3M-point map against a ~300k-point scan.
//! `cargo bench --bench large`; two threads unless BIEQUI_BENCH_THREADS says otherwise, BIEQUI_BENCH_REPS
//! repetitions (default 5). Prints a table and the process's peak RSS; asserts no timing.
//! BIEQUI_BENCH_WRITE=DIR also writes each generated pair as DIR/<scenario>/{ref,src}.npy.

use std::path::Path;
use std::time::Instant;

use biequi::geometry::{centroid, Point};
use biequi::synthetic::{crop, room};
use biequi::{Cloud, RegisterOptions, Registrar, Timings, TRAINING_POINT_LIMIT};

#[path = "../tests/common/thin_reference.rs"]
mod thin_reference;

fn env_or(name: &str, default: usize) -> usize {
    std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Named stage columns of a [`Timings`].
fn stages(t: &Timings) -> [(&'static str, f64); 12] {
    [
        ("prepare", t.prepare),
        ("subsample", t.subsample),
        ("knn", t.knn),
        ("backbone", t.backbone),
        ("geo", t.geo_embedding),
        ("transf", t.transformer),
        ("coarse", t.coarse_matching),
        ("patches", t.patches),
        ("fine", t.fine_matching),
        ("lgr", t.lgr),
        ("refine", t.refine),
        ("total", t.total),
    ]
}

fn row(label: &str, runs: &[Timings]) {
    let cols: Vec<String> = (0..12)
        .map(|k| format!("{:8.1}", 1e3 * median(runs.iter().map(|t| stages(t)[k].1).collect())))
        .collect();
    println!("{label:<34}{}", cols.join(""));
}

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// The 3dmatch-val pairs listed first in pairs-3dmatch.tsv, as (reference, source).
fn validation_pairs(n: usize) -> Vec<(Vec<Point>, Vec<Point>)> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/3dmatch-val");
    let Ok(text) = std::fs::read_to_string(root.join("pairs-3dmatch.tsv")) else {
        eprintln!("SKIP 3dmatch-val: {} not found", root.display());
        return Vec::new();
    };
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split('\t').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .expect("pairs-3dmatch.tsv column")
    };
    let (src, refc) = (col("source"), col("reference"));
    lines
        .take(n)
        .map(|l| {
            let f: Vec<&str> = l.split('\t').collect();
            let read = |p: &str| biequi_io::read_point_cloud(root.join(p)).expect("3dmatch-val fragment");
            (read(f[refc]), read(f[src]))
        })
        .collect()
}

fn bench_scenario(
    reg: &Registrar,
    opts: &RegisterOptions,
    name: &str,
    pairs: &[(Vec<Point>, Vec<Point>)],
    reps: usize,
) {
    let (mut cold, mut prepared_runs, mut prep, mut old_thin, mut new_thin) = (vec![], vec![], vec![], vec![], vec![]);
    let spacing = 0.5 * reg.config().voxel_size;
    for _ in 0..reps {
        for (x, y) in pairs {
            let c = centroid(x);
            let centred: Vec<Point> = x.iter().map(|q| [q[0] - c[0], q[1] - c[1], q[2] - c[2]]).collect();
            let t = Instant::now();
            let old = thin_reference::thin(&centred, spacing, TRAINING_POINT_LIMIT);
            old_thin.push(t.elapsed().as_secs_f64());
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(opts.threads.unwrap_or(2))
                .build()
                .unwrap();
            let t = Instant::now();
            let new = pool.install(|| biequi::geometry::thin(&centred, spacing, TRAINING_POINT_LIMIT));
            new_thin.push(t.elapsed().as_secs_f64());
            assert_eq!(old, new, "thinning differs from the reference");
            drop(centred);
            cold.push(reg.register_with(x, y, opts).map(|r| r.timings).unwrap_or_default());
            let p = reg.prepare_with(x, Cloud::Reference, opts).expect("prepare");
            prep.push(*p.timings());
            prepared_runs.push(
                reg.register_prepared(&p, y, opts)
                    .map(|r| r.timings)
                    .unwrap_or_default(),
            );
        }
    }
    let (nx, ny) = (pairs[0].0.len(), pairs[0].1.len());
    println!(
        "\n{name}: {} pair(s), first {nx} + {ny} points, {reps} repetitions, milliseconds (medians)",
        pairs.len()
    );
    let header: Vec<String> = stages(&Timings::default())
        .iter()
        .map(|(n, _)| format!("{n:>8}"))
        .collect();
    println!("{:<34}{}", "", header.join(""));
    row("cold register", &cold);
    row("prepare reference (refine=normals)", &prep);
    row("register, prepared reference", &prepared_runs);
    println!(
        "reference thinning: reference version {:.1} ms, grid {:.1} ms; peak RSS so far {:.0} MB",
        1e3 * median(old_thin),
        1e3 * median(new_thin),
        peak_rss_mb()
    );
}

fn write_pair(name: &str, x: &[Point], y: &[Point]) {
    if let Ok(dir) = std::env::var("BIEQUI_BENCH_WRITE") {
        let d = Path::new(&dir).join(name);
        std::fs::create_dir_all(&d).unwrap();
        biequi_io::write_npy(d.join("ref.npy"), x).unwrap();
        biequi_io::write_npy(d.join("src.npy"), y).unwrap();
    }
}

fn main() {
    if std::env::args().any(|a| a == "--list") {
        return;
    }
    let threads = env_or("BIEQUI_BENCH_THREADS", 2);
    let reps = env_or("BIEQUI_BENCH_REPS", 5);
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("models/biequi-small.safetensors");
    let reg = Registrar::from_file(&weights).expect("models/biequi-small.safetensors");
    let opts = RegisterOptions::default().with_threads(threads);
    println!("{threads} threads");
    let pairs = validation_pairs(env_or("BIEQUI_BENCH_PAIRS", 8));
    if !pairs.is_empty() {
        bench_scenario(&reg, &opts, "3dmatch-val, preprocessed fragments", &pairs, reps);
    }
    // A room of 800k points has ~300k within 2.6 m of each crop centre (raw depth-frame density).
    let dense = room(800_000, 1);
    let (x, y) = (crop(&dense, [2.5, 2.2, 1.0], 2.6), crop(&dense, [3.4, 2.8, 1.0], 2.6));
    write_pair("raw-300k", &x, &y);
    bench_scenario(&reg, &opts, "raw pair", &[(x, y)], reps);
    // The whole room at 3M points as the map; the scan is a crop of another sample of the same room.
    let map = room(3_000_000, 1);
    let scan = crop(&dense, [3.4, 2.8, 1.0], 2.6);
    drop(dense);
    write_pair("map-3m", &map, &scan);
    bench_scenario(&reg, &opts, "3M map, 300k scan", &[(map, scan)], reps);
}
