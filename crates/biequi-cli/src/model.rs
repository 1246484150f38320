//! Loading the model (embedded or from a file), `biequi info` and `biequi config`.

use std::path::{Path, PathBuf};

use anyhow::Context as _;
use biequi_core::{ModelConfig, ModelWeights, Registrar, EMBEDDED_MODEL};
use clap::Args;

use crate::input_error;

const NO_EMBEDDED: &str = "this build has no embedded model (models/biequi-small.safetensors was absent when it was built): pass --weights FILE";

/// The bytes of the chosen weights and a label for messages.
pub fn weight_bytes(path: Option<&Path>) -> anyhow::Result<(std::borrow::Cow<'static, [u8]>, String)> {
    match path {
        Some(p) => {
            let b = std::fs::read(p).map_err(|e| input_error(format!("{}: {e}", p.display())))?;
            Ok((b.into(), p.display().to_string()))
        }
        None => {
            let m = EMBEDDED_MODEL.ok_or_else(|| input_error(NO_EMBEDDED))?;
            Ok((m.bytes.into(), format!("embedded {}", m.name)))
        }
    }
}

/// Load a registrar from `--weights` or the embedded model.
pub fn load(path: Option<&Path>) -> anyhow::Result<(Registrar, String)> {
    let (bytes, label) = weight_bytes(path)?;
    let reg = Registrar::new(&bytes).with_context(|| label.clone())?;
    Ok((reg, label))
}

