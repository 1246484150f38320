//! The error type of the engine: every failure a caller can meet is a variant to match on.

use std::fmt;

/// Which of the two input clouds an error is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cloud {
    /// The reference cloud `X` (the frame the result maps into).
    Reference,
    /// The source cloud `Y` (the cloud the result moves).
    Source,
}

impl fmt::Display for Cloud {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Cloud::Reference => "reference",
            Cloud::Source => "source",
        })
    }
}

/// The kind of geometric degeneracy detected in an input cloud.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Degeneracy {
    /// Every point has the same coordinates: nothing to register.
    AllIdentical,
    /// The cloud is collinear at the model's resolution: its second principal standard deviation is
    /// below half the model voxel size (MODEL.md §2), so the rotation about its axis is undetermined.
    /// Planar clouds are accepted (a rigid transform between planar clouds is still determined).
    Collinear,
}

impl fmt::Display for Degeneracy {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Degeneracy::AllIdentical => "all points are identical",
            Degeneracy::Collinear => "all points are collinear",
        })
    }
}

/// Problems with a weight file. Each names the tensor or metadata key at fault.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The bytes are not a valid safetensors file.
    #[error("not a valid safetensors file: {0}")]
    Parse(String),
    /// A required `__metadata__` key is absent.
    #[error("weight file metadata lacks `{0}`")]
    MissingMetadata(&'static str),
    /// `format_version` is not `"1"`.
    #[error("unsupported weight format_version {found:?} (this engine reads \"1\")")]
    FormatVersion {
        /// The version found in the file.
        found: String,
    },
    /// `architecture` is not `"biequiformer"`.
    #[error("unsupported architecture {found:?} (expected \"biequiformer\")")]
    Architecture {
        /// The architecture found in the file.
        found: String,
    },
    /// The `config` JSON does not parse or is inconsistent.
    #[error("invalid model config: {0}")]
    Config(String),
    /// The `confidence` JSON does not parse or is inconsistent (see [`crate::confidence::ConfidenceModel`]).
    #[error("invalid confidence model: {0}")]
    Confidence(String),
    /// A tensor the model needs is not in the file.
    #[error("missing tensor `{name}`")]
    MissingTensor {
        /// Full weight name.
        name: String,
    },
    /// A tensor has the wrong shape.
    #[error("tensor `{name}` has shape {got:?}, expected {expected:?}")]
    ShapeMismatch {
        /// Full weight name.
        name: String,
        /// Shape the model needs.
        expected: Vec<usize>,
        /// Shape found in the file.
        got: Vec<usize>,
    },
    /// A tensor is not float32.
    #[error("tensor `{name}` has dtype {got}, expected F32")]
    Dtype {
        /// Full weight name.
        name: String,
        /// Dtype found in the file.
        got: String,
    },
    /// A tensor holds NaN or ±∞.
    #[error("tensor `{name}` holds a non-finite value")]
    NonFiniteTensor {
        /// Full weight name.
        name: String,
    },
    /// The file holds tensors the model never reads (export drift).
    #[error("weight file holds {} tensor(s) the model never uses: {names:?}", names.len())]
    UnusedTensors {
        /// Sorted names of the unused tensors.
        names: Vec<String>,
    },
    /// [`Registrar::embedded`](crate::Registrar::embedded) in a build without an embedded model
    /// (models/biequi-small.safetensors was absent when it was built).
    #[error("this build has no embedded model (models/biequi-small.safetensors was absent when it was built): load a weight file")]
    NotEmbedded,
}

/// Every failure of loading or registration.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A cloud has no points.
    #[error("the {cloud} cloud is empty")]
    EmptyCloud {
        /// Which cloud.
        cloud: Cloud,
    },
    /// A coordinate is NaN or infinite.
    #[error("the {cloud} cloud has a non-finite coordinate at point {index}")]
    NonFinite {
        /// Which cloud.
        cloud: Cloud,
        /// Index of the first offending point in the input.
        index: usize,
    },
    /// The cloud's geometry does not determine a rigid transform.
    #[error("the {cloud} cloud is degenerate: {kind}")]
    Degenerate {
        /// Which cloud.
        cloud: Cloud,
        /// What was detected.
        kind: Degeneracy,
    },
    /// Subsampling left a level with too few points for the model.
    #[error("the {cloud} cloud has {got} point(s) at level {level}, the model needs at least {needed}")]
    TooFewPoints {
        /// Which cloud.
        cloud: Cloud,
        /// Pyramid level (0-based).
        level: usize,
        /// Points kept at that level.
        got: usize,
        /// Minimum required.
        needed: usize,
    },
    /// Fewer than 3 fine correspondences survived: no transform can be estimated.
    #[error("only {found} fine correspondence(s) found; at least 3 are needed")]
    NoCorrespondences {
        /// Number of pooled correspondences.
        found: usize,
    },
    /// An option is out of range (non-positive voxel size, zero threads, ...).
    #[error("invalid option: {0}")]
    InvalidOptions(String),
    /// Weight file problems.
    #[error(transparent)]
    Weights(#[from] WeightsError),
    /// Reading a file failed.
    #[error("I/O error: {0}")]
    Io(#[from] std::io::Error),
}

/// Result alias of this crate.
pub type Result<T, E = Error> = std::result::Result<T, E>;
