"""Write a model to a safetensors weight file: randomly initialised (seeded), from a training checkpoint, or the
mean of several snapshots of one run.

    python -m biequi_ref.export --config small --seed 0 --out model.safetensors
    python -m biequi_ref.export --checkpoint RUN/checkpoint.pt --out models/biequi-small.safetensors
    python -m biequi_ref.export --average RUN/snapshots/step-004500.safetensors RUN/snapshots/step-005000.safetensors \
        --out models/biequi-small.safetensors

An average keeps the training record of its last file (so `train --init-weights` continues at that step) and adds
`average_of`: the step of each file averaged.
"""
import argparse
import json

import torch

from .config import CONFIGS, ModelConfig
from .model import BiEquiFormer
from .weights import average_snapshots, random_model, read_metadata, save_model


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", choices=sorted(CONFIGS), default="small")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint", help="a trainer checkpoint.pt; its config overrides --config")
    p.add_argument("--average", nargs="+", metavar="SNAPSHOT",
                   help="weight files of one run, in step order, to average; their config overrides --config")
    p.add_argument("--name", help="model name stored in the metadata")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if args.average:
        model = average_snapshots(args.average)
        metas = [read_metadata(f) for f in args.average]
        records = [json.loads(m.get("training") or "{}") for m in metas]
        training = json.dumps({**records[-1], "average_of": [r.get("step") for r in records]})
        save_model(model, args.out, name=args.name or metas[-1].get("name"), training=training)
    elif args.checkpoint:
        ckpt = torch.load(args.checkpoint, map_location="cpu", weights_only=False)
        model = BiEquiFormer(ModelConfig.from_json(ckpt["config"]))
        model.load_state_dict(ckpt["model"])
        training = json.dumps({"state": ckpt["state"], "args": ckpt["args"]})
        save_model(model, args.out, name=args.name or "biequi-small", training=training)
    else:
        model = random_model(CONFIGS[args.config](), args.seed)
        save_model(model, args.out, name=args.name or f"{args.config}-random-seed{args.seed}")
    n = sum(t.numel() for t in model.state_dict().values())
    print(f"wrote {args.out}: {n} parameters")


if __name__ == "__main__":
    main()
