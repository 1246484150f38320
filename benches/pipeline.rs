//! Criterion benches of the engine, per stage and end to end, on a generated ~20k-point-per-cloud pair
//! with a seeded random `small` model (set BIEQUI_BENCH_CONFIG=tiny|small|paper). Two threads unless
//! BIEQUI_BENCH_THREADS says otherwise. CI may run `cargo bench -- --noplot --warm-up-time 1
//! --measurement-time 2`; no timing is ever asserted.

use criterion::{criterion_group, criterion_main, Criterion};

use biequi::backbone::Pyramid;
use biequi::geometry::{centroid, knn, nearest_within, subsample, thin, KnnIndex, Point, Rigid};
use biequi::lgr::local_to_global;
use biequi::matching::{coarse_matching, sinkhorn, FineMatch};
use biequi::nalgebra::{Rotation3, Vector3};
use biequi::refine::{icp, Surface};
use biequi::{ModelConfig, ModelWeights, RegisterOptions, Registrar, SplitMix64};

fn centred(p: &[Point]) -> Vec<Point> {
    let c = centroid(p);
    p.iter().map(|q| [q[0] - c[0], q[1] - c[1], q[2] - c[2]]).collect()
}

fn benches(c: &mut Criterion) {
    let name = std::env::var("BIEQUI_BENCH_CONFIG").unwrap_or_else(|_| "small".into());
    let threads: usize = std::env::var("BIEQUI_BENCH_THREADS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2);
    let cfg = ModelConfig::by_name(&name).expect("config name");
    let reg = Registrar::new(&ModelWeights::random(&cfg, 1)).unwrap();
    let model = reg.model();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    let (x, y) = biequi::synthetic::room_pair_radius(160_000, 1, 1.5);
    let (xc, yc) = (centred(&x), centred(&y));
    let pyr = Pyramid::new(&xc, &cfg);
    let pyr_y = Pyramid::new(&yc, &cfg);
    let l = cfg.num_levels - 1;
    eprintln!(
        "bench pair: {} / {} points, {} / {} superpoints, config {name}, {threads} threads",
        x.len(),
        y.len(),
        pyr.points[l].len(),
        pyr_y.points[l].len()
    );
    let mut g = c.benchmark_group(format!("{name}-{threads}t"));
    g.sample_size(10);
    let bx = pool.install(|| model.backbone.forward(&xc, &pyr));
    let by = pool.install(|| model.backbone.forward(&yc, &pyr_y));
    let (sx, sy) = (&pyr.points[l], &pyr_y.points[l]);
    let (gx, gy) = pool.install(|| (model.transformer.geo.forward(sx), model.transformer.geo.forward(sy)));
    // The whole transformer: both clouds' one-cloud start, then the blocks on the pair.
    let transformer = || {
        let tr = &model.transformer;
        let (x0, y0) = (
            tr.first_self_stage(&bx.encoder[l], &gx),
            tr.first_self_stage(&by.encoder[l], &gy),
        );
        tr.forward(&x0, &y0, &gx, &gy, None)
    };
    let (fx, fy) = pool.install(transformer);
    let (nx, ny) = (sx.len(), sy.len());
    let z: Vec<f32> = (0..64 * 64).map(|i| ((i * 7919 % 1000) as f32 / 500.0) - 1.0).collect();
    g.bench_function("subsample", |b| {
        b.iter(|| pool.install(|| subsample(&xc, cfg.voxel_size, cfg.num_levels)))
    });
    g.bench_function("knn_stem", |b| {
        b.iter(|| pool.install(|| knn(&pyr.points[0], &xc, cfg.knn)))
    });
    g.bench_function("pyramid_with_knn", |b| {
        b.iter(|| pool.install(|| Pyramid::new(&xc, &cfg)))
    });
    g.bench_function("backbone", |b| {
        b.iter(|| pool.install(|| model.backbone.forward(&xc, &pyr)))
    });
    g.bench_function("geo_embedding", |b| {
        b.iter(|| pool.install(|| model.transformer.geo.forward(sx)))
    });
    g.bench_function("transformer", |b| b.iter(|| pool.install(transformer)));
    g.bench_function("coarse_matching", |b| {
        b.iter(|| pool.install(|| coarse_matching(&fx, &fy, nx, ny, cfg.d_model, cfg.num_correspondences)))
    });
    g.bench_function("sinkhorn_64x64", |b| {
        b.iter(|| sinkhorn(&z, 64, 64, 1.0, cfg.sinkhorn_iterations))
    });
    // The refinement and local-to-global stages on the shapes the registrar gives them: a reference thinned
    // to the input cap, the source's dense level, 512 coarse pairs of 20 fine matches (30 % true).
    let reference: Vec<Point> = thin(&x, cfg.voxel_size, 6000).into_iter().map(|i| x[i]).collect();
    let dense: Vec<Point> = thin(&y, 2.0 * cfg.voxel_size, 0).into_iter().map(|i| y[i]).collect();
    let surface = pool.install(|| Surface::new(&reference));
    let start = Rigid {
        r: *Rotation3::new(Vector3::new(0.0, 0.0, 3f64.to_radians())).matrix(),
        t: Vector3::new(0.05, -0.03, 0.02),
    };
    g.bench_function("icp_30", |b| {
        b.iter(|| pool.install(|| icp(&surface, &dense, &start, cfg.acceptance_radius, 30)))
    });
    let truth = pool.install(|| nearest_within(&KnnIndex::new(&reference), &dense, f64::INFINITY));
    let mut rng = SplitMix64::new(5);
    let mut pick = |n: usize| ((rng.uniform() * n as f64) as usize).min(n - 1);
    let matches: Vec<FineMatch> = (0..512 * 20)
        .map(|m| {
            let src_idx = pick(dense.len());
            let ref_idx = match truth[src_idx] {
                Some((_, j)) if m % 10 < 3 => j,
                _ => pick(reference.len()),
            };
            FineMatch {
                ref_idx,
                src_idx,
                score: 0.5,
                pair: m / 20,
            }
        })
        .collect();
    g.bench_function("local_to_global", |b| {
        b.iter(|| pool.install(|| local_to_global(&reference, &dense, &matches, 512, &cfg, cfg.acceptance_radius)))
    });
    let every_point = RegisterOptions::default().with_threads(threads).with_max_points(0);
    g.bench_function("end_to_end", |b| b.iter(|| reg.register_with(&x, &y, &every_point)));
    let thinned = RegisterOptions::default().with_threads(threads);
    g.bench_function("end_to_end_thinned", |b| b.iter(|| reg.register_with(&x, &y, &thinned)));
    g.finish();
}

criterion_group!(pipeline, benches);
criterion_main!(pipeline);
