"""Train a model on a dataset in the 3DMatch layout; resumable, one pair per step (batch size 1).

    python -m biequi_ref.train --data DIR --val-data DIR --run ~/.cache/biequi/runs/small \
        --config small --epochs 40 [--device cuda] [--threads 2]

State lives in the run directory (outside the repository): `checkpoint.pt` (model, optimiser, schedule, position
in the epoch, RNG state; written atomically every `--checkpoint-every` steps and at every epoch end),
`metrics.jsonl` (one line per step and per validation) and `best.safetensors` (the best validation recall so far).
Re-running the same command resumes exactly where it stopped. No rotation augmentation: the model is
bi-equivariant, so the loss does not depend on the poses (tests/test_loss.py).
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
import torch

from .config import CONFIGS, ModelConfig
from .data import FragmentCache, list_pairs
from .geometry import GeometryError
from .loss import LossConfig, pair_loss
from .metrics import registration_errors
from .model import BiEquiFormer
from .weights import load_model, read_metadata, save_model


def progress(iterable, total, desc):
    try:
        from tqdm import tqdm
        return tqdm(iterable, total=total, desc=desc, dynamic_ncols=True, file=sys.stderr)
    except ImportError:
        return iterable


def atomic_save(obj, path: Path):
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def validate(model: BiEquiFormer, pairs, cache: FragmentCache) -> dict:
    model.eval()
    ok, rre, rte, n = 0, [], [], 0
    for pair in pairs:
        ref, src = cache.get(pair.scene, pair.ref_id), cache.get(pair.scene, pair.src_id)
        try:
            est = model.register(ref, src).transform
        except GeometryError:
            est = np.eye(4)
        err = registration_errors(est, pair.t_ref_src, src)
        n += 1
        if err["rmse"] < 0.2:
            ok += 1
            rre.append(err["rre_deg"])
            rte.append(err["rte_m"])
    model.train()
    return {"val_rr": ok / max(n, 1), "val_pairs": n,
            "val_rre_deg": float(np.mean(rre)) if rre else None, "val_rte_m": float(np.mean(rte)) if rte else None}


def continue_from_snapshot(model: BiEquiFormer, path, epoch_pairs: int) -> dict:
    """Load a snapshot's weights into `model`; the training state its metadata records (epoch, step, wall time).

    The position in the epoch is the step count past the epoch's start: a snapshot is written mid-epoch and a step
    is skipped only for a degenerate fragment, which the generator's data do not contain.
    """
    training = json.loads(read_metadata(path).get("training") or "{}")
    if "step" not in training or "epoch" not in training:
        raise SystemExit(f"{path}: no training step and epoch in its metadata; not a trainer snapshot")
    snapshot = load_model(path)
    if snapshot.config != model.config:
        raise SystemExit(f"{path}: its model config differs from the run's --config")
    model.load_state_dict(snapshot.state_dict())
    epoch, step = int(training["epoch"]), int(training["step"])
    position = min(max(step - epoch * epoch_pairs, 0), epoch_pairs)
    if position == epoch_pairs:  # written at the epoch's end
        epoch, position = epoch + 1, 0
    return {"epoch": epoch, "step": step, "position": position, "wall_s": float(training.get("wall_s", 0.0))}


def repeat_low_overlap(pairs, repeats: int):
    """The training pairs with each 3DLoMatch pair listed `repeats` times: more low-overlap steps per epoch."""
    if repeats < 1:
        raise SystemExit("--lomatch-repeats must be at least 1")
    return pairs + [p for p in pairs if p.benchmark == "3DLoMatch"] * (repeats - 1)


def extra_dataset(spec: str):
    """`ROOT` or `ROOT:REPEATS` of --extra-data: the root and how often each of its pairs appears per epoch."""
    root, _, repeats = spec.rpartition(":") if ":" in spec else (spec, "", "1")
    if not repeats.isdigit() or int(repeats) < 1:
        raise SystemExit(f"--extra-data {spec}: REPEATS must be a positive integer")
    return Path(root).expanduser(), int(repeats)


def drop_unconstrained(pairs, tables, minimum: float):
    """The training pairs without those whose ground-truth overlap leaves a motion free: e₁ (the smallest
    eigenvalue of `biequi_ref.metrics.overlap_constraint`, read from `scripts/overlap-constraint --all-pairs
    --tsv` tables) below `minimum`. On a bare wall no feature can tell the matching patch from its neighbours, so
    such a pair's losses ask the features for the impossible. Every pair must have a row."""
    e1 = {}
    for path in tables:
        with open(path) as f:
            for row in csv.DictReader(f, delimiter="\t"):
                e1[(row["scene"], int(row["i"]), int(row["j"]))] = float(row["e1"])
    keys = [(q.scene, q.ref_id, q.src_id) for q in pairs]
    missing = [k for k in keys if k not in e1]
    if missing:
        scene, i, j = missing[0]
        raise SystemExit(f"--constraint-tables have no row for {scene} {i}-{j} "
                         f"({len(missing)} pairs without one; write them with scripts/overlap-constraint --all-pairs)")
    return [q for q, k in zip(pairs, keys) if e1[k] >= minimum]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="training dataset root (3DMatch layout)")
    p.add_argument("--extra-data", nargs="+", default=[], metavar="ROOT[:REPEATS]",
                   help="more training roots mixed in (e.g. real fragments of biequi_ref.tum), each pair listed "
                        "REPEATS times per epoch (default 1); their scene names must differ from --data's")
    p.add_argument("--val-data", help="validation dataset root (3DMatch layout)")
    p.add_argument("--val-pairs", type=int, default=24, help="validation pairs evaluated each epoch")
    p.add_argument("--val-every", type=int, default=0,
                   help="also validate and export every N steps (0: at the end of each epoch only)")
    p.add_argument("--val-point-limit", type=int, default=20000, help="cap per validation cloud (3DMatch size)")
    p.add_argument("--run", required=True, help="run directory for checkpoints and logs (outside the repo)")
    p.add_argument("--config", choices=sorted(CONFIGS), default="small")
    p.add_argument("--epochs", type=int, default=40)
    p.add_argument("--lr", type=float, default=1e-4)
    p.add_argument("--lr-decay", type=float, default=0.95, help="per-epoch multiplicative decay")
    p.add_argument("--weight-decay", type=float, default=1e-6)
    p.add_argument("--spacing", type=float, default=0.0125,
                   help="thin every cloud (train and validation) by radius subsampling at this spacing, metres "
                        "(0.0125: the spacing of preprocessed 3DMatch fragments)")
    p.add_argument("--point-limit", type=int, default=6000,
                   help="cap per training cloud: thin further at growing radii (equivariant) until below")
    p.add_argument("--fragment-cache",
                   help="directory that keeps the thinned training fragments, one subdirectory per spacing and point "
                        "limit (default: the run directory); runs on the same --data can share one")
    p.add_argument("--max-pairs", type=int, default=0, help="use only the first N training pairs (0: all)")
    p.add_argument("--lomatch-repeats", type=int, default=1,
                   help="times each 3DLoMatch pair appears per epoch (default 1: every pair once)")
    p.add_argument("--constraint-tables", nargs="+", default=[], metavar="TSV",
                   help="leave out the training pairs whose overlap constraint e1 in these tables "
                        "(scripts/overlap-constraint --all-pairs --tsv, one per benchmark) is below --min-constraint")
    p.add_argument("--min-constraint", type=float, default=0.005,
                   help="the e1 below which --constraint-tables drop a pair (a noisy bare wall gives about 0.003)")
    p.add_argument("--checkpoint-every", type=int, default=100)
    p.add_argument("--stop-after", type=int, default=0,
                   help="checkpoint and exit after this many steps in this invocation (0: run to the end)")
    p.add_argument("--stop-at", type=int, default=0,
                   help="checkpoint and exit when the run reaches this step (0: run to the end); a rerun of the same "
                        "command resumes and stops at the same step, so a run can be built in legs")
    p.add_argument("--stop-seconds", type=float, default=0,
                   help="checkpoint, export a snapshot and exit once this invocation has run this long (0: no limit); "
                        "for a training burst on a lent machine (scripts/gpu-burst)")
    p.add_argument("--seed", type=int, default=7351)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--device", default="cpu")
    p.add_argument("--init-weights",
                   help="start a new run (no checkpoint.pt yet) from one of this trainer's snapshots: its weights, "
                        "and the epoch and step its metadata records; the optimiser's moments start from zero. "
                        "For continuing a run whose state was lost.")
    args = p.parse_args(argv)

    torch.set_num_threads(args.threads)
    run = Path(args.run).expanduser()
    run.mkdir(parents=True, exist_ok=True)
    config: ModelConfig = CONFIGS[args.config]()
    device = torch.device(args.device)
    pairs = list_pairs(args.data)
    if args.max_pairs:
        pairs = pairs[:args.max_pairs]
    if args.constraint_tables:
        listed = len(pairs)
        pairs = drop_unconstrained(pairs, args.constraint_tables, args.min_constraint)
        print(f"left out {listed - len(pairs)} of {listed} pairs with e1 < {args.min_constraint:g}", file=sys.stderr)
    extras = [extra_dataset(spec) for spec in args.extra_data]
    for root, repeats in extras:
        extra = list_pairs(root)
        if not extra:
            raise SystemExit(f"no pairs under {root}/benchmarks")
        pairs += extra * repeats
    pairs = repeat_low_overlap(pairs, args.lomatch_repeats)
    if not pairs:
        raise SystemExit(f"no pairs under {args.data}/benchmarks")
    val_pairs = list_pairs(args.val_data)[:args.val_pairs] if args.val_data else []
    # Thinned fragments are cached on disk under a name that records how they were thinned.
    fragment_cache = Path(args.fragment_cache).expanduser() if args.fragment_cache else run
    thinned = f"fragments-{args.spacing:g}-{args.point_limit}"
    main_cache = FragmentCache(args.data, args.spacing, args.point_limit, fragment_cache / thinned)
    caches = {}  # scene -> the cache of the root that holds it
    for root, _ in extras:
        extra_cache = FragmentCache(root, args.spacing, args.point_limit, run / f"extra-{root.name}" / thinned)
        for scene in sorted({q.scene for q in list_pairs(root)}):
            if (Path(args.data) / "fragments" / scene).exists() or scene in caches:
                raise SystemExit(f"--extra-data {root}: scene {scene} is also in another training root")
            caches[scene] = extra_cache
    val_cache = (FragmentCache(args.val_data, args.spacing, args.val_point_limit,
                               run / f"val_fragments-{args.spacing:g}-{args.val_point_limit}")
                 if args.val_data else None)

    torch.manual_seed(args.seed)
    model = BiEquiFormer(config).to(device)
    opt = torch.optim.Adam(model.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    state = {"epoch": 0, "position": 0, "step": 0, "best_rr": -1.0, "wall_s": 0.0}
    ckpt = run / "checkpoint.pt"
    if ckpt.exists():
        saved = torch.load(ckpt, map_location=device, weights_only=False)
        model.load_state_dict(saved["model"])
        opt.load_state_dict(saved["optimizer"])
        state = saved["state"]
        torch.random.set_rng_state(saved["rng"])
        print(f"resumed at epoch {state['epoch']}, position {state['position']}, step {state['step']}",
              file=sys.stderr)
    elif args.init_weights:
        state.update(continue_from_snapshot(model, args.init_weights, len(pairs)))
        print(f"continuing {args.init_weights} at epoch {state['epoch']}, step {state['step']}", file=sys.stderr)
    geometry_cache = {}
    log = open(run / "metrics.jsonl", "a")
    loss_cfg = LossConfig()

    def save_checkpoint():
        atomic_save({"model": model.state_dict(), "optimizer": opt.state_dict(), "state": state,
                     "rng": torch.random.get_rng_state(), "config": config.to_json(), "args": vars(args)}, ckpt)

    exported_at = -1  # the step of the last export

    def evaluate_and_export(epoch, running):
        """Validation recall, `best.safetensors` when it is the best so far, `last.safetensors` always."""
        nonlocal exported_at
        record = {"epoch": epoch, "step": state["step"], "wall_s": state["wall_s"]}
        if val_pairs:
            record.update(validate(model, val_pairs, val_cache))
            score = record["val_rr"]
        else:
            score = -running[0] if running else 0.0
        training = json.dumps({**record, "args": vars(args)})
        if score >= state["best_rr"]:
            state["best_rr"] = score
            save_model(model, run / "best.safetensors", name=f"biequi-{args.config}", training=training)
        save_model(model, run / "last.safetensors", name=f"biequi-{args.config}", training=training)
        # Numbered snapshots let runs with different data be compared at the same step budget.
        (run / "snapshots").mkdir(exist_ok=True)
        save_model(model, run / "snapshots" / f"step-{state['step']:06d}.safetensors", name=f"biequi-{args.config}",
                   training=training)
        log.write(json.dumps(record) + "\n")
        log.flush()
        print(json.dumps(record), file=sys.stderr)
        exported_at = state["step"]

    model.train()
    steps_here = 0
    started = time.time()
    if args.stop_at and state["step"] >= args.stop_at:
        print(f"at step {state['step']}, not before --stop-at {args.stop_at}: nothing to do", file=sys.stderr)
        return
    while state["epoch"] < args.epochs:
        epoch = state["epoch"]
        for group in opt.param_groups:
            group["lr"] = args.lr * args.lr_decay ** epoch
        order = np.random.default_rng(args.seed + epoch).permutation(len(pairs))
        bar = progress(range(state["position"], len(pairs)), len(pairs) - state["position"], f"epoch {epoch}")
        running = None
        for position in bar:
            pair = pairs[order[position]]
            t0 = time.time()
            try:
                geoms = []
                for k in (pair.ref_id, pair.src_id):
                    key = (pair.scene, k)
                    if key not in geometry_cache:
                        geometry_cache[key] = model.prepare(caches.get(pair.scene, main_cache).get(pair.scene, k))
                    geoms.append(geometry_cache[key])
            except GeometryError as e:
                print(f"skipping {pair.scene} {pair.ref_id}-{pair.src_id}: {e}", file=sys.stderr)
                state["position"] = position + 1
                continue
            gen = torch.Generator().manual_seed(args.seed * 1000003 + state["step"])
            total, coarse, fine = pair_loss(model, geoms[0], geoms[1], torch.from_numpy(pair.t_ref_src),
                                            loss_cfg, gen)
            opt.zero_grad(set_to_none=True)
            total.backward()
            opt.step()
            dt = time.time() - t0
            state["step"] += 1
            state["position"] = position + 1
            state["wall_s"] += dt
            values = (total.item(), coarse.item(), fine.item())
            running = values if running is None else tuple(0.98 * r + 0.02 * v for r, v in zip(running, values))
            log.write(json.dumps({"step": state["step"], "epoch": epoch, "loss": values[0], "coarse": values[1],
                                  "fine": values[2], "seconds": dt, "scene": pair.scene}) + "\n")
            if hasattr(bar, "set_postfix"):
                bar.set_postfix(loss=f"{running[0]:.3f}", coarse=f"{running[1]:.3f}", fine=f"{running[2]:.3f}")
            steps_here += 1
            if args.val_every and state["step"] % args.val_every == 0 and state["position"] < len(pairs):
                evaluate_and_export(epoch, running)
            out_of_time = args.stop_seconds and time.time() - started >= args.stop_seconds
            stopping = steps_here == args.stop_after or state["step"] == args.stop_at or out_of_time
            if out_of_time and exported_at != state["step"]:
                evaluate_and_export(epoch, running)
            if state["step"] % args.checkpoint_every == 0 or stopping:
                log.flush()
                save_checkpoint()
            if stopping:
                print(f"stopped after {steps_here} steps (step {state['step']}); re-run to resume", file=sys.stderr)
                return
        state["epoch"] = epoch + 1
        state["position"] = 0
        evaluate_and_export(epoch, running)
        save_checkpoint()

if __name__ == "__main__":
    main()
