"""Bad input gets a clear error, never a crash deep inside the model."""
import numpy as np
import pytest

from biequi_ref import config
from biequi_ref.geometry import GeometryError
from biequi_ref.synthetic import overlapping_pair
from biequi_ref.weights import random_model


@pytest.fixture(scope="module")
def model():
    return random_model(config.tiny(), seed=0)


@pytest.fixture(scope="module")
def pair():
    ref, src, _ = overlapping_pair(seed=4, n_points=1200)
    return ref, src


@pytest.mark.parametrize("bad,message", [
    (np.zeros((0, 3)), "empty"),
    (np.zeros((10, 2)), r"\(N, 3\)"),
    (np.ones((500, 3)), "collinear"),
    (np.c_[np.linspace(0, 3.0, 1000), np.zeros(1000), np.zeros(1000)], "collinear"),
    (np.random.default_rng(0).uniform(-0.15, 0.15, (400, 3)), "superpoints"),
])
def test_unusable_clouds(model, pair, bad, message):
    with pytest.raises(GeometryError, match=message):
        model.register(bad, pair[1])
    with pytest.raises(GeometryError, match=message):
        model.register(pair[0], bad)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_point_is_named(model, pair, value):
    ref = pair[0].copy()
    ref[17, 1] = value
    with pytest.raises(GeometryError, match="reference: point 17 is not finite"):
        model.register(ref, pair[1])


def test_far_from_origin_is_exact(model, pair):
    """Clouds around 1e7 m register exactly as at the origin (the pipeline centres each cloud in float64)."""
    ref, src = pair
    base = model.register(ref, src)
    offset = np.array([1e7, -2e7, 5e6])
    far = model.register(ref + offset, src - offset)
    assert np.array_equal(far.ref_indices, base.ref_indices)
    # Compare where the transforms put the source points: the translation itself carries rotation rounding
    # (~1e-7 rad in float32 features) times the 1e7 m offset.
    near_aligned = src @ base.transform[:3, :3].T + base.transform[:3, 3] + offset
    far_aligned = (src - offset) @ far.transform[:3, :3].T + far.transform[:3, 3]
    assert np.abs(far_aligned - near_aligned).max() < 1e-4
