"""The calibrated confidence of a registration: collect the engine's signals, fit, report.

    python -m biequi_ref.confidence collect [--weights W]  # synthetic fitting/test sets and real checks → CSVs
    python -m biequi_ref.confidence fit WEIGHTS [--out OUT]  # fit on the synthetic fitting set, store in OUT's metadata
    python -m biequi_ref.confidence report WEIGHTS [--png docs/confidence-reliability.png]
    (or `python python/biequi_ref/confidence.py report ...`: numpy and matplotlib suffice, no torch)

`collect` runs `biequi eval --csv` (the release binary, honouring CARGO_TARGET_DIR) on:
  - fit: synthetic pairs of the val seed range past the scenes anything else scores (`--seed 100`:
    never trained on, never chosen by), 3DMatch- and 3DLoMatch-like, primitive scenes only (fitted on mesh
    scenes too, the model came out underconfident on real scans: models/TRAINING-LOG.md, "Confidence refit");
    plus pairs that do not overlap at all: fragments of different scenes, and fragments of one scene that the
    ground truth lays apart (no source point within 3.75 cm).
  - test: the synthetic test splits of scripts/eval-model (synth-test-6 and, with ../shared/assets and without
    --no-meshes, synth-test-12-mesh) and their non-overlapping pairs, built the same way.
  - real (checks only, never fitted on): ../shared/data/3dmatch-val (both benchmarks) and its
    non-overlapping pairs (fragments of different scenes, redkitchen's included; same-scene pairs with zero
    overlap by the chained ground truth).
Everything goes to $BIEQUI_HOME/confidence (default ~/.cache/biequi). A non-overlapping pair counts as a
failure whatever it scores.

`fit` fits a logistic regression (Newton's method, a light L2 penalty) on the fitting CSVs and writes it as
JSON under the `confidence` key of the weight file's `__metadata__`, every tensor byte left as it was
(checked). `report` prints AUROC, ECE (10 bins), the share of correct registrations kept at the default
threshold and the share of non-overlapping pairs turned away, per set, and draws the reliability diagram;
it computes each confidence from the collected signals as the engine does (`biequi eval --weights WEIGHTS`
prints the same AUROC and ECE).
"""
import argparse
import csv
import json
import math
import os
import random
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent.parent
HOME = Path(os.environ.get("BIEQUI_HOME", Path.home() / ".cache/biequi"))
OUT = HOME / "confidence"
SHARED = ROOT.parent / "shared"
BIN = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "release" / "biequi"
FRAGMENTS, VOXEL = 8, 0.0125  # as scripts/eval-model's synthetic splits
OVERLAP_RADIUS = 0.0375  # m: the 3DMatch overlap radius
# The default thresholds of crates/biequi-core/src/confidence.rs (REGISTERED_CONFIDENCE, NO_OVERLAP_CONFIDENCE).
REGISTERED, NO_OVERLAP = 0.5, 0.2
BINS = 10

# (signal, transform) inputs of the model; names as in biequi_core::Signals::NAMES. One of each kind: consensus
# (count and ratio of inliers), the margin of the verification's score over the best rival's, and feature
# agreement. On the fitting set the others (overlap, residual, LGR margin) add little beside them and cost
# calibration on real scans.
FEATURES = [
    ("inlier_count", "log1p"),
    ("inlier_ratio", "identity"),
    ("score_runner_up", "identity"),
    ("agreement", "identity"),
]


# ---------------------------------------------------------------- data


