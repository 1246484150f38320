//! `biequi eval DIR`: registration recall on a 3DMatch-layout dataset.
//!
//! Protocol (official 3DMatch): only pairs with `j − i > 1` count; ΔT = T_gt⁻¹·T_est; success when
//! `eᵀΣe/Σ₀₀ < 0.2²` with Σ from `gt.info` (see [`metrics::transform_error`]); RRE and RTE are averaged
//! over successful pairs; every figure is averaged per scene first, then over scenes.
//!
//! `--poses 54` (the BiEquiFormer robustness protocol): 27 rotations — 9 axes spread evenly over the
//! sphere (a Fibonacci lattice) × 3 angles (90°, 180°, 270°) — applied about the origin to the source
//! alone (poses 1–27) and to the reference alone (poses 28–54). Each estimate is mapped back to the
//! original frames (T = R_ref⁻¹·T'·R_src) and scored with the original `gt.info`, so every pose is judged
//! by the same yardstick. Mean RR averages success over the 54 poses; Robust RR counts a pair only if it
//! succeeds in all 54 (the minimum over poses); likewise Mean IR and Robust IR. The canonical pose 0
//! (no rotation) is always run and gives RR.
//!
//! `--round f32` is the float32 variant: each posed cloud's coordinates are rounded to float32, as a
//! scanner or any float32 file writer stores a cloud it moved, before registering. Bi-equivariance makes
//! the float64 protocol exact; rounding perturbs the inputs by ~1e-7 relative, enough to flip discrete
//! choices on borderline inputs. Each pose's deviation from the canonical estimate (rotation angle and
//! translation distance between the two mapped-back transforms) goes to the CSV, and the largest to the
//! summary.
//!
//! `biequi eval PAIRS.tsv` scores a pair list instead (columns `source`, `reference` and
//! `T_ref_src_row_major`, paths relative to the file, as in `../shared/data/*/pairs.tsv`): success when the
//! RMSE of the source points under the estimate against the ground truth is below the threshold
//! ([`metrics::point_mse`]); the list counts as one scene.

use std::collections::HashMap;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use anyhow::Context as _;
use biequi_core::Cloud;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};

use crate::metrics::{self, T4};
use crate::{input_error, ModelArgs};

/// Thresholds of the benchmark at the model's scale (3DMatch, metres).
#[derive(Debug, Clone, Copy)]
pub struct Thresholds {
    /// Success when the RMSE-style error is below this (m).
    pub rmse: f64,
    /// Inlier-ratio radius (m).
    pub inlier_radius: f64,
}

impl Default for Thresholds {
    fn default() -> Self {
        Self {
            rmse: 0.2,
            inlier_radius: 0.1,
        }
    }
}

fn parse_poses(s: &str) -> Result<usize, String> {
    match s {
        "1" => Ok(1),
        "54" => Ok(54),
        _ => Err(format!(
            "{s}: 1 (canonical only) or 54 (the rotation-robustness protocol)"
        )),
    }
}

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// Dataset root: DIR/fragments/<scene>/cloud_bin_<k>.ply and DIR/benchmarks/<BENCHMARK>/<scene>/{gt.log,gt.info};
    /// or a pairs.tsv file (columns source, reference, T_ref_src_row_major; paths relative to it).
    #[arg(value_name = "DIR|PAIRS.tsv")]
    dir: PathBuf,
    /// Which pair list to score.
    #[arg(long, default_value = "3DMatch", value_parser = ["3DMatch", "3DLoMatch"])]
    benchmark: String,
    /// 1: the canonical pairs; 54: also 27 rotations of the source alone and 27 of the reference alone.
    #[arg(long, default_value = "1", value_parser = parse_poses, value_name = "1|54")]
    poses: usize,
    /// Precision of the posed coordinates: f64 (exact) or f32 (rounded, as a float32 file stores them).
    #[arg(long, default_value = "f64", value_parser = ["f64", "f32"], value_name = "f64|f32")]
    round: String,
    /// Write one row per (pair, pose) to this CSV file.
    #[arg(long, value_name = "OUT")]
    csv: Option<PathBuf>,
    /// Only these scenes (repeatable).
    #[arg(long, value_name = "NAME")]
    scene: Vec<String>,
    /// Stop after this many pairs (for quick checks).
    #[arg(long, value_name = "N")]
    limit: Option<usize>,
    /// Success threshold on the RMSE-style error, input units (default: 0.2 at the model's voxel size,
    /// scaled with the voxel size each pair is registered at).
    #[arg(long, value_name = "M")]
    rmse_threshold: Option<f64>,
    /// Inlier-ratio radius, input units (default 0.1, scaled like --rmse-threshold).
    #[arg(long, value_name = "M")]
    inlier_radius: Option<f64>,
    /// Also score consecutive pairs (j = i + 1), which the official protocol leaves out.
    #[arg(long)]
    all_pairs: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    model: ModelArgs,
}

