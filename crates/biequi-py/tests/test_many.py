"""Pickling a Registrar and biequi.register_many (issue 28): results in order and bitwise equal to serial
calls, on local threads and on a Dask LocalCluster of two worker processes."""

from __future__ import annotations

import pickle
import shutil

import numpy as np
import pytest

import biequi
from conftest import assert_same_result, moved_pairs


def test_pickle_carries_the_weights_not_the_path(tmp_path, tiny_path, golden):
    path = tmp_path / "model.safetensors"
    shutil.copy(tiny_path, path)
    reg = biequi.Registrar(path, max_points=0, refine_iterations=0, voxel_size=0.03)
    blob = pickle.dumps(reg)
    path.unlink()  # a worker need not have the file
    copy = pickle.loads(blob)
    assert len(blob) > tiny_path.stat().st_size
    assert copy.voxel_size == 0.03 and copy.config == reg.config
    assert_same_result(copy.register(golden["ref.points"], golden["src.points"]),
                       reg.register(golden["ref.points"], golden["src.points"]))


def test_threads_travel_only_when_given(tiny_path):
    assert pickle.loads(pickle.dumps(biequi.Registrar(tiny_path, threads=1))).threads == 1
    # None stays None: a copy on another machine uses that machine's cores.
    assert pickle.loads(pickle.dumps(biequi.Registrar(tiny_path)))._options == {}


@pytest.mark.skipif(biequi.embedded_weights() is None, reason="this build embeds no model")
def test_pickle_of_the_embedded_model_names_it(golden):
    reg = biequi.Registrar(max_points=0)
    blob = pickle.dumps(reg)
    assert len(blob) < 1000, "the embedded weights must not travel"
    copy = pickle.loads(blob)
    assert copy._native.weights == reg._native.weights
    assert_same_result(copy.register(golden["ref.points"], golden["src.points"]),
                       reg.register(golden["ref.points"], golden["src.points"]))
    with pytest.raises(biequi.WeightsError, match="pickled with the embedded model 'other.safetensors'"):
        biequi._unpickle_registrar(None, "other.safetensors", {})


@pytest.fixture(scope="module")
def batch(tmp_path_factory, golden):
    """Six pairs with six different answers, two of them given as .npy paths."""
    pairs = moved_pairs(golden, 6)
    folder = tmp_path_factory.mktemp("pairs")
    for i in (1, 4):
        ref, src = folder / f"ref{i}.npy", folder / f"src{i}.npy"
        np.save(ref, pairs[i][0])
        np.save(src, pairs[i][1])
        pairs[i] = (ref, str(src))
    return pairs


@pytest.fixture(scope="module")
def serial(registrar, batch):
    return [registrar.register(*[biequi.read_point_cloud(c) if not isinstance(c, np.ndarray) else c for c in p])
            for p in batch]


@pytest.mark.parametrize("workers", [1, 3])
def test_local_threads_keep_order_and_results(registrar, batch, serial, workers):
    got = registrar.register_many(batch, workers=workers)
    assert len(got) == len(serial)
    for g, w in zip(got, serial):
        assert_same_result(g, w)
    assert len({g.transform.tobytes() for g in got}) == len(batch)


def test_module_function(tiny_path, batch, serial):
    got = biequi.register_many(batch[:2], weights=tiny_path, threads=2, max_points=0, refine_iterations=0)
    for g, w in zip(got, serial):
        assert_same_result(g, w)


def test_bad_pairs_fail_before_anything_runs(registrar, golden):
    x = golden["ref.points"]
    with pytest.raises(biequi.InputTypeError, match=r"pairs\[1\] must be a \(reference, source\) pair, got ndarray"):
        registrar.register_many([(x, x), x])
    with pytest.raises(biequi.InputTypeError, match=r"pairs\[0\] must be a \(reference, source\) pair, got tuple"):
        registrar.register_many([(x, x, x)])
    with pytest.raises(biequi.InputError, match=r"pairs\[1\] source must be an \(N, 3\) array.*got shape \(5, 2\)"):
        registrar.register_many([(x, x), (x, np.zeros((5, 2)))])
    with pytest.raises(biequi.InputError, match="workers must be at least 1"):
        registrar.register_many([(x, x)], workers=0)


def test_a_failed_pair_raises_or_takes_its_place(registrar, batch, serial, tmp_path):
    missing = tmp_path / "missing.ply"
    pairs = [batch[0], (batch[0][0], missing), batch[2]]
    with pytest.raises(FileNotFoundError, match=r"pairs\[1\]: .*missing.ply"):
        registrar.register_many(pairs)
    got = registrar.register_many(pairs, return_exceptions=True)
    assert isinstance(got[1], FileNotFoundError) and "missing.ply" in str(got[1])
    assert_same_result(got[0], serial[0])
    assert_same_result(got[2], serial[2])


def test_dask_local_cluster_of_two_processes_matches_serial_calls(registrar, batch, serial, tmp_path):
    distributed = pytest.importorskip(
        "distributed", reason="dask.distributed is not installed (pip install biequi[dask]); skipping the Dask test"
    )
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  local_directory=str(tmp_path)) as cluster, distributed.Client(cluster) as client:
        got = registrar.register_many(batch, client)
        for g, w in zip(got, serial):
            assert_same_result(g, w)
        missing = tmp_path / "missing.ply"
        mixed = registrar.register_many([batch[0], (missing, batch[0][1])], client, return_exceptions=True)
        assert_same_result(mixed[0], serial[0])
        assert isinstance(mixed[1], FileNotFoundError) and "pairs[1]" in str(mixed[1])
        with pytest.raises(biequi.InputError, match="workers= is for local threads"):
            registrar.register_many(batch, client, workers=2)
