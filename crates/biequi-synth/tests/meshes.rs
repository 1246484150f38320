//! Scenes with catalogue meshes from `../shared/assets` (skipped, saying so, when the library is absent).

use biequi_synth::assets::AssetLibrary;
use biequi_synth::dataset::{generate_scene_data_with, SceneData};
use biequi_synth::geom::{Ray, Shape};
use biequi_synth::scene::{generate_scene_with, MeshMix};
use biequi_synth::{CameraConfig, SynthConfig, TEST_SEEDS};
use std::path::PathBuf;
use std::sync::OnceLock;

fn library() -> Option<&'static AssetLibrary> {
    static L: OnceLock<Option<AssetLibrary>> = OnceLock::new();
    L.get_or_init(|| {
        let dir = std::env::var_os("BIEQUI_ASSETS")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/assets"));
        if !dir.join("catalog.tsv").is_file() {
            println!("skipped: no mesh library at {}", dir.display());
            return None;
        }
        Some(AssetLibrary::load(&dir).expect("mesh library loads"))
    })
    .as_ref()
}

fn small() -> SynthConfig {
    let mut cfg = SynthConfig {
        fragments_per_scene: 6,
        frame_stride: 10,
        voxel_size: 0.012,
        mesh_furniture_share: 0.8,
        mesh_prop_share: 0.5,
        ..Default::default()
    };
    cfg.camera.pixel_stride = 3;
    cfg
}

#[test]
fn library_loads_furniture_and_props() {
    let Some(lib) = library() else { return };
    let f = lib.with_role(biequi_synth::assets::MeshRole::Furniture).len();
    let p = lib.with_role(biequi_synth::assets::MeshRole::Prop).len();
    assert!(f >= 20 && p >= 20, "{f} furniture, {p} props");
    for m in &lib.meshes {
        assert!(!m.triangles.is_empty());
        assert!(!m.licence.is_empty() && !m.attribution.is_empty(), "{}", m.path);
    }
}

#[test]
fn mesh_scenes_are_deterministic_and_keep_the_camera_out_of_furniture() {
    let Some(lib) = library() else { return };
    let mix = MeshMix {
        lib,
        furniture_share: 0.8,
        prop_share: 0.5,
    };
    let mut with_meshes = 0;
    for seed in 0..6 {
        let a = generate_scene_with(TEST_SEEDS.start + seed, Some(mix));
        let b = generate_scene_with(TEST_SEEDS.start + seed, Some(mix));
        assert_eq!(a.bvh.prims, b.bvh.prims);
        assert_eq!(a.meshes_used, b.meshes_used);
        with_meshes += (!a.meshes_used.is_empty()) as usize;
        // Without a library the scene is the primitives-only one.
        assert_eq!(
            generate_scene_with(TEST_SEEDS.start + seed, None).bvh.prims,
            biequi_synth::scene::generate_scene(TEST_SEEDS.start + seed).bvh.prims
        );
        let mut rng = biequi_synth::rng::SplitMix64::new(seed);
        let poses = biequi_synth::trajectory::camera_path(&a, 400, &Default::default(), &mut rng);
        // The camera never enters a piece of furniture's footprint below its top (meshes included).
        for p in &poses {
            let t = p.translation.vector;
            for f in &a.footprints {
                let inside = t.x > f.min[0] && t.x < f.max[0] && t.y > f.min[1] && t.y < f.max[1] && t.z < f.height;
                assert!(!inside, "seed {seed}: camera {t:?} inside furniture {f:?}");
            }
        }
    }
    assert!(with_meshes >= 5, "only {with_meshes} of 6 scenes have meshes");
}

/// For every pair, every `stride`-th point of its source fragment mapped by the ground truth into the reference
/// camera's frame and kept when that camera's image holds it: the ray from the reference camera towards the point
/// and the point's distance along it.
fn rays_from_reference(data: &SceneData, stride: usize) -> Vec<(Ray, f64)> {
    let mut rays = Vec::new();
    for p in &data.pairs {
        let pose_i = data.fragments[p.i].pose;
        for q in data.fragments[p.j].points.iter().step_by(stride) {
            let x = (p.t_ref_src * nalgebra::Vector4::new(q[0] as f64, q[1] as f64, q[2] as f64, 1.0)).xyz();
            if x.z < 0.4 || (585.0 * x.x / x.z).abs() > 320.0 || (585.0 * x.y / x.z).abs() > 240.0 {
                continue;
            }
            let d = x.norm();
            let ray = Ray {
                o: pose_i.translation.vector,
                d: pose_i.rotation * (x / d),
            };
            rays.push((ray, d));
        }
    }
    rays
}

