//! Synthetic indoor scan pairs in the 3DMatch layout.
//!
//! A seed (`u64`) determines a procedural indoor scene ([`scene`]): one to three rooms (rectangle,
//! L-shape, adjoining room behind a door) with doors, windows, recesses, beams and lamps, furniture
//! assembled from boxes, cylinders and spheres (tables, chairs, shelves with books, sofas, beds, cabinets,
//! kitchen counters, desks with monitors, box stacks, bins, plants, lamps) and small clutter. A hand-held
//! camera walks through it ([`trajectory`]) and a Kinect-like depth camera ray-casts it exactly
//! ([`camera`]: 640 × 480, fx = fy = 585, 0.4–5 m, σ(z) = 0.0015·z², 1/8-pixel disparity quantisation,
//! no returns at grazing angles, depth edges and dark surfaces). Every 50 consecutive frames are fused
//! into one fragment in the first frame's camera coordinates and thinned on a 6 mm voxel grid, as the
//! 3DMatch fragments were.
//!
//! With a mesh library ([`assets`], `SynthConfig::assets_dir`) procedural rooms also get catalogue
//! furniture and props, and some scenes are whole furnished rooms ([`scene::room_scene`]).
//!
//! [`generate_dataset`] writes
//! ```text
//! OUT/metadata.json
//! OUT/fragments/<scene>/cloud_bin_<k>.ply                 binary little-endian float32 x y z
//! OUT/benchmarks/3DMatch/<scene>/{gt.log,gt.info,gt_overlap.log}    overlap > 0.3
//! OUT/benchmarks/3DLoMatch/<scene>/{gt.log,gt.info,gt_overlap.log}  0.1 ≤ overlap ≤ 0.3
//! ```
//! A `gt.log` record `i j n` (i < j, n fragments) is followed by the 4 × 4 `T_ref_src` mapping
//! `cloud_bin_j` into `cloud_bin_i`'s frame (`p_i = T · p_j`). The overlap of a pair is the fraction of
//! the **source** (`cloud_bin_j`) points within 3.75 cm of a reference point under that transform;
//! `gt_overlap.log` lines are `i,j,overlap`. `gt.info` holds the benchmark's information matrix, see
//! [`dataset::information_matrix`].
//!
//! # Seeds and splits
//! Scene `k` of a run gets seed `cfg.seed + k` and is named `synth-<seed, 7 digits>`. Keep the splits in
//! disjoint seed ranges ([`TRAIN_SEEDS`], [`VAL_SEEDS`], [`TEST_SEEDS`]); the binary's `--split` picks them.
//!
//! # Determinism
//! Output is byte-identical for a given configuration on any number of threads: every scene, trajectory
//! and fragment draws from its own [`rng::SplitMix64`] stream derived from the scene seed, parallel work
//! is collected in index order, and nothing else (time, paths, thread ids) enters the files.
//!
//! ```no_run
//! let cfg = biequi_synth::SynthConfig { num_scenes: 2, ..Default::default() };
//! let summary = biequi_synth::generate_dataset(&cfg, std::path::Path::new("/tmp/synth")).unwrap();
//! println!("{} pairs", summary.pairs_3dmatch + summary.pairs_3dlomatch);
//! ```

pub mod assets;
pub mod bvh;
pub mod camera;
pub mod dataset;
pub mod geom;
pub mod grid;
pub mod rng;
pub mod scene;
pub mod stats;
pub mod trajectory;

pub use camera::CameraConfig;
pub use dataset::{generate_scene_data, information_matrix, overlap, voxel_thin, Fragment, PairRecord, SceneData};
pub use trajectory::TrajectoryConfig;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::path::{Path, PathBuf};

/// Version written to `metadata.json`; bump it whenever the output for a seed changes.
pub const GENERATOR_VERSION: &str = "biequi-synth/1";

/// Seeds of training scenes.
pub const TRAIN_SEEDS: Range<u64> = 0..1_000_000;
/// Seeds of validation scenes.
pub const VAL_SEEDS: Range<u64> = 1_000_000..2_000_000;
/// Seeds of test scenes (and of the example pair).
pub const TEST_SEEDS: Range<u64> = 2_000_000..3_000_000;

/// Errors of the generator.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SynthError {
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    /// Reading a mesh or writing a fragment (the message names the file).
    #[error(transparent)]
    Ply(#[from] biequi_io::IoError),
    #[error("invalid configuration: {0}")]
    Config(String),
}

