//! `biequi register REF SRC...`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::Context as _;
use biequi_core::{Cloud, PreparedCloud, RegisterOptions, Registrar, Registration, Timings};
use clap::Args;

use crate::{metrics, ModelArgs};

/// Colour of the reference in `--merged` output (blue).
pub const REF_COLOR: [u8; 3] = [0, 114, 189];
/// Colour of the aligned source in `--merged` output (orange).
pub const SRC_COLOR: [u8; 3] = [237, 145, 33];

#[derive(Args, Debug)]
pub struct RegisterArgs {
    /// Reference cloud: the frame the result maps into (.ply, .pcd, .xyz/.txt/.csv, .npy).
    #[arg(value_name = "REF")]
    reference: PathBuf,
    /// Source cloud: the cloud the transform moves. Several: each is registered onto the reference in turn,
    /// with the reference read and prepared once, each result as the single-source command gives it.
    #[arg(value_name = "SRC", required = true, num_args = 1..)]
    sources: Vec<PathBuf>,
    #[command(flatten)]
    model: ModelArgs,
    /// Print the result as one JSON object (T_ref_src, inliers, timings); with several sources, one compact
    /// object per line (JSON Lines), `{"source": …, "error": …}` for a source that failed.
    #[arg(long)]
    json: bool,
    /// Write T_ref_src to FILE as 4 lines of 4 numbers.
    #[arg(long, value_name = "FILE")]
    out_transform: Option<PathBuf>,
    /// Write the reference (blue) and the aligned source (orange) to one binary PLY.
    #[arg(long, value_name = "OUT.ply")]
    merged: Option<PathBuf>,
    /// Ground-truth T_ref_src (4×4 text file): also print the rotation and translation errors.
    #[arg(long, value_name = "FILE")]
    gt: Option<PathBuf>,
    /// Exit with code 3 when the confidence is below P (the transform is still printed and flagged).
    #[arg(long, value_name = "P", value_parser = parse_probability)]
    min_confidence: Option<f64>,
}

fn parse_probability(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(p) if (0.0..=1.0).contains(&p) => Ok(p),
        _ => Err(format!("{s}: a probability in [0, 1]")),
    }
}

/// Read a cloud and drop non-finite points (organised PCD files mark holes with NaN), saying so.
pub fn read_cloud(path: &Path, quiet: bool) -> anyhow::Result<Vec<[f64; 3]>> {
    let mut p = biequi_io::read_point_cloud(path)?;
    let n = p.len();
    p.retain(|q| q.iter().all(|v| v.is_finite()));
    if p.len() < n && !quiet {
        eprintln!(
            "biequi: {}: dropped {} point(s) with non-finite coordinates",
            path.display(),
            n - p.len()
        );
    }
    if p.is_empty() {
        return Err(crate::input_error(format!(
            "{}: no point has finite coordinates",
            path.display()
        )));
    }
    Ok(p)
}

pub fn options(m: &ModelArgs) -> RegisterOptions {
    let mut o = RegisterOptions::default()
        .with_max_points(m.max_points)
        .with_refine_iterations(m.refine_iterations)
        .with_verify_hypotheses(m.verify_hypotheses)
        .with_second_look(m.second_look);
    if let Some(v) = m.voxel_size.0 {
        o = o.with_voxel_size(v);
    }
    if let Some(k) = m.num_correspondences {
        o = o.with_num_correspondences(k);
    }
    o
}

pub fn timings_json(t: &Timings) -> serde_json::Value {
    serde_json::json!({
        "prepare": t.prepare, "subsample": t.subsample, "knn": t.knn, "backbone": t.backbone,
        "geo_embedding": t.geo_embedding, "transformer": t.transformer, "coarse_matching": t.coarse_matching,
        "patches": t.patches, "fine_matching": t.fine_matching, "lgr": t.lgr, "refine": t.refine, "total": t.total,
    })
}

fn print_matrix(t: &metrics::T4) {
    for row in t {
        println!(
            "  {}",
            row.iter().map(|v| format!("{v:>13.9}")).collect::<Vec<_>>().join(" ")
        );
    }
}

/// With several sources, the options that name one output or ground truth for a single pair.
const SINGLE_SOURCE_OPTIONS: [&str; 3] = ["--out-transform", "--merged", "--gt"];

