//! `biequi`: global point-cloud registration with BiEquiFormer. Run `biequi --help`.
//!
//! Exit codes: 0 success, 2 a usage or input error (a one-line message naming the file and the
//! problem), 3 a registration whose confidence is below `register --min-confidence`, 1 anything else
//! (e.g. a registration that found no correspondences). `register` with several sources tries every one and
//! exits with the code of the first that failed, else 3 if any fell below `--min-confidence`.

mod eval;
mod metrics;
mod model;
mod register;
mod synth;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

/// Global point-cloud registration with a bi-equivariant transformer (BiEquiFormer), on the CPU.
#[derive(Parser, Debug)]
#[command(
    name = "biequi",
    version,
    after_help = "\
Exit codes: 0 success, 2 usage or input error, 3 confidence below --min-confidence, 1 otherwise
(register with several sources: the code of the first that failed, else 3 if any was below).
Point cloud files: .ply (ascii, binary little/big endian), .pcd (ascii, binary), .xyz/.txt/.csv, .npy (N×3)."
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Register SRC onto REF and print T_ref_src (x_ref = R·x_src + t); several SRC: each onto REF in turn.
    Register(register::RegisterArgs),
    /// Evaluate on a 3DMatch-layout dataset (registration recall with gt.log/gt.info).
    Eval(eval::EvalArgs),
    /// Generate a synthetic 3DMatch-layout dataset (biequi-synth).
    Synth(synth::SynthArgs),
    /// Describe a weight file: format version, architecture, config, parameter count.
    Info(model::InfoArgs),
    /// Print the default options (TOML-like, with units; --json for JSON).
    Config(model::ConfigArgs),
}

/// `--voxel-size`: a fixed length, or `None` for auto.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelSize(pub Option<f64>);

fn parse_voxel_size(s: &str) -> Result<VoxelSize, String> {
    if s == "auto" {
        return Ok(VoxelSize(None));
    }
    // The range is checked where the value is used, so that the error is one line naming the flag.
    s.parse::<f64>()
        .map(|v| VoxelSize(Some(v)))
        .map_err(|_| format!("{s}: `auto` or a positive length"))
}

/// Options shared by every command that runs the model.
#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// Weight file (.safetensors). Default: the model embedded at build time.
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,
    /// Voxel size of the input data, in its units, or `auto`: estimated per pair from the clouds'
    /// extent (indoor scans in metres get the model's own, 0.025). Every length parameter scales with
    /// it: e.g. 0.00125 for the Stanford bunny, 0.3 for outdoor LiDAR.
    #[arg(long, value_name = "M|auto", default_value = "auto", value_parser = parse_voxel_size)]
    pub voxel_size: VoxelSize,
    /// Coarse superpoint matches whose patches are matched point to point (default: the weight file's
    /// `num_correspondences`; `biequi config` prints it).
    #[arg(long, value_name = "K")]
    pub num_correspondences: Option<usize>,
    /// Thin each cloud to at most N points, as the training data were (0: use every point; the default
    /// is the training cap of biequi-small).
    #[arg(long, value_name = "N", default_value_t = biequi_core::TRAINING_POINT_LIMIT)]
    pub max_points: usize,
    /// Iterations of the final ICP refinement (0: the model's local-to-global transform as it is, no
    /// verification either).
    #[arg(long, value_name = "N", default_value_t = biequi_core::REFINE_ITERATIONS)]
    pub refine_iterations: usize,
    /// How many of the best local-to-global hypotheses to verify, after a short ICP each, by how well the
    /// model's features agree where they overlap, how many of its matches each explains and how firmly
    /// those pin the pose down, before the final ICP (0 or 1: the local-to-global winner).
    #[arg(long, value_name = "N", default_value_t = biequi_core::VERIFY_HYPOTHESES)]
    pub verify_hypotheses: usize,
    /// Below this confidence, register the pair again with the clouds thinned to 1.5× --max-points and
    /// keep that answer if more confident by over 0.01 (0: never; needs the weight file's confidence model).
    #[arg(long, value_name = "P", default_value_t = biequi_core::SECOND_LOOK_BELOW)]
    pub second_look: f64,
    /// Worker threads (default: all cores). Results do not depend on it.
    #[arg(long, value_name = "N")]
    pub threads: Option<usize>,
}

/// A usage or input error (exit code 2) that is not already one of the library error types.
#[derive(Debug)]
pub struct InputError(pub String);

impl std::fmt::Display for InputError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for InputError {}

/// A registration whose confidence is below `--min-confidence` (exit code 3).
#[derive(Debug)]
pub struct LowConfidence {
    pub confidence: f64,
    pub min: f64,
}

impl std::fmt::Display for LowConfidence {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "confidence {:.3} is below --min-confidence {}",
            self.confidence, self.min
        )
    }
}

