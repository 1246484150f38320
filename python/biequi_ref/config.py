"""Model configuration: the JSON object stored in every weight file (docs/MODEL.md §1)."""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import List


@dataclass
class ModelConfig:
    voxel_size: float = 0.025
    num_levels: int = 4
    dense_level: int = 1
    knn: int = 16
    blocks_per_level: int = 2
    scalar_dims: List[int] = field(default_factory=lambda: [32, 64, 96, 128])
    vector_dims: List[int] = field(default_factory=lambda: [8, 16, 24, 32])
    d_model: int = 128
    d_vector: int = 32
    num_heads: int = 4
    num_blocks: int = 3
    geo_dim: int = 64
    sigma_d: float = 0.2
    sigma_a: float = 15.0
    angle_k: int = 3
    gram_dim: int = 64
    num_correspondences: int = 256
    patch_size: int = 64
    sinkhorn_iterations: int = 100
    fine_topk: int = 3
    fine_confidence: float = 0.05
    min_patch_correspondences: int = 3
    acceptance_radius: float = 0.1
    refinement_steps: int = 5
    iterative_refinement: int = 0

    def validate(self) -> "ModelConfig":
        L = self.num_levels
        if L < 2 or len(self.scalar_dims) != L or len(self.vector_dims) != L:
            raise ValueError("scalar_dims and vector_dims need one entry per level (num_levels >= 2)")
        if not 0 <= self.dense_level < L - 1:
            raise ValueError("dense_level must be below the superpoint level")
        if self.d_model % self.num_heads or self.d_vector % self.num_heads:
            raise ValueError("d_model and d_vector must be divisible by num_heads")
        if self.geo_dim % 2:
            raise ValueError("geo_dim must be even")
        if min(self.scalar_dims) < 1 or min(self.vector_dims) < 1:
            raise ValueError("every level needs at least one scalar and one vector channel")
        if self.iterative_refinement != 0:
            raise ValueError("iterative_refinement is reserved and must be 0 in format version 1")
        return self

    @property
    def fine_dim(self) -> int:
        return self.gram_dim + self.scalar_dims[self.dense_level]

    def to_json(self) -> str:
        return json.dumps(dataclasses.asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> "ModelConfig":
        data = json.loads(text)
        names = {f.name for f in dataclasses.fields(cls)}
        missing = names - set(data)
        unknown = set(data) - names
        if missing or unknown:
            raise ValueError(f"config keys: missing {sorted(missing)}, unknown {sorted(unknown)}")
        return cls(**data).validate()


def small() -> ModelConfig:
    return ModelConfig().validate()


def tiny() -> ModelConfig:
    return ModelConfig(knn=8, blocks_per_level=1, scalar_dims=[8, 8, 16, 16], vector_dims=[4, 4, 8, 8],
                       d_model=16, d_vector=8, num_heads=2, num_blocks=1, geo_dim=16, gram_dim=8,
                       num_correspondences=32, patch_size=32, sinkhorn_iterations=20).validate()


def paper() -> ModelConfig:
    return ModelConfig(knn=20, blocks_per_level=3, scalar_dims=[64, 128, 256, 512],
                       vector_dims=[16, 32, 64, 128], d_model=256, d_vector=64, num_heads=4, num_blocks=3,
                       geo_dim=256, gram_dim=128).validate()


CONFIGS = {"small": small, "tiny": tiny, "paper": paper}
