//! Fragments, pairs and the 3DMatch-layout writer.

use crate::assets::AssetLibrary;
use crate::camera::render_frame;
use crate::grid::{cell_key, CellMap, PointGrid};
use crate::rng::{child_seed, SplitMix64};
use crate::scene::{generate_scene_with, MeshMix};
use crate::{SynthConfig, SynthError};
use nalgebra::{Isometry3, Matrix3, Matrix4, Matrix6, Point3};
use rayon::prelude::*;
use serde::Serialize;
use std::fmt::Write as _;
use std::path::Path;

/// One fused fragment: points in the camera frame of its first frame, and that frame's pose.
#[derive(Clone, Debug)]
pub struct Fragment {
    pub points: Vec<[f32; 3]>,
    /// `T_world_frag`: the first frame's camera pose.
    pub pose: Isometry3<f64>,
}

/// A registered pair, as in the 3DMatch benchmark: reference `cloud_bin_i`, source `cloud_bin_j`, i < j.
#[derive(Clone, Debug)]
pub struct PairRecord {
    pub i: usize,
    pub j: usize,
    /// Fraction of source points within `overlap_radius` of the reference under the ground truth.
    pub overlap: f64,
    /// Maps source points into the reference frame: `p_i = T · p_j`.
    pub t_ref_src: Matrix4<f64>,
    /// The benchmark's 6 × 6 information matrix (translation first).
    pub info: Matrix6<f64>,
}

/// Everything generated for one scene, before it is written.
#[derive(Clone, Debug)]
pub struct SceneData {
    pub name: String,
    pub seed: u64,
    pub fragments: Vec<Fragment>,
    /// Pairs with overlap ≥ `min_overlap`, in (i, j) order.
    pub pairs: Vec<PairRecord>,
    /// Library indices of the catalogue meshes in the scene.
    pub meshes_used: Vec<usize>,
    /// `procedural`, `procedural+meshes` or `room:<library path>`.
    pub source: String,
}

/// Directory name of the scene of `seed`.
pub fn scene_name(seed: u64) -> String {
    format!("synth-{seed:07}")
}

/// Deterministic voxel-grid thinning: one point per occupied voxel of side `voxel`, the centroid of the
/// points that fell in it, in order of the voxels' first occupation.
pub fn voxel_thin(points: impl IntoIterator<Item = [f64; 3]>, voxel: f64) -> Vec<[f32; 3]> {
    let inv = 1.0 / voxel;
    let mut index: CellMap<u32> = CellMap::default();
    let mut acc: Vec<([f64; 3], u32)> = Vec::new();
    for p in points {
        let key = cell_key(
            (p[0] * inv).floor() as i64,
            (p[1] * inv).floor() as i64,
            (p[2] * inv).floor() as i64,
        );
        let k = *index.entry(key).or_insert_with(|| {
            acc.push(([0.0; 3], 0));
            (acc.len() - 1) as u32
        });
        let a = &mut acc[k as usize];
        a.0[0] += p[0];
        a.0[1] += p[1];
        a.0[2] += p[2];
        a.1 += 1;
    }
    acc.into_iter()
        .map(|(s, n)| {
            let n = n as f64;
            [(s[0] / n) as f32, (s[1] / n) as f32, (s[2] / n) as f32]
        })
        .collect()
}

