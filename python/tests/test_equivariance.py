"""Equivariance of every layer (float64, 1e-10) and bi-equivariance of the whole registration (1e-8)."""
import numpy as np
import pytest
import torch

from biequi_ref import config, geometry
from biequi_ref.layers import HybridConv, HybridFFN, HybridUnary
from biequi_ref.synthetic import overlapping_pair, random_pose, transform
from biequi_ref.transformer import CrossAttention, GeometricEmbedding, PairAttention, SelfAttention
from biequi_ref.weights import random_model

LAYER_TOL = 1e-10


@pytest.fixture(autouse=True, scope="module")
def float64_default():
    previous = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_default_dtype(previous)


def rot(seed):
    rng = np.random.default_rng(seed)
    return torch.from_numpy(random_pose(rng)[:3, :3])


def rand_feats(n, cs, cv, seed):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, cs, generator=g), torch.randn(n, cv, 3, generator=g)


def rotate_v(v, r):
    return v @ r.T


@pytest.fixture(scope="module")
def geom_pair():
    ref, src, _ = overlapping_pair(seed=3, n_points=1500)
    return ref, src


def assert_close(a, b, tol, what):
    err = (a - b).abs().max().item()
    assert err < tol, f"{what}: max abs error {err:.3e} >= {tol:.0e}"


@pytest.mark.parametrize("seed", range(3))
def test_hybrid_conv_equivariant(seed):
    torch.manual_seed(seed)
    layer = HybridConv(6, 4, 8, 5, residual=False).double()
    pts = torch.randn(60, 3, dtype=torch.float64)
    s, v = rand_feats(60, 6, 4, seed)
    nbr = geometry.knn(pts, pts, 7)
    r, t = rot(seed), torch.randn(3, dtype=torch.float64)
    out = layer(s, v, s, v, (pts[nbr] - pts[:, None]) / 0.1, nbr)
    pts2 = pts @ r.T + t
    out2 = layer(s, rotate_v(v, r), s, rotate_v(v, r), (pts2[nbr] - pts2[:, None]) / 0.1, nbr)
    assert_close(out2[0], out[0], LAYER_TOL, "HybridConv scalars")
    assert_close(out2[1], rotate_v(out[1], r), LAYER_TOL, "HybridConv vectors")


def test_hybrid_conv_stem_translation_and_rotation():
    layer = HybridConv(1, 0, 8, 4, residual=False).double()
    pts = torch.randn(80, 3, dtype=torch.float64)
    nbr = geometry.knn(pts, pts, 9)
    ones = torch.ones(80, 1, dtype=torch.float64)
    r, t = rot(7), torch.tensor([1e3, -2e3, 5e2])
    out = layer(ones, None, ones, None, (pts[nbr] - pts[:, None]) / 0.05, nbr)
    pts2 = pts @ r.T + t
    out2 = layer(ones, None, ones, None, (pts2[nbr] - pts2[:, None]) / 0.05, nbr)
    assert_close(out2[0], out[0], 1e-9, "stem scalars")   # 1e3 offsets cost a few ulps in the differences
    assert_close(out2[1], rotate_v(out[1], r), 1e-9, "stem vectors")


@pytest.mark.parametrize("module", ["unary", "ffn"])
def test_pointwise_layers_equivariant(module):
    torch.manual_seed(1)
    layer = (HybridUnary(6, 5, 7, 3) if module == "unary" else HybridFFN(6, 5)).double()
    s, v = rand_feats(30, 6, 5, 1)
    r = rot(2)
    a = layer(s, v)
    b = layer(s, rotate_v(v, r))
    assert_close(b[0], a[0], LAYER_TOL, f"{module} scalars")
    assert_close(b[1], rotate_v(a[1], r), LAYER_TOL, f"{module} vectors")


