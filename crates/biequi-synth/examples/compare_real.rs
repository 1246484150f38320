//! Synthetic versus real 3DMatch fragments, side by side.
//!
//! `cargo run -p biequi-synth --release --example compare_real [-- N_SCENES]`
//!
//! Reads the real fragments from `$BIEQUI_DATA/3dmatch` (default: `../shared/data/3dmatch` next to the
//! repository) and generates `N_SCENES` (default 3) test-split scenes with the default configuration,
//! primitives only, and, when the mesh library is found (`$BIEQUI_ASSETS`, default `../shared/assets`),
//! also procedural rooms with catalogue meshes and whole furnished rooms.
//! Prints the mean (min–max) of each statistic of [`biequi_synth::stats::cloud_stats`] over the fragments,
//! for the synthetic fragments as written (6 mm) and thinned to 1.2 cm like the real preprocessed ones.
//! Also checks which frame the real gt.info's points are expressed in.

use biequi_synth::stats::{cloud_stats, CloudStats};
use biequi_synth::{voxel_thin, SynthConfig, TEST_SEEDS};
use nalgebra::Matrix4;
use std::path::PathBuf;

fn data_dir() -> PathBuf {
    std::env::var_os("BIEQUI_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"))
        .join("3dmatch")
}

fn summary(name: &str, s: &[CloudStats]) {
    let col = |f: &dyn Fn(&CloudStats) -> f64| {
        let v: Vec<f64> = s.iter().map(f).collect();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let lo = v.iter().cloned().fold(f64::INFINITY, f64::min);
        let hi = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        (mean, lo, hi)
    };
    let p = col(&|c| c.points as f64);
    let nn = col(&|c| c.mean_nn * 1000.0);
    let pl = col(&|c| c.plane_share * 100.0);
    let ex = col(&|c| c.extent);
    let ro = col(&|c| c.roughness * 1000.0);
    println!(
        "| {name:<32} | {:>3} | {:>7.0} ({:.0}–{:.0}) | {:>5.1} ({:.1}–{:.1}) | {:>4.0} ({:.0}–{:.0}) | {:>4.2} ({:.2}–{:.2}) | {:>4.1} ({:.1}–{:.1}) |",
        s.len(), p.0, p.1, p.2, nn.0, nn.1, nn.2, pl.0, pl.1, pl.2, ex.0, ex.1, ex.2, ro.0, ro.1, ro.2
    );
}

