"""Throughput of biequi.register_many on real scan pairs: serial calls, local threads, and a Dask
LocalCluster with one and with two worker processes. Prints a table; every mode's results must be bitwise
equal to the serial calls' (the last column).

    python crates/biequi-py/bench/register_many.py [--data DIR] [--pairs K] [--cores C]

DIR is a 3DMatch-layout folder with pairs-3dmatch.tsv (default ../shared/data/3dmatch-val); the first K
pairs (default 12) are registered, as paths, so each worker reads its own files. C (default: this
machine's cores) is split among the worker processes: threads per registrar = C // workers. Needs an
installed biequi wheel and, for the Dask rows, dask[distributed].
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

import biequi

ROOT = Path(__file__).resolve().parents[3]


def pairs_of(data: Path, k: int) -> list:
    rows = (data / "pairs-3dmatch.tsv").read_text().splitlines()
    header = rows[0].split("\t")
    src, ref = header.index("source"), header.index("reference")
    return [(str(data / r[ref]), str(data / r[src])) for r in (line.split("\t") for line in rows[1 : k + 1])]


def same(a: list, b: list) -> bool:
    return all(
        np.array_equal(x.transform, y.transform) and np.array_equal(x.correspondences, y.correspondences)
        for x, y in zip(a, b)
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data" / "3dmatch-val")
    ap.add_argument("--pairs", type=int, default=12)
    ap.add_argument("--cores", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    if not (args.data / "pairs-3dmatch.tsv").is_file():
        print(f"no pairs-3dmatch.tsv under {args.data}: nothing to measure", file=sys.stderr)
        return 2
    pairs = pairs_of(args.data, args.pairs)
    rows = []

    def timed(mode: str, workers: int, threads: int, run) -> None:
        t0 = time.perf_counter()
        results = run()
        wall = time.perf_counter() - t0
        rows.append((mode, workers, threads, wall, len(pairs) / wall, "yes" if same(results, serial) else "NO"))
        print(f"  {mode}, {workers} worker(s): {wall:.1f} s", file=sys.stderr, flush=True)

    reg = biequi.Registrar(threads=args.cores)
    reg.register_many(pairs[:1])  # page in the model and the files
    serial: list = []
    t0 = time.perf_counter()
    serial = [reg.register(biequi.read_point_cloud(r), biequi.read_point_cloud(s)) for r, s in pairs]
    wall = time.perf_counter() - t0
    rows.append(("serial register()", 1, args.cores, wall, len(pairs) / wall, "yes"))
    for workers in (1, 2):
        timed("local threads", workers, args.cores, lambda: reg.register_many(pairs, workers=workers))
    try:
        import distributed
    except ImportError:
        print("dask.distributed is not installed: no Dask rows (pip install biequi[dask])", file=sys.stderr)
    else:
        for workers in (1, 2):
            threads = max(1, args.cores // workers)
            with distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None
            ) as cluster, distributed.Client(cluster) as client:
                worker_reg = biequi.Registrar(threads=threads)
                worker_reg.register_many(pairs[:workers], client)  # start the workers' copies
                timed("Dask LocalCluster", workers, threads, lambda: worker_reg.register_many(pairs, client))

    print(f"\n{len(pairs)} pairs of {args.data}, defaults, embedded model, {args.cores} cores\n")
    print("| mode | workers | threads each | wall s | pairs/s | same as serial |")
    print("|---|---|---|---|---|---|")
    for mode, workers, threads, wall, rate, ok in rows:
        print(f"| {mode} | {workers} | {threads} | {wall:.1f} | {rate:.2f} | {ok} |")
    return 0 if all(r[-1] == "yes" for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
