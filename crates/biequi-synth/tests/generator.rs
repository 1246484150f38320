//! End-to-end checks of the generator on small datasets written to a temporary directory: the ground
//! truth, the overlaps (against an independent exact computation), the information matrices, the PLY
//! files, determinism across thread counts, and a comparison with the real 3DMatch fragments.

use biequi_synth::geom::Ray;
use biequi_synth::stats::cloud_stats;
use biequi_synth::{generate_dataset, generate_scene_data, CameraConfig, SynthConfig, TEST_SEEDS};
use nalgebra::{Matrix4, Matrix6, Vector3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// A quick configuration: 8 coarser fragments per scene.
fn small(seed: u64, scenes: usize) -> SynthConfig {
    let mut cfg = SynthConfig {
        seed,
        num_scenes: scenes,
        fragments_per_scene: 8,
        frame_stride: 10,
        voxel_size: 0.012,
        ..Default::default()
    };
    cfg.camera.pixel_stride = 3;
    cfg
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("biequi-synth-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// A PLY file's points in the generator's float32 (exact: the fragments are float32).
fn read_points(path: &Path) -> Vec<[f32; 3]> {
    let points = biequi_io::read_point_cloud(path).unwrap_or_else(|e| panic!("{e}"));
    points.iter().map(|p| p.map(|c| c as f32)).collect()
}

/// gt.log records: (i, j) → T.
fn read_log(path: &Path) -> BTreeMap<(usize, usize), Matrix4<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len() % 5, 0);
    let mut out = BTreeMap::new();
    for rec in lines.chunks(5) {
        let h: Vec<usize> = rec[0].split('\t').map(|x| x.parse().unwrap()).collect();
        assert_eq!(h.len(), 3);
        assert!(h[0] < h[1]);
        let v: Vec<f64> = rec[1..]
            .iter()
            .flat_map(|l| l.split(' ').map(|x| x.parse::<f64>().unwrap()))
            .collect();
        out.insert((h[0], h[1]), Matrix4::from_row_slice(&v));
    }
    out
}

fn read_overlaps(path: &Path) -> BTreeMap<(usize, usize), f64> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<&str> = l.split(',').collect();
            ((v[0].parse().unwrap(), v[1].parse().unwrap()), v[2].parse().unwrap())
        })
        .collect()
}

fn read_info(path: &Path) -> BTreeMap<(usize, usize), Matrix6<f64>> {
    let text = std::fs::read_to_string(path).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len() % 7, 0);
    lines
        .chunks(7)
        .map(|rec| {
            let h: Vec<usize> = rec[0].split('\t').map(|x| x.parse().unwrap()).collect();
            let v: Vec<f64> = rec[1..]
                .iter()
                .flat_map(|l| l.split('\t').map(|x| x.parse::<f64>().unwrap()))
                .collect();
            ((h[0], h[1]), Matrix6::from_row_slice(&v))
        })
        .collect()
}

fn apply(t: &Matrix4<f64>, p: &[f32; 3]) -> Vector3<f64> {
    (t * nalgebra::Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0)).xyz()
}

/// Exact overlap without any grid: reference points sorted by x, each query scans the x-window ±r.
fn overlap_sorted(reference: &[[f32; 3]], src: &[[f32; 3]], t: &Matrix4<f64>, r: f64) -> f64 {
    let mut refs: Vec<[f64; 3]> = reference
        .iter()
        .map(|p| [p[0] as f64, p[1] as f64, p[2] as f64])
        .collect();
    refs.sort_by(|a, b| a[0].partial_cmp(&b[0]).unwrap());
    let xs: Vec<f64> = refs.iter().map(|p| p[0]).collect();
    let hits = src
        .iter()
        .filter(|p| {
            let q = apply(t, p);
            let start = xs.partition_point(|&x| x < q.x - r);
            refs[start..]
                .iter()
                .take_while(|a| a[0] <= q.x + r)
                .any(|a| (a[0] - q.x).powi(2) + (a[1] - q.y).powi(2) + (a[2] - q.z).powi(2) <= r * r)
        })
        .count();
    hits as f64 / src.len() as f64
}

struct Shared {
    dir: PathBuf,
    cfg: SynthConfig,
}

/// One small dataset (2 scenes) shared by several tests.
fn shared() -> &'static Shared {
    static S: OnceLock<Shared> = OnceLock::new();
    S.get_or_init(|| {
        let cfg = small(TEST_SEEDS.start + 40, 2);
        let dir = tmp("shared");
        generate_dataset(&cfg, &dir).unwrap();
        Shared { dir, cfg }
    })
}