/// One input configuration of a pair.
#[derive(Debug, Clone)]
pub struct Pose {
    pub id: usize,
    /// "none", "source" or "reference".
    pub rotated: &'static str,
    pub axis: [f64; 3],
    pub angle_deg: f64,
    pub r: T4,
}

/// `n` evenly spread unit vectors (Fibonacci lattice).
fn fibonacci_axes(n: usize) -> Vec<[f64; 3]> {
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    (0..n)
        .map(|k| {
            let z = 1.0 - 2.0 * (k as f64 + 0.5) / n as f64;
            let r = (1.0 - z * z).sqrt();
            let phi = golden * k as f64;
            [r * phi.cos(), r * phi.sin(), z]
        })
        .collect()
}

/// Pose 0 (canonical) and, for `n = 54`, the 54 rotated configurations.
pub fn poses(n: usize) -> Vec<Pose> {
    let id = metrics::rotation([0.0, 0.0, 1.0], 0.0);
    let mut out = vec![Pose {
        id: 0,
        rotated: "none",
        axis: [0.0, 0.0, 1.0],
        angle_deg: 0.0,
        r: id,
    }];
    if n == 54 {
        for rotated in ["source", "reference"] {
            for axis in fibonacci_axes(9) {
                for angle_deg in [90.0, 180.0, 270.0] {
                    let r = metrics::rotation(axis, f64::to_radians(angle_deg));
                    out.push(Pose {
                        id: out.len(),
                        rotated,
                        axis,
                        angle_deg,
                        r,
                    });
                }
            }
        }
    }
    out
}

/// The outcome of one (pair, pose).
#[derive(Debug, Clone)]
pub struct Outcome {
    pub success: bool,
    pub error: f64,
    pub rre_deg: f64,
    pub rte: f64,
    pub inlier_ratio: f64,
    pub num_correspondences: usize,
    /// Correspondences within the inlier radius under the ground truth.
    pub true_correspondences: usize,
    pub seconds: f64,
    pub status: String,
    /// The registration's signals and confidence (None when it failed).
    pub signals: Option<biequi_core::Signals>,
    pub confidence: Option<f64>,
    /// [`biequi_core::Registration::looks`] (0 when it failed).
    pub looks: usize,
    /// (degrees, input units) between this pose's mapped-back estimate and the canonical one; `None`
    /// when either failed to register.
    pub deviation: Option<(f64, f64)>,
}

/// Per-scene (or overall) figures, as fractions and units of the input.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct Summary {
    pub scene: String,
    pub pairs: usize,
    pub rr: f64,
    pub rre_deg: Option<f64>,
    pub rte: Option<f64>,
    pub inlier_ratio: f64,
    pub mean_rr: Option<f64>,
    pub robust_rr: Option<f64>,
    pub mean_ir: Option<f64>,
    pub robust_ir: Option<f64>,
    /// Median over the pairs (canonical pose) of the correspondences within the inlier radius under the ground
    /// truth: what limits recall on low overlap.
    pub median_true_correspondences: Option<f64>,
    /// Largest deviation of a rotated pose's estimate from the canonical one, degrees and input units.
    pub max_deviation_deg: Option<f64>,
    pub max_deviation: Option<f64>,
    pub seconds_per_registration: f64,
}

fn median(mut v: Vec<usize>) -> Option<f64> {
    v.sort_unstable();
    let n = v.len();
    (n > 0).then(|| (v[(n - 1) / 2] + v[n / 2]) as f64 / 2.0)
}

fn mean(v: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (s, n) = v.into_iter().fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    (n > 0).then(|| s / n as f64)
}

fn largest(v: impl IntoIterator<Item = f64>) -> Option<f64> {
    v.into_iter().reduce(f64::max)
}