impl std::error::Error for LowConfidence {}

/// `register` with several sources, some of which failed or fell below `--min-confidence` (each reported
/// as it happened): the exit code of the first that failed, else 3.
#[derive(Debug)]
pub struct BatchFailed {
    pub code: u8,
    pub message: String,
}

impl std::fmt::Display for BatchFailed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.message)
    }
}

impl std::error::Error for BatchFailed {}

/// Shorthand: an [`InputError`] as an `anyhow::Error`.
pub fn input_error(msg: impl Into<String>) -> anyhow::Error {
    InputError(msg.into()).into()
}

/// Exit code of an error: 2 for usage/input errors, 3 for a low confidence, 1 otherwise.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    use biequi_core::Error as E;
    for cause in e.chain() {
        if let Some(b) = cause.downcast_ref::<BatchFailed>() {
            return b.code;
        }
        if cause.is::<LowConfidence>() {
            return 3;
        }
        if cause.is::<InputError>() || cause.is::<biequi_io::IoError>() || cause.is::<biequi_core::WeightsError>() {
            return 2;
        }
        if let Some(c) = cause.downcast_ref::<E>() {
            return match c {
                E::EmptyCloud { .. }
                | E::NonFinite { .. }
                | E::Degenerate { .. }
                | E::TooFewPoints { .. }
                | E::InvalidOptions(_)
                | E::Weights(_)
                | E::Io(_) => 2,
                _ => 1,
            };
        }
    }
    1
}

/// Build the global rayon pool when `--threads` is given.
pub fn init_threads(threads: Option<usize>) -> anyhow::Result<()> {
    if let Some(n) = threads {
        if n == 0 {
            return Err(input_error("--threads must be at least 1"));
        }
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build_global()
            .map_err(|e| anyhow::anyhow!("thread pool: {e}"))?;
    }
    Ok(())
}

fn main() -> ExitCode {
    // Like other Unix tools, end quietly when stdout is a closed pipe (`biequi … | head`); Rust ignores
    // SIGPIPE by default, and `println!` would then panic with a backtrace.
    #[cfg(unix)]
    // SAFETY: restoring the default disposition of SIGPIPE before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse(); // usage errors: clap prints them and exits with 2
    let result = match cli.command {
        Command::Register(a) => register::run(a),
        Command::Eval(a) => eval::run(a),
        Command::Synth(a) => synth::run(a),
        Command::Info(a) => model::info(a),
        Command::Config(a) => model::config(a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("biequi: error: {}", one_line(&e));
            ExitCode::from(exit_code(&e))
        }
    }
}

/// The error and its causes joined by ": " on one line, without a backtrace. A cause whose text the
/// message already holds is skipped: errors that print their source would otherwise repeat it.
pub fn one_line(e: &anyhow::Error) -> String {
    let mut msg = String::new();
    for cause in e.chain() {
        let text = cause.to_string().replace('\n', " ");
        if msg.contains(&text) {
            continue;
        }
        if !msg.is_empty() {
            msg.push_str(": ");
        }
        msg.push_str(&text);
    }
    msg
}

#[cfg(test)]
mod tests {
    use super::*;
    use anyhow::Context as _;

    #[test]
    fn one_line_messages_do_not_repeat_causes() {
        let io = std::io::Error::new(std::io::ErrorKind::NotFound, "No such file");
        let e = anyhow::Error::new(biequi_io::IoError::Io {
            path: "a.ply".into(),
            source: io,
        })
        .context("reading the reference");
        assert_eq!(one_line(&e), "reading the reference: a.ply: No such file");
    }

    #[test]
    fn exit_codes() {
        let core = |e: biequi_core::Error| Err::<(), _>(e).context("registering a onto b").unwrap_err();
        assert_eq!(exit_code(&core(biequi_core::Error::NoCorrespondences { found: 2 })), 1);
        assert_eq!(
            exit_code(&core(biequi_core::Error::EmptyCloud {
                cloud: biequi_core::Cloud::Source
            })),
            2
        );
        assert_eq!(exit_code(&core(biequi_core::Error::InvalidOptions("x".into()))), 2);
        assert_eq!(exit_code(&input_error("bad")), 2);
        let io = biequi_io::IoError::UnknownFormat { path: "a.bin".into() };
        assert_eq!(exit_code(&anyhow::Error::from(io).context("reading")), 2);
        assert_eq!(exit_code(&anyhow::anyhow!("something else")), 1);
        let low = LowConfidence {
            confidence: 0.2,
            min: 0.5,
        };
        assert_eq!(low.to_string(), "confidence 0.200 is below --min-confidence 0.5");
        assert_eq!(exit_code(&anyhow::Error::from(low)), 3);
    }
}
