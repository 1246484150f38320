"""Write a randomly initialised (seeded) model to a safetensors weight file.

    python -m biequi_ref.export --config small --seed 0 --out model.safetensors
"""
import argparse

from .config import CONFIGS
from .weights import random_model, save_model


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", choices=sorted(CONFIGS), default="small")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    model = random_model(CONFIGS[args.config](), args.seed)
    save_model(model, args.out, name=f"{args.config}-random-seed{args.seed}")
    n = sum(t.numel() for t in model.state_dict().values())
    print(f"wrote {args.out}: config {args.config}, {n} parameters")


if __name__ == "__main__":
    main()
