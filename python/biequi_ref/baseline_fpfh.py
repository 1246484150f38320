"""Classical baseline on a 3DMatch-layout dataset: Open3D FPFH features + RANSAC, scored like `biequi eval`.

    pip install open3d-cpu      # and Debian's libusb-1.0-0 for `import open3d`
    python -m biequi_ref.baseline_fpfh DIR [--benchmark 3DMatch] [--voxel 0.05] [--all-pairs]
    python -m biequi_ref.baseline_fpfh PAIRS.tsv [--voxel 0.0025 --rmse 0.01]

Success is the official 3DMatch test (gt.info: eᵀΣe/Σ₀₀ < 0.2², e = [t; q_xyz] of T_gt⁻¹·T_est (`official_error`); only pairs with
j − i > 1 unless --all-pairs); recall is averaged per scene, then over scenes. A pairs.tsv list (columns source,
reference, T_ref_src_row_major; paths relative to it) is scored like `biequi eval PAIRS.tsv`: success when the RMSE
of the source points under the estimate against the ground truth is below --rmse.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from .data import read_gt_log, read_ply
from .metrics import registration_errors


def read_gt_info(path):
    lines = [l.split() for l in Path(path).read_text().splitlines() if l.strip()]
    out = {}
    for k in range(0, len(lines), 7):
        i, j = int(lines[k][0]), int(lines[k][1])
        out[(i, j)] = np.array([[float(x) for x in lines[k + r]] for r in range(1, 7)])
    return out


def official_error(t_est: np.ndarray, t_gt: np.ndarray, info: np.ndarray) -> float:
    """eᵀΣe/Σ₀₀ with e = [t; q_xyz] of ΔT = T_gt⁻¹·T_est, q the unit quaternion of ΔR (Hamilton, w ≥ 0: the rotation
    by θ about a is q_xyz = sin(θ/2)·a). This is the toolbox's Matlab `[t; -dcm2quat(R)(2:4)]` (its dcm2quat
    describes the transposed rotation), the Python ports' `[t, mat2quat(R)[1:]]`, and `biequi eval`'s
    `metrics::transform_error`; with Σ = Σ_p gᵀg, g = [I | −[p]×], it is the mean of |t + q × p|²."""
    delta = np.linalg.inv(t_gt) @ t_est
    r = delta[:3, :3]
    w = np.sqrt(max(0.0, 1.0 + np.trace(r))) / 2
    if w > 1e-8:
        q = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]) / (4 * w)
    else:  # w = 0, a half turn (a failed pair anyway): the axis' magnitudes from the diagonal
        q = np.sqrt(np.maximum(0.0, (1 + 2 * np.diag(r) - np.trace(r)) / 4))
    e = np.concatenate([delta[:3, 3], q])
    return float(e @ info @ e / info[0, 0])


def fpfh_ransac(src: np.ndarray, ref: np.ndarray, voxel: float) -> np.ndarray:
    import open3d as o3d
    reg = o3d.pipelines.registration

    def prep(points):
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(voxel)
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        feat = reg.compute_fpfh_feature(pcd, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
        return pcd, feat

    (ps, fs), (pr, fr) = prep(src), prep(ref)
    result = reg.registration_ransac_based_on_feature_matching(
        ps, pr, fs, fr, True, 1.5 * voxel, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel)],
        reg.RANSACConvergenceCriteria(100000, 0.999))
    return np.asarray(result.transformation)


def list_pairs(path: Path):
    """(source, reference, T_ref_src) per row of a pairs.tsv list."""
    rows = [l.split("\t") for l in path.read_text().splitlines() if l.strip()]
    head = [h.strip() for h in rows[0]]
    cs, cr, ct = head.index("source"), head.index("reference"), head.index("T_ref_src_row_major")
    return [(path.parent / r[cs].strip(), path.parent / r[cr].strip(),
             np.array([float(v) for v in r[ct].split()]).reshape(4, 4)) for r in rows[1:]]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root")
    p.add_argument("--benchmark", default="3DMatch")
    p.add_argument("--voxel", type=float, default=0.05)
    p.add_argument("--all-pairs", action="store_true")
    p.add_argument("--rmse", type=float, default=0.2, help="success threshold of a pairs.tsv list (input units)")
    args = p.parse_args(argv)
    import open3d as o3d
    o3d.utility.random.seed(0)
    root = Path(args.root)
    if root.is_file():
        results = []
        for src_path, ref_path, t_gt in list_pairs(root):
            src, ref = read_ply(src_path), read_ply(ref_path)
            t0 = time.perf_counter()
            rmse = registration_errors(fpfh_ransac(src, ref, args.voxel), t_gt, src)["rmse"]
            results.append(rmse < args.rmse)
            print(json.dumps({"pair": [ref_path.name, src_path.name], "rmse": rmse, "success": results[-1],
                              "seconds": round(time.perf_counter() - t0, 3)}))
        print(json.dumps({"pairs": len(results), "registration_recall": float(np.mean(results))}))
        return
    per_scene = {}
    for scene_dir in sorted((root / "benchmarks" / args.benchmark).iterdir()):
        info = read_gt_info(scene_dir / "gt.info")
        for i, j, t_gt in read_gt_log(scene_dir / "gt.log"):
            if j - i <= 1 and not args.all_pairs:
                continue
            ref = read_ply(root / "fragments" / scene_dir.name / f"cloud_bin_{i}.ply")
            src = read_ply(root / "fragments" / scene_dir.name / f"cloud_bin_{j}.ply")
            t0 = time.perf_counter()
            t_est = fpfh_ransac(src, ref, args.voxel)
            err = official_error(t_est, t_gt, info[(i, j)])
            per_scene.setdefault(scene_dir.name, []).append(err < 0.2 ** 2)
            print(json.dumps({"scene": scene_dir.name, "pair": [i, j], "error": err, "success": err < 0.04,
                              "seconds": round(time.perf_counter() - t0, 3)}))
    recalls = [float(np.mean(v)) for v in per_scene.values()]
    print(json.dumps({"benchmark": args.benchmark, "pairs": sum(len(v) for v in per_scene.values()),
                      "registration_recall": float(np.mean(recalls)) if recalls else None}))


if __name__ == "__main__":
    main()