/// Fuses the frames `poses` (`T_world_cam`) into one fragment in the first frame's camera coordinates.
pub fn render_fragment(
    scene: &crate::scene::Scene,
    poses: &[Isometry3<f64>],
    cfg: &SynthConfig,
    seed: u64,
) -> Fragment {
    let mut rng = SplitMix64::new(seed);
    let frag_from_world = poses[0].inverse();
    let mut pts: Vec<[f64; 3]> = Vec::new();
    let stride = cfg.frame_stride.max(1);
    let ps = cfg.camera.pixel_stride.max(1);
    let k = if cfg.camera.fusion_average == 0 {
        stride as u32 * ps * ps
    } else {
        cfg.camera.fusion_average
    };
    let fusion = crate::camera::FusedNoise::new(&cfg.camera, k);
    // Tracking error of the fusion: a random walk in the pose used to fuse each frame (the first frame is
    // exact, so the ground truth between fragments stays exact).
    let mut drift = Isometry3::identity();
    for (phase, f) in (0..poses.len()).step_by(stride).enumerate() {
        if phase > 0 && (cfg.fusion_drift_m > 0.0 || cfg.fusion_drift_deg > 0.0) {
            let dt = nalgebra::Vector3::new(rng.normal(), rng.normal(), rng.normal()) * cfg.fusion_drift_m;
            let dr =
                nalgebra::Vector3::new(rng.normal(), rng.normal(), rng.normal()) * cfg.fusion_drift_deg.to_radians();
            drift = Isometry3::new(dt, dr) * drift;
        }
        let t = frag_from_world * poses[f] * drift;
        render_frame(
            &scene.bvh,
            &cfg.camera,
            &poses[f],
            phase,
            fusion.as_ref(),
            &mut rng,
            |p| {
                let q = t * Point3::from(p);
                pts.push([q.x, q.y, q.z]);
            },
        );
    }
    Fragment {
        points: voxel_thin(pts, cfg.voxel_size),
        pose: poses[0],
    }
}

fn transform_points(t: &Matrix4<f64>, pts: &[[f32; 3]]) -> Vec<[f64; 3]> {
    pts.iter()
        .map(|p| {
            let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
            [
                t[(0, 0)] * x + t[(0, 1)] * y + t[(0, 2)] * z + t[(0, 3)],
                t[(1, 0)] * x + t[(1, 1)] * y + t[(1, 2)] * z + t[(1, 3)],
                t[(2, 0)] * x + t[(2, 1)] * y + t[(2, 2)] * z + t[(2, 3)],
            ]
        })
        .collect()
}

/// Fraction of `src` points that lie within `radius` of some `reference` point after `t_ref_src`.
pub fn overlap(reference: &[[f32; 3]], src: &[[f32; 3]], t_ref_src: &Matrix4<f64>, radius: f64) -> f64 {
    let grid = PointGrid::new(reference, radius);
    overlap_with(&grid, src, t_ref_src, radius, 1)
}

fn overlap_with(grid: &PointGrid, src: &[[f32; 3]], t: &Matrix4<f64>, radius: f64, stride: usize) -> f64 {
    if src.is_empty() {
        return 0.0;
    }
    let sub: Vec<[f32; 3]> = src.iter().step_by(stride).copied().collect();
    let q = transform_points(t, &sub);
    let hits = q.iter().filter(|p| grid.any_within(**p, radius)).count();
    hits as f64 / q.len() as f64
}

/// The 3DMatch benchmark's information matrix of a pair, restated: take the correspondences (source points
/// with a reference point within `radius` under the ground truth), at most 5000 of them (evenly strided
/// when there are more), each point `p` the source point mapped into the reference frame; with
/// `G = [I₃ | −[p]×]` (3 × 6, translation first) the matrix is `Σ Gᵀ G`: for a small rigid error with
/// parameters `e = [t; ω]` acting on those points, `eᵀ Σ e / Σ₀₀` is the mean squared displacement of the
/// correspondences, the quantity the benchmark thresholds. (The frame was checked against the real
/// `gt.info`: its first-order sums match the centroid of the overlap in the reference frame, not in the
/// source frame; see `examples/compare_real.rs`.)
pub fn information_matrix(
    reference: &[[f32; 3]],
    src: &[[f32; 3]],
    t_ref_src: &Matrix4<f64>,
    radius: f64,
) -> Matrix6<f64> {
    let grid = PointGrid::new(reference, radius);
    info_with(&grid, src, t_ref_src, radius)
}

fn info_with(grid: &PointGrid, src: &[[f32; 3]], t: &Matrix4<f64>, radius: f64) -> Matrix6<f64> {
    let q = transform_points(t, src);
    let corr: Vec<usize> = (0..src.len()).filter(|&k| grid.any_within(q[k], radius)).collect();
    info_from(&q, &corr)
}

