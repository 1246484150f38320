//! The default model compiled into the library (cargo feature `embedded-model`, on by default in the
//! `biequi` crate): one mechanism that the CLI and the Python wheel reuse. build.rs embeds
//! `models/biequi-small.safetensors` when it exists at build time.

use crate::error::{Result, WeightsError};
use crate::Registrar;

/// A weight file compiled into the binary.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EmbeddedModel {
    /// The file name it was built from (`biequi-small.safetensors`).
    pub name: &'static str,
    /// Its safetensors bytes.
    pub bytes: &'static [u8],
}

/// The embedded model, or `None` when the weight file was absent at build time (or
/// `BIEQUI_EMBED_WEIGHTS=` was set empty).
#[cfg(biequi_embedded_weights)]
pub const EMBEDDED_MODEL: Option<EmbeddedModel> = Some(EmbeddedModel {
    name: env!("BIEQUI_EMBEDDED_WEIGHTS_NAME"),
    bytes: include_bytes!(env!("BIEQUI_EMBEDDED_WEIGHTS_PATH")),
});
/// The embedded model, or `None` when the weight file was absent at build time (or
/// `BIEQUI_EMBED_WEIGHTS=` was set empty).
#[cfg(not(biequi_embedded_weights))]
pub const EMBEDDED_MODEL: Option<EmbeddedModel> = None;

impl Registrar {
    /// The default model, compiled into the library: no file to find or ship.
    ///
    /// ```
    /// # fn main() -> Result<(), Box<dyn std::error::Error>> {
    /// # if biequi_core::EMBEDDED_MODEL.is_none() { return Ok(()); }
    /// let reg = biequi_core::Registrar::embedded()?;
    /// assert_eq!(reg.config().voxel_size, 0.025);
    /// # Ok(())
    /// # }
    /// ```
    ///
    /// Errors: [`WeightsError::NotEmbedded`] when this build holds no model.
    pub fn embedded() -> Result<Self> {
        let model = EMBEDDED_MODEL.ok_or(WeightsError::NotEmbedded)?;
        Self::new(model.bytes)
    }
}
