"""Write a model to a safetensors weight file: randomly initialised (seeded), from a training checkpoint, or the
mean of several snapshots of one run.

    python -m biequi_ref.export --config small --seed 0 --out model.safetensors
    python -m biequi_ref.export --checkpoint RUN/checkpoint.pt --out models/biequi-small.safetensors
    python -m biequi_ref.export --average RUN/snapshots/step-004500.safetensors RUN/snapshots/step-005000.safetensors \
        --out models/biequi-small.safetensors

    python -m biequi_ref.export --retune models/biequi-small.safetensors num_correspondences=512 --out NEW.safetensors

`--retune` copies a file with new values for config keys that only inference reads (`INFERENCE_KEYS`): every tensor
and every other metadata entry stays as it was, and `retuned` in the metadata lists the values changed.

An average keeps the training record of its last file (so `train --init-weights` continues at that step) and adds
`average_of`: the step of each file averaged.
"""
import argparse
import json

import torch
from safetensors import safe_open
from safetensors.torch import save_file

from .config import CONFIGS, ModelConfig
from .model import BiEquiFormer
from .weights import average_snapshots, random_model, read_metadata, save_model


# Config keys the trainer's losses never read: changing them changes how the engine infers, not what was learned.
INFERENCE_KEYS = ("num_correspondences", "fine_topk", "fine_confidence",
                  "min_patch_correspondences", "acceptance_radius", "refinement_steps")


def retune(src, settings, out):
    """Copy weight file `src` to `out` with the inference config keys of `settings` ("KEY=VALUE") set."""
    with safe_open(str(src), framework="pt") as f:
        meta = dict(f.metadata() or {})
        tensors = {k: f.get_tensor(k) for k in f.keys()}
    config = json.loads(meta["config"])
    changed = json.loads(meta.get("retuned", "{}"))
    for item in settings:
        key, _, value = item.partition("=")
        if key not in INFERENCE_KEYS:
            raise SystemExit(f"--retune {item}: {key!r} is not an inference key ({', '.join(INFERENCE_KEYS)})")
        config[key] = type(config[key])(json.loads(value))
        changed[key] = config[key]
    meta["config"] = ModelConfig.from_json(json.dumps(config)).to_json()
    meta["retuned"] = json.dumps(changed)
    save_file(tensors, str(out), metadata=meta)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", choices=sorted(CONFIGS), default="small")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--checkpoint", help="a trainer checkpoint.pt; its config overrides --config")
    p.add_argument("--average", nargs="+", metavar="SNAPSHOT",
                   help="weight files of one run, in step order, to average; their config overrides --config")
    p.add_argument("--retune", nargs="+", metavar=("WEIGHTS", "KEY=VALUE"),
                   help="a weight file and the inference config values to set in its copy")
    p.add_argument("--name", help="model name stored in the metadata")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    if args.retune:
        retune(args.retune[0], args.retune[1:], args.out)
        print(f"wrote {args.out}: {args.retune[0]} with {' '.join(args.retune[1:])}")
        return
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