def read_ply_xyz(path):
    """x, y, z of a binary little-endian or ASCII PLY (the formats of the synthetic and 3DMatch fragments)."""
    data = Path(path).read_bytes()
    end = data.index(b"end_header") + len(b"end_header")
    end = data.index(b"\n", end) + 1
    head = data[:end].decode("ascii").splitlines()
    fmt = next(l.split()[1] for l in head if l.startswith("format"))
    n, props, in_vertex = 0, [], False
    for l in head:
        w = l.split()
        if w[:2] == ["element", "vertex"]:
            n, in_vertex = int(w[2]), True
        elif w and w[0] == "element":
            in_vertex = False
        elif w and w[0] == "property" and in_vertex:
            props.append((w[-1], w[1]))
    names = [p[0] for p in props]
    if fmt == "ascii":
        rows = np.loadtxt(data[end:].decode("ascii").splitlines()[:n], ndmin=2)
        return rows[:, [names.index(c) for c in "xyz"]]
    sizes = {"float": "f4", "float32": "f4", "double": "f8", "uchar": "u1", "uint8": "u1", "int": "i4",
             "uint": "u4", "short": "i2", "ushort": "u2", "int32": "i4", "uint32": "u4"}
    dt = np.dtype([(p[0], "<" + sizes[p[1]]) for p in props])
    v = np.frombuffer(data, dtype=dt, count=n, offset=end)
    return np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)


def read_gt_log(path):
    lines = [l for l in Path(path).read_text().splitlines() if l.strip()]
    out = {}
    for k in range(0, len(lines), 5):
        i, j, _ = (int(v) for v in lines[k].split())
        out[(i, j)] = np.array([[float(v) for v in lines[k + r].split()] for r in range(1, 5)])
    return out


def scene_poses(root, scene):
    """T_frag0_fragk for every fragment reachable from fragment 0 by chaining gt.log records (both
    benchmarks): the ground truth of every pair of the scene, overlapping or not."""
    edges = {}
    for b in ("3DMatch", "3DLoMatch"):
        log = root / "benchmarks" / b / scene / "gt.log"
        if log.exists():
            edges.update(read_gt_log(log))
    poses, todo = {0: np.eye(4)}, [0]
    while todo:
        i = todo.pop()
        for (a, b), t in edges.items():  # t maps b into a
            if a == i and b not in poses:
                poses[b] = poses[a] @ t
                todo.append(b)
            elif b == i and a not in poses:
                poses[a] = poses[b] @ np.linalg.inv(t)
                todo.append(a)
    return poses


def fragments(root, scene):
    d = root / "fragments" / scene
    return sorted(int(p.stem.split("_")[-1]) for p in d.glob("cloud_bin_*.ply"))


def zero_overlap_pairs(root, scene):
    """(i, j) fragment pairs of one scene that the chained ground truth lays apart: no source point within
    OVERLAP_RADIUS of the reference (nor the other way round)."""
    from scipy.spatial import cKDTree

    poses = scene_poses(root, scene)
    ids = [k for k in fragments(root, scene) if k in poses]
    clouds = {k: read_ply_xyz(root / "fragments" / scene / f"cloud_bin_{k}.ply") for k in ids}
    world = {k: clouds[k] @ poses[k][:3, :3].T + poses[k][:3, 3] for k in ids}
    trees = {k: cKDTree(world[k]) for k in ids}
    out = []
    for a, i in enumerate(ids):
        for j in ids[a + 1:]:
            d, _ = trees[i].query(world[j][::4], distance_upper_bound=OVERLAP_RADIUS)
            if np.isfinite(d).any():
                continue
            d, _ = trees[j].query(world[i][::4], distance_upper_bound=OVERLAP_RADIUS)
            if not np.isfinite(d).any():
                out.append((i, j))
    return out


def write_pairs(path, pairs):
    """A pairs.tsv for `biequi eval` (absolute paths; the identity stands in for a ground truth that
    does not exist: every row counts as a failure)."""
    eye = " ".join(str(float(v)) for v in np.eye(4).ravel())
    with open(path, "w") as f:
        f.write("pair_id\tsource\treference\tT_ref_src_row_major\n")
        for k, (src, ref) in enumerate(pairs):
            f.write(f"{k}\t{src}\t{ref}\t{eye}\n")


