"""Time training steps (forward, backward, Adam) on one pair thinned as the trainer thins it.

    python -m biequi_ref.bench_train [--ref A.ply --src B.ply --t T.txt] [--threads 1] [--steps 5]

Defaults to the shipped example pair (examples/pair). Prints the median seconds per phase as JSON. Run it under
`scripts/train-small`'s allocator to compare: `LD_PRELOAD=/usr/lib/x86_64-linux-gnu/libjemalloc.so.2
MALLOC_CONF=dirty_decay_ms:-1,muzzy_decay_ms:-1 python -m biequi_ref.bench_train`.
"""
import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from .config import CONFIGS
from .data import cap_points, read_ply
from .loss import LossConfig, pair_loss
from .model import BiEquiFormer

EXAMPLE = Path(__file__).resolve().parents[2] / "examples" / "pair"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ref", default=str(EXAMPLE / "ref.ply"))
    p.add_argument("--src", default=str(EXAMPLE / "src.ply"))
    p.add_argument("--t", default=str(EXAMPLE / "T_ref_src.txt"), help="ground-truth T_ref_src (4×4 text)")
    p.add_argument("--config", choices=sorted(CONFIGS), default="small")
    p.add_argument("--spacing", type=float, default=0.0125)
    p.add_argument("--point-limit", type=int, default=6000)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--steps", type=int, default=5)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = BiEquiFormer(CONFIGS[args.config]())
    gx, gy = (model.prepare(cap_points(read_ply(f), args.spacing, args.point_limit)) for f in (args.ref, args.src))
    t_ref_src = torch.from_numpy(np.loadtxt(args.t))
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)
    phases = []
    for step in range(args.steps + 1):          # the first step warms caches and the allocator
        t0 = time.perf_counter()
        total, _, _ = pair_loss(model, gx, gy, t_ref_src, LossConfig(), torch.Generator().manual_seed(step))
        t1 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        total.backward()
        t2 = time.perf_counter()
        opt.step()
        if step:
            phases.append((t1 - t0, t2 - t1, time.perf_counter() - t2))
    med = np.median(np.array(phases), axis=0)
    print(json.dumps({"points": [gx.points.shape[0], gy.points.shape[0]],
                      "superpoints": [gx.superpoints.shape[0], gy.superpoints.shape[0]], "threads": args.threads,
                      "seconds": {"forward": round(med[0], 3), "backward": round(med[1], 3), "adam": round(med[2], 3),
                                  "step": round(float(med.sum()), 3)}}))


if __name__ == "__main__":
    main()