fn main() {
    let n_scenes: u64 = std::env::args().nth(1).map_or(3, |s| s.parse().expect("N_SCENES"));
    let dir = data_dir();
    let frag_dir = dir.join("fragments/7-scenes-redkitchen");
    println!("| fragments                        |   n | points              | mean NN spacing (mm) | on large planes (%) | extent (m)        | roughness (mm)   |");
    println!("|----------------------------------|-----|---------------------|-------------------|-----------------|-------------------|------------------|");
    let mut real_clouds = Vec::new();
    if frag_dir.is_dir() {
        for k in [0, 6, 21, 34] {
            let points =
                biequi_io::read_point_cloud(frag_dir.join(format!("cloud_bin_{k}.ply"))).expect("real fragment");
            let points: Vec<[f32; 3]> = points.iter().map(|p| p.map(|c| c as f32)).collect();
            real_clouds.push((k, points));
        }
        let st: Vec<CloudStats> = real_clouds.iter().map(|(_, c)| cloud_stats(c)).collect();
        summary("real 3DMatch (redkitchen)", &st);
    } else {
        println!("(real fragments not found at {}: skipped)", frag_dir.display());
    }
    // Mesh library (BIEQUI_ASSETS, default ../shared/assets): adds rows for procedural rooms with
    // catalogue meshes and for the whole furnished rooms.
    let assets = std::env::var_os("BIEQUI_ASSETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/assets"));
    let lib = if assets.join("catalog.tsv").is_file() {
        Some(biequi_synth::assets::AssetLibrary::load(&assets).expect("mesh library"))
    } else {
        None
    };
    let mut variants: Vec<(&str, f64, bool)> = vec![("primitives", 0.0, false)];
    if lib.is_some() {
        variants.push(("procedural + meshes", 0.0, true));
        variants.push(("whole mesh rooms", 1.0, true));
    } else {
        println!("(no mesh library at {}: primitives only)", assets.display());
    }
    let mut counts = Vec::new();
    for (label, room_share, meshes) in variants {
        let cfg = SynthConfig {
            mesh_room_share: room_share,
            ..Default::default()
        };
        let mut raw = Vec::new();
        let mut thin = Vec::new();
        let mut pairs = (0usize, 0usize);
        for s in 0..n_scenes {
            let d = biequi_synth::dataset::generate_scene_data_with(
                &cfg,
                TEST_SEEDS.start + s,
                if meshes { lib.as_ref() } else { None },
            );
            pairs.0 += d.pairs.iter().filter(|p| p.overlap > cfg.lo_overlap).count();
            pairs.1 += d.pairs.iter().filter(|p| p.overlap <= cfg.lo_overlap).count();
            for f in &d.fragments {
                raw.push(cloud_stats(&f.points));
                let t = voxel_thin(f.points.iter().map(|p| [p[0] as f64, p[1] as f64, p[2] as f64]), 0.012);
                thin.push(cloud_stats(&t));
            }
        }
        summary(&format!("{label}, 6 mm ({n_scenes} scenes)"), &raw);
        summary(&format!("{label}, thinned to 1.2 cm"), &thin);
        counts.push((label, pairs));
    }
    for (label, pairs) in counts {
        println!(
            "{label}: {} 3DMatch + {} 3DLoMatch pairs in {n_scenes} scenes",
            pairs.0, pairs.1
        );
    }
    // Which frame are the real gt.info points in? Compare its first row (Σz, −Σy over N) with the centroid
    // of the source's overlapping points in the source frame and in the reference frame.
    let log = dir.join("benchmarks/3DMatch/7-scenes-redkitchen/gt.log");
    let info = dir.join("benchmarks/3DMatch/7-scenes-redkitchen/gt.info");
    if let (Ok(log), Ok(info)) = (std::fs::read_to_string(log), std::fs::read_to_string(info)) {
        let ll: Vec<&str> = log.lines().collect();
        let il: Vec<&str> = info.lines().collect();
        for rec in 0..ll.len() / 5 {
            let h: Vec<usize> = ll[rec * 5].split_whitespace().map(|x| x.parse().unwrap()).collect();
            let vals: Vec<f64> = ll[rec * 5 + 1..rec * 5 + 5]
                .iter()
                .flat_map(|l| l.split_whitespace().map(|x| x.parse::<f64>().unwrap()))
                .collect();
            let t = Matrix4::from_row_slice(&vals);
            let row0: Vec<f64> = il[rec * 7 + 1].split_whitespace().map(|x| x.parse().unwrap()).collect();
            let row1: Vec<f64> = il[rec * 7 + 2].split_whitespace().map(|x| x.parse().unwrap()).collect();
            let nn = row0[0];
            let (sx, sy, sz) = (row1[5] / nn, -row0[5] / nn, row0[4] / nn);
            let get = |k: usize| real_clouds.iter().find(|(kk, _)| *kk == k).map(|(_, c)| c.clone());
            let (Some(ri), Some(sj)) = (get(h[0]), get(h[1])) else {
                continue;
            };
            let grid = biequi_synth::grid::PointGrid::new(&ri, 0.0375);
            let (mut cj, mut ci, mut m) = (nalgebra::Vector3::zeros(), nalgebra::Vector3::zeros(), 0.0);
            for p in &sj {
                let pj = nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
                let pi = t * pj;
                if grid.any_within([pi.x, pi.y, pi.z], 0.0375) {
                    cj += pj.xyz();
                    ci += pi.xyz();
                    m += 1.0;
                }
            }
            println!(
                "gt.info {}-{}: info centroid ({sx:.3}, {sy:.3}, {sz:.3}); overlap centroid in source frame ({:.3}, {:.3}, {:.3}), in reference frame ({:.3}, {:.3}, {:.3})",
                h[0], h[1], cj.x / m, cj.y / m, cj.z / m, ci.x / m, ci.y / m, ci.z / m
            );
        }
    }
}