/// Σ GᵀG over at most 5000 of the correspondences `corr` (indices into the mapped source points `q`).
fn info_from(q: &[[f64; 3]], corr: &[usize]) -> Matrix6<f64> {
    let stride = corr.len().div_ceil(5000).max(1);
    let mut info = Matrix6::zeros();
    for &k in corr.iter().step_by(stride) {
        let [x, y, z] = q[k];
        let m = Matrix3::new(0.0, z, -y, -z, 0.0, x, y, -x, 0.0);
        info.fixed_view_mut::<3, 3>(0, 0).add_assign(&Matrix3::identity());
        info.fixed_view_mut::<3, 3>(0, 3).add_assign(&m);
        info.fixed_view_mut::<3, 3>(3, 0).add_assign(&m.transpose());
        info.fixed_view_mut::<3, 3>(3, 3).add_assign(&(m.transpose() * m));
    }
    info
}

use std::ops::AddAssign;

/// Generates one scene in memory: scene, trajectory, fragments, and the pairs with their ground truth.
/// Primitives only; see [`generate_scene_data_with`] for catalogue meshes.
pub fn generate_scene_data(cfg: &SynthConfig, seed: u64) -> SceneData {
    generate_scene_data_with(cfg, seed, None)
}

/// [`generate_scene_data`] with catalogue meshes mixed in by `cfg.mesh_furniture_share` and
/// `cfg.mesh_prop_share` when `lib` is given.
pub fn generate_scene_data_with(cfg: &SynthConfig, seed: u64, lib: Option<&AssetLibrary>) -> SceneData {
    let mix = lib.map(|lib| MeshMix {
        lib,
        furniture_share: cfg.mesh_furniture_share,
        prop_share: cfg.mesh_prop_share,
    });
    // With a library, a share of the scenes are whole furnished rooms (decided by a stream of their own).
    let rooms = lib.map_or(Vec::new(), |l| l.with_role(crate::assets::MeshRole::Room));
    let mut pick = SplitMix64::new(child_seed(seed, 7));
    let scene = match lib {
        Some(l) if !rooms.is_empty() && pick.chance(cfg.mesh_room_share) => {
            crate::scene::room_scene(seed, l, *pick.pick(&rooms))
        }
        _ => generate_scene_with(seed, mix),
    };
    let source = match (&scene.free_grid, lib) {
        (Some(_), Some(l)) => format!("room:{}", l.meshes[scene.meshes_used[0]].path),
        (None, Some(_)) => "procedural+meshes".to_string(),
        _ => "procedural".to_string(),
    };
    let n_frag = cfg.fragments_per_scene;
    let fpf = cfg.frames_per_fragment.max(1);
    let mut rng = SplitMix64::new(child_seed(seed, 1));
    let period = fpf + cfg.frames_between_fragments;
    let poses = crate::trajectory::camera_path(&scene, n_frag * period, &cfg.trajectory, &mut rng);
    let fragments: Vec<Fragment> = (0..n_frag)
        .into_par_iter()
        .map(|k| {
            render_fragment(
                &scene,
                &poses[k * period..k * period + fpf],
                cfg,
                child_seed(seed, 1000 + k as u64),
            )
        })
        .collect();
    let pairs = find_pairs(&fragments, cfg);
    SceneData {
        name: scene_name(seed),
        seed,
        fragments,
        pairs,
        meshes_used: scene.meshes_used,
        source,
    }
}

/// All pairs i < j whose overlap reaches `min_overlap`. Pairs whose overlap estimated on every 16th source
/// point is below half of `min_overlap` are skipped without the exact count (a deterministic shortcut: the
/// estimate's error is far below that margin at these point counts).
pub fn find_pairs(fragments: &[Fragment], cfg: &SynthConfig) -> Vec<PairRecord> {
    let r = cfg.overlap_radius;
    let grids: Vec<PointGrid> = fragments.par_iter().map(|f| PointGrid::new(&f.points, r)).collect();
    let n = fragments.len();
    let cand: Vec<(usize, usize)> = (0..n).flat_map(|i| (i + 1..n).map(move |j| (i, j))).collect();
    cand.par_iter()
        .filter_map(|&(i, j)| {
            let t = (fragments[i].pose.inverse() * fragments[j].pose).to_homogeneous();
            let src = &fragments[j].points;
            if src.len() < 100 || fragments[i].points.len() < 100 {
                return None;
            }
            if overlap_with(&grids[i], src, &t, r, 16) < 0.5 * cfg.min_overlap {
                return None;
            }
            let q = transform_points(&t, src);
            let corr: Vec<usize> = (0..src.len()).filter(|&k| grids[i].any_within(q[k], r)).collect();
            let ov = corr.len() as f64 / src.len() as f64;
            if ov < cfg.min_overlap {
                return None;
            }
            let info = info_from(&q, &corr);
            Some(PairRecord {
                i,
                j,
                overlap: ov,
                t_ref_src: t,
                info,
            })
        })
        .collect()
}

