"""Write the golden vectors the Rust engine is checked against, stage by stage (float32, `tiny`).

    python -m biequi_ref.golden [--out tests/golden]

Writes `tiny.safetensors` (random weights, seed 0) and `golden.safetensors` (inputs and every stage's
outputs; names listed in tests/golden/README.md). The pair is made here (synthetic.overlapping_pair), so
nothing outside the repository is read.
"""
import argparse
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file

from .config import tiny
from .synthetic import overlapping_pair
from .weights import load_model, random_model, save_model

PAIR_SEED = 0
POINTS = 2000
MIN_MARGIN = 2e-4   # relative margin of every discrete decision, so float32 rounding cannot flip one


def decision_margin(trace: dict, cfg) -> float:
    """Smallest relative margin of the discrete decisions: the coarse top-K boundary, the fine confidence
    threshold and the fine top-k boundaries of every row and column."""
    fx, fy = trace["ref.coarse_features"].double(), trace["src.coarse_features"].double()
    s = torch.exp(2 * fx @ fy.T - 2)
    s = (s / s.sum(1, keepdim=True)) * (s / s.sum(0, keepdim=True))
    v = torch.sort(s.flatten(), descending=True).values
    k = len(trace["coarse.scores"])
    margins = [float((v[k - 1] - v[k]) / v[k - 1])] if k < len(v) else []
    scores = [torch.exp(lp.double()) for lp in trace["fine.all_log_p"]]
    for c in scores:
        margins.append(float((c - cfg.fine_confidence).abs().min() / cfg.fine_confidence))
        for mat in (c, c.T):
            if mat.shape[1] > cfg.fine_topk:
                top = torch.sort(mat, dim=1, descending=True).values
                gap = (top[:, cfg.fine_topk - 1] - top[:, cfg.fine_topk]) / top[:, cfg.fine_topk - 1]
                margins.append(float(gap.min()))
    return min(margins)


def generate(out: Path) -> dict:
    out.mkdir(parents=True, exist_ok=True)
    weights = out / "tiny.safetensors"
    ref, src, _ = overlapping_pair(PAIR_SEED, POINTS)
    for seed in range(100):       # the first weight seed whose decisions all have a safe margin
        save_model(random_model(tiny(), seed), weights, name=f"golden-tiny-random-seed{seed}")
        model = load_model(weights)                   # exactly what the Rust engine loads
        result = model.register(ref, src, trace=True)
        margin = decision_margin(result.trace, model.config)
        if margin > MIN_MARGIN:
            break
    else:
        raise RuntimeError("no weight seed below 100 gives safe decision margins")
    del result.trace["fine.all_log_p"]
    tensors = {"ref.points": torch.from_numpy(ref), "src.points": torch.from_numpy(src)}
    for name, value in result.trace.items():
        value = value.detach().cpu()
        if value.dtype == torch.int64 or value.dtype == torch.float64:
            tensors[name] = value.contiguous()
        else:
            tensors[name] = value.to(torch.float32).contiguous()
    save_file(tensors, str(out / "golden.safetensors"), metadata={"pair_seed": str(PAIR_SEED),
                                                                  "weight_seed": str(seed),
                                                                  "decision_margin": f"{margin:.3e}"})
    return {"seed": seed, "margin": margin, "correspondences": len(result.scores), "inliers": result.inlier_count,
            "transform": result.transform, "tensors": len(tensors)}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=str(Path(__file__).resolve().parents[2] / "tests" / "golden"))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    info = generate(Path(args.out))
    total = sum(f.stat().st_size for f in Path(args.out).glob("*.safetensors"))
    print(f"weight seed {info['seed']}, smallest relative decision margin {info['margin']:.2e}")
    print(f"wrote {info['tensors']} tensors to {args.out} ({total / 1e6:.2f} MB), "
          f"{info['correspondences']} correspondences, {info['inliers']} inliers")
    print(np.array2string(info["transform"], precision=6))


if __name__ == "__main__":
    main()
