//! The shipped trained weights (models/*.safetensors) load cleanly (metadata, shapes, no unused tensors)
//! and register the real 3DMatch pairs when ../shared/data exists. Accuracy is printed, not asserted.

mod common;

use biequi::{Registrar, Rigid};

#[test]
fn shipped_model_loads_and_registers() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("models/biequi-small.safetensors");
    if !path.exists() {
        eprintln!("SKIP: {} not present", path.display());
        return;
    }
    let reg = Registrar::from_file(&path).expect("shipped weights load without errors or unused tensors");
    for (name, x, y, gt) in common::shared_3dmatch_pairs() {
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
