"""Real training fragments from TUM RGB-D depth frames (../shared/data-train/tum; CC BY 4.0, Sturm et al., IROS 2012).

    python -m biequi_ref.tum --tum ../shared/data-train/tum --out ~/.cache/biequi/data/tum-fragments

Writes a 3DMatch-layout dataset the trainer reads like any other (`--data`, or mixed in by `biequi_ref.mix`):
`fragments/<scene>/cloud_bin_k.ply` and `benchmarks/{3DMatch,3DLoMatch}/<scene>/{gt.log,gt_overlap.log}`.

A fragment fuses a window of consecutive depth frames the way 3DMatch's fragments are made (TSDF fusion of ~50
frames, then points sampled on the fused surface), approximated by voxel voting: every frame is back-projected
into the window's first camera frame, points are pooled per `voxel` cube, and a cube is kept as the mean of its
points when at least `min_views` frames saw it. The vote drops what one frame alone sees (flying pixels, depth
edges), the mean averages the sensor noise as a TSDF does. Windows do not share frames, so no two fragments
share a noise realisation. Pairs are the windows of one sequence whose overlap (share of source points within
`OVERLAP_RADIUS` of the reference under the ground truth) reaches 10 %; above 30 % they are 3DMatch-like, else
3DLoMatch-like: the thresholds of `biequi synth`.
"""
from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .data import write_ply

OVERLAP_RADIUS = 0.0375
MIN_OVERLAP, LO_OVERLAP = 0.1, 0.3
DEPTH_SCALE = 5000.0  # TUM depth PNG: metres = value / 5000


@dataclass(frozen=True)
class Camera:
    fx: float
    fy: float
    cx: float
    cy: float


# The README's intrinsics (depth registered to the RGB camera). freiburg1's distortion is left out, as in the
# README's own checks.
FREIBURG1 = Camera(517.3, 516.5, 318.6, 255.3)
FREIBURG3 = Camera(535.4, 539.2, 320.1, 247.6)


@dataclass
class Frame:
    depth_png: Path
    t_world_cam: np.ndarray  # 4×4 camera-to-world


def pose_matrix(tx, ty, tz, qx, qy, qz, qw) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = Rotation.from_quat([qx, qy, qz, qw]).as_matrix()
    t[:3, 3] = (tx, ty, tz)
    return t


def read_depth(path: Path) -> np.ndarray:
    """Metres, 0 where the sensor measured nothing."""
    from PIL import Image  # only needed to build the fragments, not by the trainer or the tests

    return np.asarray(Image.open(path), dtype=np.float64) / DEPTH_SCALE


def back_project(depth: np.ndarray, cam: Camera, stride: int, near: float, far: float) -> np.ndarray:
    """Camera-frame points of the pixels (every `stride`-th row and column) with near ≤ depth ≤ far."""
    v, u = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    z = depth[v, u]
    ok = (z >= near) & (z <= far)
    z, u, v = z[ok], u[ok], v[ok]
    return np.stack([(u - cam.cx) * z / cam.fx, (v - cam.cy) * z / cam.fy, z], 1)


def fuse(clouds: Sequence[np.ndarray], voxel: float, min_views: int) -> np.ndarray:
    """Voxel voting over clouds already in one frame: the mean point of every `voxel` cube seen by at least
    `min_views` of the clouds, in cube order (deterministic)."""
    points = np.concatenate(clouds)
    cells = np.floor(points / voxel).astype(np.int64)
    cells -= cells.min(0)
    dims = cells.max(0) + 1
    key = (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]  # one integer per cube: a fast sort
    cubes, inverse, count = np.unique(key, return_inverse=True, return_counts=True)
    sums = np.stack([np.bincount(inverse, points[:, c], minlength=len(cubes)) for c in range(3)], 1)
    bounds = np.cumsum([0] + [len(c) for c in clouds])
    per_view = np.concatenate([np.unique(inverse[a:b]) for a, b in zip(bounds[:-1], bounds[1:])])
    keep = np.bincount(per_view, minlength=len(cubes)) >= min_views
    return sums[keep] / count[keep, None]


def overlap(reference: np.ndarray, source: np.ndarray, t_ref_src: np.ndarray) -> float:
    moved = source @ t_ref_src[:3, :3].T + t_ref_src[:3, 3]
    d, _ = cKDTree(reference).query(moved, distance_upper_bound=OVERLAP_RADIUS)
    return float(np.mean(np.isfinite(d)))


def freiburg1_rpy(root: Path) -> List[Frame]:
    """Depth frames with the ground-truth pose nearest in time, kept within 20 ms (TUM's associate.py)."""
    gt = np.loadtxt(root / "groundtruth.txt", comments="#")
    frames = []
    for line in (root / "depth.txt").read_text().splitlines():
        if line.startswith("#") or not line.strip():
            continue
        stamp, name = line.split()
        k = int(np.argmin(np.abs(gt[:, 0] - float(stamp))))
        if abs(gt[k, 0] - float(stamp)) < 0.02:
            frames.append(Frame(root / name, pose_matrix(*gt[k, 1:])))
    return frames


