"""The committed golden vectors are what the reference computes today (guards against silent drift)."""
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file

from biequi_ref.weights import load_model

GOLDEN = Path(__file__).resolve().parents[2] / "tests" / "golden"


def test_reference_reproduces_golden_vectors():
    stored = load_file(str(GOLDEN / "golden.safetensors"))
    model = load_model(GOLDEN / "tiny.safetensors")
    result = model.register(stored["ref.points"].numpy(), stored["src.points"].numpy(), trace=True)
    trace = {k: v for k, v in result.trace.items() if k != "fine.all_log_p"}
    assert set(trace) | {"ref.points", "src.points"} == set(stored)
    for name, value in trace.items():
        want = stored[name]
        got = value.detach().cpu()
        if want.dtype == torch.int64:
            assert torch.equal(got, want), name
        else:
            err = (got.double() - want.double()).abs().max().item()
            assert err < 1e-5, f"{name}: max abs difference {err:.2e}"
    assert np.abs(result.transform - stored["transform"].numpy()).max() < 1e-6