/// Summarise one scene: `outcomes[pair][pose]`, pose 0 canonical.
pub fn summarise(scene: &str, outcomes: &[Vec<Outcome>]) -> Summary {
    let canon: Vec<&Outcome> = outcomes.iter().map(|o| &o[0]).collect();
    let ok: Vec<&&Outcome> = canon.iter().filter(|o| o.success).collect();
    let rotated = outcomes.first().is_some_and(|o| o.len() > 1);
    let over = |f: &dyn Fn(&[Outcome]) -> f64| {
        if rotated {
            mean(outcomes.iter().map(|o| f(&o[1..])))
        } else {
            None
        }
    };
    Summary {
        scene: scene.to_string(),
        pairs: outcomes.len(),
        rr: mean(canon.iter().map(|o| o.success as u8 as f64)).unwrap_or(0.0),
        rre_deg: mean(ok.iter().map(|o| o.rre_deg)),
        rte: mean(ok.iter().map(|o| o.rte)),
        inlier_ratio: mean(canon.iter().map(|o| o.inlier_ratio)).unwrap_or(0.0),
        mean_rr: over(&|p| mean(p.iter().map(|o| o.success as u8 as f64)).unwrap_or(0.0)),
        robust_rr: over(&|p| p.iter().all(|o| o.success) as u8 as f64),
        mean_ir: over(&|p| mean(p.iter().map(|o| o.inlier_ratio)).unwrap_or(0.0)),
        robust_ir: over(&|p| p.iter().map(|o| o.inlier_ratio).fold(f64::INFINITY, f64::min)),
        median_true_correspondences: median(canon.iter().map(|o| o.true_correspondences).collect()),
        max_deviation_deg: largest(
            outcomes
                .iter()
                .flat_map(|o| &o[1..])
                .filter_map(|o| o.deviation.map(|d| d.0)),
        ),
        max_deviation: largest(
            outcomes
                .iter()
                .flat_map(|o| &o[1..])
                .filter_map(|o| o.deviation.map(|d| d.1)),
        ),
        seconds_per_registration: mean(outcomes.iter().flatten().map(|o| o.seconds)).unwrap_or(0.0),
    }
}

/// The mean over scenes (the official averaging); the median true correspondences over every pair, `true_counts`.
pub fn overall(scenes: &[Summary], true_counts: Vec<usize>) -> Summary {
    let m = |f: &dyn Fn(&Summary) -> Option<f64>| mean(scenes.iter().filter_map(f));
    Summary {
        scene: "overall (mean over scenes)".into(),
        pairs: scenes.iter().map(|s| s.pairs).sum(),
        rr: m(&|s| Some(s.rr)).unwrap_or(0.0),
        rre_deg: m(&|s| s.rre_deg),
        rte: m(&|s| s.rte),
        inlier_ratio: m(&|s| Some(s.inlier_ratio)).unwrap_or(0.0),
        mean_rr: m(&|s| s.mean_rr),
        robust_rr: m(&|s| s.robust_rr),
        mean_ir: m(&|s| s.mean_ir),
        robust_ir: m(&|s| s.robust_ir),
        median_true_correspondences: median(true_counts),
        max_deviation_deg: largest(scenes.iter().filter_map(|s| s.max_deviation_deg)),
        max_deviation: largest(scenes.iter().filter_map(|s| s.max_deviation)),
        seconds_per_registration: m(&|s| Some(s.seconds_per_registration)).unwrap_or(0.0),
    }
}

/// How a pair's estimate is judged against its ground truth.
enum Yardstick {
    /// The official 3DMatch test with the pair's `gt.info` information matrix.
    Info(Box<[[f64; 6]; 6]>),
    /// The RMSE of the source points (pair lists without `gt.info`).
    PointRmse,
}

struct Pair {
    /// Labels for messages and the CSV: fragment numbers, or file names of a pair list.
    reference: String,
    source: String,
    ref_path: PathBuf,
    src_path: PathBuf,
    gt: T4,
    yardstick: Yardstick,
}

/// The scored pairs of one scene (j − i > 1 unless `all`, with a gt.info record).
fn scene_pairs(bench_dir: &Path, frag_dir: &Path, all: bool) -> anyhow::Result<Vec<Pair>> {
    let log = biequi_io::benchmark::read_gt_log(bench_dir.join("gt.log"))?;
    let info = biequi_io::benchmark::read_gt_info(bench_dir.join("gt.info"))?;
    let info: HashMap<(usize, usize), [[f64; 6]; 6]> = info.into_iter().map(|r| ((r.i, r.j), r.m)).collect();
    let mut out = Vec::new();
    for r in log.into_iter().filter(|r| all || r.j > r.i + 1) {
        let m = *info.get(&(r.i, r.j)).ok_or_else(|| {
            input_error(format!(
                "{}: no record for pair {} {}",
                bench_dir.join("gt.info").display(),
                r.i,
                r.j
            ))
        })?;
        out.push(Pair {
            reference: r.i.to_string(),
            source: r.j.to_string(),
            ref_path: frag_dir.join(format!("cloud_bin_{}.ply", r.i)),
            src_path: frag_dir.join(format!("cloud_bin_{}.ply", r.j)),
            gt: r.m,
            yardstick: Yardstick::Info(Box::new(m)),
        });
    }
    Ok(out)
}