def non_overlapping(roots, count, seed):
    """`count` pairs that share no surface, half of fragments of different scenes, half of one scene laid
    apart by the ground truth, from 3DMatch-layout `roots`."""
    rng = random.Random(seed)
    scenes = [(r, s.name) for r in roots for s in sorted((r / "fragments").iterdir()) if s.is_dir()]
    path = lambda r, s, k: str((r / "fragments" / s / f"cloud_bin_{k}.ply").resolve())
    same = [(path(r, s, j), path(r, s, i)) for r, s in scenes for i, j in zero_overlap_pairs(r, s)]
    rng.shuffle(same)
    same = same[: count // 2]
    cross = set()
    while len(cross) < count - len(same) and len(scenes) > 1:
        (ra, sa), (rb, sb) = rng.sample(scenes, 2)
        cross.add((path(ra, sa, rng.choice(fragments(ra, sa))), path(rb, sb, rng.choice(fragments(rb, sb)))))
    print(f"non-overlapping pairs: {len(same)} of one scene, {len(cross)} of different scenes", file=sys.stderr)
    return same + sorted(cross)


def synth(out, split, seed, scenes, assets):
    if not (out / "metadata.json").exists():
        cmd = [str(BIN), "synth", "--out", str(out), "--split", split, "--seed", str(seed), "--scenes", str(scenes),
               "--fragments", str(FRAGMENTS), "--voxel", str(VOXEL)]
        if assets:
            cmd += ["--assets", str(assets)]
        print("+", " ".join(cmd), file=sys.stderr)
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return out


def evaluate(target, csv_out, a, extra=()):
    if csv_out.exists():
        return
    weights = ["--weights", a.weights] if a.weights else []
    cmd = [str(BIN), "eval", str(target), "--csv", str(csv_out) + ".part", "--threads", str(a.threads), *weights, *extra]
    print("+", " ".join(cmd), file=sys.stderr)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    os.replace(str(csv_out) + ".part", csv_out)


def collect(a):
    OUT.mkdir(parents=True, exist_ok=True)
    assets = SHARED / "assets" if (SHARED / "assets" / "catalog.tsv").exists() and not a.no_meshes else None
    real = SHARED / "data" / "3dmatch-val"
    # Generated when their turn comes, so that the fitting set is scored first.
    groups = {
        "fit": lambda: [synth(HOME / "data" / f"confidence-fit-{a.fit_scenes}", "val", 100, a.fit_scenes, None)],
        "real": lambda: [real] if real.exists() and not a.synthetic_only else [],
        "test": lambda: [synth(HOME / "data" / "synth-test-6", "test", 0, 6, None)]
        + ([synth(HOME / "data" / "synth-test-12-mesh", "test", 0, 12, assets)] if assets else []),
    }
    for group, make in groups.items():
        roots = make()
        if not roots:
            continue
        for k, root in enumerate(roots):
            for bench in ("3DMatch", "3DLoMatch"):
                evaluate(root, OUT / f"{group}-{k}-{bench}.csv", a, ["--benchmark", bench])
        tsv = OUT / f"{group}-nonoverlap.tsv"
        if not tsv.exists():
            extra = [SHARED / "data" / "3dmatch"] if group == "real" and (SHARED / "data" / "3dmatch").exists() else []
            write_pairs(tsv, non_overlapping(roots + extra, a.non_overlapping[group], seed=len(group)))
        evaluate(tsv, OUT / f"{group}-nonoverlap.csv", a)


# ---------------------------------------------------------------- fit


def load(group):
    """Rows of a group's CSVs: (signals dict or None when it failed, success, overlapping)."""
    rows = []
    for f in sorted(OUT.glob(f"{group}-*.csv")):
        overlapping = "nonoverlap" not in f.name
        with open(f) as h:
            for r in csv.DictReader(h):
                sig = None
                if r["status"] == "ok":
                    sig = {k[len("signal_"):]: float(v) for k, v in r.items() if k.startswith("signal_")}
                rows.append((sig, overlapping and r["success"] == "1", overlapping))
    if not rows:
        sys.exit(f"no {group}-*.csv in {OUT}: run `python -m biequi_ref.confidence collect` first")
    return rows


def design(signals):
    cols = []
    for name, tf in FEATURES:
        v = np.array([s[name] for s in signals])
        cols.append(np.log1p(np.maximum(v, 0.0)) if tf == "log1p" else v)
    return np.stack(cols, axis=1)


def logistic_fit(x, y, l2=1e-2, iterations=50, weight=None):
    """Newton's method on the (`weight`-weighted) mean log-loss plus l2/2 ‖w‖² (the bias unpenalised)."""
    n, d = x.shape
    weight = np.ones(n) if weight is None else np.asarray(weight, float)
    weight = weight / weight.mean()
    xa = np.hstack([np.ones((n, 1)), x])
    w = np.zeros(d + 1)
    pen = np.full(d + 1, l2)
    pen[0] = 0.0
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-xa @ w))
        g = xa.T @ (weight * (p - y)) / n + pen * w
        h = (xa * (weight * p * (1 - p))[:, None]).T @ xa / n + np.diag(pen)
        step = np.linalg.solve(h, g)
        w -= step
        if np.abs(step).max() < 1e-10:
            break
    return w