def freiburg3_cabinet(root: Path) -> List[Frame]:
    """Key frame k is `depth_imgs/000k_depth_raw.png` with row k of `truth_cam_poses.txt`."""
    rows = [l.split() for l in (root / "truth_cam_poses.txt").read_text().splitlines() if l.strip()]
    return [Frame(root / "depth_imgs" / f"{k:04d}_depth_raw.png", pose_matrix(*map(float, r[1:8])))
            for k, r in enumerate(rows)]


# (scene name, folder, frame lister, camera, frames per fragment). The cabinet's key frames are 0.67 s apart,
# so its windows are short (the README's advice).
SEQUENCES = [
    ("tum-freiburg1-rpy", "freiburg1_rpy", freiburg1_rpy, FREIBURG1, 40),
    ("tum-freiburg3-cabinet", "freiburg3_cabinet", freiburg3_cabinet, FREIBURG3, 6),
]


def make_fragments(frames: Sequence[Frame], cam: Camera, window: int, voxel: float, min_views: int,
                   stride: int, near: float, far: float) -> List[Tuple[np.ndarray, np.ndarray]]:
    """(points in the window's first camera frame, that camera's pose) per window of `window` frames."""
    out = []
    for start in range(0, len(frames) - window + 1, window):
        group = frames[start:start + window]
        anchor = group[0].t_world_cam
        to_anchor = np.linalg.inv(anchor)
        clouds = []
        for f in group:
            pts = back_project(read_depth(f.depth_png), cam, stride, near, far)
            t = to_anchor @ f.t_world_cam
            clouds.append(pts @ t[:3, :3].T + t[:3, 3])
        out.append((fuse(clouds, voxel, min(min_views, len(group))), anchor))
    return out


def write_scene(out: Path, scene: str, fragments: Sequence[Tuple[np.ndarray, np.ndarray]]) -> Tuple[int, int]:
    """Write the fragments and their pair lists; returns the (3DMatch-like, 3DLoMatch-like) pair counts."""
    (out / "fragments" / scene).mkdir(parents=True, exist_ok=True)
    for k, (pts, _) in enumerate(fragments):
        write_ply(out / "fragments" / scene / f"cloud_bin_{k}.ply", pts)
    n = len(fragments)
    lists = {"3DMatch": [], "3DLoMatch": []}
    for i in range(n):
        for j in range(i + 1, n):
            t = np.linalg.inv(fragments[i][1]) @ fragments[j][1]  # maps cloud_bin_j into cloud_bin_i
            ov = overlap(fragments[i][0], fragments[j][0], t)
            if ov >= MIN_OVERLAP:
                lists["3DMatch" if ov > LO_OVERLAP else "3DLoMatch"].append((i, j, t, ov))
    for bench, rows in lists.items():
        d = out / "benchmarks" / bench / scene
        d.mkdir(parents=True, exist_ok=True)
        log = "".join(f"{i}\t{j}\t{n}\n" + "".join(" ".join(f"{v:.8e}" for v in r) + "\n" for r in t)
                      for i, j, t, _ in rows)
        (d / "gt.log").write_text(log)
        (d / "gt_overlap.log").write_text("".join(f"{i},{j},{ov:.6f}\n" for i, j, _, ov in rows))
    return len(lists["3DMatch"]), len(lists["3DLoMatch"])


def main(argv: Optional[Sequence[str]] = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--tum", required=True, help="the TUM folder (../shared/data-train/tum)")
    p.add_argument("--out", required=True, help="dataset root to write")
    p.add_argument("--voxel", type=float, default=0.01, help="fusion cube, metres")
    p.add_argument("--min-views", type=int, default=3, help="frames that must see a cube for it to be kept")
    p.add_argument("--stride", type=int, default=2, help="pixel stride of the back-projection")
    p.add_argument("--near", type=float, default=0.4)
    p.add_argument("--far", type=float, default=3.5, help="3DMatch's fusion range is about this deep")
    a = p.parse_args(argv)
    out = Path(a.out).expanduser()
    for scene, folder, lister, cam, window in SEQUENCES:
        frags = make_fragments(lister(Path(a.tum) / folder), cam, window, a.voxel, a.min_views, a.stride,
                               a.near, a.far)
        hi, lo = write_scene(out, scene, frags)
        sizes = [len(f[0]) for f in frags]
        print(f"{scene}: {len(frags)} fragments ({min(sizes)}-{max(sizes)} points), {hi} 3DMatch-like and {lo} "
              f"3DLoMatch-like pairs")


if __name__ == "__main__":
    main()
