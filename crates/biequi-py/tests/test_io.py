"""biequi.read_point_cloud on files written here and on the real scans when present."""

from __future__ import annotations

import numpy as np
import pytest

import biequi
from conftest import DATA


def test_ascii_ply_and_xyz(tmp_path):
    p = tmp_path / "a.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nproperty uchar red\nend_header\n1 2 3 255\n4 5 6.5 0\n")
    a = biequi.read_point_cloud(p)
    assert a.dtype == np.float64 and a.shape == (2, 3) and a.flags.c_contiguous
    np.testing.assert_array_equal(a, [[1, 2, 3], [4, 5, 6.5]])
    q = tmp_path / "a.csv"
    q.write_text("x,y,z\n1,2,3\n4,5,6.5\n")
    np.testing.assert_array_equal(biequi.read_point_cloud(str(q)), a)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("order", ["C", "F"])
def test_npy(tmp_path, dtype, order):
    x = np.random.default_rng(0).normal(size=(50, 3)).astype(dtype)
    p = tmp_path / "x.npy"
    np.save(p, np.asarray(x, order=order))
    np.testing.assert_array_equal(biequi.read_point_cloud(p), x.astype(np.float64))


def test_bad_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="missing.ply"):
        biequi.read_point_cloud(tmp_path / "missing.ply")
    cut = tmp_path / "cut.ply"
    cut.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n")
    with pytest.raises(biequi.PointCloudFileError, match=r"cut.ply: PLY: truncated after 1 of 3 vertices"):
        biequi.read_point_cloud(cut)
    n = tmp_path / "bad.npy"
    np.save(n, np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"\(4, 2\)"):
        biequi.read_point_cloud(n)
    u = tmp_path / "x.bin"
    u.write_text("1 2 3\n")
    with pytest.raises(biequi.PointCloudFileError, match="unknown point cloud format"):
        biequi.read_point_cloud(u)


@pytest.mark.skipif(not DATA.is_dir(), reason=f"no real data at {DATA}")
def test_real_scans():
    frag = biequi.read_point_cloud(DATA / "3dmatch/fragments/7-scenes-redkitchen/cloud_bin_0.ply")
    assert frag.shape == (18977, 3) and np.isfinite(frag).all()
    assert biequi.read_point_cloud(DATA / "bunny/bun000.ply").shape == (40256, 3)
    assert biequi.read_point_cloud(DATA / "lidar/source.ply").shape == (69792, 3)
    assert biequi.read_point_cloud(DATA / "readers/cloud_bin_0.pcd").shape == (3903, 3)