/// Noise-free: points of fragment j that the reference camera sees on a mesh triangle, mapped by the
/// ground truth, lie on that triangle's surface.
#[test]
fn mesh_surface_points_coincide_under_ground_truth() {
    let Some(lib) = library() else { return };
    let mut cfg = small();
    cfg.camera = CameraConfig {
        pixel_stride: 3,
        ..CameraConfig::default().noise_free()
    };
    cfg.fusion_drift_m = 0.0;
    cfg.fusion_drift_deg = 0.0;
    let seed = TEST_SEEDS.start + 3;
    let data = generate_scene_data_with(&cfg, seed, Some(lib));
    let scene = generate_scene_with(
        seed,
        Some(MeshMix {
            lib,
            furniture_share: cfg.mesh_furniture_share,
            prop_share: cfg.mesh_prop_share,
        }),
    );
    let (mut on_mesh, mut off_mesh) = (0usize, 0usize);
    for (ray, d) in rays_from_reference(&data, 3) {
        let Some(h) = scene.bvh.intersect(&ray, 1e-6, 100.0) else {
            continue;
        };
        if !matches!(scene.bvh.prims[h.prim as usize].shape, Shape::Triangle { .. }) {
            continue;
        }
        // Only points that are not occluded from the reference camera.
        if h.t < d - 0.01 {
            continue;
        }
        if (h.t - d).abs() < 0.003 {
            on_mesh += 1;
        } else {
            off_mesh += 1;
        }
    }
    assert!(on_mesh >= 500, "only {on_mesh} mesh points checked");
    assert!(
        (off_mesh as f64) < 0.05 * on_mesh as f64,
        "{off_mesh} off the mesh surface vs {on_mesh} on it"
    );
}

#[test]
fn mesh_datasets_are_identical_on_one_and_two_threads_and_carry_credits() {
    let Some(_) = library() else { return };
    let dir_root = std::env::var_os("BIEQUI_ASSETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/assets"));
    let mut cfg = small();
    cfg.fragments_per_scene = 3;
    cfg.num_scenes = 2;
    cfg.seed = TEST_SEEDS.start + 11;
    cfg.assets_dir = Some(dir_root);
    let mut outs = Vec::new();
    for threads in [1, 2] {
        let dir = std::env::temp_dir().join(format!("biequi-synth-mesh-{}-{threads}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
        let summary = pool.install(|| biequi_synth::generate_dataset(&cfg, &dir)).unwrap();
        assert!(!summary.assets.is_empty());
        let meta = std::fs::read_to_string(dir.join("metadata.json")).unwrap();
        assert!(meta.contains("\"attribution\""));
        let mut files = Vec::new();
        for s in &summary.scenes {
            for k in 0..3 {
                files.push(std::fs::read(dir.join(format!("fragments/{}/cloud_bin_{k}.ply", s.name))).unwrap());
            }
        }
        files.push(meta.into_bytes());
        outs.push(files);
        std::fs::remove_dir_all(&dir).ok();
    }
    assert!(outs[0] == outs[1], "mesh datasets differ between 1 and 2 threads");
}

/// Every whole furnished room gives free floor, camera paths that stay on it (never inside geometry),
/// and fragments whose points coincide under the ground truth.
#[test]
fn whole_rooms_have_free_floor_and_exact_ground_truth() {
    let Some(lib) = library() else { return };
    let rooms = lib.with_role(biequi_synth::assets::MeshRole::Room);
    assert!(rooms.len() >= 3);
    for (k, &mi) in rooms.iter().enumerate() {
        let scene = biequi_synth::scene::room_scene(k as u64, lib, mi);
        let grid = scene.free_grid.as_ref().unwrap();
        let free = grid.free.iter().filter(|&&f| f).count();
        assert!(
            free as f64 * 0.01 > 4.0,
            "{}: only {free} free cells",
            lib.meshes[mi].path
        );
        let mut rng = biequi_synth::rng::SplitMix64::new(k as u64);
        let poses = biequi_synth::trajectory::camera_path(&scene, 300, &Default::default(), &mut rng);
        let off = poses
            .iter()
            .filter(|p| !grid.is_free(p.translation.vector.x, p.translation.vector.y, 0.0))
            .count();
        assert!(off <= 3, "{}: {off}/300 poses off the free floor", lib.meshes[mi].path);
    }
    // Ground truth on one room, noise-free.
    let mut cfg = small();
    cfg.camera = CameraConfig {
        pixel_stride: 3,
        ..CameraConfig::default().noise_free()
    };
    cfg.fusion_drift_m = 0.0;
    cfg.fusion_drift_deg = 0.0;
    cfg.mesh_room_share = 1.0;
    let seed = TEST_SEEDS.start + 5;
    let data = generate_scene_data_with(&cfg, seed, Some(lib));
    assert!(data.source.starts_with("room:"), "{}", data.source);
    let mi = data.meshes_used[0];
    let scene = biequi_synth::scene::room_scene(seed, lib, mi);
    let (mut on, mut front) = (0usize, 0usize);
    for (ray, d) in rays_from_reference(&data, 5) {
        let t = scene.bvh.intersect(&ray, 1e-6, 100.0).map_or(f64::INFINITY, |h| h.t);
        if (t - d).abs() < 0.003 {
            on += 1;
        } else if t > d + 0.003 {
            front += 1;
        }
    }
    assert!(on >= 500, "{}: only {on} points on the surface", data.source);
    assert!(
        (front as f64) < 0.02 * on as f64,
        "{}: {front} points in free space vs {on} on the surface",
        data.source
    );
}