#[test]
fn layout_and_metadata() {
    let s = shared();
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(s.dir.join("metadata.json")).unwrap()).unwrap();
    assert_eq!(meta["generator"], biequi_synth::GENERATOR_VERSION);
    assert_eq!(meta["scenes"].as_array().unwrap().len(), 2);
    let cfg_back: SynthConfig = serde_json::from_value(meta["config"].clone()).unwrap();
    assert_eq!(cfg_back, s.cfg);
    for sc in meta["scenes"].as_array().unwrap() {
        let name = sc["name"].as_str().unwrap();
        for k in 0..8 {
            let pts = read_points(&s.dir.join(format!("fragments/{name}/cloud_bin_{k}.ply")));
            assert_eq!(pts.len() as u64, sc["points"][k].as_u64().unwrap());
        }
        for b in ["3DMatch", "3DLoMatch"] {
            for f in ["gt.log", "gt.info", "gt_overlap.log"] {
                assert!(s.dir.join(format!("benchmarks/{b}/{name}/{f}")).is_file());
            }
        }
    }
    let total = meta["pairs_3dmatch"].as_u64().unwrap() + meta["pairs_3dlomatch"].as_u64().unwrap();
    assert!(total >= 10, "only {total} pairs");
}

/// The PLY files hold exactly the in-memory fragments.
#[test]
fn ply_files_round_trip() {
    let s = shared();
    let data = generate_scene_data(&s.cfg, s.cfg.seed);
    for (k, f) in data.fragments.iter().enumerate() {
        let back = read_points(&s.dir.join(format!("fragments/{}/cloud_bin_{k}.ply", data.name)));
        assert_eq!(back, f.points, "fragment {k}");
    }
}

/// Every listed overlap agrees with an exact grid-free computation from the files, every pair of the
/// scene is listed exactly when its overlap reaches 10 %, and the 3DMatch / 3DLoMatch split is at 30 %.
#[test]
fn overlaps_agree_with_independent_computation() {
    let s = shared();
    let mut checked = 0;
    for k in 0..2 {
        let name = biequi_synth::dataset::scene_name(s.cfg.seed + k);
        let frags: Vec<Vec<[f32; 3]>> = (0..8)
            .map(|i| read_points(&s.dir.join(format!("fragments/{name}/cloud_bin_{i}.ply"))))
            .collect();
        let mut listed = BTreeMap::new();
        for (b, lo, hi) in [("3DMatch", 0.3, 1.0), ("3DLoMatch", 0.1, 0.3)] {
            let d = s.dir.join(format!("benchmarks/{b}/{name}"));
            let ov = read_overlaps(&d.join("gt_overlap.log"));
            let log = read_log(&d.join("gt.log"));
            assert_eq!(ov.keys().collect::<Vec<_>>(), log.keys().collect::<Vec<_>>());
            for (&(i, j), &o) in &ov {
                assert!(o > lo - 1e-9 && o <= hi + 1e-9, "{b} {i}-{j}: {o}");
                listed.insert((i, j), (o, log[&(i, j)]));
            }
        }
        // Ground-truth transforms of unlisted pairs, from the poses (listed ones are checked against them).
        let data = generate_scene_data(&s.cfg, s.cfg.seed + k);
        for i in 0..8 {
            for j in i + 1..8 {
                let t = (data.fragments[i].pose.inverse() * data.fragments[j].pose).to_homogeneous();
                let exact = overlap_sorted(&frags[i], &frags[j], &t, 0.0375);
                match listed.get(&(i, j)) {
                    Some(&(o, tl)) => {
                        assert!((tl - t).abs().max() < 1e-7, "{i}-{j}: gt.log differs from the poses");
                        assert!((o - exact).abs() < 0.01, "{i}-{j}: listed {o}, exact {exact}");
                        checked += 1;
                    }
                    None => assert!(exact < 0.1 + 0.01, "{i}-{j}: overlap {exact} but not listed"),
                }
            }
        }
    }
    assert!(checked >= 10, "only {checked} pairs checked");
}