def fit(a):
    rows = [r for r in load("fit") if r[0] is not None]
    x = design([r[0] for r in rows])
    y = np.array([float(r[1]) for r in rows])
    overlapping = np.array([r[2] for r in rows])
    # The non-overlapping pairs together weigh as much as the overlapping failures: they teach the low end
    # without swamping the calibration of the pairs that do overlap (they outnumber those failures ~10:1).
    failures = ((y == 0) & overlapping).sum()
    weight = np.where(overlapping, 1.0, failures / max((~overlapping).sum(), 1))
    mean, scale = x.mean(axis=0), x.std(axis=0)
    scale[scale == 0] = 1.0
    w = logistic_fit((x - mean) / scale, y, weight=weight)
    model = {
        "version": 1,
        "bias": float(w[0]),
        "features": [{"signal": n, "transform": t, "mean": float(m), "scale": float(s), "weight": float(c)}
                     for (n, t), m, s, c in zip(FEATURES, mean, scale, w[1:])],
        "fitted_on": f"{len(rows)} synthetic registrations ({int(y.sum())} correct; "
                     f"{sum(not r[2] for r in rows)} of non-overlapping pairs), "
                     f"python -m biequi_ref.confidence fit",
    }
    print(json.dumps(model, indent=1))
    set_metadata(Path(a.weights), Path(a.out or a.weights), "confidence", json.dumps(model))


def set_metadata(src, dst, key, value):
    """Rewrite the safetensors header of `src` into `dst` with `__metadata__[key] = value`; the tensor bytes
    are copied unchanged and checked to be."""
    data = src.read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    header = json.loads(data[8:8 + n])
    body = data[8 + n:]
    header.setdefault("__metadata__", {})[key] = value
    text = json.dumps(header, separators=(",", ":")).encode()
    text += b" " * (-(len(text)) % 8)  # keep the data 8-byte aligned, as safetensors writers do
    out = struct.pack("<Q", len(text)) + text + body
    (m,) = struct.unpack("<Q", out[:8])
    check = json.loads(out[8:8 + m])
    assert out[8 + m:] == body
    assert {k: v for k, v in check.items() if k != "__metadata__"} == {
        k: v for k, v in header.items() if k != "__metadata__"}
    dst.write_bytes(out)
    print(f"wrote {dst}: __metadata__[{key!r}] set, {len(body)} tensor bytes identical", file=sys.stderr)


# ---------------------------------------------------------------- report


def auroc(p, y):
    order = np.argsort(p, kind="stable")
    p, y = p[order], y[order]
    ranks = np.empty(len(p))
    i = 0
    while i < len(p):
        j = i
        while j < len(p) and p[j] == p[i]:
            j += 1
        ranks[i:j] = (i + 1 + j) / 2
        i = j
    pos = y.sum()
    neg = len(y) - pos
    if pos == 0 or neg == 0:
        return float("nan")
    return float((ranks[y == 1].sum() - pos * (pos + 1) / 2) / (pos * neg))


def ece(p, y, bins=BINS):
    b = np.minimum((p * bins).astype(int), bins - 1)
    return float(sum(abs(p[b == k].sum() - y[b == k].sum()) for k in range(bins)) / max(len(p), 1))


def read_model(weights):
    data = Path(weights).read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    meta = json.loads(data[8:8 + n]).get("__metadata__", {})
    if "confidence" not in meta:
        sys.exit(f"{weights}: no confidence model in its metadata; run `fit` first")
    return json.loads(meta["confidence"])


