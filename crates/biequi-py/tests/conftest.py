"""Shared fixtures: the golden pair and tiny random model of tests/golden (read without torch)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[3]
GOLDEN = ROOT / "tests" / "golden"
DATA = ROOT.parent / "shared" / "data"

_DTYPES = {"F64": "<f8", "F32": "<f4", "I64": "<i8", "I32": "<i4"}


def read_safetensors(path: Path) -> dict:
    b = path.read_bytes()
    (n,) = struct.unpack("<Q", b[:8])
    header = json.loads(b[8 : 8 + n])
    out = {}
    for k, v in header.items():
        if k == "__metadata__":
            continue
        s, e = v["data_offsets"]
        out[k] = np.frombuffer(b[8 + n + s : 8 + n + e], dtype=_DTYPES[v["dtype"]]).reshape(v["shape"])
    return out


def rigid(seed: int, scale: float = 3.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    t = np.eye(4)
    t[:3, :3] = q
    t[:3, 3] = rng.normal(size=3) * scale
    return t


def apply(t: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ t[:3, :3].T + t[:3, 3]


def moved_pairs(golden: dict, n: int) -> list:
    """The golden pair under n different pairs of rigid motions: n inputs with n different answers."""
    x, y = golden["ref.points"], golden["src.points"]
    return [(apply(rigid(2 * i + 1), x), apply(rigid(2 * i + 2), y)) for i in range(n)]


def assert_same_result(got, want) -> None:
    """Bitwise-equal registrations (every array, not only the transform)."""
    np.testing.assert_array_equal(got.transform, want.transform)
    np.testing.assert_array_equal(got.correspondences, want.correspondences)
    np.testing.assert_array_equal(got.scores, want.scores)
    np.testing.assert_array_equal(got.inliers, want.inliers)
    assert got.inlier_ratio == want.inlier_ratio and got.num_superpoints == want.num_superpoints


@pytest.fixture(scope="session")
def golden() -> dict:
    return read_safetensors(GOLDEN / "golden.safetensors")


@pytest.fixture(scope="session")
def tiny_path() -> Path:
    return GOLDEN / "tiny.safetensors"


@pytest.fixture(scope="session")
def registrar(tiny_path):
    import biequi

    # The model alone, as the golden vectors were made: no input thinning, no ICP refinement.
    return biequi.Registrar(tiny_path, threads=2, max_points=0, refine_iterations=0)
