"""biequi_ref.tum: back-projection, voxel-vote fusion and the pair lists it writes (on made-up frames)."""
import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from biequi_ref import tum
from biequi_ref.data import list_pairs, read_ply


def test_back_projection_inverts_the_pinhole():
    cam = tum.Camera(500.0, 400.0, 2.0, 1.0)
    depth = np.full((3, 5), 2.0)
    depth[0, 0] = 0.0  # no measurement
    depth[2, 4] = 9.0  # beyond `far`
    pts = tum.back_project(depth, cam, stride=1, near=0.5, far=3.0)
    assert len(pts) == 13
    u = pts[:, 0] * cam.fx / pts[:, 2] + cam.cx
    v = pts[:, 1] * cam.fy / pts[:, 2] + cam.cy
    assert np.allclose(pts[:, 2], 2.0)
    assert np.allclose(u, np.round(u)) and np.allclose(v, np.round(v))


def test_fusion_keeps_what_enough_views_saw_and_averages_it():
    rng = np.random.default_rng(0)
    surface = np.stack(np.meshgrid(np.arange(20) * 0.05 + 0.025, np.arange(20) * 0.05 + 0.025, [0.025]), -1)
    surface = surface.reshape(-1, 3)
    views = [surface + rng.normal(0, 0.002, surface.shape) for _ in range(4)]
    stray = np.array([[5.0, 5.0, 5.0]])
    views[0] = np.concatenate([views[0], stray])
    fused = tum.fuse(views, voxel=0.05, min_views=2)
    assert len(fused) == len(surface)  # the stray point, seen once, is gone
    d, _ = cKDTree(fused).query(surface)
    assert d.max() < 0.004  # one fused point per cube, the noise (σ 2 mm per axis) averaged down
    assert len(tum.fuse(views, voxel=0.05, min_views=5)) == 0


def test_scene_lists_pairs_by_overlap_with_the_fragment_transforms(tmp_path):
    rng = np.random.default_rng(1)
    world = rng.uniform(0, 2, (4000, 3))
    poses = []
    for k, shift in enumerate([0.0, 0.5, 1.9]):
        t = np.eye(4)
        t[:3, :3] = Rotation.from_rotvec([0.0, 0.3 * k, 0.1]).as_matrix()
        t[:3, 3] = (shift, 0.0, 0.0)
        poses.append(t)
    # Fragment k sees the world points with x in [shift, shift + 1], stored in its own frame.
    frags = []
    for t, shift in zip(poses, [0.0, 0.5, 1.9]):
        seen = world[(world[:, 0] >= shift) & (world[:, 0] <= shift + 1.0)]
        inv = np.linalg.inv(t)
        frags.append((seen @ inv[:3, :3].T + inv[:3, 3], t))
    hi, lo = tum.write_scene(tmp_path, "s", frags)
    assert (hi, lo) == (1, 0)  # 0-1 overlap by half; 2 overlaps nothing
    (pair,) = list_pairs(tmp_path)
    assert (pair.ref_id, pair.src_id, pair.benchmark) == (0, 1, "3DMatch")
    ref, src = read_ply(tmp_path / "fragments/s/cloud_bin_0.ply"), read_ply(tmp_path / "fragments/s/cloud_bin_1.ply")
    assert 0.4 < tum.overlap(ref, src, pair.t_ref_src) < 0.6
    assert np.allclose(pair.t_ref_src, np.linalg.inv(poses[0]) @ poses[1], atol=1e-7)