def test_attention_layers_equivariant():
    cfg = config.tiny()
    torch.manual_seed(4)
    emb, self_attn, cross, pair = (m.double() for m in (GeometricEmbedding(cfg), SelfAttention(cfg),
                                                         CrossAttention(cfg), PairAttention(cfg)))
    px, py = torch.randn(25, 3), torch.randn(19, 3)
    sx, vx = rand_feats(25, cfg.d_model, cfg.d_vector, 5)
    sy, vy = rand_feats(19, cfg.d_model, cfg.d_vector, 6)
    rx, ry, tx = rot(8), rot(9), torch.randn(3)
    geo = emb(px, torch.float64)
    geo2 = emb(px @ rx.T + tx, torch.float64)
    assert_close(geo2, geo, LAYER_TOL, "geometric embedding")
    a = self_attn(sx, vx, geo)
    b = self_attn(sx, rotate_v(vx, rx), geo2)
    assert_close(b[0], a[0], LAYER_TOL, "self-attention scalars")
    assert_close(b[1], rotate_v(a[1], rx), LAYER_TOL, "self-attention vectors")
    s_c, assign = cross(sx, sy)
    p1 = pair(s_c, vx, sy, vy, assign)
    p2 = pair(s_c, rotate_v(vx, rx), sy, rotate_v(vy, ry), assign)
    assert_close(p2[0], p1[0], LAYER_TOL, "pair-attention scalars (invariant to both poses)")
    assert_close(p2[1], rotate_v(p1[1], rx), LAYER_TOL, "pair-attention vectors (rotate with X only)")


def test_backbone_features_equivariant(geom_pair):
    model = random_model(config.tiny(), seed=1).double()
    ref, _ = geom_pair
    pose = random_pose(np.random.default_rng(11))
    g1, g2 = model.prepare(ref), model.prepare(transform(pose, ref))
    for a, b in zip(g1.level_indices, g2.level_indices):
        assert torch.equal(a, b), "kept indices changed under a rigid motion"
    enc1, dense1, fine1 = model.encode(g1)
    enc2, dense2, fine2 = model.encode(g2)
    r = torch.from_numpy(pose[:3, :3])
    for level, ((s1, v1), (s2, v2)) in enumerate(zip(enc1, enc2)):
        assert_close(s2, s1, LAYER_TOL, f"level {level} scalars")
        assert_close(v2, rotate_v(v1, r), LAYER_TOL, f"level {level} vectors")
    assert_close(fine2, fine1, LAYER_TOL, "fine features")


def rotation_error(a, b):
    """Angle of R_aᵀR_b in radians, from its skew part (arccos of the trace is blind below ~1e-8)."""
    d = a[:3, :3].T @ b[:3, :3]
    skew = np.array([d[2, 1] - d[1, 2], d[0, 2] - d[2, 0], d[1, 0] - d[0, 1]]) / 2
    return float(np.arctan2(np.linalg.norm(skew), (np.trace(d) - 1) / 2))


@pytest.fixture(scope="module")
def f64_model():
    return random_model(config.tiny(), seed=2).double()


def test_registration_bi_equivariant(f64_model, geom_pair):
    ref, src = geom_pair
    base = f64_model.register(ref, src)
    assert len(base.scores) >= 3
    rng = np.random.default_rng(2024)
    worst_r = worst_t = 0.0
    for _ in range(20):
        t1, t2 = random_pose(rng, 5.0), random_pose(rng, 5.0)
        out = f64_model.register(transform(t1, ref), transform(t2, src))
        expected = t1 @ base.transform @ np.linalg.inv(t2)
        assert np.array_equal(out.ref_indices, base.ref_indices)
        assert np.array_equal(out.src_indices, base.src_indices)
        worst_r = max(worst_r, rotation_error(out.transform, expected))
        worst_t = max(worst_t, float(np.abs(out.transform[:3, 3] - expected[:3, 3]).max()))
    print(f"worst deviation over 20 pose pairs: rotation {worst_r:.2e} rad, translation {worst_t:.2e} m")
    assert worst_r < 1e-8 and worst_t < 1e-8


@pytest.mark.xfail(strict=True, reason="distances within one tie-key quantum (0.4 % of d², docs/MODEL.md §0) tie and "
                   "go by index, so a permutation reorders them: traded for float32 pose robustness")
def test_registration_permutation_invariant(f64_model, geom_pair):
    ref, src = geom_pair
    base = f64_model.register(ref, src)
    rng = np.random.default_rng(5)
    pr, ps = rng.permutation(len(ref)), rng.permutation(len(src))
    out = f64_model.register(ref[pr], src[ps])
    assert np.array_equal(pr[out.ref_indices], base.ref_indices)
    assert np.array_equal(ps[out.src_indices], base.src_indices)
    assert np.abs(out.transform - base.transform).max() < 1e-10