pub fn run(a: RegisterArgs) -> anyhow::Result<()> {
    if let Some(v) = a.model.voxel_size.0 {
        if !(v > 0.0 && v.is_finite()) {
            return Err(crate::input_error(format!("--voxel-size must be positive, got {v}")));
        }
    }
    let given = [a.out_transform.is_some(), a.merged.is_some(), a.gt.is_some()];
    if a.sources.len() > 1 {
        if let Some((flag, _)) = SINGLE_SOURCE_OPTIONS.iter().zip(given).find(|(_, g)| *g) {
            return Err(crate::input_error(format!(
                "{flag} takes a single SRC, got {}: with several, --json gives each t_ref_src",
                a.sources.len()
            )));
        }
    }
    crate::init_threads(a.model.threads)?;
    let t0 = Instant::now();
    let gt = a.gt.as_deref().map(biequi_io::read_transform).transpose()?;
    let (reg, label) = crate::model::load(a.model.weights.as_deref())?;
    if a.min_confidence.is_some() && reg.confidence_model().is_none() {
        return Err(crate::input_error(format!(
            "--min-confidence: the weights ({label}) carry no confidence model"
        )));
    }
    let load_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let x = read_cloud(&a.reference, a.json)?;
    let reference_read_s = t1.elapsed().as_secs_f64();
    let [source] = &a.sources[..] else {
        return run_batch(&a, &reg, &label, &x, load_s);
    };
    let t2 = Instant::now();
    let y = read_cloud(source, a.json)?;
    let read_s = reference_read_s + t2.elapsed().as_secs_f64();
    let r: Registration = reg
        .register_with(&x, &y, &options(&a.model))
        .with_context(|| format!("registering {} onto {}", source.display(), a.reference.display()))?;
    let t = r.t_ref_src;
    if let Some(f) = &a.out_transform {
        biequi_io::write_transform(f, &t)?;
    }
    if let Some(f) = &a.merged {
        let mut pts = x.clone();
        pts.extend(y.iter().map(|p| metrics::apply(&t, p)));
        let mut colors = vec![REF_COLOR; x.len()];
        colors.resize(pts.len(), SRC_COLOR);
        biequi_io::write_ply(f, &pts, Some(&colors))?;
    }
    let gt_err = gt.map(|g| (metrics::rre_deg(&g, &t), metrics::rte(&g, &t)));
    let below = below_min(&a, &r);
    let out = Outcome {
        source,
        points: [x.len(), y.len()],
        r: &r,
        below: below.is_some(),
        read_s,
        load_s,
    };
    if a.json {
        let mut j = out.json(&a, &label);
        j["ground_truth"] =
            serde_json::json!(gt_err.map(|(rre, rte)| serde_json::json!({ "path": a.gt, "rre_deg": rre, "rte": rte })));
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        out.print(&a, &label);
        if let Some((rre, rte)) = gt_err {
            println!("vs gt         rotation error {rre:.3}°, translation error {rte:.4} (input units)");
        }
        if let Some(f) = &a.out_transform {
            println!("wrote         {}", f.display());
        }
        if let Some(f) = &a.merged {
            println!("wrote         {} (reference blue, aligned source orange)", f.display());
        }
    }
    match below {
        Some(e) => Err(e.into()),
        None => Ok(()),
    }
}

/// The [`crate::LowConfidence`] of a registration under `--min-confidence`, if it is one.
fn below_min(a: &RegisterArgs, r: &Registration) -> Option<crate::LowConfidence> {
    match (a.min_confidence, r.confidence) {
        (Some(min), Some(p)) if p < min => Some(crate::LowConfidence { confidence: p, min }),
        _ => None,
    }
}

