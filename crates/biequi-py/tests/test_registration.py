"""A real registration through the wheel: the golden transform, bi-equivariance seen from Python,
GIL release, thread-count independence and fork safety."""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
import warnings

import numpy as np
import pytest

import biequi
from conftest import apply, rigid


def test_golden_transform_and_result_shape(registrar, golden):
    r = registrar.register(golden["ref.points"], golden["src.points"])
    assert isinstance(r, biequi.RegistrationResult)
    assert r.transform.shape == (4, 4) and r.transform.dtype == np.float64
    np.testing.assert_allclose(r.transform, golden["transform"], atol=1e-5)
    np.testing.assert_array_equal(r.transform[3], [0, 0, 0, 1])
    k = len(r.correspondences)
    assert k >= 3
    assert r.correspondences.shape == (k, 2) and r.correspondences.dtype == np.int64
    assert r.correspondences.min() >= 0 and r.correspondences.max() < 2000
    assert r.scores.shape == (k,) and r.scores.dtype == np.float32
    assert np.all((r.scores > 0) & (r.scores <= 1))
    assert r.inliers.dtype == np.bool_ and int(r.inliers.sum()) == r.inlier_count
    assert r.inlier_ratio == pytest.approx(r.inlier_count / k)
    assert r.timings["total"] > 0 and "backbone" in r.timings
    assert len(r.num_superpoints) == 2
    np.testing.assert_array_equal(r.rotation, r.transform[:3, :3])
    # The golden tiny file carries no confidence model: signals, but no confidence and no verdict.
    assert r.confidence is None and r.verdict is None
    assert r.signals["inlier_ratio"] == pytest.approx(r.inlier_ratio)
    assert r.signals["inlier_count"] == r.inlier_count


def test_bi_equivariance(registrar, golden):
    x, y = golden["ref.points"], golden["src.points"]
    base = registrar.register(x, y)
    for seed in range(3):
        t1, t2 = rigid(2 * seed + 1), rigid(2 * seed + 2)
        moved = registrar.register(apply(t1, x), apply(t2, y))
        # register(T1·X, T2·Y) = T1 · T · T2⁻¹
        np.testing.assert_allclose(moved.transform, t1 @ base.transform @ np.linalg.inv(t2), atol=1e-6)
        np.testing.assert_array_equal(moved.correspondences, base.correspondences)
        for name, v in base.signals.items():
            assert moved.signals[name] == pytest.approx(v, abs=1e-6), name
        np.testing.assert_allclose(moved.scores, base.scores, rtol=1e-4, atol=1e-6)


def test_swapping_inputs_inverts(registrar, golden):
    fwd = registrar.register(golden["ref.points"], golden["src.points"])
    bwd = registrar.register(golden["src.points"], golden["ref.points"])
    np.testing.assert_allclose(bwd.transform @ fwd.transform, np.eye(4), atol=5e-2)


def test_thread_count_does_not_change_the_result(tiny_path, golden):
    one = biequi.Registrar(tiny_path, threads=1).register(golden["ref.points"], golden["src.points"])
    two = biequi.Registrar(tiny_path, threads=2).register(golden["ref.points"], golden["src.points"])
    np.testing.assert_array_equal(one.transform, two.transform)
    np.testing.assert_array_equal(one.correspondences, two.correspondences)


def test_gil_is_released(registrar, golden):
    x, y = golden["ref.points"], golden["src.points"]
    # With the GIL held for the whole call this thread would stall for about the call's duration, every time; a
    # call of ~25 ms can also meet one scheduling hiccup of that size on a busy machine, so the best of three counts.
    stalls = []
    for _ in range(3):
        t0 = time.perf_counter()
        registrar.register(x, y)
        duration = time.perf_counter() - t0
        worker = threading.Thread(target=registrar.register, args=(x, y))
        stamps = []
        worker.start()
        while worker.is_alive():
            stamps.append(time.perf_counter())
        worker.join()
        gaps = np.diff(stamps) if len(stamps) > 1 else np.array([duration])
        stalls.append((gaps.max() / duration, gaps.max(), duration))
    ratio, gap, duration = min(stalls)
    assert ratio < 0.5, f"main thread stalled {gap:.3f} s of a {duration:.3f} s call (best of 3)"


def _child(weights, x, y, q):
    try:
        q.put(biequi.Registrar(weights, threads=2, max_points=0, refine_iterations=0).register(x, y).transform)
    except BaseException as e:  # pragma: no cover - reported to the parent
        q.put(repr(e))