/// Noise-free fragments: a source point mapped into the reference frame by gt.log lies on the surface
/// that the reference's first camera sees along that ray (or behind it, when occluded), never in front.
#[test]
fn ground_truth_puts_points_on_the_seen_surface() {
    let mut cfg = small(TEST_SEEDS.start + 41, 1);
    cfg.camera = CameraConfig::default().noise_free();
    cfg.camera.pixel_stride = 3;
    cfg.fusion_drift_m = 0.0;
    cfg.fusion_drift_deg = 0.0;
    let dir = tmp("gt");
    generate_dataset(&cfg, &dir).unwrap();
    let name = biequi_synth::dataset::scene_name(cfg.seed);
    let scene = biequi_synth::scene::generate_scene(cfg.seed);
    let data = generate_scene_data(&cfg, cfg.seed);
    let cam = &cfg.camera;
    let mut n_pairs = 0;
    for b in ["3DMatch", "3DLoMatch"] {
        for ((i, j), t) in read_log(&dir.join(format!("benchmarks/{b}/{name}/gt.log"))) {
            let src = read_points(&dir.join(format!("fragments/{name}/cloud_bin_{j}.ply")));
            let pose_i = data.fragments[i].pose;
            let (mut on, mut front, mut seen) = (0usize, 0usize, 0usize);
            for p in src.iter().step_by(7) {
                let q = apply(&t, p);
                if q.z < cam.min_depth {
                    continue;
                }
                let u = cam.fx * q.x / q.z + cam.cx;
                let v = cam.fy * q.y / q.z + cam.cy;
                if u < 0.0 || v < 0.0 || u > cam.width as f64 - 1.0 || v > cam.height as f64 - 1.0 {
                    continue;
                }
                let dist = q.norm();
                let ray = Ray {
                    o: pose_i.translation.vector,
                    d: pose_i.rotation * (q / dist),
                };
                let t_hit = scene.bvh.intersect(&ray, 1e-6, 100.0).map_or(f64::INFINITY, |h| h.t);
                seen += 1;
                if (t_hit - dist).abs() < 0.002 {
                    on += 1;
                } else if t_hit > dist + 0.002 {
                    front += 1;
                }
            }
            if seen < 200 {
                continue;
            }
            n_pairs += 1;
            let (on_f, front_f) = (on as f64 / seen as f64, front as f64 / seen as f64);
            assert!(
                on_f > 0.5,
                "{i}-{j}: only {on_f:.3} of the mapped points are on the surface"
            );
            assert!(
                front_f < 0.02,
                "{i}-{j}: {front_f:.3} of the mapped points float in free space"
            );
        }
    }
    assert!(n_pairs >= 5, "only {n_pairs} pairs checked");
    std::fs::remove_dir_all(&dir).ok();
}

/// With noise, overlapping points of two fragments coincide under gt.log to within the noise; a 1° error
/// in the transform is plainly visible in the same measure.
#[test]
fn noisy_fragments_coincide_under_ground_truth() {
    let s = shared();
    let name = biequi_synth::dataset::scene_name(s.cfg.seed);
    let log = read_log(&s.dir.join(format!("benchmarks/3DMatch/{name}/gt.log")));
    assert!(!log.is_empty());
    let rot1 = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), 1f64.to_radians()).to_homogeneous();
    for (&(i, j), t) in log.iter().take(6) {
        let refp = read_points(&s.dir.join(format!("fragments/{name}/cloud_bin_{i}.ply")));
        let src = read_points(&s.dir.join(format!("fragments/{name}/cloud_bin_{j}.ply")));
        let grid = biequi_synth::grid::PointGrid::new(&refp, 0.05);
        // Point-to-plane distance to the reference surface (PCA plane of its points within 3 cm).
        let median_nn = |t: &Matrix4<f64>| {
            let mut d: Vec<f64> = src
                .iter()
                .step_by(5)
                .filter_map(|p| {
                    let q = apply(t, p);
                    let mut nb: Vec<Vector3<f64>> = Vec::new();
                    grid.for_each_within([q.x, q.y, q.z], 0.03, |k, _| {
                        let r = refp[k as usize];
                        nb.push(Vector3::new(r[0] as f64, r[1] as f64, r[2] as f64));
                    });
                    if nb.len() < 8 {
                        return None;
                    }
                    let c = nb.iter().sum::<Vector3<f64>>() / nb.len() as f64;
                    let cov = nb
                        .iter()
                        .fold(nalgebra::Matrix3::zeros(), |m, p| m + (p - c) * (p - c).transpose());
                    let e = nalgebra::SymmetricEigen::new(cov);
                    let k = e.eigenvalues.imin();
                    Some(e.eigenvectors.column(k).dot(&(q - c)).abs())
                })
                .collect();
            d.sort_by(|a, b| a.partial_cmp(b).unwrap());
            (d[d.len() / 2], d.len())
        };
        let (good, n) = median_nn(t);
        let (bad, _) = median_nn(&(rot1 * t));
        assert!(good < 0.003, "{i}-{j}: median distance {good} over {n} points");
        assert!(bad > 2.0 * good, "{i}-{j}: a 1° error is not visible ({bad} vs {good})");
        println!(
            "{i}-{j}: median point-to-plane {:.2} mm under gt.log, {:.2} mm with a 1° error",
            good * 1e3,
            bad * 1e3
        );
    }
}

