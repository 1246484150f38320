"""Measure (and print) the reference's equivariance errors in float64 and float32, and the swap asymmetry.

    python -m biequi_ref.report_equivariance [--config tiny] [--poses 20]
"""
import argparse

import numpy as np
import torch

from .config import CONFIGS
from .synthetic import overlapping_pair, random_pose, transform
from .weights import random_model


def rotation_angle(r: np.ndarray) -> float:
    skew = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / 2
    return float(np.arctan2(np.linalg.norm(skew), (np.trace(r) - 1) / 2))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", choices=sorted(CONFIGS), default="tiny")
    p.add_argument("--poses", type=int, default=20)
    args = p.parse_args(argv)
    ref, src, _ = overlapping_pair(seed=3, n_points=1500)
    for dtype in (torch.float64, torch.float32):
        model = random_model(CONFIGS[args.config](), seed=2).to(dtype)
        base = model.register(ref, src)
        rng = np.random.default_rng(2024)
        worst_r = worst_t = 0.0
        same = 0
        for _ in range(args.poses):
            t1, t2 = random_pose(rng, 5.0), random_pose(rng, 5.0)
            out = model.register(transform(t1, ref), transform(t2, src))
            expected = t1 @ base.transform @ np.linalg.inv(t2)
            worst_r = max(worst_r, rotation_angle(out.transform[:3, :3].T @ expected[:3, :3]))
            worst_t = max(worst_t, float(np.abs(out.transform[:3, 3] - expected[:3, 3]).max()))
            same += np.array_equal(out.ref_indices, base.ref_indices) and np.array_equal(out.src_indices, base.src_indices)
        swapped = model.register(src, ref).transform
        loop = base.transform @ swapped
        print(f"{str(dtype):14s} {args.config}: worst over {args.poses} pose pairs: rotation {worst_r:.2e} rad, "
              f"translation {worst_t:.2e} m, identical correspondences {same}/{args.poses}; "
              f"swap: T(X,Y)·T(Y,X) is {rotation_angle(loop[:3, :3]):.2e} rad and "
              f"{np.linalg.norm(loop[:3, 3]):.2e} m from the identity")


if __name__ == "__main__":
    main()
