"""Write a model to a safetensors weight file: randomly initialised (seeded), or from a training checkpoint.

    python -m biequi_ref.export --config small --seed 0 --out model.safetensors
    python -m biequi_ref.export --checkpoint RUN/checkpoint.pt --out models/biequi-small.safetensors
"""
import json

import torch

from .config import ModelConfig
from .model import BiEquiFormer
import argparse

from .config import CONFIGS
from .weights import random_model, save_model


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", choices=sorted(CONFIGS), default="small")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint", help="a trainer checkpoint.pt; its config overrides --config")
    p.add_argument("--name", help="model name stored in the metadata")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if args.checkpoint:
        ckpt = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
        model = BiEquiFormer(ModelConfig.from_json(ckpt["config"]))
        model.load_state_dict(ckpt["model"])
        training = json.dumps({"state": ckpt["state"], "args": ckpt["args"]})
        save_model(model, args.out, name=args.name or "biequi-small", training=training)
    else:
        model = random_model(CONFIGS[args.config](), args.seed)
        save_model(model, args.out, name=args.name or f"{args.config}-random-seed{args.seed}")
    n = sum(t.numel() for t in model.state_dict().values())
    print(f"wrote {args.out}: config {args.config}, {n} parameters")


if __name__ == "__main__":
    main()
