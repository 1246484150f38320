"""Peer benchmark: biequi, KISS-Matcher and Open3D FPFH + RANSAC on the same pairs, 2 threads each, one table.

    python -m biequi_ref.bench_peers PAIRS... [--every 4] [--repeat 1] [--threads 2] [--jsonl OUT]
    python -m biequi_ref.bench_peers --densify DIR SCENE I J OUT [--points 300000]   # a raw-density pair
    python -m biequi_ref.bench_peers --summarize LOG.jsonl...                           # the table of --jsonl logs

PAIRS is a dataset in the official 3DMatch layout (`fragments/`, `benchmarks/{3DMatch,3DLoMatch}/<scene>/gt.log,
gt.info`) or a pairs.tsv list (columns source, reference, T_ref_src_row_major). Each method registers every pair;
the table gives per method and pair set the pairs, the registration recall and the median seconds per pair.

Recall. Official layout: the official 3DMatch test, `eᵀΣe/Σ₀₀ < 0.2²` with Σ from gt.info and e = [t; q_xyz] of
T_gt⁻¹·T_est (`baseline_fpfh.official_error`, the criterion of `biequi eval`), only pairs with j − i > 1, averaged
per scene, then over scenes. pairs.tsv: RMSE of the source points under T_gt⁻¹·T_est below 0.2 m (as
`biequi eval PAIRS.tsv`), one scene. A method that fails (an exception, a non-zero exit) fails the pair.

Time: the registration call only, from points in memory to the transform (no file reading, no model loading):
biequi's `timings.total` from `biequi register --json` (the release CLI, embedded model, every default, `--threads
2`), KISS-Matcher's own stage timers summed (C++ voxelization to solver; the Python binding converts the arrays row
by row before that, slow at 300k points: printed as its `python_call` stage, left out of its time), and the wall time
of `baseline_fpfh.fpfh_ransac`. Each method's stage line also gives `cpu`, the CPU seconds (all threads) of the call,
which a busy machine inflates far less than wall time: biequi's is the whole CLI process (model load and file
reading included), KISS-Matcher's includes the binding's conversion. With `--repeat R` each method runs
R times per pair and the pair's time is the best of the R, stage by stage (a shared machine only slows a run down). Threads: `--threads 2` for biequi; OMP_NUM_THREADS=2
for Open3D (OpenMP), set before it loads; KISS-Matcher (TBB) is pinned to 2 CPUs by affinity (on a 2-core machine
all of them). Everything else on the machine still competes: quote the machine with the figures.

Peer parameters (their documented recipes at 3DMatch scale; neither was tuned here):
  - KISS-Matcher 1.0.2 (`pip install kiss-matcher`): `KISSMatcherConfig(voxel_size=0.05)`, every other parameter
    its default (normal radius 3 × voxel, FPFH radius 5 × voxel, ROBIN + GNC, at most 5,000 correspondences,
    voxel sampling on). 0.05 m is the top of the 0.025–0.05 m indoor range and the voxel the FPFH literature
    uses on 3DMatch.
  - Open3D 0.20.0 FPFH + RANSAC (`pip install open3d`): the Open3D global-registration tutorial, as
    `baseline_fpfh.fpfh_ransac` has it: voxel 0.05 m, normals in 2 × voxel (30 neighbours), FPFH in 5 × voxel
    (100), mutual filter, RANSAC on 3 correspondences with distance 1.5 × voxel and the 0.9 edge-length check,
    at most 100,000 iterations at confidence 0.999, seed 0.
A peer that does not import gets "not installed" in its row. Install the peers beside the torch environment:

    python3 -m venv ~/.cache/biequi/venv-peers
    ~/.cache/biequi/venv-peers/bin/pip install numpy scipy kiss-matcher==1.0.2 open3d==0.20.0
    PYTHONPATH=python ~/.cache/biequi/venv-peers/bin/python -m biequi_ref.bench_peers ../shared/data/3dmatch-val

This module, `data`, `metrics` and `baseline_fpfh` need numpy and scipy only (no torch).

`--densify DIR SCENE I J OUT` writes a raw-density pair in the official layout: fragments I and J of SCENE in DIR,
each grown to about `--points` points by sampling discs in each point's tangent plane (16-neighbour PCA; disc
radius the median nearest-neighbour spacing; 0.5 mm normal noise; seed 0), with the pair's gt.log and gt.info
records. Raw 3DMatch fragments (the fused TSDF vertices before the usual downsampling) have about 300k points; the
shared data holds only the preprocessed ones, so this is "a pair generated at that density" with real geometry.

Results (2026-12-21, the shared 2-core machine, quiet) and what they mean for the timing targets:
docs/PEERS.md.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .baseline_fpfh import list_pairs as list_tsv_pairs, official_error, read_gt_info
from .data import read_gt_log, read_ply, write_ply
from .metrics import registration_errors

REPO = Path(__file__).resolve().parents[2]


class NotInstalled(Exception):
    pass


# ----------------------------------------------------------------------------------------------------- pair sets

def pair_sets(path: Path, every: int):
    """[(set name, [(scene, ref path, src path, T_gt, info or None)])] of a dataset root or a pairs.tsv list;
    every `every`-th scored pair of each set, in file order."""
    if path.is_file():
        pairs = [("list", ref, src, t, None) for src, ref, t in list_tsv_pairs(path)]
        return [(path.name, pairs[::every])]
    out = []
    for bench in ("3DMatch", "3DLoMatch"):
        base = path / "benchmarks" / bench
        if not base.is_dir():
            continue
        pairs = []
        for scene_dir in sorted(p for p in base.iterdir() if p.is_dir()):
            info = read_gt_info(scene_dir / "gt.info")
            frag = path / "fragments" / scene_dir.name
            for i, j, t in read_gt_log(scene_dir / "gt.log"):
                if j - i > 1:
                    pairs.append((scene_dir.name, frag / f"cloud_bin_{i}.ply", frag / f"cloud_bin_{j}.ply", t,
                                  info[(i, j)]))
        out.append((f"{path.name} {bench}", pairs[::every]))
    return out


def success(t_est, t_gt, info, src_points) -> bool:
    if t_est is None:
        return False
    if info is not None:
        return official_error(t_est, t_gt, info) < 0.2 ** 2
    return registration_errors(t_est, t_gt, src_points)["rmse"] < 0.2


def recall(rows) -> float:
    """Mean success per scene, then over scenes."""
    scenes = {}
    for r in rows:
        scenes.setdefault(r["scene"], []).append(r["success"])
    return float(np.mean([np.mean(v) for v in scenes.values()])) if scenes else float("nan")


# ------------------------------------------------------------------------------------------------------- methods

class Biequi:
    name = "biequi (CLI, defaults)"

    def __init__(self, cli: Path, threads: int):
        if not cli.is_file():
            raise NotInstalled(f"{cli} missing (cargo build --release -p biequi-cli)")
        self.cli, self.threads = cli, threads

    def register(self, ref_path, src_path, ref, src):
        """(T_ref_src, seconds, per-stage timings)."""
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        out = subprocess.run([str(self.cli), "register", str(ref_path), str(src_path), "--json",
                              "--threads", str(self.threads)], capture_output=True, text=True)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        if out.returncode != 0:
            raise RuntimeError(out.stderr.strip().splitlines()[-1] if out.stderr.strip() else f"exit {out.returncode}")
        j = json.loads(out.stdout)
        stages = dict(j["timings"], cli_load=j["load_seconds"], cli_read=j["read_seconds"],
                      cpu=after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime)
        return np.array(j["t_ref_src"], dtype=np.float64), j["timings"]["total"], stages


class KissMatcher:
    name = "KISS-Matcher 1.0.2, voxel 0.05"

    def __init__(self, voxel: float = 0.05):
        try:
            import kiss_matcher
        except ImportError as e:
            raise NotInstalled(str(e)) from e
        self.km, self.voxel = kiss_matcher, voxel

    def register(self, ref_path, src_path, ref, src):
        """The time is the sum of KISS-Matcher's own stage timers (C++); `python_call` adds the binding's
        conversion of the (N, 3) arrays to std::vector<Vector3f>, row by row, which is slow at 300k points."""
        matcher = self.km.KISSMatcher(self.km.KISSMatcherConfig(self.voxel))
        src32, ref32 = src.astype(np.float32), ref.astype(np.float32)
        c0, t0 = time.process_time(), time.perf_counter()
        sol = matcher.estimate(src32, ref32)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        stages = {"voxelize": matcher.get_processing_time(), "features": matcher.get_extraction_time(),
                  "matching": matcher.get_matching_time(), "solver": matcher.get_solver_time()}
        stages["total"] = sum(stages.values())
        stages["rejection (in matching)"] = matcher.get_rejection_time()
        stages["python_call"] = wall
        stages["cpu"] = cpu
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = np.asarray(sol.rotation), np.asarray(sol.translation).ravel()
        return t, stages["total"], stages


class Open3dRansac:
    name = "Open3D FPFH + RANSAC, voxel 0.05"

    def __init__(self, voxel: float = 0.05):
        try:
            import open3d
        except (ImportError, OSError) as e:
            raise NotInstalled(str(e)) from e
        open3d.utility.random.seed(0)
        self.voxel = voxel

    def register(self, ref_path, src_path, ref, src):
        from .baseline_fpfh import fpfh_ransac
        c0, t0 = time.process_time(), time.perf_counter()
        t = fpfh_ransac(src, ref, self.voxel)
        wall = time.perf_counter() - t0
        return t, wall, {"total": wall, "cpu": time.process_time() - c0}


# -------------------------------------------------------------------------------------------------- densify

def densify(points: np.ndarray, target: int, seed: int = 0, noise: float = 5e-4) -> np.ndarray:
    """About `target` points on the surface `points` samples: each point spawns ⌈target/N⌉ − 1 points uniformly in
    a disc of the median nearest-neighbour spacing in its tangent plane (16-neighbour PCA), plus Gaussian noise
    along the normal. The originals are kept first."""
    from scipy.spatial import cKDTree
    rng = np.random.default_rng(seed)
    tree = cKDTree(points)
    dist, near = tree.query(points, k=16)
    radius = float(np.median(dist[:, 1]))
    local = points[near] - points[near].mean(axis=1, keepdims=True)
    axes = np.linalg.eigh(np.einsum("nki,nkj->nij", local, local))[1]  # (N, 3, 3), columns ascending
    normal, u, v = axes[:, :, 0], axes[:, :, 1], axes[:, :, 2]
    m = max(1, -(-target // len(points)) - 1)
    r = radius * np.sqrt(rng.random((len(points), m, 1)))
    phi = 2 * np.pi * rng.random((len(points), m, 1))
    h = noise * rng.standard_normal((len(points), m, 1))
    new = (points[:, None] + r * np.cos(phi) * u[:, None] + r * np.sin(phi) * v[:, None] + h * normal[:, None])
    return np.concatenate([points, new.reshape(-1, 3)])[:target]


def write_dense_pair(root: Path, scene: str, i: int, j: int, out: Path, target: int):
    frag = out / "fragments" / scene
    frag.mkdir(parents=True, exist_ok=True)
    for k, seed in ((i, 0), (j, 1)):
        pts = densify(read_ply(root / "fragments" / scene / f"cloud_bin_{k}.ply"), target, seed)
        write_ply(frag / f"cloud_bin_{k}.ply", pts)
        print(f"{frag / f'cloud_bin_{k}.ply'}: {len(pts)} points")
    for bench in ("3DMatch", "3DLoMatch"):
        src_dir = root / "benchmarks" / bench / scene
        if not src_dir.is_dir():
            continue
        found = [(a, b, t) for a, b, t in read_gt_log(src_dir / "gt.log") if (a, b) == (i, j)]
        if not found:
            continue
        n = open(src_dir / "gt.log").readline().split()[2]
        info = read_gt_info(src_dir / "gt.info")[(i, j)]
        dst = out / "benchmarks" / bench / scene
        dst.mkdir(parents=True, exist_ok=True)
        (dst / "gt.log").write_text(f"{i} {j} {n}\n" + "".join(" ".join(f"{x:.9f}" for x in row) + "\n"
                                                             for row in found[0][2]))
        (dst / "gt.info").write_text(f"{i} {j} {n}\n" + "".join(" ".join(f"{x:.9e}" for x in row) + "\n"
                                                             for row in info))
        print(f"{dst}: the {bench} record {i} {j}")


# ---------------------------------------------------------------------------------------------------------- main

def make_methods(args):
    out = []
    for name, build in (("biequi", lambda: Biequi(Path(args.biequi), args.threads)),
                        ("KISS-Matcher 1.0.2", lambda: KissMatcher(args.voxel)),
                        ("Open3D FPFH + RANSAC", lambda: Open3dRansac(args.voxel))):
        try:
            out.append((name, build(), None))
        except NotInstalled as e:
            out.append((name, None, str(e)))
    return out


def median(values):
    values = [v for v in values if v is not None]
    return float(np.median(values)) if values else float("nan")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("pairs", nargs="*", type=Path, help="official-layout dataset roots or pairs.tsv lists")
    p.add_argument("--every", type=int, default=1, help="every N-th scored pair of each set")
    p.add_argument("--repeat", type=int, default=1, help="runs per pair and method; the pair's time is the best")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--voxel", type=float, default=0.05, help="the peers' voxel size (m)")
    p.add_argument("--biequi", default=str(REPO / "target" / "release" / "biequi"))
    p.add_argument("--only", action="append", help="run only methods whose name starts with this (repeatable)")
    p.add_argument("--jsonl", type=Path, help="write one JSON line per (method, pair) here")
    p.add_argument("--densify", nargs=5, metavar=("DIR", "SCENE", "I", "J", "OUT"))
    p.add_argument("--points", type=int, default=300000, help="points per fragment for --densify")
    p.add_argument("--summarize", nargs="+", type=Path, metavar="JSONL", help="only print the table of these logs")
    args = p.parse_args(argv)
    if args.summarize:
        summarize(args.summarize, args.threads)
        return
    if args.densify:
        d, scene, i, j, out = args.densify
        write_dense_pair(Path(d), scene, int(i), int(j), Path(out), args.points)
        return
    if not args.pairs:
        p.error("give at least one dataset root or pairs.tsv")
    os.environ["OMP_NUM_THREADS"] = str(args.threads)  # Open3D reads it when it loads (below)
    if hasattr(os, "sched_setaffinity") and len(os.sched_getaffinity(0)) > args.threads:
        os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:args.threads])  # TBB (KISS-Matcher) follows it
    methods = [m for m in make_methods(args) if not args.only or any(m[0].startswith(o) for o in args.only)]
    log = open(args.jsonl, "w") if args.jsonl else None
    table = []
    for path in args.pairs:
        for set_name, pairs in pair_sets(path, args.every):
            rows = {name: [] for name, _, _ in methods}
            for scene, ref_path, src_path, t_gt, info in pairs:
                ref, src = read_ply(ref_path), read_ply(src_path)
                for name, method, _ in methods:
                    if method is None:
                        continue
                    times, t_est, stages, error = [], None, None, None
                    for _ in range(args.repeat):
                        try:
                            t_est, seconds, stages_k = method.register(ref_path, src_path, ref, src)
                            times.append(seconds)
                            stages = stages if stages_k is None else [*(stages or []), stages_k]
                        except Exception as e:  # a failed registration fails the pair
                            t_est, error = None, f"{type(e).__name__}: {e}"
                            break
                    row = {"method": name, "set": set_name, "scene": scene, "ref": ref_path.name,
                           "src": src_path.name, "ref_points": len(ref), "src_points": len(src),
                           "success": success(t_est, t_gt, info, src), "seconds": min(times) if times else None,
                           "stages": {k: min(s[k] for s in stages) for k in stages[0]} if stages else None,
                           "error": error, "t_est": None if t_est is None else np.asarray(t_est).tolist()}
                    rows[name].append(row)
                    if log:
                        log.write(json.dumps(row) + "\n")
                        log.flush()
                    print(f"  {name:22s} {set_name} {scene} {ref_path.stem}<-{src_path.stem}: "
                          f"{'ok  ' if row['success'] else 'FAIL'} {row['seconds'] or float('nan'):.3f} s"
                          + (f" ({error})" if error else ""), file=sys.stderr)
            table += [summary(name, set_name, rows[name], why) for name, _, why in methods]
    print_table(table, args.threads)


def summary(method, set_name, rows, missing=None):
    """One table row: recall, median seconds, median points and median stage times of a method's pair rows."""
    staged = [x["stages"] for x in rows if x["stages"]]
    return {"method": method, "set": set_name, "pairs": len(rows), "missing": missing,
            "recall": recall(rows) if rows else None, "median_s": median([x["seconds"] for x in rows]),
            "points": median([x["ref_points"] + x["src_points"] for x in rows]) if rows else None,
            "stages": {k: median([s[k] for s in staged]) for k in staged[0]} if staged else None}


def summarize(paths, threads):
    """The table of earlier runs' --jsonl logs (e.g. of a run cut short)."""
    groups = {}
    for path in paths:
        for line in Path(path).read_text().splitlines():
            row = json.loads(line)
            groups.setdefault((row["set"], row["method"]), []).append(row)
    print_table([summary(m, s, rows) for (s, m), rows in groups.items()], threads)


def print_table(table, threads):
    print(f"\n| method | pairs | points per pair (median) | recall | median time per pair, {threads} threads |")
    print("|---|---|---|---|---|")
    for t in table:
        if t["missing"]:
            print(f"| {t['method']} | {t['set']} | | not installed | |")
            continue
        print(f"| {t['method']} | {t['set']}: {t['pairs']} | {t['points']:,.0f} | {100 * t['recall']:.1f} % "
              f"| {1000 * t['median_s']:.0f} ms |")
    for t in table:
        if t["stages"]:
            print(f"\n{t['method']} stages, {t['set']}, median over pairs (ms): "
                  + ", ".join(f"{k} {1000 * v:.1f}" for k, v in t["stages"].items()))


if __name__ == "__main__":
    main()
