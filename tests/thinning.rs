//! `Registrar`'s default input thinning is the trainer's (`thin_dataset` / `biequi_ref.data.cap_points`):
//! registering the full clouds equals registering the clouds thinned beforehand with thinning off.
//! (`max_points(0)` taking the input as given is what `tests/parity.rs` checks against the reference.)

use biequi::geometry::{centroid, thin};
use biequi::synthetic::room_pair;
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