/// The pairs of a `pairs.tsv` list.
fn list_pairs(file: &Path) -> anyhow::Result<Vec<Pair>> {
    let bad = |what: String| input_error(format!("{}: {what}", file.display()));
    let text = std::fs::read_to_string(file).map_err(|e| bad(e.to_string()))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let header: Vec<&str> = lines
        .next()
        .ok_or_else(|| bad("empty file".into()))?
        .split('\t')
        .collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| h.trim() == name)
            .ok_or_else(|| bad(format!("no column `{name}` in the header")))
    };
    let (cs, cr, ct) = (column("source")?, column("reference")?, column("T_ref_src_row_major")?);
    let dir = file.parent().unwrap_or(Path::new("."));
    let mut out = Vec::new();
    for (n, line) in lines.enumerate() {
        let f: Vec<&str> = line.split('\t').collect();
        let field = |c: usize| {
            f.get(c)
                .map(|s| s.trim())
                .ok_or_else(|| bad(format!("row {}: too few columns", n + 1)))
        };
        let v: Vec<f64> = field(ct)?
            .split_whitespace()
            .map(str::parse)
            .collect::<Result<_, _>>()
            .map_err(|e| bad(format!("row {}: T_ref_src_row_major: {e}", n + 1)))?;
        if v.len() != 16 {
            return Err(bad(format!(
                "row {}: T_ref_src_row_major has {} numbers, not 16",
                n + 1,
                v.len()
            )));
        }
        let gt: T4 = std::array::from_fn(|r| std::array::from_fn(|c| v[4 * r + c]));
        let (src, refr) = (field(cs)?, field(cr)?);
        out.push(Pair {
            reference: refr.to_string(),
            source: src.to_string(),
            ref_path: dir.join(refr),
            src_path: dir.join(src),
            gt,
            yardstick: Yardstick::PointRmse,
        });
    }
    Ok(out)
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) {
        format!("\"{}\"", s.replace('"', "\"\"").replace('\n', " "))
    } else {
        s.to_string()
    }
}

fn fmt_pct(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{:.1}", 100.0 * x))
}

fn fmt_num(v: Option<f64>, d: usize) -> String {
    v.map_or("-".into(), |x| format!("{x:.d$}"))
}

/// The scenes of a 3DMatch-layout dataset and their scored pairs (`--scene`, `--limit` applied).
fn benchmark_scenes(a: &EvalArgs) -> anyhow::Result<Vec<(String, Vec<Pair>)>> {
    let bench_root = a.dir.join("benchmarks").join(&a.benchmark);
    let mut scenes: Vec<String> = std::fs::read_dir(&bench_root)
        .map_err(|e| {
            input_error(format!(
                "{}: {e} (expected DIR/benchmarks/{}/<scene>/gt.log)",
                bench_root.display(),
                a.benchmark
            ))
        })?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().join("gt.log").is_file())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    scenes.sort();
    if !a.scene.is_empty() {
        for s in &a.scene {
            if !scenes.contains(s) {
                return Err(input_error(format!("{}: no scene {s}", bench_root.display())));
            }
        }
        scenes.retain(|s| a.scene.contains(s));
    }
    if scenes.is_empty() {
        return Err(input_error(format!("{}: no scene with a gt.log", bench_root.display())));
    }
    let mut per_scene = Vec::new();
    let mut total = 0;
    for s in &scenes {
        let frag_dir = a.dir.join("fragments").join(s);
        let mut p = scene_pairs(&bench_root.join(s), &frag_dir, a.all_pairs)?;
        if let Some(l) = a.limit {
            p.truncate(l.saturating_sub(total));
        }
        total += p.len();
        per_scene.push((s.clone(), p));
    }
    if total == 0 {
        let hint = if a.all_pairs {
            ""
        } else {
            " with j − i > 1 (consecutive pairs do not count; --all-pairs scores them)"
        };
        return Err(input_error(format!("{}: no pair to score{hint}", bench_root.display())));
    }
    Ok(per_scene)
}