#[derive(Args, Debug)]
pub struct InfoArgs {
    /// Weight file (.safetensors). Default: the embedded model.
    weights: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

/// What a safetensors header says, read without the engine.
struct Header {
    metadata: serde_json::Map<String, serde_json::Value>,
    tensors: usize,
    parameters: u64,
    dtypes: std::collections::BTreeSet<String>,
}

fn read_header(bytes: &[u8]) -> Result<Header, String> {
    let n = bytes.get(..8).ok_or("shorter than 8 bytes")?;
    let n = u64::from_le_bytes(n.try_into().unwrap()) as usize;
    let h = bytes
        .get(8..8usize.saturating_add(n))
        .ok_or_else(|| format!("header of {n} bytes runs past the end"))?;
    let v: serde_json::Value = serde_json::from_slice(h).map_err(|e| format!("header is not JSON: {e}"))?;
    let obj = v.as_object().ok_or("header is not a JSON object")?;
    let mut out = Header {
        metadata: Default::default(),
        tensors: 0,
        parameters: 0,
        dtypes: Default::default(),
    };
    for (k, t) in obj {
        if k == "__metadata__" {
            out.metadata = t.as_object().cloned().unwrap_or_default();
            continue;
        }
        out.tensors += 1;
        let shape = t
            .get("shape")
            .and_then(|s| s.as_array())
            .ok_or_else(|| format!("tensor {k} has no shape"))?;
        out.parameters += shape.iter().map(|d| d.as_u64().unwrap_or(0)).product::<u64>();
        if let Some(d) = t.get("dtype").and_then(|d| d.as_str()) {
            out.dtypes.insert(d.to_string());
        }
    }
    Ok(out)
}

pub fn info(a: InfoArgs) -> anyhow::Result<()> {
    let (bytes, label) = weight_bytes(a.weights.as_deref())?;
    let h = read_header(&bytes).map_err(|e| input_error(format!("{label}: not a safetensors file: {e}")))?;
    let load = Registrar::new(&bytes);
    let meta_str = |k: &str| h.metadata.get(k).and_then(|v| v.as_str()).map(str::to_string);
    let config: Option<serde_json::Value> = meta_str("config").and_then(|c| serde_json::from_str(&c).ok());
    if a.json {
        let mut other = h.metadata.clone();
        other.remove("config");
        let j = serde_json::json!({
            "weights": label,
            "bytes": bytes.len(),
            "format_version": meta_str("format_version"),
            "architecture": meta_str("architecture"),
            "name": meta_str("name"),
            "tensors": h.tensors,
            "parameters": h.parameters,
            "dtypes": h.dtypes,
            "config": config,
            "metadata": other,
            "loads": load.as_ref().err().map_or("ok".to_string(), |e| e.to_string()),
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
    } else {
        let na = || "(absent)".to_string();
        println!("weights         {label} ({} bytes)", bytes.len());
        println!("format_version  {}", meta_str("format_version").unwrap_or_else(na));
        println!("architecture    {}", meta_str("architecture").unwrap_or_else(na));
        println!("name            {}", meta_str("name").unwrap_or_else(na));
        println!(
            "tensors         {} ({})",
            h.tensors,
            h.dtypes.iter().cloned().collect::<Vec<_>>().join(", ")
        );
        println!("parameters      {}", h.parameters);
        for (k, v) in &h.metadata {
            if !matches!(k.as_str(), "format_version" | "architecture" | "name" | "config") {
                let s = v.as_str().map(str::to_string).unwrap_or_else(|| v.to_string());
                let s: String = if s.chars().count() > 200 {
                    s.chars().take(200).collect::<String>() + "…"
                } else {
                    s
                };
                println!("{k:<15} {s}");
            }
        }
        match &config {
            Some(c) => {
                println!("config:");
                for (k, v) in c.as_object().into_iter().flatten() {
                    println!("  {k:<26} {v}");
                }
            }
            None => println!("config          (absent or not JSON)"),
        }
        match &load {
            Ok(_) => println!("loads           ok (every tensor present, shape-checked and used)"),
            Err(e) => println!("loads           FAILED: {e}"),
        }
    }
    load.map(|_| ()).with_context(|| label)
}

#[derive(Args, Debug)]
pub struct ConfigArgs {
    /// Take the model defaults from this weight file (default: the embedded model, else `small`).
    #[arg(long, value_name = "FILE")]
    weights: Option<PathBuf>,
    /// Print JSON.
    #[arg(long)]
    json: bool,
}

pub fn config(a: ConfigArgs) -> anyhow::Result<()> {
    let (cfg, source) = match (&a.weights, EMBEDDED_MODEL) {
        (Some(p), _) => {
            let (b, l) = weight_bytes(Some(p))?;
            (ModelWeights::from_bytes(&b).with_context(|| l.clone())?.config, l)
        }
        (None, Some(m)) => (
            ModelWeights::from_bytes(m.bytes)?.config,
            format!("embedded {}", m.name),
        ),
        (None, None) => (
            ModelConfig::small(),
            "ModelConfig::small (no embedded model in this build)".to_string(),
        ),
    };
    let threads = rayon::current_num_threads();
    let e = crate::eval::Thresholds::default();
    if a.json {
        let j = serde_json::json!({
            "model_source": source,
            "register": {
                "voxel_size": "auto",
                "model_voxel_size": cfg.voxel_size,
                "num_correspondences": cfg.num_correspondences,
                "sinkhorn_iterations": cfg.sinkhorn_iterations,
                "acceptance_radius": cfg.acceptance_radius,
                "max_points": biequi_core::TRAINING_POINT_LIMIT,
                "verify_hypotheses": biequi_core::VERIFY_HYPOTHESES,
                "second_look": biequi_core::SECOND_LOOK_BELOW,
                "refine_iterations": biequi_core::REFINE_ITERATIONS,
                "threads": threads,
                "registered_confidence": biequi_core::confidence::REGISTERED_CONFIDENCE,
                "no_overlap_confidence": biequi_core::confidence::NO_OVERLAP_CONFIDENCE,
            },
            "eval": { "benchmark": "3DMatch", "poses": 1, "rmse_threshold": e.rmse, "inlier_radius": e.inlier_radius },
            "model": cfg,
        });
        println!("{}", serde_json::to_string_pretty(&j)?);
        return Ok(());
    }
    println!("# biequi defaults; model: {source}");
    println!("[register]");
    println!(
        "voxel_size = \"auto\"             # --voxel-size M|auto: auto estimates it per pair from the clouds' extent"
    );
    println!(
        "model_voxel_size = {:<12} # m: what auto picks for indoor scans in metres; every length below scales with the voxel size",
        cfg.voxel_size
    );
    println!(
        "num_correspondences = {:<9} # coarse top-K superpoint pairs (--num-correspondences)",
        cfg.num_correspondences
    );
    println!(
        "sinkhorn_iterations = {:<9} # optimal-transport iterations per patch pair",
        cfg.sinkhorn_iterations
    );
    println!(
        "acceptance_radius = {:<11} # m: inlier radius of local-to-global registration",
        cfg.acceptance_radius
    );
    println!(
        "max_points = {:<18} # thin each cloud to at most this many points (--max-points; 0: every point)",
        biequi_core::TRAINING_POINT_LIMIT
    );
    println!(
        "verify_hypotheses = {:<11} # best hypotheses verified by agreement × consensus × spread (--verify-hypotheses)",
        biequi_core::VERIFY_HYPOTHESES
    );
    println!(
        "second_look = {:<17} # below this confidence, register again at 1.5x max_points, keep the more confident (--second-look; 0: never)",
        biequi_core::SECOND_LOOK_BELOW
    );
    println!(
        "refine_iterations = {:<11} # final ICP iterations (--refine-iterations; 0: no ICP, no verification)",
        biequi_core::REFINE_ITERATIONS
    );
    println!(
        "threads = {:<21} # all cores (--threads); results do not depend on it",
        threads
    );
    println!(
        "registered_confidence = {:<7} # verdict `registered` at or above this confidence",
        biequi_core::confidence::REGISTERED_CONFIDENCE
    );
    println!(
        "no_overlap_confidence = {:<7} # verdict `no_overlap` below it; `uncertain` in between",
        biequi_core::confidence::NO_OVERLAP_CONFIDENCE
    );
    println!("[eval]");
    println!("benchmark = \"3DMatch\"             # or \"3DLoMatch\" (--benchmark)");
    println!("poses = 1                         # 54: the rotation-robustness protocol (--poses)");
    println!(
        "round = \"f64\"                     # f32: posed coordinates rounded as a float32 file stores them (--round)"
    );
    println!(
        "rmse_threshold = {:<14} # m: success when eᵀΣe/Σ₀₀ < rmse_threshold², scaled with --voxel-size",
        e.rmse
    );
    println!(
        "inlier_radius = {:<15} # m: a correspondence is an inlier within this of the ground truth",
        e.inlier_radius
    );
    println!("[model]                           # fixed by the weight file");
    if let serde_json::Value::Object(m) = serde_json::to_value(&cfg)? {
        for (k, v) in m {
            println!("{k} = {v}");
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_of_a_random_model() {
        let b = ModelWeights::random(&ModelConfig::tiny(), 3);
        let h = read_header(&b).unwrap();
        assert_eq!(h.metadata.get("format_version").and_then(|v| v.as_str()), Some("1"));
        assert!(h.tensors > 10 && h.parameters > 1000);
        assert_eq!(h.dtypes.iter().collect::<Vec<_>>(), ["F32"]);
        assert!(read_header(b"\x10\x00\x00\x00\x00\x00\x00\x00{}").is_err());
        assert!(read_header(b"abc").is_err());
    }
}
