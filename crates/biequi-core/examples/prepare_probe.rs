//! Where `prepare` spends its time on a large cloud: each step of checks, centring and thinning, one thread.
//!
//!     cargo run --release -p biequi-core --example prepare_probe -- CLOUD.ply [reps]

use std::time::Instant;

use biequi_core::geometry::{centroid, covariance_eigenvalues, subsample_level, thin, visit_order, THIN_RADIUS_GROWTH};

fn best<T>(reps: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let mut out = None;
    let mut t_best = f64::INFINITY;
    for _ in 0..reps {
        let t = Instant::now();
        let v = f();
        t_best = t_best.min(t.elapsed().as_secs_f64());
        out = Some(v);
    }
    (1000.0 * t_best, out.unwrap())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let reps: usize = args.get(2).map_or(5, |s| s.parse().unwrap());
    let p = biequi_io::read_point_cloud(&args[1]).expect("read");
    rayon::ThreadPoolBuilder::new().num_threads(1).build_global().unwrap();
    let scale = 1.0; // 3DMatch data are at the model's scale (voxel 0.025 m)
    let voxel = 0.025 * scale;
    let (t, c) = best(reps, || centroid(&p));
    println!("centroid {t:.1} ms");
    let (t, pts) = best(reps, || {
        p.iter()
            .map(|q| [(q[0] - c[0]) * scale, (q[1] - c[1]) * scale, (q[2] - c[2]) * scale])
            .collect::<Vec<_>>()
    });
    println!("centre {t:.1} ms");
    let (t, _) = best(reps, || {
        pts.iter().all(|q| *q == pts[0]) || p.iter().all(|q| q == &p[0])
    });
    println!("identical check {t:.1} ms");
    let (t, _) = best(reps, || covariance_eigenvalues(&pts));
    println!("covariance {t:.1} ms");
    let (t, order) = best(reps, || visit_order(&pts));
    println!("visit order {t:.1} ms");
    let (t, first) = best(reps, || subsample_level(&pts, &order, 0.5 * voxel));
    println!(
        "first round at {:.4}: {} of {} kept, {t:.1} ms",
        0.5 * voxel,
        first.len(),
        pts.len()
    );
    let (t, _) = best(reps, || {
        let mut kept = first.clone();
        let mut r = 0.5 * voxel;
        let mut rounds = 0;
        while kept.len() > 6000 {
            r *= THIN_RADIUS_GROWTH;
            kept = subsample_level(&pts, &kept, r);
            rounds += 1;
        }
        (rounds, kept.len())
    });
    println!("later rounds {t:.1} ms");
    let (t, kept) = best(reps, || thin(&pts, 0.5 * voxel, 6000));
    println!("thin total {t:.1} ms ({} kept)", kept.len());
}