/// gt.info has the benchmark's structure: N·I in the translation block with N = min(5000, correspondences),
/// symmetric and positive definite.
#[test]
fn information_matrices_have_the_benchmark_structure() {
    let s = shared();
    let name = biequi_synth::dataset::scene_name(s.cfg.seed);
    for b in ["3DMatch", "3DLoMatch"] {
        let info = read_info(&s.dir.join(format!("benchmarks/{b}/{name}/gt.info")));
        let log = read_log(&s.dir.join(format!("benchmarks/{b}/{name}/gt.log")));
        assert_eq!(info.keys().collect::<Vec<_>>(), log.keys().collect::<Vec<_>>());
        for (&(i, j), m) in &info {
            let n = m[(0, 0)];
            assert!((1.0..=5000.0).contains(&n) && n.fract() == 0.0, "{i}-{j}: N = {n}");
            for a in 0..3 {
                assert_eq!(m[(a, a)], n);
            }
            assert!((m - m.transpose()).abs().max() < 1e-6 * m.abs().max());
            assert!(m.symmetric_eigenvalues().min() > 0.0, "{i}-{j}: not positive definite");
            // Recompute from the files with the library function.
            let refp = read_points(&s.dir.join(format!("fragments/{name}/cloud_bin_{i}.ply")));
            let src = read_points(&s.dir.join(format!("fragments/{name}/cloud_bin_{j}.ply")));
            let again = biequi_synth::information_matrix(&refp, &src, &log[&(i, j)], 0.0375);
            assert!((again - m).abs().max() < 1e-3 * m.abs().max(), "{i}-{j}");
        }
    }
}

fn dir_bytes(root: &Path) -> BTreeMap<PathBuf, Vec<u8>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.insert(p.strip_prefix(root).unwrap().to_path_buf(), std::fs::read(&p).unwrap());
            }
        }
    }
    out
}

/// The same configuration gives byte-identical datasets on one and on two threads.
#[test]
fn output_is_identical_on_one_and_two_threads() {
    let mut cfg = small(TEST_SEEDS.start + 7, 2);
    cfg.fragments_per_scene = 4;
    let mut trees = Vec::new();
    for threads in [1, 2] {
        let dir = tmp(&format!("threads{threads}"));
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        pool.install(|| generate_dataset(&cfg, &dir)).unwrap();
        trees.push(dir_bytes(&dir));
        std::fs::remove_dir_all(&dir).ok();
    }
    assert_eq!(trees[0].keys().collect::<Vec<_>>(), trees[1].keys().collect::<Vec<_>>());
    for (k, v) in &trees[0] {
        assert!(v == &trees[1][k], "{} differs between 1 and 2 threads", k.display());
    }
    assert!(trees[0].len() > 2 * 4 + 2 * 6);
}

/// Synthetic against real fragments: prints both sets of statistics; skipped without the real data.
#[test]
fn compare_with_real_3dmatch_fragments() {
    let real_dir = std::env::var_os("BIEQUI_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"))
        .join("3dmatch/fragments/7-scenes-redkitchen");
    if !real_dir.is_dir() {
        println!("skipped: no real 3DMatch fragments at {}", real_dir.display());
        return;
    }
    let mut real = Vec::new();
    for k in [0, 6, 21, 34] {
        let pts = read_points(&real_dir.join(format!("cloud_bin_{k}.ply")));
        real.push(cloud_stats(&pts));
    }
    let cfg = SynthConfig {
        fragments_per_scene: 4,
        ..Default::default()
    };
    let data = generate_scene_data(&cfg, TEST_SEEDS.start);
    let synth: Vec<_> = data.fragments.iter().map(|f| cloud_stats(&f.points)).collect();
    println!(
        "{:<10} {:>8} {:>10} {:>8} {:>8} {:>10}",
        "", "points", "NN (mm)", "planes", "extent", "rough (mm)"
    );
    for (name, s) in real
        .iter()
        .map(|s| ("real", s))
        .chain(synth.iter().map(|s| ("synthetic", s)))
    {
        println!(
            "{name:<10} {:>8} {:>10.1} {:>8.2} {:>8.2} {:>10.1}",
            s.points,
            s.mean_nn * 1e3,
            s.plane_share,
            s.extent,
            s.roughness * 1e3
        );
    }
    let mean = |v: &[biequi_synth::stats::CloudStats], f: fn(&biequi_synth::stats::CloudStats) -> f64| {
        v.iter().map(f).sum::<f64>() / v.len() as f64
    };
    // Same kind of data: room-scale extent, mostly planar, millimetre-level surfaces.
    let (re, se) = (mean(&real, |s| s.extent), mean(&synth, |s| s.extent));
    assert!(se > 0.5 * re && se < 2.5 * re, "extent {se} vs real {re}");
    let (rp, sp) = (mean(&real, |s| s.plane_share), mean(&synth, |s| s.plane_share));
    assert!(sp > 0.3 && rp > 0.3, "plane share {sp} vs real {rp}");
    let sr = mean(&synth, |s| s.roughness);
    assert!(sr > 0.0005 && sr < 0.02, "roughness {sr}");
}
