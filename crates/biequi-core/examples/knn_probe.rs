//! Per-call k-NN timings of one cloud's pyramid (1 thread): `cargo run --release --example knn_probe`.
use biequi_core::geometry::{centroid, knn, subsample, Point};
use std::time::Instant;
fn main() {
    let (x, _) = biequi_core::synthetic::room_pair_radius(160_000, 1, 1.5);
    let c = centroid(&x);
    let p: Vec<Point> = x.iter().map(|q| [q[0] - c[0], q[1] - c[1], q[2] - c[2]]).collect();
    let idx = subsample(&p, 0.025, 4);
    let lv: Vec<Vec<Point>> = idx.iter().map(|ix| ix.iter().map(|&i| p[i]).collect()).collect();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    pool.install(|| {
        for l in 0..4 {
            let sup: &[Point] = if l == 0 { &p } else { &lv[l - 1] };
            for (what, s, k) in [("down", sup, 16), ("self", &lv[l][..], 16)] {
                let t = Instant::now();
                let r = knn(&lv[l], s, k);
                println!(
                    "l{l} {what}: {} q in {} s: {:.2} ms",
                    lv[l].len(),
                    s.len(),
                    t.elapsed().as_secs_f64() * 1e3
                );
                std::hint::black_box(r);
            }
        }
    });
}
