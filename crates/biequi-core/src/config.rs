//! Model hyper-parameters (docs/MODEL.md §1), stored as JSON in the weight file's `__metadata__`.

use serde::{Deserialize, Serialize};

use crate::error::WeightsError;

/// The model configuration. Every key is required in a weight file; [`Default`] is [`ModelConfig::small`].
/// Lengths are metres at the training scale (3DMatch-like indoor scans).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// v, metres; level radii r_l = v·2^l.
    pub voxel_size: f64,
    /// L; superpoints are level L−1.
    pub num_levels: usize,
    /// Level of the fine (dense) points.
    pub dense_level: usize,
    /// Neighbours per aggregation (k).
    pub knn: usize,
    /// Non-strided aggregation layers after each level's strided layer.
    pub blocks_per_level: usize,
    /// C_s per level.
    pub scalar_dims: Vec<usize>,
    /// C_v per level.
    pub vector_dims: Vec<usize>,
    /// Transformer scalar width d.
    pub d_model: usize,
    /// Transformer vector channels d_v.
    pub d_vector: usize,
    /// H; d and d_v divisible by H.
    pub num_heads: usize,
    /// B transformer blocks.
    pub num_blocks: usize,
    /// d_g, width of the geometric structure embedding (even).
    pub geo_dim: usize,
    /// Distance scale of the geometric embedding, metres.
    pub sigma_d: f64,
    /// Angle scale of the geometric embedding, degrees.
    pub sigma_a: f64,
    /// Neighbours for the angular embedding.
    pub angle_k: usize,
    /// d_u, width of the invariant Gram feature.
    pub gram_dim: usize,
    /// K, coarse top-K.
    pub num_correspondences: usize,
    /// Maximum points per patch.
    pub patch_size: usize,
    /// Sinkhorn iterations.
    pub sinkhorn_iterations: usize,
    /// Mutual top-k in fine matching.
    pub fine_topk: usize,
    /// Minimum fine score.
    pub fine_confidence: f64,
    /// A patch pair yields a hypothesis from this many matches.
    pub min_patch_correspondences: usize,
    /// Metres, LGR inlier threshold.
    pub acceptance_radius: f64,
    /// Weighted Procrustes refinements of the winner.
    pub refinement_steps: usize,
    /// Reserved; must be 0 in format 1.
    pub iterative_refinement: usize,
}

impl Default for ModelConfig {
    fn default() -> Self {
        Self::small()
    }
}

impl ModelConfig {
    /// The `small` config (the default).
    pub fn small() -> Self {
        Self {
            voxel_size: 0.025,
            num_levels: 4,
            dense_level: 1,
            knn: 16,
            blocks_per_level: 2,
            scalar_dims: vec![32, 64, 96, 128],
            vector_dims: vec![8, 16, 24, 32],
            d_model: 128,
            d_vector: 32,
            num_heads: 4,
            num_blocks: 3,
            geo_dim: 64,
            sigma_d: 0.2,
            sigma_a: 15.0,
            angle_k: 3,
            gram_dim: 64,
            num_correspondences: 256,
            patch_size: 64,
            sinkhorn_iterations: 100,
            fine_topk: 3,
            fine_confidence: 0.05,
            min_patch_correspondences: 3,
            acceptance_radius: 0.1,
            refinement_steps: 5,
            iterative_refinement: 0,
        }
    }

    /// The `tiny` config (tests).
    pub fn tiny() -> Self {
        Self {
            knn: 8,
            blocks_per_level: 1,
            scalar_dims: vec![8, 8, 16, 16],
            vector_dims: vec![4, 4, 8, 8],
            d_model: 16,
            d_vector: 8,
            num_heads: 2,
            num_blocks: 1,
            geo_dim: 16,
            gram_dim: 8,
            num_correspondences: 32,
            patch_size: 32,
            sinkhorn_iterations: 20,
            ..Self::small()
        }
    }

