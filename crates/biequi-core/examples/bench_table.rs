//! One table of per-stage timings, peak memory and GEMM efficiency on a ~20k-point-per-cloud pair.
//!
//!     cargo run --release -p biequi-core --example bench_table -- [small|tiny|paper] [reps] [threads]
//!
//! Uses a seeded random model of the chosen config (weights do not change the work done, except through
//! the number of fine correspondences). Runs the generated pair, and the shared 3DMatch redkitchen pair
//! when ../shared/data exists.

use std::time::Instant;

use biequi_core::tensor::matmul_nt;
use biequi_core::{ModelConfig, ModelWeights, RegisterOptions, Registrar, Timings};

/// A pair to time: (label for the table, reference points, source points).
type LabelledPair = (String, Vec<[f64; 3]>, Vec<[f64; 3]>);

fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM"))
                .map(|l| l.split_whitespace().nth(1).unwrap_or("0").parse::<f64>().unwrap_or(0.0))
        })
        .unwrap_or(0.0)
        / 1024.0
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn gflops(m: usize, k: usize, n: usize, secs: f64) -> f64 {
    2.0 * (m * k * n) as f64 / secs / 1e9
}

/// Best of `reps` (a shared machine only ever slows a run down).
fn time_it(reps: usize, mut f: impl FnMut()) -> f64 {
    f();
    let mut best = f64::INFINITY;
    for _ in 0..reps {
        let s = Instant::now();
        f();
        best = best.min(s.elapsed().as_secs_f64());
    }
    best
}

/// faer's own GEMM, `c (m×n) = a (m×k) · b (k×n)`, row-major, in one call.
fn faer_gemm(c: &mut [f32], a: &[f32], b: &[f32], (m, k, n): (usize, usize, usize), threads: usize) {
    faer::linalg::matmul::matmul(
        faer::MatMut::from_row_major_slice_mut(c, m, n),
        faer::Accum::Replace,
        faer::MatRef::from_row_major_slice(a, m, k),
        faer::MatRef::from_row_major_slice(b, k, n),
        1.0f32,
        faer::Par::rayon(threads),
    )
}

/// The engine's matrix products against faer: against its 1024³ throughput, and against faer itself on
/// the same shape (thin shapes are bound by memory traffic, for faer as much as for the engine).
fn gemm_report(threads: usize) {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
    pool.install(|| {
        let n = 1024;
        let (a, b, mut c) = (vec![0.5f32; n * n], vec![0.25f32; n * n], vec![0.0f32; n * n]);
        let peak = gflops(n, n, n, time_it(10, || faer_gemm(&mut c, &a, &b, (n, n, n), threads)));
        println!("faer f32 GEMM 1024³, Par::rayon({threads}): {peak:.1} GFLOP/s (reference throughput)");
        // the engine's GEMM shapes: (rows, k) · (k, n)ᵀ through tensor::matmul_nt (fixed row chunks)
        for &(m, k, nn, what) in &[
            (
                65536usize,
                8usize,
                32usize,
                "HybridConv edge n·sca_normᵀ (small, level 0)",
            ),
            (65536, 32, 8, "HybridConv edge gate"),
            (20000, 64, 64, "geo embedding projection rows × d_g²"),
            (400, 128, 128, "transformer Linear d×d"),
            (400, 256, 256, "transformer fc1/fc2 2d"),
            (4096, 256, 256, "paper-size Linear"),
        ] {
            let x = vec![0.5f32; m * k];
            let w = vec![0.25f32; nn * k];
            let mut out = vec![0.0f32; m * nn];
            let ours = gflops(
                m,
                k,
                nn,
                time_it(10, || {
                    std::hint::black_box(matmul_nt(&x, m, k, &w, nn));
                }),
            );
            let theirs = gflops(
                m,
                k,
                nn,
                time_it(10, || faer_gemm(&mut out, &x, &w, (m, k, nn), threads)),
            );
            println!(
                "  {what:48} ({m}×{k})·({k}×{nn}): {ours:7.1} GFLOP/s = {:5.1} % of faer peak, {:5.1} % of faer \
                 on this shape ({theirs:.1})",
                100.0 * ours / peak,
                100.0 * ours / theirs
            );
        }
    });
}

