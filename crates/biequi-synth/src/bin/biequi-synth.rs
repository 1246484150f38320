//! `biequi-synth`: writes a synthetic 3DMatch-layout dataset. Run with `--help`.

use biequi_synth::{generate_dataset, SynthConfig, TEST_SEEDS, TRAIN_SEEDS, VAL_SEEDS};
use std::path::PathBuf;
use std::process::ExitCode;

const HELP: &str = "\
biequi-synth: synthetic indoor scan pairs in the 3DMatch layout

USAGE: biequi-synth --out DIR [OPTIONS]
       biequi-synth --print-config

OPTIONS:
  --out DIR            output directory (created)
  --split NAME         train | val | test: seeds are offset into that split's range
                       (train 0.., val 1000000.., test 2000000..) [train]
  --seed N             first scene seed within the split [0]
  --scenes N           number of scenes [100]
  --fragments N        fragments per scene [16]
  --voxel M            thinning voxel size in metres [0.006]
  --threads N          worker threads (0 = all cores); output does not depend on it [0]
  --assets DIR         mesh library (catalog.tsv + meshes/, e.g. ../shared/assets): mix real furniture
                       and prop meshes into the rooms; without it, or if DIR is missing, primitives only
  --mesh-share F       share of furniture that is a catalogue mesh when --assets is given [0.5]
  --config FILE        JSON configuration (as printed by --print-config); flags override it
  --print-config       print the configuration as JSON and exit
  -h, --help           this text
";

fn parse() -> Result<(SynthConfig, Option<PathBuf>, usize, bool), String> {
    let mut args = std::env::args().skip(1);
    let mut cfg = SynthConfig::default();
    let mut out = None;
    let mut threads = 0usize;
    let mut print = false;
    let mut split = TRAIN_SEEDS.start;
    let mut seed: Option<u64> = None;
    let mut flags: Vec<(String, String)> = Vec::new();
    while let Some(a) = args.next() {
        match a.as_str() {
            "-h" | "--help" => {
                print!("{HELP}");
                std::process::exit(0);
            }
            "--print-config" => print = true,
            "--out" | "--split" | "--seed" | "--scenes" | "--fragments" | "--voxel" | "--threads" | "--config"
            | "--assets" | "--mesh-share" => {
                let v = args.next().ok_or_else(|| format!("{a} needs a value"))?;
                flags.push((a, v));
            }
            _ => return Err(format!("unknown argument {a} (see --help)")),
        }
    }
    // The config file first, so that flags override it.
    if let Some((_, f)) = flags.iter().find(|(k, _)| k == "--config") {
        let text = std::fs::read_to_string(f).map_err(|e| format!("{f}: {e}"))?;
        cfg = serde_json::from_str(&text).map_err(|e| format!("{f}: {e}"))?;
    }
    let num =
        |k: &str, v: &str| -> Result<u64, String> { v.parse::<u64>().map_err(|_| format!("{k}: not a number: {v}")) };
    for (k, v) in &flags {
        match k.as_str() {
            "--out" => out = Some(PathBuf::from(v)),
            "--split" => {
                split = match v.as_str() {
                    "train" => TRAIN_SEEDS.start,
                    "val" => VAL_SEEDS.start,
                    "test" => TEST_SEEDS.start,
                    _ => return Err(format!("--split: train, val or test, not {v}")),
                }
            }
            "--seed" => seed = Some(num(k, v)?),
            "--scenes" => cfg.num_scenes = num(k, v)? as usize,
            "--fragments" => cfg.fragments_per_scene = num(k, v)? as usize,
            "--voxel" => cfg.voxel_size = v.parse().map_err(|_| format!("--voxel: not a number: {v}"))?,
            "--threads" => threads = num(k, v)? as usize,
            "--assets" => {
                let d = PathBuf::from(v);
                if d.join("catalog.tsv").is_file() {
                    cfg.assets_dir = Some(d);
                } else {
                    eprintln!(
                        "note: no mesh library at {} (no catalog.tsv): primitives only",
                        d.display()
                    );
                    cfg.assets_dir = None;
                }
            }
            "--mesh-share" => {
                cfg.mesh_furniture_share = v.parse().map_err(|_| format!("--mesh-share: not a number: {v}"))?
            }
            _ => {}
        }
    }
    if seed.is_some() || flags.iter().any(|(k, _)| k == "--split") {
        cfg.seed = split + seed.unwrap_or(0);
    }
    Ok((cfg, out, threads, print))
}

fn main() -> ExitCode {
    let (cfg, out, threads, print) = match parse() {
        Ok(x) => x,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    if print {
        println!("{}", serde_json::to_string_pretty(&cfg).unwrap());
        return ExitCode::SUCCESS;
    }
    let Some(out) = out else {
        eprintln!("error: --out DIR is required (see --help)");
        return ExitCode::from(2);
    };
    let pool = match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: thread pool: {e}");
            return ExitCode::FAILURE;
        }
    };
    let t0 = std::time::Instant::now();
    match pool.install(|| generate_dataset(&cfg, &out)) {
        Ok(s) => {
            let pts: usize = s.scenes.iter().flat_map(|x| x.points.iter()).sum();
            eprintln!(
                "{} scenes, {} fragments ({:.0} points each on average), {} 3DMatch + {} 3DLoMatch pairs, {} catalogue meshes used, in {:.1} s on {} threads -> {}",
                s.scenes.len(),
                s.fragments,
                pts as f64 / s.fragments.max(1) as f64,
                s.pairs_3dmatch,
                s.pairs_3dlomatch,
                s.assets.len(),
                t0.elapsed().as_secs_f64(),
                pool.current_num_threads(),
                out.display()
            );
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