/// Every source onto the reference `x` in turn. The reference is prepared once per voxel size: the
/// automatic size is the pair's, as a single-source call estimates it (indoor scans in metres all get the
/// model's own), so that every result is bit for bit the one `register REF SRC` gives. A source that
/// fails is reported and the rest still run; a reference that cannot be prepared ends the run.
fn run_batch(a: &RegisterArgs, reg: &Registrar, label: &str, x: &[[f64; 3]], load_s: f64) -> anyhow::Result<()> {
    let opts = options(&a.model);
    let model_voxel = reg.model().config.voxel_size;
    let mut prepared: Vec<(f64, PreparedCloud)> = Vec::new();
    let (mut failed, mut below) = (Vec::new(), 0usize);
    let mut fail = |source: &Path, e: anyhow::Error| {
        let msg = crate::one_line(&e);
        eprintln!("biequi: error: {msg}");
        if a.json {
            println!("{}", serde_json::json!({ "source": { "path": source }, "error": msg }));
        }
        failed.push(crate::exit_code(&e));
    };
    for (k, source) in a.sources.iter().enumerate() {
        let t = Instant::now();
        let y = match read_cloud(source, a.json) {
            Ok(y) => y,
            Err(e) => {
                fail(source, e);
                continue;
            }
        };
        let read_s = t.elapsed().as_secs_f64();
        let voxel = a
            .model
            .voxel_size
            .0
            .unwrap_or_else(|| biequi_core::voxel::auto_voxel_size(x, &y, model_voxel).unwrap_or(model_voxel));
        let opts = opts.clone().with_voxel_size(voxel);
        let at = match prepared.iter().position(|(v, _)| *v == voxel) {
            Some(i) => i,
            None => {
                let p = reg
                    .prepare_with(x, Cloud::Reference, &opts)
                    .with_context(|| format!("preparing {}", a.reference.display()))?;
                prepared.push((voxel, p));
                prepared.len() - 1
            }
        };
        let r = match reg
            .register_prepared(&prepared[at].1, &y[..], &opts)
            .with_context(|| format!("registering {} onto {}", source.display(), a.reference.display()))
        {
            Ok(r) => r,
            Err(e) => {
                fail(source, e);
                continue;
            }
        };
        let low = below_min(a, &r).is_some();
        below += low as usize;
        let out = Outcome {
            source,
            points: [x.len(), y.len()],
            r: &r,
            below: low,
            read_s,
            load_s,
        };
        if a.json {
            println!("{}", serde_json::to_string(&out.json(a, label))?);
        } else {
            println!("== {} ({} of {})", source.display(), k + 1, a.sources.len());
            out.print(a, label);
            println!();
        }
    }
    let n = a.sources.len();
    match (failed.first(), a.min_confidence) {
        (Some(&code), _) => Err(crate::BatchFailed {
            code,
            message: format!("{} of {n} sources failed", failed.len()),
        }
        .into()),
        (None, Some(min)) if below > 0 => Err(crate::BatchFailed {
            code: 3,
            message: format!("{below} of {n} registrations below --min-confidence {min}"),
        }
        .into()),
        _ => Ok(()),
    }
}

/// One registration as `register` reports it.
struct Outcome<'a> {
    source: &'a Path,
    /// Reference and source points as read.
    points: [usize; 2],
    r: &'a Registration,
    below: bool,
    read_s: f64,
    load_s: f64,
}

impl Outcome<'_> {
    fn json(&self, a: &RegisterArgs, label: &str) -> serde_json::Value {
        let r = self.r;
        serde_json::json!({
            "reference": { "path": a.reference, "points": self.points[0] },
            "source": { "path": self.source, "points": self.points[1] },
            "weights": label,
            "t_ref_src": r.t_ref_src,
            "num_correspondences": r.correspondences.len(),
            "inlier_count": r.inlier_count,
            "inlier_ratio": r.inlier_ratio,
            "num_superpoints": r.num_superpoints,
            "confidence": r.confidence,
            "verdict": r.verdict,
            "looks": r.looks,
            "max_points": r.max_points,
            "below_min_confidence": self.below,
            "signals": r.signals,
            "voxel_size": r.voxel_size,
            "voxel_size_auto": a.model.voxel_size.0.is_none(),
            "timings": timings_json(&r.timings),
            "read_seconds": self.read_s,
            "load_seconds": self.load_s,
            "ground_truth": null,
        })
    }

    fn print(&self, a: &RegisterArgs, label: &str) {
        let r = self.r;
        println!(
            "T_ref_src (x_ref = R·x_src + t; maps {} into {}):",
            self.source.display(),
            a.reference.display()
        );
        print_matrix(&r.t_ref_src);
        println!(
            "inliers       {} of {} correspondences ({:.1} %)",
            r.inlier_count,
            r.correspondences.len(),
            100.0 * r.inlier_ratio
        );
        println!(
            "points        reference {}, source {}; superpoints {}, {}",
            self.points[0], self.points[1], r.num_superpoints[0], r.num_superpoints[1]
        );
        println!(
            "voxel size    {}{}",
            r.voxel_size,
            if a.model.voxel_size.0.is_none() { " (auto)" } else { "" }
        );
        let tm = &r.timings;
        println!(
            "time          {:.3} s (backbone {:.3}, transformer {:.3}, matching {:.3}, LGR {:.3}, verification + ICP {:.3}); reading {:.3} s, model load {:.3} s",
            tm.total,
            tm.backbone,
            tm.transformer,
            tm.coarse_matching + tm.patches + tm.fine_matching,
            tm.lgr,
            tm.refine,
            self.read_s,
            self.load_s
        );
        match (r.confidence, r.verdict) {
            (Some(p), Some(v)) => println!(
                "confidence    {p:.3} ({v}){}",
                if self.below { "  BELOW --min-confidence" } else { "" }
            ),
            _ => println!("confidence    - (the weights carry no confidence model)"),
        }
        if r.looks > 1 {
            println!(
                "second look   the first answer was below --second-look {}; kept the one at max_points {}",
                a.model.second_look, r.max_points
            );
        }
        println!("weights       {label}");
    }
}