fn row(name: &str, t: &[Timings]) {
    let f = |g: fn(&Timings) -> f64| median(t.iter().map(g).collect()) * 1e3;
    let best = t.iter().map(|t| t.total).fold(f64::INFINITY, f64::min) * 1e3;
    println!(
        "| {name:28} | {:7.1} | {:6.1} | {:6.1} | {:6.1} | {:6.1} | {:6.1} | {:6.1} | {:6.1} | {:6.1} | {:6.1} | {:6.1} | {:7.1} |",
        f(|t| t.prepare),
        f(|t| t.subsample),
        f(|t| t.knn),
        f(|t| t.backbone),
        f(|t| t.geo_embedding),
        f(|t| t.transformer),
        f(|t| t.coarse_matching),
        f(|t| t.patches),
        f(|t| t.fine_matching),
        f(|t| t.lgr),
        f(|t| t.refine),
        f(|t| t.total)
    );
    println!("  (best total of the runs: {best:.1} ms)");
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let cfg_name = args.get(1).map(String::as_str).unwrap_or("small");
    let reps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let threads: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(2);
    if std::env::var("BIEQUI_SCALAR").is_ok_and(|v| v == "1") {
        biequi_core::tensor::set_scalar_only(true);
        println!("(BIEQUI_SCALAR=1: baseline code paths only)");
    }
    let cfg = ModelConfig::by_name(cfg_name).expect("config: small, tiny or paper");
    let reg = Registrar::new(&ModelWeights::random(&cfg, 1)).expect("random model");
    // Every input point (the same work as the reference, and the heavier case), then the default thinning to
    // the training density (`RegisterOptions::max_points`), which is what users get.
    let modes = [
        ("", RegisterOptions::default().with_threads(threads).with_max_points(0)),
        (", thinned", RegisterOptions::default().with_threads(threads)),
    ];
    let mut pairs: Vec<LabelledPair> = Vec::new();
    let (x, y) = biequi_core::synthetic::room_pair_radius(160_000, 1, 1.5);
    pairs.push(("generated room".into(), x, y));
    let frag = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../../shared/data/3dmatch/fragments/7-scenes-redkitchen");
    match (
        biequi_io::read_point_cloud(frag.join("cloud_bin_0.ply")),
        biequi_io::read_point_cloud(frag.join("cloud_bin_6.ply")),
    ) {
        (Ok(a), Ok(b)) => pairs.push(("3DMatch redkitchen 0←6".into(), a, b)),
        _ => println!("(shared redkitchen pair not found at {}; skipped)", frag.display()),
    }
    if let Ok(dir) = std::env::var("BIEQUI_DUMP") {
        // the model and the pairs as raw little-endian f64 (N×3), for a side-by-side run of the reference
        std::fs::write(
            format!("{dir}/model_{cfg_name}.safetensors"),
            ModelWeights::random(&cfg, 1),
        )
        .unwrap();
        for (i, (_, x, y)) in pairs.iter().enumerate() {
            let raw = |p: &[[f64; 3]]| p.iter().flatten().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>();
            std::fs::write(format!("{dir}/pair{i}_ref.f64"), raw(x)).unwrap();
            std::fs::write(format!("{dir}/pair{i}_src.f64"), raw(y)).unwrap();
        }
        println!("wrote model and {} pair(s) to {dir}", pairs.len());
    }
    println!("config {cfg_name}, {threads} thread(s), median of {reps} runs, milliseconds");
    println!("| pair                         | prepare | subsam |    knn | backbn |    geo | transf | coarse | patch  |   fine |    lgr | refine |   total |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for ((name, x, y), (mode, opts)) in pairs.iter().flat_map(|p| modes.iter().map(move |m| (p, m))) {
        let name = format!("{name}{mode}");
        let mut ts = Vec::new();
        let mut info = String::new();
        for i in 0..=reps {
            match reg.register_with(x, y, opts) {
                Ok(r) => {
                    if i > 0 {
                        ts.push(r.timings);
                    }
                    info = format!(
                        "{} / {} points, {} / {} superpoints, {} correspondences",
                        x.len(),
                        y.len(),
                        r.num_superpoints[0],
                        r.num_superpoints[1],
                        r.correspondences.len()
                    );
                }
                Err(e) => {
                    println!("| {name} | failed: {e} |");
                    break;
                }
            }
        }
        if !ts.is_empty() {
            row(&name, &ts);
            println!("  ({info})");
        }
    }
    println!("peak RSS {:.0} MB", peak_rss_mb());
    gemm_report(threads);
}
