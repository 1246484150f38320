//! biequi: bi-equivariant global point cloud registration.
//!
//! This crate re-exports [`biequi_core`]; see its documentation for the API.
pub use biequi_core::*;
