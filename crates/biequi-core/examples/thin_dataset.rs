//! Thin every fragment of a 3DMatch-layout dataset the way the trainer does (`biequi_ref.data.cap_points`,
//! here [`biequi_core::geometry::thin`] on the centred cloud, which `Registrar` also applies to its inputs). Writes
//! `OUT/<scene>/<k>.npy` ((N, 3) float64, kept points in input order), the trainer's fragment cache, so a
//! run starts without spending minutes of Python per fragment.
//!
//! cargo run --release -p biequi-core --example thin_dataset -- DATA OUT SPACING LIMIT
use std::path::{Path, PathBuf};

use biequi_core::geometry::{centroid, thin};
use rayon::prelude::*;

fn thin_cloud(points: &[[f64; 3]], spacing: f64, limit: usize) -> Vec<[f64; 3]> {
    let c = centroid(points);
    let centred: Vec<[f64; 3]> = points.iter().map(|p| [p[0] - c[0], p[1] - c[1], p[2] - c[2]]).collect();
    thin(&centred, spacing, limit).into_iter().map(|i| points[i]).collect()
}

/// Write through a temporary file, so that an interrupted run leaves no half-written `.npy` that a rerun
/// would skip as done.
fn write_npy_atomic(path: &Path, points: &[[f64; 3]]) -> std::io::Result<()> {
    std::fs::create_dir_all(path.parent().unwrap())?;
    let tmp = path.with_extension("tmp");
    biequi_io::write_npy(&tmp, points).map_err(std::io::Error::other)?;
    std::fs::rename(tmp, path)
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 5 {
        eprintln!("usage: thin_dataset DATA OUT SPACING LIMIT");
        std::process::exit(2);
    }
    let (data, out) = (PathBuf::from(&args[1]), PathBuf::from(&args[2]));
    let spacing: f64 = args[3].parse().expect("SPACING is a number of metres");
    let limit: usize = args[4].parse().expect("LIMIT is a point count");
    let mut jobs = Vec::new();
    for scene in std::fs::read_dir(data.join("fragments")).expect("DATA/fragments") {
        let scene = scene.unwrap().path();
        for f in std::fs::read_dir(&scene).unwrap() {
            let f = f.unwrap().path();
            let name = f.file_stem().unwrap().to_string_lossy().to_string();
            if let Some(k) = name.strip_prefix("cloud_bin_") {
                let target = out.join(scene.file_name().unwrap()).join(format!("{k}.npy"));
                if !target.exists() {
                    jobs.push((f.clone(), target));
                }
            }
        }
    }
    let t0 = std::time::Instant::now();
    jobs.par_iter().for_each(|(src, dst)| {
        let pts = biequi_io::read_point_cloud(src).unwrap_or_else(|e| panic!("{e}"));
        write_npy_atomic(dst, &thin_cloud(&pts, spacing, limit)).unwrap();
    });
    eprintln!(
        "thinned {} fragments in {:.1} s",
        jobs.len(),
        t0.elapsed().as_secs_f64()
    );
}
