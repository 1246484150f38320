//! biequi: bi-equivariant global point cloud registration.
//!
//! Add `biequi = { path = "…" }` (or a version) and register with the model compiled into the crate:
//!
//! ```
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let reg = biequi::Registrar::embedded()?;
//! let reference = biequi::io::read_point_cloud("examples/pair/ref.ply")?;
//! let source = biequi::io::read_point_cloud("examples/pair/src.ply")?;
//! let result = reg.register(&reference, &source)?;
//! println!("T_ref_src =\n{}", result.isometry().to_homogeneous());
//! # Ok(())
//! # }
//! ```
//!
//! Points may be `[f64; 3]` (borrowed, no copy), `[f32; 3]` or `nalgebra::Point3` ([`PointCloud`]); the
//! voxel size is estimated from the data unless given ([`voxel`]). Cargo features, both on by default:
//! `embedded-model` ([`Registrar::embedded`]) and `io` (this crate's [`io`], the file readers).
//!
//! This crate re-exports [`biequi_core`]; see its documentation for the API.
pub use biequi_core::*;
/// Point-cloud files: [`biequi_io`] (feature `io`).
#[cfg(feature = "io")]
pub use biequi_io as io;
