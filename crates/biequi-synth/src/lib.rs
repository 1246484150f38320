//! Synthetic indoor scan-pair generator.
