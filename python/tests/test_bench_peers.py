"""The peer benchmark's pieces that need no peer: torch-free import, densification, recall, missing peers."""
import subprocess
import sys
from pathlib import Path

import numpy as np

from biequi_ref import bench_peers as bp

PYTHON_DIR = Path(__file__).resolve().parents[1]


def test_imports_without_torch():
    code = "import sys, biequi_ref.bench_peers; assert 'torch' not in sys.modules, 'torch was imported'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=PYTHON_DIR)


def test_densify_stays_on_the_surface():
    rng = np.random.default_rng(3)
    plane = np.column_stack([rng.random(2000), rng.random(2000), np.zeros(2000)])  # z = 0
    dense = bp.densify(plane, 30000, seed=0, noise=1e-4)
    assert dense.shape == (30000, 3)
    np.testing.assert_array_equal(dense[:2000], plane)  # the originals come first
    assert np.abs(dense[:, 2]).max() < 1e-3  # new points lie in the tangent plane, up to the noise
    assert dense[:, :2].min() > -0.05 and dense[:, :2].max() < 1.05


def test_recall_is_per_scene_then_over_scenes():
    rows = [{"scene": "a", "success": True}, {"scene": "a", "success": False}, {"scene": "a", "success": False},
            {"scene": "a", "success": False}, {"scene": "b", "success": True}]
    assert bp.recall(rows) == (0.25 + 1.0) / 2


def test_missing_peer_is_reported_not_raised(tmp_path, capsys):
    args = type("A", (), {"biequi": str(tmp_path / "no-biequi"), "threads": 2, "voxel": 0.05})()
    methods = bp.make_methods(args)
    name, method, why = methods[0]
    assert name == "biequi" and method is None and "missing" in why
    bp.print_table([{"method": name, "set": "x", "pairs": 3, "missing": why, "recall": None, "median_s": None,
                     "points": None, "stages": None}], 2)
    assert "not installed" in capsys.readouterr().out


def test_official_error_matches_the_info_matrix_definition():
    """Σ = Σ_p gᵀg with g = [I | −[p]×] (how gt.info is built from the overlap points): eᵀΣe/Σ₀₀ is then the mean
    of |t + q × p|² with q_xyz = sin(θ/2)·axis, the sign `biequi eval` and the Python ports use."""
    from biequi_ref.baseline_fpfh import official_error
    rng = np.random.default_rng(5)
    pts = rng.normal(size=(500, 3)) + [0.5, -1.0, 2.0]
    g = np.zeros((len(pts), 3, 6))
    g[:, :, :3] = np.eye(3)
    x, y, z = pts.T
    g[:, 0, 4], g[:, 0, 5], g[:, 1, 3], g[:, 1, 5], g[:, 2, 3], g[:, 2, 4] = z, -y, -z, x, y, -x
    info = np.einsum("nki,nkj->ij", g, g)
    axis, angle, t = np.array([2.0, -1.0, 0.5]) / np.linalg.norm([2.0, -1.0, 0.5]), 0.1, np.array([0.03, 0.0, -0.02])
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    t_est = np.eye(4)
    t_est[:3, :3] = np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k
    t_est[:3, 3] = t
    q = np.sin(angle / 2) * axis
    expect = np.mean(np.sum((t + np.cross(q, pts)) ** 2, axis=1))
    assert abs(official_error(t_est, np.eye(4), info) - expect) < 1e-12 * max(1.0, expect)
