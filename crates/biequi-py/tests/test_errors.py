"""Bad input raises typed exceptions (ValueError subclasses) that say what they got."""

from __future__ import annotations

import numpy as np
import pytest

import biequi


@pytest.fixture(scope="module")
def good(golden):
    return golden["ref.points"]


@pytest.mark.parametrize(
    "bad, needle",
    [
        (np.zeros((5, 2)), "shape (5, 2) dtype float64"),
        (np.zeros(6), "shape (6,) dtype float64"),
        (np.zeros((2, 3, 3)), "shape (2, 3, 3)"),
        (np.zeros((10, 3), dtype=np.int64), "shape (10, 3) dtype int64"),
        (np.zeros((10, 3), dtype=np.float16), "dtype float16"),
        ("not an array", "got"),
    ],
)
def test_wrong_shape_or_dtype(registrar, good, bad, needle):
    with pytest.raises(ValueError, match="must be an \\(N, 3\\) float32 or float64 array") as e:
        registrar.register(bad, good)
    assert isinstance(e.value, biequi.InputError)
    assert needle in str(e.value) and "reference" in str(e.value)
    with pytest.raises(biequi.InputError, match="source"):
        registrar.register(good, bad)


def test_nan_empty_degenerate(registrar, good):
    nan = good.copy()
    nan[17, 1] = np.nan
    with pytest.raises(biequi.InputError, match="non-finite coordinate at point 17"):
        registrar.register(good, nan)
    inf = good.copy()
    inf[3, 0] = np.inf
    with pytest.raises(ValueError, match="reference cloud has a non-finite"):
        registrar.register(inf, good)
    with pytest.raises(biequi.InputError, match="empty"):
        registrar.register(np.zeros((0, 3)), good)
    with pytest.raises(biequi.InputError, match="identical"):
        registrar.register(good, np.ones((100, 3)))
    line = np.outer(np.linspace(0, 5, 500), [1.0, 2.0, 3.0])
    with pytest.raises(biequi.InputError, match="collinear"):
        registrar.register(line, good)


def test_bad_weights_and_options(tmp_path, tiny_path):
    with pytest.raises(FileNotFoundError, match="nope.safetensors"):
        biequi.Registrar(tmp_path / "nope.safetensors")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"definitely not safetensors")
    with pytest.raises(biequi.WeightsError, match="bad.safetensors"):
        biequi.Registrar(bad)
    with pytest.raises(biequi.WeightsError):
        biequi.Registrar(b"\x00" * 16)
    for kw in [dict(voxel_size=0.0), dict(voxel_size=float("nan")), dict(threads=0), dict(acceptance_radius=-1.0), dict(num_correspondences=0)]:
        with pytest.raises(biequi.InputError):
            biequi.Registrar(tiny_path, **kw)
    if biequi.embedded_weights() is None:
        with pytest.raises(biequi.WeightsError, match="no embedded model"):
            biequi.Registrar()
    else:
        biequi.Registrar()


def test_error_hierarchy():
    assert issubclass(biequi.InputError, ValueError) and issubclass(biequi.InputError, biequi.BiequiError)
    assert issubclass(biequi.WeightsError, ValueError)
    assert issubclass(biequi.PointCloudFileError, ValueError)
    assert issubclass(biequi.RegistrationError, RuntimeError)
