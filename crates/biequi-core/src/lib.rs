//! # biequi-core: the BiEquiFormer inference engine
//!
//! Global point-cloud registration with a bi-equivariant transformer, on the CPU, number for number as
//! specified in `docs/MODEL.md`. One obvious call:
//!
//! ```
//! use biequi_core::{ModelConfig, ModelWeights, Registrar};
//! // Trained weights: `Registrar::from_file("model.safetensors")?`. Here: a seeded random model.
//! let reg = Registrar::new(&ModelWeights::random(&ModelConfig::tiny(), 0))?;
//! let mut rng = biequi_core::SplitMix64::new(5);
//! let reference: Vec<[f64; 3]> =
//!     (0..2000).map(|_| [rng.uniform() * 2.0, rng.uniform() * 2.0, rng.uniform()]).collect();
//! let source = reference.clone();
//! match reg.register(&reference, &source) {
//!     Ok(r) => assert_eq!(r.t_ref_src[3], [0.0, 0.0, 0.0, 1.0]),
//!     Err(biequi_core::Error::NoCorrespondences { .. }) => {} // possible with random weights
//!     Err(e) => panic!("{e}"),
//! }
//! # Ok::<(), biequi_core::Error>(())
//! ```
//!
//! The pieces stay public for research use: [`geometry`] (subsampling, k-NN, patches, Kabsch),
//! [`layers`], [`backbone`], [`transformer`], [`matching`] (coarse matching, Sinkhorn, mutual top-k),
//! [`lgr`], and [`Model::run`] which returns a [`Trace`] of every stage.
//!
//! Precision: geometry is float64, features float32. Parallelism: rayon; results do not depend on the
//! thread count (all parallel work is split into fixed-size, independently computed pieces).
//!
//! Memory: a registration at the default 6,000-point cap peaks at 270–320 MB on two threads; a long-running
//! process should call [`memory::limit_retained_memory`] once at start-up (the module says why).
#![warn(missing_docs)]

pub mod backbone;
pub mod confidence;
pub mod config;
#[cfg(feature = "embedded-model")]
pub mod embedded;
pub mod error;
pub mod geometry;
pub mod interop;
pub mod layers;
pub mod lgr;
pub mod matching;
pub mod memory;
pub mod model;
pub mod refine;
pub mod registrar;
pub mod synthetic;
pub mod tensor;
pub mod transformer;
pub mod voxel;
pub mod weights;

pub use confidence::{ConfidenceModel, Signals, Verdict};
pub use config::ModelConfig;
#[cfg(feature = "embedded-model")]
pub use embedded::{EmbeddedModel, EMBEDDED_MODEL};
pub use error::{Cloud, Degeneracy, Error, Result, WeightsError};
pub use geometry::{Point, Rigid};
pub use interop::{PointCloud, PointCoords};
pub use model::{EncodedCloud, Model, Timings, Trace};
/// Re-exported so callers can use [`Rigid`] without a version mismatch.
pub use nalgebra;
pub use registrar::{
    CloudInput, Correspondence, PreparedCloud, RegisterOptions, Registrar, Registration, REFINE_ITERATIONS,
    SECOND_LOOK_BELOW, SECOND_LOOK_MARGIN, SECOND_LOOK_POINTS, TRAINING_POINT_LIMIT, VERIFY_HYPOTHESES,
};
pub use weights::{ModelWeights, SplitMix64};
