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
