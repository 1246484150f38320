"""The weight file: safetensors (float32) whose `__metadata__` fully determines the model (docs/MODEL.md §10)."""
from __future__ import annotations

from pathlib import Path
from typing import Dict, Optional

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import save_file

from .config import ModelConfig
from .model import BiEquiFormer

FORMAT_VERSION = "1"
ARCHITECTURE = "biequiformer"


class WeightsError(ValueError):
    """A weight file that does not describe a valid model; the message names the offending field or tensor."""


def save_model(model: BiEquiFormer, path, name: Optional[str] = None, training: Optional[str] = None) -> None:
    tensors = {k: v.detach().to(torch.float32).cpu().contiguous() for k, v in model.state_dict().items()}
    meta = {"format_version": FORMAT_VERSION, "architecture": ARCHITECTURE, "config": model.config.to_json()}
    if name:
        meta["name"] = name
    if training:
        meta["training"] = training
    save_file(tensors, str(path), metadata=meta)


def read_metadata(path) -> Dict[str, str]:
    try:
        with safe_open(str(path), framework="pt") as f:
            return dict(f.metadata() or {})
    except (SafetensorError, OSError) as e:
        raise WeightsError(f"{path}: not a readable safetensors file ({e})") from e


def load_model(path, dtype: torch.dtype = torch.float32, device: str = "cpu") -> BiEquiFormer:
    path = Path(path)
    meta = read_metadata(path)
    if meta.get("format_version") != FORMAT_VERSION:
        raise WeightsError(f"{path}: format_version {meta.get('format_version')!r}, expected {FORMAT_VERSION!r}")
    if meta.get("architecture") != ARCHITECTURE:
        raise WeightsError(f"{path}: architecture {meta.get('architecture')!r}, expected {ARCHITECTURE!r}")
    if "config" not in meta:
        raise WeightsError(f"{path}: no config in the metadata")
    try:
        config = ModelConfig.from_json(meta["config"])
    except (ValueError, TypeError) as e:
        raise WeightsError(f"{path}: invalid config ({e})") from e
    model = BiEquiFormer(config)
    expected = model.state_dict()
    state = {}
    with safe_open(str(path), framework="pt") as f:
        names = set(f.keys())
        for key, ref in expected.items():
            if key not in names:
                raise WeightsError(f"{path}: missing tensor {key} (expected shape {tuple(ref.shape)})")
            t = f.get_tensor(key)
            if t.dtype != torch.float32:
                raise WeightsError(f"{path}: tensor {key} has dtype {t.dtype}, expected float32")
            if tuple(t.shape) != tuple(ref.shape):
                raise WeightsError(f"{path}: tensor {key} has shape {tuple(t.shape)}, expected {tuple(ref.shape)}")
            state[key] = t
    unused = sorted(names - set(expected))
    if unused:
        raise WeightsError(f"{path}: tensors the model never uses: {', '.join(unused)}")
    model.load_state_dict(state)
    return model.to(dtype=dtype, device=device).eval()


def average_snapshots(paths) -> BiEquiFormer:
    """The element-wise mean of several weight files of one config (snapshots of one run, in step order).

    Averaging snapshots of one trajectory (Polyak / SWA) smooths the step-to-step noise of batch-size-1 training;
    any weights give a bi-equivariant model, so the mean does too. Files of different configs are an error.
    """
    paths = list(paths)
    if not paths:
        raise WeightsError("no weight files to average")
    models = [load_model(p) for p in paths]
    for p, m in zip(paths[1:], models[1:]):
        if m.config != models[0].config:
            raise WeightsError(f"{p}: its config differs from {paths[0]}'s; only snapshots of one run average")
    states = [m.state_dict() for m in models]
    mean = {k: torch.stack([s[k] for s in states]).mean(0) for k in states[0]}
    models[0].load_state_dict(mean)
    return models[0]


def random_model(config: ModelConfig, seed: int = 0) -> BiEquiFormer:
    """A randomly initialised model; the seed fixes every weight."""
    gen_state = torch.random.get_rng_state()
    torch.manual_seed(seed)
    try:
        model = BiEquiFormer(config)
        with torch.no_grad():
            # Random, not default, affine parameters so that tests exercise every weight.
            for name, p in model.named_parameters():
                if name.endswith("norm_s.weight") or name.endswith("norm_v.weight") or name.endswith("phi_norm.weight"):
                    p.uniform_(0.5, 1.5)
                elif name.endswith("norm_s.bias") or name.endswith("phi_norm.bias"):
                    p.uniform_(-0.2, 0.2)
    finally:
        torch.random.set_rng_state(gen_state)
    return model.eval()