impl SynthError {
    pub(crate) fn io(path: &Path, source: std::io::Error) -> Self {
        SynthError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

/// Everything that decides a dataset. Defaults in brackets; lengths in metres.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SynthConfig {
    /// Seed of the first scene; scene k uses `seed + k` (0, the start of [`TRAIN_SEEDS`]).
    pub seed: u64,
    /// Number of scenes (100).
    pub num_scenes: usize,
    /// Fragments per scene, along one trajectory (16).
    pub fragments_per_scene: usize,
    /// Depth frames fused into one fragment (50, as in 3DMatch).
    pub frames_per_fragment: usize,
    /// Frames skipped between the end of one fragment and the start of the next (50): the walk goes on
    /// while nothing is recorded, so a scene's fragments spread over more of it and low-overlap pairs
    /// are common.
    pub frames_between_fragments: usize,
    /// Cast every n-th of those frames (5): with the camera's pixel stride this trades rays for time; the
    /// fused cloud is thinned to `voxel_size` anyway.
    pub frame_stride: usize,
    /// Voxel size of the deterministic thinning (0.006).
    pub voxel_size: f64,
    /// Tracking error of the fusion, per cast frame: a random walk with these standard deviations per
    /// step in translation, m (0.0005), and rotation, degrees (0.02), applied to the pose each frame is
    /// fused with (never to a fragment's first frame, so the ground truth stays exact).
    pub fusion_drift_m: f64,
    pub fusion_drift_deg: f64,
    /// Radius for the overlap and the correspondences of `gt.info` (0.0375).
    pub overlap_radius: f64,
    /// Pairs below this overlap are dropped (0.1).
    pub min_overlap: f64,
    /// Pairs above this go to 3DMatch, the others to 3DLoMatch (0.3).
    pub lo_overlap: f64,
    pub camera: CameraConfig,
    pub trajectory: TrajectoryConfig,
    /// Folder of the mesh library (`catalog.tsv`, `meshes/`); `None` = primitives only (None).
    pub assets_dir: Option<PathBuf>,
    /// With a library: probability that a piece of furniture is a catalogue mesh (0.5) ...
    pub mesh_furniture_share: f64,
    /// ... and that a clutter object is a catalogue prop (0.3) ...
    pub mesh_prop_share: f64,
    /// ... and that a scene is one of the library's whole furnished rooms instead of a procedural one (0.2).
    pub mesh_room_share: f64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            seed: TRAIN_SEEDS.start,
            num_scenes: 100,
            fragments_per_scene: 16,
            frames_per_fragment: 50,
            frames_between_fragments: 50,
            frame_stride: 5,
            voxel_size: 0.006,
            fusion_drift_m: 0.0005,
            fusion_drift_deg: 0.02,
            overlap_radius: 0.0375,
            min_overlap: 0.1,
            lo_overlap: 0.3,
            camera: CameraConfig::default(),
            trajectory: TrajectoryConfig::default(),
            assets_dir: None,
            mesh_furniture_share: 0.5,
            mesh_prop_share: 0.3,
            mesh_room_share: 0.2,
        }
    }
}

impl SynthConfig {
    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: &str| Err(SynthError::Config(m.to_string()));
        if self.fragments_per_scene < 2 {
            return bad("fragments_per_scene must be at least 2");
        }
        if self.frames_per_fragment == 0 || self.frame_stride == 0 {
            return bad("frames_per_fragment and frame_stride must be positive");
        }
        if !(self.voxel_size > 0.0 && self.overlap_radius > 0.0) {
            return bad("voxel_size and overlap_radius must be positive");
        }
        if !(0.0..=1.0).contains(&self.min_overlap) || self.lo_overlap < self.min_overlap {
            return bad("need 0 ≤ min_overlap ≤ lo_overlap");
        }
        if self.camera.pixel_stride == 0 || self.camera.width == 0 || self.camera.height == 0 {
            return bad("camera size and pixel_stride must be positive");
        }
        Ok(())
    }
}

/// What [`generate_dataset`] wrote; also the content of `metadata.json`.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct DatasetSummary {
    pub generator: String,
    pub config: SynthConfig,
    pub scenes: Vec<dataset::SceneSummary>,
    pub fragments: usize,
    pub pairs_3dmatch: usize,
    pub pairs_3dlomatch: usize,
    /// Every catalogue mesh used, with its licence and the credit it requires (empty: primitives only).
    pub assets: Vec<assets::AssetCredit>,
}

/// Generates `cfg.num_scenes` scenes into `out_dir` (created if missing), scenes in parallel on the
/// current rayon pool. The output does not depend on the pool's size.
pub fn generate_dataset(cfg: &SynthConfig, out_dir: &Path) -> Result<DatasetSummary, SynthError> {
    cfg.validate()?;
    let lib = match &cfg.assets_dir {
        Some(d) => Some(assets::AssetLibrary::load(d)?),
        None => None,
    };
    std::fs::create_dir_all(out_dir).map_err(|e| SynthError::io(out_dir, e))?;
    let done: Vec<(dataset::SceneSummary, Vec<usize>)> = (0..cfg.num_scenes as u64)
        .into_par_iter()
        .map(|k| {
            let data = dataset::generate_scene_data_with(cfg, cfg.seed + k, lib.as_ref());
            dataset::write_scene(out_dir, &data, cfg).map(|s| (s, data.meshes_used))
        })
        .collect::<Result<_, _>>()?;
    let used: std::collections::BTreeSet<usize> = done.iter().flat_map(|(_, m)| m.iter().copied()).collect();
    let assets = match &lib {
        Some(lib) => used.iter().map(|&i| lib.credit(i)).collect(),
        None => Vec::new(),
    };
    let scenes: Vec<dataset::SceneSummary> = done.into_iter().map(|(s, _)| s).collect();
    let summary = DatasetSummary {
        generator: GENERATOR_VERSION.to_string(),
        config: cfg.clone(),
        fragments: scenes.iter().map(|s| s.fragments).sum(),
        pairs_3dmatch: scenes.iter().map(|s| s.pairs_3dmatch).sum(),
        pairs_3dlomatch: scenes.iter().map(|s| s.pairs_3dlomatch).sum(),
        scenes,
        assets,
    };
    let meta = out_dir.join("metadata.json");
    let json = serde_json::to_string_pretty(&summary).expect("summary serialises");
    std::fs::write(&meta, json + "\n").map_err(|e| SynthError::io(&meta, e))?;
    Ok(summary)
}