/// A pairs.tsv list as one scene named after the file's folder (`--limit` applied).
fn pair_list(a: &EvalArgs) -> anyhow::Result<Vec<(String, Vec<Pair>)>> {
    let mut pairs = list_pairs(&a.dir)?;
    if let Some(l) = a.limit {
        pairs.truncate(l);
    }
    if pairs.is_empty() {
        return Err(input_error(format!("{}: no pair to score", a.dir.display())));
    }
    let name = a
        .dir
        .parent()
        .and_then(|d| d.file_name())
        .map_or("pairs".into(), |n| n.to_string_lossy().into_owned());
    Ok(vec![(name, pairs)])
}

pub fn run(a: EvalArgs) -> anyhow::Result<()> {
    // Hundreds of registrations in one process: keep what malloc retains between them bounded (3 % CPU).
    biequi_core::memory::limit_retained_memory();
    crate::init_threads(a.model.threads)?;
    let is_pair_list = a.dir.is_file();
    let per_scene = if is_pair_list {
        pair_list(&a)?
    } else {
        benchmark_scenes(&a)?
    };
    let benchmark = if is_pair_list { "pairs" } else { a.benchmark.as_str() };
    let total: usize = per_scene.iter().map(|(_, p)| p.len()).sum();
    let (reg, label) = crate::model::load(a.model.weights.as_deref())?;
    let model_voxel = reg.config().voxel_size;
    let d = Thresholds::default();
    // The benchmark's thresholds scale with the voxel size each pair is registered at (auto or given).
    let at_voxel = |given: Option<f64>, at_model: f64, voxel: f64| given.unwrap_or(at_model * voxel / model_voxel);
    // As the summary states them: a number, or the rule that gives each pair's.
    let stated = |given: Option<f64>, at_model: f64| match (given, a.model.voxel_size.0) {
        (Some(t), _) => serde_json::json!(t),
        (None, Some(v)) => serde_json::json!(at_model * v / model_voxel),
        (None, None) => serde_json::json!(format!("{at_model} × voxel / {model_voxel}")),
    };
    let (rmse, radius) = (
        stated(a.rmse_threshold, d.rmse),
        stated(a.inlier_radius, d.inlier_radius),
    );
    let opts = crate::register::options(&a.model);
    let poses = poses(a.poses);
    let f32_coordinates = a.round == "f32";
    let posed = |t: &T4, p: &[f64; 3]| {
        let q = metrics::apply(t, p);
        if f32_coordinates {
            q.map(|v| v as f32 as f64)
        } else {
            q
        }
    };

    let mut csv = match &a.csv {
        Some(f) => {
            let mut w = std::io::BufWriter::new(
                std::fs::File::create(f).map_err(|e| input_error(format!("{}: {e}", f.display())))?,
            );
            writeln!(
                w,
                "benchmark,scene,reference,source,pose,rotated,axis_x,axis_y,axis_z,angle_deg,success,error,rre_deg,rte,inlier_ratio,num_correspondences,true_correspondences,seconds,status,confidence,verdict,looks,deviation_deg,deviation,{}",
                biequi_core::Signals::NAMES.map(|n| format!("signal_{n}")).join(",")
            )?;
            Some(w)
        }
        None => None,
    };
    let pb = ProgressBar::new((total * poses.len()) as u64);
    pb.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} registrations {msg} [{elapsed_precise} < {eta}]").unwrap(),
    );
    let mut summaries = Vec::new();
    let mut true_counts = Vec::new();
    // (confidence, success) of every registration, for AUROC and calibration error.
    let mut scored: Vec<(f64, bool)> = Vec::new();
    for (scene, pairs) in &per_scene {
        if pairs.is_empty() {
            continue;
        }
        let mut cache: HashMap<PathBuf, Vec<[f64; 3]>> = HashMap::new();
        let mut outcomes: Vec<Vec<Outcome>> = Vec::new();
        for pair in pairs {
            for f in [&pair.ref_path, &pair.src_path] {
                if !cache.contains_key(f) {
                    cache.insert(f.clone(), crate::register::read_cloud(f, true)?);
                }
            }
            let (x, y) = (&cache[&pair.ref_path], &cache[&pair.src_path]);
            let context = |pose: usize| format!("{scene}: pair {} {}, pose {pose}", pair.reference, pair.source);
            // Each pose moves one cloud: the other is prepared once per pair (bitwise the same result). Both at
            // the pair's voxel size, as a plain registration of the pair would choose it: a cloud prepared
            // with an automatic size would bring its own estimate instead.
            let identity = metrics::rotation([0.0, 0.0, 1.0], 0.0);
            let mut opts = opts.clone();
            opts.voxel_size = opts
                .voxel_size
                .or_else(|| biequi_core::voxel::auto_voxel_size(x, y, model_voxel));
            let unmoved = |c: &[[f64; 3]], role| {
                let p: Vec<[f64; 3]> = c.iter().map(|p| posed(&identity, p)).collect();
                reg.prepare_with(&p, role, &opts).with_context(|| context(0))
            };
            let (px, py) = (unmoved(x, Cloud::Reference)?, unmoved(y, Cloud::Source)?);
            let mut row = Vec::with_capacity(poses.len());
            let mut canonical: Option<T4> = None;
            for pose in &poses {
                pb.set_message(format!("{scene} {}-{} pose {}", pair.reference, pair.source, pose.id));
                let moved = |c: &[[f64; 3]]| -> Vec<[f64; 3]> { c.iter().map(|p| posed(&pose.r, p)).collect() };
                let (rx, ry, registered, prepared_seconds) = match pose.rotated {
                    "source" => (
                        identity,
                        pose.r,
                        reg.register_prepared(&px, &moved(y), &opts),
                        px.timings().total,
                    ),
                    "reference" => (
                        pose.r,
                        identity,
                        reg.register_prepared(&moved(x), &py, &opts),
                        py.timings().total,
                    ),
                    _ => (
                        identity,
                        identity,
                        reg.register_prepared(&px, &py, &opts),
                        px.timings().total + py.timings().total,
                    ),
                };
                let o = match registered {
                    Ok(r) => {
                        let rmse = at_voxel(a.rmse_threshold, d.rmse, r.voxel_size);
                        let radius = at_voxel(a.inlier_radius, d.inlier_radius, r.voxel_size);
                        // Back to the original frames: x = Rx⁻¹ x', y' = Ry y  ⇒  T = Rx⁻¹ · T' · Ry.
                        let est = metrics::mul(&metrics::inv(&rx), &metrics::mul(&r.t_ref_src, &ry));
                        let error = match &pair.yardstick {
                            Yardstick::Info(info) => metrics::transform_error(&pair.gt, &est, info),
                            Yardstick::PointRmse => metrics::point_mse(&pair.gt, &est, y),
                        };
                        if pose.id == 0 {
                            canonical = Some(est);
                        }
                        let true_correspondences = metrics::true_correspondences(
                            &pair.gt,
                            r.correspondences.iter().map(|c| (x[c.ref_index], y[c.src_index])),
                            radius,
                        );
                        let ir = true_correspondences as f64 / r.correspondences.len().max(1) as f64;
                        Outcome {
                            success: error < rmse * rmse,
                            error,
                            rre_deg: metrics::rre_deg(&pair.gt, &est),
                            rte: metrics::rte(&pair.gt, &est),
                            inlier_ratio: ir,
                            num_correspondences: r.correspondences.len(),
                            true_correspondences,
                            seconds: r.timings.total + prepared_seconds,
                            status: "ok".into(),
                            signals: Some(r.signals),
                            confidence: r.confidence,
                            looks: r.looks,
                            deviation: canonical.map(|c| metrics::deviation(&c, &est)),
                        }
                    }
                    Err(e @ biequi_core::Error::NoCorrespondences { .. }) => Outcome {
                        success: false,
                        error: f64::INFINITY,
                        rre_deg: f64::NAN,
                        rte: f64::NAN,
                        inlier_ratio: 0.0,
                        num_correspondences: 0,
                        true_correspondences: 0,
                        seconds: 0.0,
                        status: e.to_string(),
                        signals: None,
                        // Nothing registered: certainly not a correct registration.
                        confidence: reg.confidence_model().map(|_| 0.0),
                        looks: 0,
                        deviation: None,
                    },
                    Err(e) => return Err(e).with_context(|| context(pose.id)),
                };
                if let Some(w) = csv.as_mut() {
                    writeln!(
                        w,
                        "{},{},{},{},{},{},{:.6},{:.6},{:.6},{},{},{:.6e},{:.4},{:.5},{:.5},{},{},{:.4},{},{},{},{},{},{},{}",
                        benchmark,
                        csv_field(scene),
                        csv_field(&pair.reference),
                        csv_field(&pair.source),
                        pose.id,
                        pose.rotated,
                        pose.axis[0],
                        pose.axis[1],
                        pose.axis[2],
                        pose.angle_deg,
                        o.success as u8,
                        o.error,
                        o.rre_deg,
                        o.rte,
                        o.inlier_ratio,
                        o.num_correspondences,
                        o.true_correspondences,
                        o.seconds,
                        csv_field(&o.status),
                        o.confidence.map_or(String::new(), |p| format!("{p:.6}")),
                        o.confidence.map_or("", |p| biequi_core::Verdict::of(p).as_str()),
                        o.looks,
                        o.deviation.map_or(String::new(), |d| format!("{:.3e}", d.0)),
                        o.deviation.map_or(String::new(), |d| format!("{:.3e}", d.1)),
                        signal_fields(o.signals.as_ref())
                    )?;
                }
                row.push(o);
                pb.inc(1);
            }
            outcomes.push(row);
        }
        true_counts.extend(outcomes.iter().map(|o| o[0].true_correspondences));
        summaries.push(summarise(scene, &outcomes));
        scored.extend(
            outcomes
                .iter()
                .flatten()
                .filter_map(|o| o.confidence.map(|p| (p, o.success))),
        );
    }
    pb.finish_and_clear();
    if let Some(mut w) = csv {
        w.flush()?;
    }
    let all = overall(&summaries, true_counts);
    let calibration = (!scored.is_empty()).then(|| Calibration {
        registrations: scored.len(),
        auroc: metrics::auroc(&scored),
        ece: metrics::expected_calibration_error(&scored, CALIBRATION_BINS),
    });
    if a.json {
        let j = serde_json::json!({
            "benchmark": benchmark, "weights": label, "poses": a.poses, "round": a.round, "rmse_threshold": rmse,
            "inlier_radius": radius, "scenes": summaries, "overall": all, "confidence": calibration,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    let test = if is_pair_list { "point RMSE" } else { "eᵀΣe/Σ₀₀" };
    println!(
        "{benchmark} on {} ({label}); success: {test} < ({})²; IR radius {}",
        a.dir.display(),
        shown(&rmse),
        shown(&radius)
    );
    let rot = a.poses > 1;
    let mut head = format!(
        "{:<28} {:>6} {:>7} {:>8} {:>8} {:>7} {:>7}",
        "scene", "pairs", "RR %", "RRE °", "RTE", "IR %", "true"
    );
    if rot {
        head += &format!(
            " {:>9} {:>11} {:>9} {:>11}",
            "MeanRR %", "RobustRR %", "MeanIR %", "RobustIR %"
        );
    }
    head += &format!(" {:>8}", "s/reg");
    println!("{head}");
    for s in summaries.iter().chain(std::iter::once(&all)) {
        let mut line = format!(
            "{:<28} {:>6} {:>7} {:>8} {:>8} {:>7} {:>7}",
            s.scene,
            s.pairs,
            fmt_pct(Some(s.rr)),
            fmt_num(s.rre_deg, 2),
            fmt_num(s.rte, 3),
            fmt_pct(Some(s.inlier_ratio)),
            fmt_num(s.median_true_correspondences, 0)
        );
        if rot {
            line += &format!(
                " {:>9} {:>11} {:>9} {:>11}",
                fmt_pct(s.mean_rr),
                fmt_pct(s.robust_rr),
                fmt_pct(s.mean_ir),
                fmt_pct(s.robust_ir)
            );
        }
        line += &format!(" {:>8.3}", s.seconds_per_registration);
        println!("{line}");
    }
    match &calibration {
        Some(c) => println!(
            "confidence over {} registrations: AUROC {}, ECE ({CALIBRATION_BINS} bins) {}",
            c.registrations,
            fmt_num(c.auroc, 3),
            fmt_num(Some(c.ece), 3)
        ),
        None => println!("confidence: - (the weights carry no confidence model)"),
    }
    if let (true, Some(deg), Some(dist)) = (rot, all.max_deviation_deg, all.max_deviation) {
        println!(
            "largest deviation of a rotated pose's estimate from the canonical one ({} coordinates): {deg:.3e}° and {dist:.3e}",
            a.round
        );
    }
    if let Some(f) = &a.csv {
        println!("wrote {}", f.display());
    }
    Ok(())
}

/// Equal-width confidence bins of the expected calibration error.
pub const CALIBRATION_BINS: usize = 10;

/// How well the confidence separates and predicts success over every registration of a run.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Calibration {
    pub registrations: usize,
    /// None when every registration succeeded or every one failed.
    pub auroc: Option<f64>,
    pub ece: f64,
}

/// The signals as CSV fields in [`biequi_core::Signals::NAMES`] order (empty when the registration failed).
fn signal_fields(s: Option<&biequi_core::Signals>) -> String {
    biequi_core::Signals::NAMES
        .map(|n| s.and_then(|s| s.get(n)).map_or(String::new(), |v| format!("{v:.6}")))
        .join(",")
}

/// A threshold as the summary prints it: a number, or the rule that gives each pair's.
fn shown(v: &serde_json::Value) -> String {
    v.as_str().map_or_else(|| v.to_string(), str::to_string)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn o(success: bool, ir: f64) -> Outcome {
        Outcome {
            success,
            error: 0.0,
            rre_deg: 1.0,
            rte: 0.1,
            inlier_ratio: ir,
            num_correspondences: 10,
            true_correspondences: (10.0 * ir) as usize,
            seconds: 1.0,
            status: "ok".into(),
            signals: None,
            confidence: None,
            looks: 1,
            deviation: Some((0.0, 0.0)),
        }
    }

    #[test]
    fn pose_set() {
        let p = poses(54);
        assert_eq!(p.len(), 55);
        assert_eq!(p.iter().filter(|p| p.rotated == "source").count(), 27);
        assert_eq!(p.iter().filter(|p| p.rotated == "reference").count(), 27);
        let axes = fibonacci_axes(9);
        assert!(axes
            .iter()
            .all(|a| ((a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt() - 1.0).abs() < 1e-12));
        // 27 distinct rotations
        for a in 1..28 {
            for b in a + 1..28 {
                let d: f64 = (0..3)
                    .flat_map(|r| (0..3).map(move |c| (r, c)))
                    .map(|(r, c)| (p[a].r[r][c] - p[b].r[r][c]).abs())
                    .sum();
                assert!(d > 1e-3, "poses {a} and {b} coincide");
            }
        }
        assert_eq!(poses(1).len(), 1);
    }

    #[test]
    fn mean_and_robust_recall() {
        // pair 0: canonical ok, all rotated ok; pair 1: canonical ok, one rotated pose fails.
        let p0 = vec![o(true, 0.5), o(true, 0.4), o(true, 0.6)];
        let p1 = vec![o(true, 0.3), o(false, 0.0), o(true, 0.2)];
        let s = summarise("s", &[p0, p1]);
        assert_eq!(s.rr, 1.0);
        assert_eq!(s.mean_rr, Some(0.75));
        assert_eq!(s.robust_rr, Some(0.5));
        assert!((s.mean_ir.unwrap() - 0.3).abs() < 1e-12);
        assert!((s.robust_ir.unwrap() - 0.2).abs() < 1e-12);
        assert!((s.inlier_ratio - 0.4).abs() < 1e-12);
        let t = summarise("t", &[vec![o(false, 0.0)]]);
        assert_eq!((t.rr, t.rre_deg, t.mean_rr), (0.0, None, None));
        assert_eq!(s.median_true_correspondences, Some(4.0));
        let all = overall(&[s, t], vec![5, 3, 0]);
        assert_eq!((all.rr, all.rre_deg, all.pairs), (0.5, Some(1.0), 3));
        assert_eq!(all.median_true_correspondences, Some(3.0));
    }

    #[test]
    fn rotated_estimate_maps_back() {
        // A perfect estimate on rotated inputs maps back to the ground truth.
        let gt = metrics::mul(
            &metrics::rotation([1.0, 2.0, 0.5], 0.8),
            &[
                [1.0, 0.0, 0.0, 0.3],
                [0.0, 1.0, 0.0, -0.2],
                [0.0, 0.0, 1.0, 1.5],
                [0.0, 0.0, 0.0, 1.0],
            ],
        );
        let (rx, ry) = (
            metrics::rotation([0.0, 1.0, 1.0], 2.0),
            metrics::rotation([1.0, 0.0, 0.0], 3.0),
        );
        let est_rot = metrics::mul(&rx, &metrics::mul(&gt, &metrics::inv(&ry)));
        let back = metrics::mul(&metrics::inv(&rx), &metrics::mul(&est_rot, &ry));
        let mut info = [[0.0; 6]; 6];
        (0..6).for_each(|k| info[k][k] = 1000.0);
        assert!(metrics::transform_error(&gt, &back, &info) < 1e-20);
    }
}