def confidence(model, signals):
    """The engine's ConfidenceModel::confidence (0 for a registration that found no transform)."""
    if signals is None:
        return 0.0
    z = model["bias"]
    for f in model["features"]:
        v = signals[f["signal"]]
        v = math.log1p(max(v, 0.0)) if f["transform"] == "log1p" else v
        z += f["weight"] * (v - f["mean"]) / f["scale"]
    return 1.0 / (1.0 + math.exp(-z))


def scored(group, model):
    rows = load(group)
    p = np.array([confidence(model, r[0]) for r in rows])
    y = np.array([float(r[1]) for r in rows])
    overlapping = np.array([r[2] for r in rows])
    return p, y, overlapping


def report(a):
    lines = ["| set | registrations | correct | AUROC | ECE (10 bins) | correct kept at ≥ "
             f"{REGISTERED} | non-overlapping pairs turned away (uncertain or no_overlap) |",
             "|---|---|---|---|---|---|---|"]
    curves = {}
    model = read_model(a.weights)
    for group, label in (("real", "real 3DMatch + 3DLoMatch validation (2 scenes)"),
                         ("test", "synthetic test splits"), ("fit", "synthetic fitting set")):
        if not list(OUT.glob(f"{group}-*.csv")):
            continue
        p, y, ov = scored(group, model)
        po, yo = p[ov], y[ov]
        kept = (po[yo == 1] >= REGISTERED).mean() if yo.sum() else float("nan")
        away = (p[~ov] < REGISTERED).mean() if (~ov).any() else float("nan")
        lines.append(f"| {label} | {ov.sum()} + {(~ov).sum()} non-overlapping | {int(yo.sum())} | "
                     f"{auroc(po, yo):.3f} | {ece(po, yo):.3f} | {100 * kept:.1f} % | {100 * away:.1f} % "
                     f"({int((p[~ov] < NO_OVERLAP).sum())} no_overlap) |")
        lines.append(f"| {label}, with the non-overlapping pairs | {len(p)} | {int(y.sum())} | "
                     f"{auroc(p, y):.3f} | {ece(p, y):.3f} | | |")
        curves[label] = (po, yo)
    print("\n".join(lines))
    if a.png:
        reliability_png(curves, Path(a.png))


def reliability_png(curves, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.2, 5.0), dpi=120)
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="perfect calibration")
    edges = np.linspace(0, 1, BINS + 1)
    for label, (p, y) in curves.items():
        b = np.minimum((p * BINS).astype(int), BINS - 1)
        xs, ys, ns = [], [], []
        for k in range(BINS):
            m = b == k
            if m.any():
                xs.append(p[m].mean())
                ys.append(y[m].mean())
                ns.append(m.sum())
        ax.plot(xs, ys, marker="o", label=f"{label} (ECE {ece(p, y):.3f}, AUROC {auroc(p, y):.3f})")
    ax.set_xticks(edges[::2])
    ax.set_xlabel("confidence (mean per bin of 0.1)")
    ax.set_ylabel("share of correct registrations (RMSE < 0.2 m)")
    ax.set_title("biequi-small: reliability of the confidence")
    ax.legend(fontsize=7, loc="upper left")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    print(f"wrote {path}", file=sys.stderr)


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command", required=True)
    c = sub.add_parser("collect")
    c.add_argument("--threads", type=int, default=2)
    c.add_argument("--weights", help="weight file to register with (default: the model embedded in the binary)")
    c.add_argument("--fit-scenes", type=int, default=24)
    c.add_argument("--synthetic-only", action="store_true")
    c.add_argument("--no-meshes", action="store_true", help="no mesh test split (faster)")
    c.add_argument("--non-overlapping", type=json.loads,
                   default={"fit": 300, "test": 100, "real": 500}, help="pairs per group (JSON)")
    f = sub.add_parser("fit")
    f.add_argument("weights")
    f.add_argument("--out")
    r = sub.add_parser("report")
    r.add_argument("weights")
    r.add_argument("--png")
    a = ap.parse_args()
    {"collect": collect, "fit": fit, "report": report}[a.command](a)


if __name__ == "__main__":
    main()
