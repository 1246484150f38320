"""Datasets in the official 3DMatch layout: `fragments/<scene>/cloud_bin_k.ply` and
`benchmarks/{3DMatch,3DLoMatch}/<scene>/gt.log` (a record `i j n` maps cloud_bin_j into cloud_bin_i's frame,
so reference = cloud_bin_i, source = cloud_bin_j)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np

PLY_TYPES = {"char": "i1", "uchar": "u1", "short": "i2", "ushort": "u2", "int": "i4", "uint": "u4",
             "float": "f4", "double": "f8", "int8": "i1", "uint8": "u1", "int16": "i2", "uint16": "u2",
             "int32": "i4", "uint32": "u4", "float32": "f4", "float64": "f8"}


def read_ply(path) -> np.ndarray:
    """x, y, z of a PLY file's vertices (ascii or binary, either endianness; other properties ignored)."""
    data = Path(path).read_bytes()
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise ValueError(f"{path}: not a PLY file")
    header = data[:end].decode("ascii", "replace").splitlines()
    body = data[data.index(b"\n", end) + 1:]
    fmt, count, props, in_vertex = None, 0, [], False
    for line in header:
        words = line.split()
        if not words:
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            in_vertex = words[1] == "vertex"
            if in_vertex:
                count = int(words[2])
        elif words[0] == "property" and in_vertex:
            if words[1] == "list":
                raise ValueError(f"{path}: list properties on vertices are not supported")
            props.append((words[2], PLY_TYPES[words[1]]))
    names = [p[0] for p in props]
    if not {"x", "y", "z"} <= set(names):
        raise ValueError(f"{path}: vertices have no x, y, z")
    if fmt == "ascii":
        rows = body.decode("ascii").split("\n")[:count]
        table = np.array([r.split()[:len(names)] for r in rows], dtype=np.float64)
        return table[:, [names.index(c) for c in "xyz"]]
    order = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(n, order + t) for n, t in props])
    table = np.frombuffer(body, dtype=dtype, count=count)
    return np.stack([table[c].astype(np.float64) for c in "xyz"], 1)


def write_ply(path, points: np.ndarray) -> None:
    """Binary little-endian PLY with float32 x, y, z (the 3DMatch fragment format)."""
    pts = np.ascontiguousarray(points, dtype="<f4")
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(pts)}\n"
              "property float x\nproperty float y\nproperty float z\nend_header\n")
    Path(path).write_bytes(header.encode("ascii") + pts.tobytes())


def read_gt_log(path) -> List[tuple]:
    lines = [l.split() for l in Path(path).read_text().splitlines() if l.strip()]
    out = []
    for k in range(0, len(lines), 5):
        i, j = int(lines[k][0]), int(lines[k][1])
        t = np.array([[float(x) for x in lines[k + r]] for r in range(1, 5)])
        out.append((i, j, t))
    return out


@dataclass
class Pair:
    scene: str
    ref_id: int
    src_id: int
    t_ref_src: np.ndarray
    benchmark: str

    def fragment(self, root: Path, k: int) -> Path:
        return root / "fragments" / self.scene / f"cloud_bin_{k}.ply"


def list_pairs(root, benchmarks=("3DMatch", "3DLoMatch")) -> List[Pair]:
    root = Path(root)
    pairs = []
    for bench in benchmarks:
        base = root / "benchmarks" / bench
        if not base.is_dir():
            continue
        for scene_dir in sorted(p for p in base.iterdir() if p.is_dir()):
            for i, j, t in read_gt_log(scene_dir / "gt.log"):
                pairs.append(Pair(scene_dir.name, i, j, t, bench))
    return pairs


def cap_points(points: np.ndarray, spacing: float, limit: int) -> np.ndarray:
    """Equivariant thinning for training: radius-subsample at `spacing`, then, while more than `limit` points
    remain, subsample the kept points again at a 1.25× larger radius. Returns the kept points in input order."""
    from .geometry import radius_subsample, visit_order  # needs torch; the rest of this module does not

    centred = points - points.mean(0)
    order = visit_order(centred)
    kept = radius_subsample(centred, order, spacing)
    radius = spacing
    while limit and len(kept) > limit:
        radius *= 1.25
        kept = radius_subsample(centred, kept, radius)
    return points[np.sort(kept)]


class FragmentCache:
    """Loads fragments once, thinned by `cap_points`; keyed by (scene, id), optionally cached on disk."""

    def __init__(self, root, spacing: Optional[float], limit: Optional[int], disk: Optional[Path] = None):
        self.root, self.spacing, self.limit, self.disk = Path(root), spacing, limit, disk
        self._cache: Dict[tuple, np.ndarray] = {}

    def get(self, scene: str, k: int) -> np.ndarray:
        key = (scene, k)
        if key not in self._cache:
            cached = self.disk / scene / f"{k}.npy" if self.disk else None
            if cached is not None and cached.exists():
                pts = np.load(cached)
            else:
                pts = read_ply(self.root / "fragments" / scene / f"cloud_bin_{k}.ply")
                if self.spacing:
                    pts = cap_points(pts, self.spacing, self.limit or 0)
                if cached is not None:
                    cached.parent.mkdir(parents=True, exist_ok=True)
                    np.save(cached, pts)
            self._cache[key] = pts
        return self._cache[key]
