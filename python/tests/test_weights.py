"""Export → load reproduces a model exactly; every kind of broken weight file is rejected by name."""
import json

import numpy as np
import pytest
import torch
from safetensors.torch import load_file, save_file

from biequi_ref import config
from biequi_ref.synthetic import overlapping_pair
from biequi_ref import export
from biequi_ref.weights import WeightsError, average_snapshots, load_model, random_model, read_metadata, save_model


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp("w") / "tiny.safetensors"
    model = random_model(config.tiny(), seed=9)
    save_model(model, path, name="test")
    return model, path


def rewrite(src, dst, tensors=None, metadata=None):
    from safetensors import safe_open
    with safe_open(str(src), framework="pt") as f:
        meta = dict(f.metadata())
    state = load_file(str(src))
    if tensors:
        tensors(state)
    if metadata:
        metadata(meta)
    save_file(state, str(dst), metadata=meta)


def test_roundtrip_reproduces_outputs_exactly(saved):
    model, path = saved
    loaded = load_model(path)
    for (k, a), (k2, b) in zip(model.state_dict().items(), loaded.state_dict().items()):
        assert k == k2 and torch.equal(a, b), k
    ref, src, _ = overlapping_pair(seed=1, n_points=1500)
    a, b = model.register(ref, src), loaded.register(ref, src)
    assert np.array_equal(a.transform, b.transform)
    assert np.array_equal(a.ref_indices, b.ref_indices) and np.array_equal(a.scores, b.scores)


def test_metadata_describes_the_model(saved):
    _, path = saved
    from safetensors import safe_open
    with safe_open(str(path), framework="pt") as f:
        meta = f.metadata()
    assert meta["format_version"] == "1" and meta["architecture"] == "biequiformer"
    assert config.ModelConfig.from_json(meta["config"]) == config.tiny()


def test_wrong_shape_names_the_tensor(saved, tmp_path):
    _, path = saved
    bad = tmp_path / "bad.safetensors"
    rewrite(path, bad, tensors=lambda s: s.__setitem__("fine.gram.weight", torch.zeros(3, 3)))
    with pytest.raises(WeightsError, match=r"fine\.gram\.weight.*shape \(3, 3\), expected \(8, 16\)"):
        load_model(bad)


def test_missing_and_unused_tensors_are_named(saved, tmp_path):
    _, path = saved
    bad = tmp_path / "missing.safetensors"
    rewrite(path, bad, tensors=lambda s: s.pop("transformer.out_proj.bias"))
    with pytest.raises(WeightsError, match=r"missing tensor transformer\.out_proj\.bias"):
        load_model(bad)
    extra = tmp_path / "extra.safetensors"
    rewrite(path, extra, tensors=lambda s: s.__setitem__("backbone.stray", torch.zeros(2)))
    with pytest.raises(WeightsError, match=r"never uses: backbone\.stray"):
        load_model(extra)


def test_wrong_dtype_version_and_architecture(saved, tmp_path):
    _, path = saved
    cases = {
        "dtype": dict(tensors=lambda s: s.__setitem__("fine.dustbin", torch.ones(1, dtype=torch.float64))),
        "version": dict(metadata=lambda m: m.__setitem__("format_version", "2")),
        "arch": dict(metadata=lambda m: m.__setitem__("architecture", "geotransformer")),
        "config": dict(metadata=lambda m: m.__setitem__("config", json.dumps({"knn": 3}))),
    }
    expected = {"dtype": r"fine\.dustbin has dtype", "version": "format_version '2'",
                "arch": "architecture 'geotransformer'", "config": "invalid config"}
    for name, kw in cases.items():
        bad = tmp_path / f"{name}.safetensors"
        rewrite(path, bad, **kw)
        with pytest.raises(WeightsError, match=expected[name]):
            load_model(bad)


def test_corrupt_file_is_an_error(saved, tmp_path):
    _, path = saved
    data = path.read_bytes()
    for i, blob in enumerate([b"", b"garbage", data[: len(data) // 2], b"\xff" * 8 + data[8:]]):
        bad = tmp_path / f"corrupt{i}.safetensors"
        bad.write_bytes(blob)
        with pytest.raises(WeightsError):
            load_model(bad)


def test_average_is_the_elementwise_mean_and_keeps_the_last_training_record(tmp_path):
    paths = []
    for seed, step in ((1, 4500), (2, 5000)):
        path = tmp_path / f"step-{step}.safetensors"
        save_model(random_model(config.tiny(), seed=seed), path, name="biequi-tiny",
                   training=json.dumps({"epoch": 1, "step": step}))
        paths.append(path)
    a, b = (load_model(p).state_dict() for p in paths)
    mean = average_snapshots(paths).state_dict()
    for k in a:
        assert torch.equal(mean[k], (a[k] + b[k]) / 2), k
    out = tmp_path / "mean.safetensors"
    export.main(["--average", *map(str, paths), "--out", str(out)])
    meta = read_metadata(out)
    assert meta["name"] == "biequi-tiny"
    assert json.loads(meta["training"]) == {"epoch": 1, "step": 5000, "average_of": [4500, 5000]}
    assert all(torch.equal(t, mean[k]) for k, t in load_model(out).state_dict().items())


def test_average_refuses_files_of_different_configs(saved, tmp_path):
    other = tmp_path / "small.safetensors"
    save_model(random_model(config.small(), seed=0), other)
    with pytest.raises(WeightsError, match="small.safetensors: its config differs"):
        average_snapshots([saved[1], other])
    with pytest.raises(WeightsError, match="no weight files"):
        average_snapshots([])


def test_retune_sets_inference_keys_and_keeps_tensors_and_metadata(saved, tmp_path):
    _, path = saved
    out = tmp_path / "retuned.safetensors"
    export.main(["--retune", str(path), "num_correspondences=64", "--out", str(out)])
    before, after = read_metadata(path), read_metadata(out)
    assert json.loads(after["config"]) == {**json.loads(before["config"]), "num_correspondences": 64}
    assert json.loads(after["retuned"]) == {"num_correspondences": 64}
    unchanged = lambda meta: {k: v for k, v in meta.items() if k not in ("config", "retuned")}
    assert unchanged(after) == unchanged(before)
    a, b = load_file(str(path)), load_file(str(out))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    with pytest.raises(SystemExit, match="not an inference key"):
        export.main(["--retune", str(path), "d_model=8", "--out", str(tmp_path / "bad.safetensors")])
