"""scripts/compare-runs: weight and loss differences of two runs, on hand-made weights and metrics."""
import json
import math

import numpy as np
import pytest
from safetensors.numpy import save_file

SCRIPT_NAME = "compare-runs"


def test_weight_difference_is_relative_l2_over_all_tensors(script):
    a = {"w": np.array([3.0, 0.0], np.float32), "b": np.array([4.0], np.float32), "frozen": np.ones(2, np.float32)}
    b = {"w": np.array([3.0, 1.0], np.float32), "b": np.array([4.0], np.float32), "frozen": np.ones(2, np.float32)}
    rel, equal, (worst, worst_rel) = script.weight_difference(a, b)
    assert rel == pytest.approx(1.0 / math.sqrt(9 + 16 + 2))
    assert equal == ["b", "frozen"]
    assert (worst, worst_rel) == ("w", pytest.approx(1.0 / 3.0))
    assert script.weight_difference(a, a)[:2] == (0.0, sorted(a))


@pytest.mark.parametrize("other", [{"w": np.zeros(3, np.float32)}, {"v": np.zeros(2, np.float32)}])
def test_weights_of_another_model_are_refused(script, other):
    with pytest.raises(ValueError):
        script.weight_difference({"w": np.zeros(2, np.float32)}, other)


def metrics(path, losses, scenes=None):
    with open(path, "w") as f:
        for step, loss in enumerate(losses, 1):
            scene = (scenes or {}).get(step, "s")
            row = {"step": step, "loss": loss, "coarse": loss / 2, "fine": loss / 2, "scene": scene}
            f.write(json.dumps(row) + "\n")
        f.write(json.dumps({"step": len(losses), "val_rr": 0.5}) + "\n")  # a validation row: no loss, skipped


def test_loss_bands_and_same_pairs(script, tmp_path):
    metrics(tmp_path / "a.jsonl", [4.0] * 60)
    metrics(tmp_path / "b.jsonl", [4.0] + [4.5] * 9 + [4.0] * 50, scenes={55: "other"})
    bands = script.loss_bands(script.read_losses(tmp_path / "a.jsonl"), script.read_losses(tmp_path / "b.jsonl"))
    assert bands == [(1, 1, 0.0, 0.0, 1, True), (2, 10, 0.5, 0.5, 9, True), (11, 50, 0.0, 0.0, 40, True),
                     (51, 60, 0.0, 0.0, 10, False)]
    run = script.read_losses(tmp_path / "b.jsonl")
    assert script.leading_means(run, 50) == pytest.approx((4.09, 2.045, 2.045))
    assert script.leading_means(run, 100) is None


def test_command_line(script, tmp_path, capsys):
    save_file({"w": np.array([1.0, 2.0], np.float32)}, str(tmp_path / "a.safetensors"), {"training": '{"step": 1}'})
    save_file({"w": np.array([1.0, 2.0], np.float32)}, str(tmp_path / "b.safetensors"))
    script.main(["weights", str(tmp_path / "a.safetensors"), str(tmp_path / "b.safetensors")])
    out = capsys.readouterr().out
    assert "relative L2 difference 0.0000e+00; 1 of 1 tensors bitwise equal" in out
    assert '{"step": 1}' in out and "no training metadata" in out
    (tmp_path / "corrupt.safetensors").write_bytes(b"\xff" * 16)
    (tmp_path / "corrupt.jsonl").write_text("{not json\n")
    for argv in (["weights", str(tmp_path / "a.safetensors"), str(tmp_path / "corrupt.safetensors")],
                 ["losses", str(tmp_path / "corrupt.jsonl"), str(tmp_path / "corrupt.jsonl")], ["sizes", "a", "b"]):
        with pytest.raises(SystemExit) as e:
            script.main(argv)
        assert e.value.code != 0