/// Per-scene counts for `metadata.json`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct SceneSummary {
    pub name: String,
    pub seed: u64,
    /// `procedural`, `procedural+meshes` or `room:<library path>`.
    pub source: String,
    pub fragments: usize,
    pub points: Vec<usize>,
    pub pairs_3dmatch: usize,
    pub pairs_3dlomatch: usize,
    /// Number of distinct catalogue meshes in the scene.
    pub meshes: usize,
}

fn fmt_log(pairs: &[&PairRecord], n: usize) -> String {
    let mut s = String::new();
    for p in pairs {
        writeln!(s, "{}\t{}\t{}", p.i, p.j, n).unwrap();
        for r in 0..4 {
            let row = p.t_ref_src.row(r);
            writeln!(s, "{:.8} {:.8} {:.8} {:.8}", row[0], row[1], row[2], row[3]).unwrap();
        }
    }
    s
}

fn fmt_info(pairs: &[&PairRecord], n: usize) -> String {
    let mut s = String::new();
    for p in pairs {
        writeln!(s, "{}\t{}\t{}", p.i, p.j, n).unwrap();
        for r in 0..6 {
            let row: Vec<String> = (0..6).map(|c| format!("{:.12}", p.info[(r, c)])).collect();
            writeln!(s, "{}", row.join("\t")).unwrap();
        }
    }
    s
}

fn fmt_overlap(pairs: &[&PairRecord]) -> String {
    let mut s = String::new();
    for p in pairs {
        writeln!(s, "{},{},{:.6}", p.i, p.j, p.overlap).unwrap();
    }
    s
}

fn write(path: &Path, text: &str) -> Result<(), SynthError> {
    std::fs::write(path, text).map_err(|e| SynthError::io(path, e))
}

fn mkdir(path: &Path) -> Result<(), SynthError> {
    std::fs::create_dir_all(path).map_err(|e| SynthError::io(path, e))
}

/// Writes one scene in the 3DMatch layout under `out`.
pub fn write_scene(out: &Path, data: &SceneData, cfg: &SynthConfig) -> Result<SceneSummary, SynthError> {
    let frag_dir = out.join("fragments").join(&data.name);
    mkdir(&frag_dir)?;
    for (k, f) in data.fragments.iter().enumerate() {
        biequi_io::write_ply_f32(frag_dir.join(format!("cloud_bin_{k}.ply")), &f.points)?;
    }
    let n = data.fragments.len();
    let hi: Vec<&PairRecord> = data.pairs.iter().filter(|p| p.overlap > cfg.lo_overlap).collect();
    let lo: Vec<&PairRecord> = data.pairs.iter().filter(|p| p.overlap <= cfg.lo_overlap).collect();
    for (bench, set) in [("3DMatch", &hi), ("3DLoMatch", &lo)] {
        let d = out.join("benchmarks").join(bench).join(&data.name);
        mkdir(&d)?;
        write(&d.join("gt.log"), &fmt_log(set, n))?;
        write(&d.join("gt.info"), &fmt_info(set, n))?;
        write(&d.join("gt_overlap.log"), &fmt_overlap(set))?;
    }
    Ok(SceneSummary {
        name: data.name.clone(),
        seed: data.seed,
        source: data.source.clone(),
        fragments: n,
        points: data.fragments.iter().map(|f| f.points.len()).collect(),
        pairs_3dmatch: hi.len(),
        pairs_3dlomatch: lo.len(),
        meshes: data.meshes_used.len(),
    })
}
