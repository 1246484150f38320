"""PyTorch reference implementation of the biequi model (see docs/MODEL.md).

The reference is the executable definition of the network: it trains the weights, exports them to
safetensors, and writes the golden vectors the Rust engine is checked against.

The exports below load torch on first use, so the torch-free modules (`data`, `metrics`, `baseline_fpfh`,
`bench_peers`) import in an environment without it.
"""
import importlib

_EXPORTS = {"ModelConfig": "config", "CONFIGS": "config", "BiEquiFormer": "model", "Registration": "model",
            "save_model": "weights", "load_model": "weights", "WeightsError": "weights"}

__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
