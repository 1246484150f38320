//! Any scale without flags: the example pair (synthetic, exact ground truth) rescaled by 0.01, 0.1, 10 and
//! 100 registers with the default auto voxel size as well as at its own scale, with the embedded model.

mod common;

use biequi::{Registrar, Rigid};

#[test]
fn rescaled_pairs_register_as_well_as_at_their_own_scale() {
    let reg = match Registrar::embedded() {
        Ok(r) => r,
        Err(e) => return eprintln!("SKIP: {e}"),
    };
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/pair");
    let x = biequi::io::read_point_cloud(dir.join("ref.ply")).unwrap();
    let y = biequi::io::read_point_cloud(dir.join("src.ply")).unwrap();
    let gt = Rigid::from_array(&biequi::io::read_transform(dir.join("T_ref_src.txt")).unwrap());
    let mut errors = Vec::new();
    for f in [1.0, 0.01, 0.1, 10.0, 100.0] {
        let scaled = |p: &[[f64; 3]]| p.iter().map(|q| q.map(|v| v * f)).collect::<Vec<_>>();
        let r = reg.register(&scaled(&x), &scaled(&y)).unwrap();
        let est = Rigid {
            r: r.rigid().r,
            t: r.rigid().t / f,
        };
        let (dr, dt) = common::deviation(&est, &gt);
        eprintln!(
            "×{f}: voxel {:.3e}, rotation error {:.3}°, translation error {:.4} (metres at ×1), inlier ratio {:.3}",
            r.voxel_size,
            dr.to_degrees(),
            dt,
            r.inlier_ratio
        );
        errors.push((f, dr.to_degrees(), dt));
    }
    let (_, r1, t1) = errors[0];
    assert!(r1 < 1.0 && t1 < 0.03, "at its own scale: {r1}° {t1} m");
    for (f, dr, dt) in &errors[1..] {
        // registered, and within the accuracy of the unscaled run (ICP settles to a few millimetres)
        assert!(
            *dr < r1.max(0.5) * 2.0 && *dt < t1.max(0.01) * 2.0,
            "×{f}: {dr}° {dt} m (×1: {r1}° {t1} m)"
        );
    }
}
