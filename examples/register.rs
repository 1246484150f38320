//! Register two scans with the model embedded in the crate and use the result as a nalgebra isometry:
//! the start of a robotics integration (a ROS node, a mapping back end) that needs no model file.
//!
//! ```sh
//! cargo run --release --example register -- examples/pair/ref.ply examples/pair/src.ply
//! ```
//! Any cloud that `biequi::io` reads works (PLY, PCD, XYZ/CSV, NPY); points already in memory can be
//! passed as `[f32; 3]`, `[f64; 3]` or `nalgebra::Point3` slices.

use biequi::nalgebra::Point3;
use biequi::{RegisterOptions, Registrar};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let (Some(reference), Some(source)) = (args.next(), args.next()) else {
        return Err("usage: register REFERENCE SOURCE".into());
    };
    // Load once and reuse: the registrar is immutable and Sync, one per process serves every thread.
    let registrar = Registrar::embedded()?;
    // A sensor driver would hand over float32 points; here they come from files.
    let to_f32 = |p: Vec<[f64; 3]>| -> Vec<Point3<f32>> {
        p.iter()
            .map(|q| Point3::new(q[0] as f32, q[1] as f32, q[2] as f32))
            .collect()
    };
    let reference = to_f32(biequi::io::read_point_cloud(&reference)?);
    let source = to_f32(biequi::io::read_point_cloud(&source)?);
    let result = registrar.register_with(&reference, &source, &RegisterOptions::default())?;
    // x_ref = iso * x_src: compose it with the reference's pose to place the source in the map.
    let iso = result.isometry();
    let (axis, angle) = iso
        .rotation
        .axis_angle()
        .map_or(([0.0; 3], 0.0), |(a, t)| (a.into_inner().into(), t));
    println!("translation   {:.4?}", iso.translation.vector.as_slice());
    println!("rotation      {:.3}° about {axis:.3?}", angle.to_degrees());
    println!(
        "inliers       {} of {} ({:.1} %), voxel size {}",
        result.inlier_count,
        result.correspondences.len(),
        100.0 * result.inlier_ratio,
        result.voxel_size
    );
    Ok(())
}
