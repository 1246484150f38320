//! Criterion benches of the input thinning (`geometry::thin` at the defaults `Registrar` uses: spacing half
//! the `small` voxel, cap 6000) on generated rooms of 30k, 300k and 3M points, the parallel grid version
//! ("grid") beside the sequential `HashMap` version it replaced ("reference", tests/common/thin_reference.rs).
//! Two threads unless BIEQUI_BENCH_THREADS says otherwise. No timing is ever asserted.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};

use biequi::geometry::{centroid, thin, Point};
use biequi::{ModelConfig, TRAINING_POINT_LIMIT};

#[path = "../tests/common/thin_reference.rs"]
mod thin_reference;

fn centred(p: &[Point]) -> Vec<Point> {
    let c = centroid(p);
    p.iter().map(|q| [q[0] - c[0], q[1] - c[1], q[2] - c[2]]).collect()
}

fn benches(c: &mut Criterion) {
    let threads: usize = std::env::var("BIEQUI_BENCH_THREADS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let spacing = 0.5 * ModelConfig::small().voxel_size;
    let mut g = c.benchmark_group(format!("thin-{threads}t"));
    g.sample_size(10);
    for n in [30_000, 300_000, 3_000_000] {
        let p = centred(&biequi::synthetic::room(n, 1));
        g.bench_with_input(BenchmarkId::new("grid", n), &p, |b, p| {
            b.iter(|| pool.install(|| thin(p, spacing, TRAINING_POINT_LIMIT)))
        });
        g.bench_with_input(BenchmarkId::new("reference", n), &p, |b, p| {
            b.iter(|| thin_reference::thin(p, spacing, TRAINING_POINT_LIMIT))
        });
    }
    g.finish();
}

criterion_group!(thinning, benches);
criterion_main!(thinning);
