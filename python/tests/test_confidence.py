"""biequi_ref.confidence: the metrics, the fit and the metadata rewrite that keeps every tensor byte."""
import json
import struct

import numpy as np
import pytest

from biequi_ref import confidence as c


def test_auroc_counts_ordered_pairs_ties_half():
    assert c.auroc(np.array([0.9, 0.1]), np.array([1.0, 0.0])) == 1.0
    assert c.auroc(np.array([0.5, 0.5]), np.array([1.0, 0.0])) == 0.5
    # As the engine's metrics::auroc test: 3 of 4 pairs ordered, one tie.
    assert c.auroc(np.array([0.8, 0.4, 0.4, 0.2]), np.array([1.0, 1.0, 0.0, 0.0])) == 3.5 / 4


def test_ece_of_binned_probabilities():
    p = np.array([0.7, 0.7, 0.7])
    assert c.ece(p, np.array([1.0, 0.0, 1.0])) == pytest.approx(abs(0.7 - 2 / 3))
    assert c.ece(np.array([0.05, 0.95]), np.array([0.0, 1.0])) == pytest.approx(0.05)


def test_logistic_fit_recovers_a_known_model():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4000, 2))
    y = (rng.uniform(size=4000) < 1 / (1 + np.exp(-(0.5 + 2 * x[:, 0] - x[:, 1])))).astype(float)
    w = c.logistic_fit(x, y, l2=0.0)
    assert np.allclose(w, [0.5, 2.0, -1.0], atol=0.2), w


def test_confidence_matches_the_engine_formula():
    model = {"bias": -1.0, "features": [
        {"signal": "inlier_ratio", "transform": "identity", "mean": 0.1, "scale": 0.1, "weight": 2.0},
        {"signal": "inlier_count", "transform": "log1p", "mean": 3.0, "scale": 1.0, "weight": 0.5}]}
    z = -1.0 + 2.0 * (0.3 - 0.1) / 0.1 + 0.5 * (np.log(100.0) - 3.0)
    assert c.confidence(model, {"inlier_ratio": 0.3, "inlier_count": 99}) == pytest.approx(1 / (1 + np.exp(-z)))
    assert c.confidence(model, None) == 0.0


def test_metadata_rewrite_keeps_every_tensor_byte(tmp_path):
    body = np.arange(12, dtype="<f4").tobytes()
    header = {"__metadata__": {"format_version": "1"},
              "a": {"dtype": "F32", "shape": [3, 4], "data_offsets": [0, len(body)]}}
    text = json.dumps(header).encode()
    src = tmp_path / "w.safetensors"
    src.write_bytes(struct.pack("<Q", len(text)) + text + body)
    dst = tmp_path / "out.safetensors"
    c.set_metadata(src, dst, "confidence", '{"version": 1}')
    data = dst.read_bytes()
    (n,) = struct.unpack("<Q", data[:8])
    assert n % 8 == 0
    h = json.loads(data[8:8 + n])
    assert h["__metadata__"] == {"format_version": "1", "confidence": '{"version": 1}'}
    assert h["a"] == header["a"] and data[8 + n:] == body
    assert c.read_model(dst) == {"version": 1}