    /// The `paper` config.
    pub fn paper() -> Self {
        Self {
            knn: 20,
            blocks_per_level: 3,
            scalar_dims: vec![64, 128, 256, 512],
            vector_dims: vec![16, 32, 64, 128],
            d_model: 256,
            d_vector: 64,
            num_heads: 4,
            num_blocks: 3,
            geo_dim: 256,
            gram_dim: 128,
            ..Self::small()
        }
    }

    /// A config by name: `small`, `tiny` or `paper`.
    pub fn by_name(name: &str) -> Option<Self> {
        match name {
            "small" => Some(Self::small()),
            "tiny" => Some(Self::tiny()),
            "paper" => Some(Self::paper()),
            _ => None,
        }
    }

    /// Parse and validate the JSON config of a weight file.
    pub fn from_json(s: &str) -> Result<Self, WeightsError> {
        let c: Self = serde_json::from_str(s).map_err(|e| WeightsError::Config(e.to_string()))?;
        c.validate()?;
        Ok(c)
    }

    /// The JSON form stored in weight files.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("config serialises")
    }

    /// Fine feature width `d_f = gram_dim + scalar_dims[dense_level]`.
    pub fn fine_dim(&self) -> usize {
        self.gram_dim + self.scalar_dims[self.dense_level]
    }

    /// Check internal consistency (lengths, divisibility, ranges).
    pub fn validate(&self) -> Result<(), WeightsError> {
        let err = |m: String| Err(WeightsError::Config(m));
        let l = self.num_levels;
        if l < 1 {
            return err("num_levels must be ≥ 1".into());
        }
        if self.scalar_dims.len() != l || self.vector_dims.len() != l {
            return err(format!(
                "scalar_dims/vector_dims must have num_levels = {l} entries (got {}, {})",
                self.scalar_dims.len(),
                self.vector_dims.len()
            ));
        }
        if self.dense_level >= l {
            return err(format!("dense_level {} must be < num_levels {l}", self.dense_level));
        }
        if self.scalar_dims.contains(&0) || self.vector_dims.contains(&0) {
            return err("scalar_dims and vector_dims must be positive".into());
        }
        if self.knn == 0 || self.num_heads == 0 || self.d_model == 0 || self.d_vector == 0 {
            return err("knn, num_heads, d_model and d_vector must be positive".into());
        }
        if !self.d_model.is_multiple_of(self.num_heads) || !self.d_vector.is_multiple_of(self.num_heads) {
            return err(format!(
                "d_model {} and d_vector {} must be divisible by num_heads {}",
                self.d_model, self.d_vector, self.num_heads
            ));
        }
        if self.geo_dim == 0 || !self.geo_dim.is_multiple_of(2) {
            return err(format!("geo_dim {} must be even and positive", self.geo_dim));
        }
        if !(self.voxel_size > 0.0 && self.voxel_size.is_finite()) {
            return err("voxel_size must be positive".into());
        }
        if !(self.sigma_d > 0.0 && self.sigma_a > 0.0) {
            return err("sigma_d and sigma_a must be positive".into());
        }
        if self.patch_size == 0 || self.fine_topk == 0 || self.gram_dim == 0 {
            return err("patch_size, fine_topk and gram_dim must be positive".into());
        }
        #[allow(clippy::neg_cmp_op_on_partial_ord)] // negated so that NaN is rejected too
        if !(self.acceptance_radius > 0.0) {
            return err("acceptance_radius must be positive".into());
        }
        if self.iterative_refinement != 0 {
            return err("iterative_refinement must be 0 in format version 1".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_validate_and_roundtrip() {
        for c in [ModelConfig::small(), ModelConfig::tiny(), ModelConfig::paper()] {
            c.validate().unwrap();
            assert_eq!(ModelConfig::from_json(&c.to_json()).unwrap(), c);
        }
        assert_eq!(ModelConfig::small().fine_dim(), 64 + 64);
    }

    #[test]
    fn missing_key_is_an_error() {
        let mut v: serde_json::Value = serde_json::from_str(&ModelConfig::tiny().to_json()).unwrap();
        v.as_object_mut().unwrap().remove("knn");
        assert!(matches!(
            ModelConfig::from_json(&v.to_string()),
            Err(WeightsError::Config(_))
        ));
    }
}
