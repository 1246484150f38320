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
