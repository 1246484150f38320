//! `Registrar`'s default input thinning is the trainer's (`thin_dataset` / `biequi_ref.data.cap_points`):
//! registering the full clouds equals registering the clouds thinned beforehand with thinning off.
//! (`max_points(0)` taking the input as given is what `tests/parity.rs` checks against the reference.)
//! The parallel grid thinning keeps exactly the points of the sequential version it replaced.

mod common;

use biequi::geometry::{centroid, thin, visit_order, Point};
use biequi::synthetic::{room, room_pair};
use biequi::{ModelConfig, ModelWeights, RegisterOptions, Registrar, TRAINING_POINT_LIMIT};

/// The trainer's thinning of a cloud: kept input indices, ascending.
fn trainer_thinning(p: &[[f64; 3]], spacing: f64) -> Vec<usize> {
    let c = centroid(p);
    let centred: Vec<[f64; 3]> = p.iter().map(|q| [q[0] - c[0], q[1] - c[1], q[2] - c[2]]).collect();
    thin(&centred, spacing, TRAINING_POINT_LIMIT)
}

#[test]
fn default_thinning_is_the_trainers() {
    let cfg = ModelConfig::tiny();
    let spacing = 0.5 * cfg.voxel_size;
    let reg = Registrar::new(&ModelWeights::random(&cfg, 5)).unwrap();
    let (x, y) = room_pair(60_000, 4);
    assert!(
        x.len() > 2 * TRAINING_POINT_LIMIT && y.len() > 2 * TRAINING_POINT_LIMIT,
        "the cap must bind"
    );
    let (kx, ky) = (trainer_thinning(&x, spacing), trainer_thinning(&y, spacing));
    assert!(kx.len() <= TRAINING_POINT_LIMIT && ky.len() <= TRAINING_POINT_LIMIT);
    let pick = |p: &[[f64; 3]], k: &[usize]| -> Vec<[f64; 3]> { k.iter().map(|&i| p[i]).collect() };

    let full = reg
        .register_with(&x, &y, &RegisterOptions::default().with_threads(1))
        .unwrap();
    let pre = reg
        .register_with(
            &pick(&x, &kx),
            &pick(&y, &ky),
            &RegisterOptions::default().with_threads(1).with_max_points(0),
        )
        .unwrap();
    // Indices come back in the caller's numbering: the full clouds' for `full`.
    let mapped: Vec<(usize, usize)> = pre
        .correspondences
        .iter()
        .map(|c| (kx[c.ref_index], ky[c.src_index]))
        .collect();
    let got: Vec<(usize, usize)> = full
        .correspondences
        .iter()
        .map(|c| (c.ref_index, c.src_index))
        .collect();
    assert_eq!(got, mapped);
    assert!(full
        .correspondences
        .iter()
        .all(|c| c.ref_point == x[c.ref_index] && c.src_point == y[c.src_index]));
    // Only the centring differs (full mean plus kept mean vs kept mean): rounding-level differences.
    let worst = (0..16)
        .map(|k| (full.t_ref_src[k / 4][k % 4] - pre.t_ref_src[k / 4][k % 4]).abs())
        .fold(0.0, f64::max);
    assert!(worst < 1e-6, "transforms differ by {worst}");
}

fn centred(p: &[Point]) -> Vec<Point> {
    let c = centroid(p);
    p.iter().map(|q| [q[0] - c[0], q[1] - c[1], q[2] - c[2]]).collect()
}

/// Clouds that stress the greedy order: a dense room (most candidates rejected), a lattice full of exact
/// distance ties and duplicates, a plane, a few non-finite points, and the real scans when present.
fn thinning_clouds() -> Vec<(String, Vec<Point>)> {
    let mut r = biequi::SplitMix64::new(7);
    let lattice: Vec<Point> = (0..40_000)
        .map(|_| [0, 1, 2].map(|_| (r.uniform() * 40.0).floor() * 0.0125))
        .collect();
    let plane: Vec<Point> = (0..30_000)
        .map(|i| [(i % 173) as f64 * 0.004, (i / 173) as f64 * 0.004, 0.0])
        .collect();
    let mut odd = room(20_000, 9);
    odd[5] = [f64::NAN, 0.0, 1.0];
    odd[77] = [f64::INFINITY, 2.0, 0.0];
    let mut clouds = vec![
        ("room 200k".to_string(), centred(&room(200_000, 3))),
        ("lattice".to_string(), centred(&lattice)),
        ("plane".to_string(), centred(&plane)),
        ("non-finite points".to_string(), odd),
    ];
    for (name, x, y, _) in common::shared_pairs("3dmatch") {
        clouds.push((format!("{name} reference"), centred(&x)));
        clouds.push((format!("{name} source"), centred(&y)));
    }
    let lidar = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/data/lidar/source.ply");
    match biequi_io::read_point_cloud(&lidar) {
        Ok(p) => clouds.push(("lidar source".to_string(), centred(&p))),
        Err(e) => eprintln!("SKIP lidar thinning: {}: {e}", lidar.display()),
    }
    clouds
}

#[test]
fn grid_thinning_keeps_the_reference_points_bit_for_bit() {
    let pools = [1, 2].map(|n| rayon::ThreadPoolBuilder::new().num_threads(n).build().unwrap());
    for (name, p) in thinning_clouds() {
        let order = visit_order(&p);
        assert_eq!(order, common::thin_reference::visit_order(&p), "{name}: visit order");
        for (spacing, limit) in [(0.0125, TRAINING_POINT_LIMIT), (0.0125, 0), (0.04, 500)] {
            let expected = common::thin_reference::thin(&p, spacing, limit);
            for pool in &pools {
                let got = pool.install(|| thin(&p, spacing, limit));
                assert_eq!(got, expected, "{name}: spacing {spacing}, limit {limit}");
            }
        }
    }
}
