//! `biequi synth`: the biequi-synth generator behind the biequi command.

use std::path::PathBuf;

use clap::Args;

use crate::input_error;

#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Output directory (created); gets the 3DMatch layout that `biequi eval` reads.
    #[arg(long, value_name = "DIR", required_unless_present = "print_config")]
    out: Option<PathBuf>,
    /// train | val | test: seeds are offset into that split's disjoint range.
    #[arg(long, default_value = "train", value_parser = ["train", "val", "test"])]
    split: String,
    /// First scene seed within the split.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Number of scenes [default: 100, or the --config file's].
    #[arg(long, value_name = "N")]
    scenes: Option<usize>,
    /// Fragments per scene [default: 16, or the --config file's].
    #[arg(long, value_name = "N")]
    fragments: Option<usize>,
    /// Thinning voxel size in metres [default: 0.006, or the --config file's].
    #[arg(long, value_name = "M")]
    voxel: Option<f64>,
    /// Worker threads (default: all cores); the output does not depend on it.
    #[arg(long, value_name = "N")]
    threads: Option<usize>,
    /// Mesh library (catalog.tsv + meshes/, e.g. ../shared/assets): mix catalogue furniture, props and whole
    /// furnished rooms into the scenes. Without it, or if DIR has no catalog.tsv, primitives only.
    #[arg(long, value_name = "DIR")]
    assets: Option<PathBuf>,
    /// Share of furniture that is a catalogue mesh when --assets is given [default: 0.5].
    #[arg(long, value_name = "F")]
    mesh_share: Option<f64>,
    /// JSON configuration (as printed by --print-config); the flags above override it.
    #[arg(long, value_name = "FILE")]
    config: Option<PathBuf>,
    /// Print the configuration as JSON and exit.
    #[arg(long)]
    print_config: bool,
}

pub fn run(a: SynthArgs) -> anyhow::Result<()> {
    let mut cfg = match &a.config {
        Some(f) => {
            let text = std::fs::read_to_string(f).map_err(|e| input_error(format!("{}: {e}", f.display())))?;
            serde_json::from_str::<biequi_synth::SynthConfig>(&text)
                .map_err(|e| input_error(format!("{}: {e}", f.display())))?
        }
        None => biequi_synth::SynthConfig::default(),
    };
    let base = match a.split.as_str() {
        "val" => biequi_synth::VAL_SEEDS.start,
        "test" => biequi_synth::TEST_SEEDS.start,
        _ => biequi_synth::TRAIN_SEEDS.start,
    };
    if a.config.is_none() || a.seed != 0 || a.split != "train" {
        cfg.seed = base + a.seed;
    }
    if let Some(n) = a.scenes {
        cfg.num_scenes = n;
    }
    if let Some(n) = a.fragments {
        cfg.fragments_per_scene = n;
    }
    if let Some(v) = a.voxel {
        cfg.voxel_size = v;
    }
    if let Some(d) = &a.assets {
        if d.join("catalog.tsv").is_file() {
            cfg.assets_dir = Some(d.clone());
        } else {
            eprintln!(
                "biequi: no mesh library at {} (no catalog.tsv): primitives only",
                d.display()
            );
            cfg.assets_dir = None;
        }
    }
    if let Some(f) = a.mesh_share {
        cfg.mesh_furniture_share = f;
    }
    cfg.validate().map_err(|e| input_error(e.to_string()))?;
    if a.print_config {
        println!("{}", serde_json::to_string_pretty(&cfg)?);
        return Ok(());
    }
    let out = a.out.expect("clap requires --out");
    crate::init_threads(a.threads)?;
    let t0 = std::time::Instant::now();
    let s = biequi_synth::generate_dataset(&cfg, &out)?;
    println!(
        "{} scenes, {} fragments, {} 3DMatch + {} 3DLoMatch pairs, {} catalogue meshes, in {:.1} s -> {}",
        s.scenes.len(),
        s.fragments,
        s.pairs_3dmatch,
        s.pairs_3dlomatch,
        s.assets.len(),
        t0.elapsed().as_secs_f64(),
        out.display()
    );
    Ok(())
}