def _child_reuse(q):
    try:
        q.put(_SHARED["reg"].register(_SHARED["x"], _SHARED["y"]).transform)
    except BaseException as e:  # pragma: no cover
        q.put(repr(e))


_SHARED: dict = {}


def registrar_weights() -> str:
    from conftest import GOLDEN

    return str(GOLDEN / "tiny.safetensors")


@pytest.mark.skipif(not hasattr(mp, "get_context") or "fork" not in mp.get_all_start_methods(), reason="no fork")
def test_safe_after_fork(registrar, golden):
    x, y = golden["ref.points"], golden["src.points"]
    want = registrar.register(x, y).transform  # the parent's pool now exists
    _SHARED.update(reg=registrar, x=x, y=y)
    ctx = mp.get_context("fork")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # Python ≥ 3.12 warns about fork with threads
        # the parent's registrar (its pool's threads do not exist in the child) and a fresh one
        for target, args in [(_child_reuse, ()), (_child, (registrar_weights(), x, y))]:
            q = ctx.Queue()
            p = ctx.Process(target=target, args=(*args, q))
            p.start()
            got = q.get(timeout=120)
            p.join(timeout=30)
            assert not isinstance(got, str), got
            np.testing.assert_array_equal(got, want)
            assert p.exitcode == 0


def test_one_shot_register(tiny_path, golden):
    r = biequi.register(golden["ref.points"], golden["src.points"], weights=tiny_path, threads=1, max_points=0,
                        refine_iterations=0)
    np.testing.assert_allclose(r.transform, golden["transform"], atol=1e-5)


def test_registrar_properties(registrar, tiny_path):
    assert registrar.threads == 2
    assert registrar.config["d_model"] == 16
    assert registrar.voxel_size is None
    assert "tiny.safetensors" in repr(registrar)
    r = biequi.Registrar(tiny_path.read_bytes(), voxel_size=0.05)
    assert r.voxel_size == 0.05


def test_voxel_size_scales_every_length(tiny_path, golden):
    # Data 10× larger with a 10× larger voxel size gives the same rotation and a 10× translation.
    x, y = golden["ref.points"], golden["src.points"]
    base = biequi.Registrar(tiny_path).register(x, y)
    big = biequi.Registrar(tiny_path, voxel_size=0.25).register(10 * x, 10 * y)
    np.testing.assert_allclose(big.transform[:3, :3], base.transform[:3, :3], atol=1e-6)
    np.testing.assert_allclose(big.transform[:3, 3], 10 * base.transform[:3, 3], atol=1e-5)
    assert big.voxel_size == 0.25 and base.voxel_size == biequi.Registrar(tiny_path).config["voxel_size"]


def test_prepared_clouds_register_like_arrays(registrar, tiny_path, golden):
    x, y = golden["ref.points"], golden["src.points"]
    plain = registrar.register(x, y)
    px, py = registrar.prepare(x), registrar.prepare(y, role="source")
    assert isinstance(px, biequi.PreparedCloud) and 0 < px.num_points <= len(x)
    assert px.voxel_size == plain.voxel_size
    for a, b in [(px, y), (x, py), (px, py)]:
        r = registrar.register(a, b)
        np.testing.assert_array_equal(r.transform, plain.transform)
        np.testing.assert_array_equal(r.correspondences, plain.correspondences)
    with pytest.raises(biequi.InputError, match="role"):
        registrar.prepare(x, role="map")
    with pytest.raises(biequi.InputError, match="another Registrar"):
        biequi.Registrar(tiny_path).register(px, y)


@pytest.mark.skipif(biequi.embedded_weights() is None, reason="this build embeds no model")
def test_a_second_look_keeps_the_more_confident_answer(golden):
    x, y = golden["ref.points"], golden["src.points"]
    once = biequi.Registrar(second_look=0.0, threads=2).register(x, y)
    always = biequi.Registrar(second_look=1.0, threads=2).register(x, y)
    assert (once.looks, once.max_points) == (1, biequi.TRAINING_POINT_LIMIT)
    assert always.looks == 2 and always.max_points in (biequi.TRAINING_POINT_LIMIT, biequi.TRAINING_POINT_LIMIT * 3 // 2)
    assert always.confidence >= once.confidence
    if always.max_points == biequi.TRAINING_POINT_LIMIT:
        np.testing.assert_array_equal(always.transform, once.transform)
