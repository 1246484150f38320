"""PyTorch reference implementation of the biequi model (see docs/MODEL.md).

The reference is the executable definition of the network: it trains the weights, exports them to
safetensors, and writes the golden vectors the Rust engine is checked against.
"""
from .config import ModelConfig, CONFIGS
from .model import BiEquiFormer, Registration
from .weights import save_model, load_model, WeightsError

__all__ = ["ModelConfig", "CONFIGS", "BiEquiFormer", "Registration", "save_model", "load_model", "WeightsError"]
