"""The training loss needs no rotation augmentation: it is unchanged when either cloud moves rigidly."""
import numpy as np
import pytest
import torch

from biequi_ref import config
from biequi_ref.loss import LossConfig, pair_loss, patch_overlap
from biequi_ref.synthetic import overlapping_pair, random_pose, transform
from biequi_ref.weights import random_model


@pytest.fixture(scope="module")
def setup():
    model = random_model(config.tiny(), seed=3).double()
    ref, src, t = overlapping_pair(seed=6, n_points=1500)
    return model, ref, src, t


def loss_of(model, ref, src, t):
    gx, gy = model.prepare(ref), model.prepare(src)
    total, coarse, fine = pair_loss(model, gx, gy, torch.from_numpy(t), LossConfig(),
                                    torch.Generator().manual_seed(0))
    return total.item(), coarse.item(), fine.item()


def test_loss_is_invariant_to_either_pose(setup):
    model, ref, src, t = setup
    base = loss_of(model, ref, src, t)
    assert base[1] > 0 and base[2] > 0, "both terms must be active on an overlapping pair"
    rng = np.random.default_rng(1)
    for _ in range(3):
        t1, t2 = random_pose(rng, 3.0), random_pose(rng, 3.0)
        moved = loss_of(model, transform(t1, ref), transform(t2, src), t1 @ t @ np.linalg.inv(t2))
        assert np.allclose(moved, base, rtol=1e-9, atol=1e-12), (moved, base)


def test_loss_has_gradients_for_every_learned_stage(setup):
    model, ref, src, t = setup
    model.zero_grad()
    gx, gy = model.prepare(ref), model.prepare(src)
    total, _, _ = pair_loss(model, gx, gy, torch.from_numpy(t))
    total.backward()
    for name in ["backbone.levels.0.down.sca_ctr.weight", "transformer.blocks.0.pair_attn.kv.weight",
                 "transformer.blocks.0.self_attn.geo_proj.weight", "fine.gram.weight", "fine.dustbin"]:
        grad = dict(model.named_parameters())[name].grad
        assert grad is not None and grad.abs().sum() > 0, name


def test_patch_overlap_is_high_for_true_neighbours(setup):
    model, ref, src, t = setup
    gx, gy = model.prepare(ref), model.prepare(src)
    ov = patch_overlap(gx, gy, torch.from_numpy(t), model.config.dense_level, 0.05)
    assert ov.shape == (gx.superpoints.shape[0], gy.superpoints.shape[0])
    assert 0 <= ov.min() and ov.max() <= 1
    # The best partner of a patch in the shared region overlaps strongly.
    assert (ov.max(1).values > 0.5).sum() >= 5
