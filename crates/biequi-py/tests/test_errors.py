"""Bad clouds, weights and options raise typed exceptions (ValueError subclasses) that say what they got;
the array layout and dtype matrix is in test_boundary.py."""

from __future__ import annotations

import numpy as np
import pytest

import biequi


@pytest.fixture(scope="module")
def good(golden):
    return golden["ref.points"]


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
    for kw, needle in [
        (dict(voxel_size=0.0), "voxel_size must be positive and finite, got 0"),
        (dict(voxel_size=float("nan")), "voxel_size must be positive"),
        (dict(acceptance_radius=-1.0), "acceptance_radius must be positive"),
        (dict(threads=0), "threads must be at least 1, got 0"),
        (dict(num_correspondences=0), "num_correspondences must be at least 1, got 0"),
        (dict(max_points=-1), "max_points must be at least 0, got -1"),
        (dict(refine_iterations=-2), "refine_iterations must be at least 0, got -2"),
        (dict(verify_hypotheses=-1), "verify_hypotheses must be at least 0"),
        (dict(sinkhorn_iterations=-1), "sinkhorn_iterations must be at least 0"),
        (dict(second_look=1.5), r"second_look must be a confidence in \[0, 1\], got 1.5"),
        (dict(second_look=float("nan")), "second_look must be a confidence"),
    ]:
        with pytest.raises(biequi.InputError, match=needle):
            biequi.Registrar(tiny_path, **kw)
    with pytest.raises(TypeError, match="threads"):
        biequi.Registrar(tiny_path, threads="2")
    with pytest.raises(TypeError, match="voxel_size"):
        biequi.Registrar(tiny_path, voxel_size="small")
    if biequi.embedded_weights() is None:
        with pytest.raises(biequi.WeightsError, match="no embedded model"):
            biequi.Registrar()
    else:
        biequi.Registrar()


def test_error_hierarchy():
    assert issubclass(biequi.InputError, ValueError) and issubclass(biequi.InputError, biequi.BiequiError)
    assert issubclass(biequi.InputTypeError, biequi.InputError) and issubclass(biequi.InputTypeError, TypeError)
    assert issubclass(biequi.WeightsError, ValueError)
    assert issubclass(biequi.PointCloudFileError, ValueError)
    assert issubclass(biequi.RegistrationError, RuntimeError)
