"""scripts/reproduce-small retrains the shipped file: its chain of legs, printed by DRY_RUN=1, must end with the
step and the trainer flags that the shipped file's metadata records, and each leg must start from what an
earlier leg wrote."""
import json
import os
import shlex
import subprocess
from pathlib import Path

from biequi_ref.weights import read_metadata

ROOT = Path(__file__).resolve().parents[2]
# Pairs per epoch of the 40-scene training set (models/README.md, "Training"): the meshes run's epochs end at
# multiples of it.
EPOCH_PAIRS = 2587


def chain(tmp_path):
    env = {**os.environ, "DRY_RUN": "1", "ASSETS": "assets", "BIEQUI_HOME": str(tmp_path)}
    out = subprocess.run([str(ROOT / "scripts" / "reproduce-small")], env=env, check=True, capture_output=True,
                         text=True).stdout
    return [shlex.split(line) for line in out.splitlines()]


def flags(words):
    """`--name value` pairs after the program, keyed like the trainer's argparse namespace."""
    start = next(i for i, w in enumerate(words) if w.startswith("--"))
    return {words[i][2:].replace("-", "_"): words[i + 1] for i in range(start, len(words), 2)}


def test_chain_ends_at_the_shipped_file(tmp_path):
    steps = chain(tmp_path)
    legs = [s for s in steps if "scripts/train-small" in s]
    last = flags(legs[-1])
    shipped = json.loads(read_metadata(ROOT / "models" / "biequi-small.safetensors")["training"])
    assert int(last["stop_at"]) == shipped["step"]
    for name in ("lr", "val_every", "lomatch_repeats", "threads", "epochs", "checkpoint_every"):
        assert float(last[name]) == float(shipped["args"][name]), name
    copy, compare = steps[-2:]
    assert copy[0] == "cp" and copy[1].endswith(f"step-{shipped['step']:06d}.safetensors")
    assert compare[1:] == ["scripts/compare-runs", "weights", "models/biequi-small.safetensors", copy[2]]


def test_each_leg_starts_from_an_earlier_legs_output(tmp_path):
    written, reached = set(), {}
    for step in chain(tmp_path):
        if "scripts/train-small" in step:
            run = next(w.split("=", 1)[1] for w in step if w.startswith("RUN="))
            f = flags(step)
            stop = int(f["stop_at"])
            assert stop > reached.get(run, 0), f"{run} goes forward"
            if "init_weights" in f:
                assert run not in reached, "only a fresh run directory starts from weights"
                assert f["init_weights"] in written, f"{f['init_weights']} is written before it is read"
            if "extra_data" in f:
                assert f["extra_data"].rsplit(":", 1)[0] in written, "the real fragments are made before a leg reads them"
            reached[run] = stop
            # The trainer writes a snapshot at every validation: every N steps and at each epoch's end (only the
            # meshes run's epoch ends are read, and only they are counted).
            validations = range(int(f["val_every"]), stop + 1, int(f["val_every"]))
            epoch_ends = range(EPOCH_PAIRS, stop + 1, EPOCH_PAIRS) if "lomatch_repeats" not in f else ()
            written |= {f"{run}/snapshots/step-{s:06d}.safetensors" for s in (*validations, *epoch_ends)}
        elif "--average" in step:
            inputs = step[step.index("--average") + 1:step.index("--out")]
            assert all(p in written for p in inputs), inputs
            written.add(step[step.index("--out") + 1])
        elif "biequi_ref.tum" in step:
            written.add(step[step.index("--out") + 1])
        elif step[0] == "cp":
            assert step[1] in written
            written.add(step[2])
        else:
            assert "scripts/compare-runs" in step and step[-1] in written
