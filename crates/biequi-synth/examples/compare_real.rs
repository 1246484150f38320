//! Synthetic versus real 3DMatch fragments, side by side.
//!
//! `cargo run -p biequi-synth --release --example compare_real [-- N_SCENES [DIR ...]]`
//!
//! Reads the real fragments from `$BIEQUI_DATA/3dmatch` (default: `../shared/data/3dmatch` next to the
//! repository) and generates `N_SCENES` (default 3) test-split scenes with the default configuration,
//! primitives only, and, when the mesh library is found (`$BIEQUI_ASSETS`, default `../shared/assets`),
//! also procedural rooms with catalogue meshes and whole furnished rooms.
//! Prints the mean (min–max) of each statistic of [`biequi_synth::stats::cloud_stats`] over the fragments,
//! for the synthetic fragments as written (6 mm) and thinned to 1.2 cm like the real preprocessed ones.
//! Each DIR (a 3DMatch-layout root, e.g. `../shared/data/3dmatch-val` or the TUM fragments of
//! `python -m biequi_ref.tum`) adds a row over all its fragments and a line on its pairs' overlaps.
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
    if s.is_empty() {
        return;
    }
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
    let roots: Vec<PathBuf> = std::env::args().skip(2).map(PathBuf::from).collect();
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
    let mut overlaps = Vec::new();
    for root in &roots {
        let mut st = Vec::new();
        for scene in sorted_dirs(&root.join("fragments")) {
            for f in std::fs::read_dir(&scene).expect("fragment folder").flatten() {
                let points = biequi_io::read_point_cloud(f.path()).expect("fragment");
                st.push(cloud_stats(
                    &points.iter().map(|p| p.map(|c| c as f32)).collect::<Vec<_>>(),
                ));
            }
        }
        summary(&root.file_name().unwrap().to_string_lossy(), &st);
        overlaps.push((root, gt_overlaps(root)));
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
    for (root, (hi, lo)) in overlaps {
        let median = |v: &[f64]| if v.is_empty() { f64::NAN } else { v[v.len() / 2] };
        println!(
            "{}: {} 3DMatch pairs (median overlap {:.2}) + {} 3DLoMatch pairs (median {:.2})",
            root.display(),
            hi.len(),
            median(&hi),
            lo.len(),
            median(&lo)
        );
    }
    for (label, pairs) in counts.iter().filter(|_| n_scenes > 0) {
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

fn sorted_dirs(d: &std::path::Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(d)
        .map(|r| r.flatten().map(|e| e.path()).filter(|p| p.is_dir()).collect())
        .unwrap_or_default();
    v.sort();
    v
}

/// The sorted overlaps (from `gt_overlap.log`: `i,j,overlap`) of the pairs each scene's `gt.log` lists, per
/// benchmark.
fn gt_overlaps(root: &std::path::Path) -> (Vec<f64>, Vec<f64>) {
    let read = |bench: &str| {
        let mut v = Vec::new();
        for d in sorted_dirs(&root.join("benchmarks").join(bench)) {
            let (Ok(log), Ok(ov)) = (
                std::fs::read_to_string(d.join("gt.log")),
                std::fs::read_to_string(d.join("gt_overlap.log")),
            ) else {
                continue;
            };
            let ij = |l: &str| {
                let w: Vec<&str> = l.split([',', ' ', '\t']).filter(|w| !w.is_empty()).collect();
                (w.len() == 3).then(|| (w[0].to_string(), w[1].to_string(), w[2].to_string()))
            };
            let overlap: std::collections::HashMap<(String, String), f64> = ov
                .lines()
                .filter_map(ij)
                .filter_map(|(i, j, o)| Some(((i, j), o.parse().ok()?)))
                .collect();
            let listed = log.lines().step_by(5).filter_map(ij);
            v.extend(listed.filter_map(|(i, j, _)| overlap.get(&(i, j)).copied()));
        }
        v.sort_by(f64::total_cmp);
        v
    };
    (read("3DMatch"), read("3DLoMatch"))
}
