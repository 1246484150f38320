"""Soak test of the Python package (issue 29): register N pairs in one process and report its resident
memory at the start, after warm-up and at the end.

    python crates/biequi-py/bench/soak.py N [--warmup W] [--threads T] [--weights FILE] [--max-growth PCT]

Each iteration reads the shipped example pair (examples/pair/{ref,src}.ply) from disk, moves each cloud by
its own seeded rigid motion and registers it with the default options (embedded model unless --weights);
every 20th iteration also registers a cloud holding a NaN and expects biequi.InputError, so the error path
is soaked too. Exits 1 when the RSS grew by more than --max-growth percent (default 5) between the end of
the warm-up and the end. Needs Linux (/proc/self/statm) and an installed biequi wheel.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

import biequi

PAIR = Path(__file__).resolve().parents[3] / "examples" / "pair"


def rss_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


def rigid(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    t = np.eye(4)
    t[:3, :3] = q
    t[:3, 3] = rng.normal(size=3) * 5.0
    return t


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("n", type=int, help="registrations")
    ap.add_argument("--warmup", type=int, help="registrations before the reference RSS (default: max(10, N/10))")
    ap.add_argument("--threads", type=int, help="threads of the registrar (default: all cores)")
    ap.add_argument("--weights", help="a .safetensors file (default: the embedded model)")
    ap.add_argument("--max-growth", type=float, default=5.0, help="allowed RSS growth after warm-up, percent")
    args = ap.parse_args()
    warmup = args.warmup if args.warmup is not None else max(10, args.n // 10)
    if not 0 < warmup < args.n:
        ap.error(f"the warm-up ({warmup}) must be between 0 and N ({args.n})")

    start = rss_mb()
    reg = biequi.Registrar(args.weights, threads=args.threads)
    print(f"biequi soak: {args.n} registrations of {PAIR} with {reg!r}", flush=True)
    print(f"rss at start           {start:8.1f} MB", flush=True)
    rng = np.random.default_rng(0)
    after_warmup = 0.0
    t0 = time.perf_counter()
    for i in range(1, args.n + 1):
        x, y = (biequi.read_point_cloud(PAIR / f) for f in ("ref.ply", "src.ply"))
        x, y = (p @ t[:3, :3].T + t[:3, 3] for p, t in ((x, rigid(rng)), (y, rigid(rng))))
        result = reg.register(x, y)
        assert np.isfinite(result.transform).all()
        if i % 20 == 0:
            y[len(y) // 2, 1] = np.nan
            try:
                reg.register(x, y)
            except biequi.InputError:
                pass
            else:
                raise AssertionError("a NaN point was accepted")
        if i == warmup:
            after_warmup = rss_mb()
            print(f"rss after warm-up ({warmup}) {after_warmup:8.1f} MB", flush=True)
        if i % max(1, args.n // 10) == 0:
            print(f"  {i:6d} done, {(time.perf_counter() - t0) / i:.3f} s each, rss {rss_mb():.1f} MB", flush=True)
    end = rss_mb()
    growth = 100.0 * (end - after_warmup) / after_warmup
    print(f"rss at end             {end:8.1f} MB")
    print(f"growth after warm-up   {growth:+8.2f} % (limit {args.max_growth} %)")
    return 0 if growth <= args.max_growth else 1


if __name__ == "__main__":
    sys.exit(main())
