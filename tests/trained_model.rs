//! The shipped trained weights (models/*.safetensors) load cleanly (metadata, shapes, no unused tensors),
//! register the real 3DMatch pairs when ../shared/data exists (accuracy printed: five pairs say little), and
//! keep a floor of recall on the 23 real bunny pairs, and give the same answer in other units.

mod common;

use biequi::{RegisterOptions, Registrar, Rigid};

fn shipped_model() -> Option<Registrar> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/biequi-small.safetensors");
    if !path.exists() {
        eprintln!("SKIP: {} not present", path.display());
        return None;
    }
    Some(Registrar::from_file(&path).expect("shipped weights load without errors or unused tensors"))
}

#[test]
fn shipped_model_loads_and_registers() {
    let Some(reg) = shipped_model() else { return };
    for (name, x, y, gt) in common::shared_pairs("3dmatch") {
        match reg.register(&x, &y) {
            Ok(r) => {
                let (dr, dt) = common::deviation(&r.rigid(), &Rigid::from_array(&gt));
                eprintln!(
                    "{name}: {} correspondences, inlier ratio {:.3}, rotation error {:.2}°, translation error {:.3} m, {:.0} ms",
                    r.correspondences.len(),
                    r.inlier_ratio,
                    dr.to_degrees(),
                    dt,
                    r.timings.total * 1e3
                );
            }
            Err(e) => eprintln!("{name}: {e}"),
        }
    }
}

/// Bunny scans are metres at 1/20 of 3DMatch's lengths: the voxel size and the success threshold (RMSE of the
/// source points under the estimate against the ground truth, 0.2 m at 3DMatch scale) scale alike. The
/// registrations use the default auto voxel size, as `biequi eval ../shared/data/bunny/pairs.tsv
/// --rmse-threshold 0.01 --inlier-radius 0.005` does, which must land near this.
const BUNNY_VOXEL: f64 = 0.00125;

/// Of the 23 pairs the shipped file registers 22 and FPFH + RANSAC 22 (models/README.md); earlier files
/// registered 18–23 with today's defaults. The floor leaves room for a snapshot's noise and
/// fails a broken model.
const BUNNY_RECALL_FLOOR: usize = 16;

#[test]
fn shipped_model_registers_most_real_bunny_pairs() {
    let Some(reg) = shipped_model() else { return };
    let pairs = common::shared_pairs("bunny");
    if pairs.is_empty() {
        return;
    }
    let scale = BUNNY_VOXEL / reg.config().voxel_size;
    let mut registered = 0;
    for (name, x, y, gt) in &pairs {
        let gt = Rigid::from_array(gt);
        let rmse = match reg.register(x, y) {
            Ok(r) => {
                assert!(
                    (r.voxel_size / BUNNY_VOXEL - 1.0).abs() < 0.2,
                    "{name}: auto voxel size {}",
                    r.voxel_size
                );
                let est = r.rigid();
                let sq: f64 = y
                    .iter()
                    .map(|p| {
                        let (a, b) = (est.apply(p), gt.apply(p));
                        (0..3).map(|k| (a[k] - b[k]).powi(2)).sum::<f64>()
                    })
                    .sum();
                (sq / y.len() as f64).sqrt()
            }
            Err(e) => {
                eprintln!("{name}: {e}");
                f64::INFINITY
            }
        };
        registered += usize::from(rmse < 0.2 * scale);
        eprintln!("{name}: RMSE {:.4} m", rmse);
    }
    eprintln!("bunny: {registered} of {} registered", pairs.len());
    assert!(
        registered >= BUNNY_RECALL_FLOOR,
        "{registered} of {} bunny pairs registered",
        pairs.len()
    );
}

/// Both clouds and the voxel size scaled by 1/20 change nothing but the units, with the default
/// verification of the best hypotheses (a random model's near-tied hypotheses cannot show this:
/// tests/bad_input.rs).
#[test]
fn shipped_model_is_exact_under_voxel_scaling() {
    let Some(reg) = shipped_model() else { return };
    let (x, y) = common::room_pair(20_000, 6);
    let s = 0.05;
    let (base, g) = common::register_at_scale(&reg, &RegisterOptions::default(), &x, &y, s);
    assert_eq!(g.correspondences.len(), base.correspondences.len());
    let (a, b) = (g.rigid(), base.rigid());
    let (dr, dt) = ((a.r - b.r).norm(), (a.t - b.t * s).norm() / s);
    eprintln!("1/20 scale: rotation {dr:.3e}, translation {dt:.3e} (metres at full scale)");
    assert!(dr < 1e-6 && dt < 1e-6, "{dr} {dt}");
}
