"""metrics.overlap_constraint and scripts/overlap-constraint: which overlaps pin down a rigid motion."""
import numpy as np

from biequi_ref.data import write_ply
from biequi_ref.metrics import overlap_constraint

SCRIPT_NAME = "overlap-constraint"


def grid(u, v, spacing=0.01):
    a, b = np.meshgrid(np.arange(0, u, spacing), np.arange(0, v, spacing), indexing="ij")
    return np.stack([a.ravel(), b.ravel()], 1)


def face(axis, size=1.0, offset=0.0):
    """A size × size square of points at 1 cm in the plane {x_axis = offset}."""
    uv = grid(size, size)
    return np.insert(uv, axis, offset, axis=1)


def rigid(seed):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    t = np.eye(4)
    t[:3, :3] = q * np.sign(np.linalg.det(q))
    t[:3, 3] = rng.normal(size=3)
    return t


def apply(t, p):
    return p @ t[:3, :3].T + t[:3, 3]


def pair(reference):
    """(reference, source, T_ref_src): the source is the reference moved by the inverse of a random pose."""
    t = rigid(1)
    return reference, apply(np.linalg.inv(t), reference), t


def test_a_plane_leaves_three_motions_free():
    ev = overlap_constraint(*pair(face(2)))
    assert ev[2] < 1e-6 and ev[3] > 0.05


def test_two_planes_leave_the_slide_along_their_crease_free():
    ev = overlap_constraint(*pair(np.vstack([face(2), face(0)])))
    # Not 0: normals at the crease average both faces.
    assert ev[0] < 1e-3 and ev[1] > 0.01


def test_a_box_corner_pins_every_motion():
    ev = overlap_constraint(*pair(np.vstack([face(0), face(1), face(2)])))
    assert ev[0] > 0.02


def test_no_overlap_gives_zeros():
    ref = face(2)
    assert np.all(overlap_constraint(ref, ref + [0.0, 0.0, 1.0], np.eye(4)) == 0)


def test_independent_of_the_pose_of_either_cloud():
    corner = np.vstack([face(0), face(1), face(2, offset=0.3)[::3]])
    # Jittered, so that no two neighbours tie (on the exact grid rounding would pick among equals).
    corner += np.random.default_rng(4).normal(scale=1e-3, size=corner.shape)
    ref, src, t = pair(corner)
    a, b = rigid(2), rigid(3)
    # Moving the reference by a and the source by b changes the ground truth to a · t · b⁻¹.
    moved = overlap_constraint(apply(a, ref), apply(b, src), a @ t @ np.linalg.inv(b))
    assert np.allclose(moved, overlap_constraint(ref, src, t), atol=1e-10)


def test_script_bins_pairs_and_counts_outcomes(script, tmp_path):
    """A scene of a wall (fragments 0, 2) and a room corner (fragments 1, 3): one pair of each kind."""
    frags = tmp_path / "fragments" / "s"
    frags.mkdir(parents=True)
    wall, corner = face(2), np.vstack([face(0), face(1), face(2)])
    for k, cloud in enumerate([wall, corner, wall, corner]):
        write_ply(frags / f"cloud_bin_{k}.ply", cloud)
    bench = tmp_path / "benchmarks" / "3DMatch" / "s"
    bench.mkdir(parents=True)
    eye = "\n".join(" ".join(map(str, row)) for row in np.eye(4))
    bench.joinpath("gt.log").write_text(f"0 2 4\n{eye}\n1 3 4\n{eye}\n0 1 4\n{eye}\n")
    results = tmp_path / "eval.csv"
    results.write_text("scene,reference,source,pose,success\ns,0,2,0,0\ns,1,3,0,1\ns,1,3,1,0\n")

    baseline = tmp_path / "fpfh.txt"  # baseline_fpfh's JSON lines: one per pair, then a summary
    baseline.write_text('{"scene": "s", "pair": [0, 2], "success": true}\n{"scene": "s", "pair": [1, 3], '
                        '"success": false}\n{"benchmark": "3DMatch", "pairs": 2}\n')
    assert script.outcomes(baseline) == {("s", 0, 2): True, ("s", 1, 3): False}

    eig = script.constraints(tmp_path, "3DMatch")
    assert sorted(eig) == [("s", 0, 2), ("s", 1, 3)]  # consecutive fragments are not scored
    assert sorted(script.constraints(tmp_path, "3DMatch", all_pairs=True)) == [("s", 0, 1), ("s", 0, 2), ("s", 1, 3)]
    rows = script.table(eig, {"m": script.outcomes(results)})
    assert rows[2] == "| e₁ < 0.005 | 1 | 0 |"
    assert rows[-2] == "| e₁ ≥ 0.02 | 1 | 1 |"
    assert rows[-1] == "| all | 2 | 1 |"
    # One scene: of its two pairs only the corner is constrained, and the method registered it.
    assert script.recalls(eig, {"m": script.outcomes(results)}) == [
        "recall if exactly the pairs at e₁ ≥ 0.005 register: 50.0 %",
        "m: recall on the pairs at e₁ ≥ 0.005: 100.0 %",
    ]
