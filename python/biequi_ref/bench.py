"""Time the reference's registration of one pair (no grad), per stage, for comparison with the Rust engine.

    python -m biequi_ref.bench [--weights FILE | --config small] [--ref A.ply --src B.ply] [--threads 2]

Without --ref/--src it uses `synthetic.overlapping_pair(0, 20000, extent=4.0)` (about 3DMatch size).
"""
import argparse
import json
import time

import torch

from .config import CONFIGS
from .data import read_ply
from .synthetic import overlapping_pair
from .weights import load_model, random_model


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights")
    p.add_argument("--config", choices=sorted(CONFIGS), default="small")
    p.add_argument("--ref")
    p.add_argument("--src")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeat", type=int, default=3)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    model = load_model(args.weights) if args.weights else random_model(CONFIGS[args.config](), 0)
    if args.ref:
        ref, src = read_ply(args.ref), read_ply(args.src)
    else:
        ref, src, _ = overlapping_pair(0, 20000, extent=4.0)
    runs = []
    for _ in range(args.repeat):
        with torch.no_grad():
            t0 = time.perf_counter()
            gx, gy = model.prepare(ref), model.prepare(src)
            t1 = time.perf_counter()
            enc_x, _, _ = model.encode(gx)
            enc_y, _, _ = model.encode(gy)
            t2 = time.perf_counter()
            model.coarse_features(enc_x, enc_y, gx, gy)
            t3 = time.perf_counter()
            model.register(ref, src)
            t4 = time.perf_counter()
        runs.append({"geometry": t1 - t0, "backbone": t2 - t1, "transformer": t3 - t2, "end_to_end": t4 - t3})
    best = min(runs, key=lambda r: r["end_to_end"])
    print(json.dumps({"points": [len(ref), len(src)], "levels_ref": [len(i) for i in gx.level_indices],
                      "threads": args.threads, "seconds": {k: round(v, 4) for k, v in best.items()}}))

if __name__ == "__main__":
    main()
