"""Training runs on a 3DMatch-layout dataset, resumes exactly where it stopped, and continues from a snapshot."""
import dataclasses
import json

import numpy as np
import pytest
from safetensors.torch import load_file

from biequi_ref import train
from biequi_ref.data import list_pairs, read_ply, write_ply
from biequi_ref.synthetic import overlapping_pair


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    for s in range(2):
        scene = f"scene{s}"
        (root / "fragments" / scene).mkdir(parents=True)
        (root / "benchmarks" / "3DMatch" / scene).mkdir(parents=True)
        ref, src, t = overlapping_pair(seed=10 + s, n_points=1200)
        write_ply(root / "fragments" / scene / "cloud_bin_0.ply", ref)
        write_ply(root / "fragments" / scene / "cloud_bin_1.ply", src)
        rows = "\n".join("\t".join(f"{v:.12e}" for v in r) for r in t)
        (root / "benchmarks" / "3DMatch" / scene / "gt.log").write_text(f"0\t1\t2\n{rows}\n")
    return root


def test_dataset_reading(dataset):
    pairs = list_pairs(dataset)
    assert [(p.scene, p.ref_id, p.src_id) for p in pairs] == [("scene0", 0, 1), ("scene1", 0, 1)]
    ref = read_ply(dataset / "fragments" / "scene0" / "cloud_bin_0.ply")
    assert ref.shape == (1200, 3)


def run(dataset, out, *extra):
    train.main(["--data", str(dataset), "--run", str(out), "--config", "tiny", "--epochs", "2",
                "--threads", "1", "--point-limit", "1000", "--val-every", "3", *extra])


def test_resume_is_exact(dataset, tmp_path):
    run(dataset, tmp_path / "straight")
    run(dataset, tmp_path / "interrupted", "--stop-after", "3")
    run(dataset, tmp_path / "interrupted")
    a = load_file(str(tmp_path / "straight" / "last.safetensors"))
    b = load_file(str(tmp_path / "interrupted" / "last.safetensors"))
    assert a.keys() == b.keys()
    for k in a:
        assert np.array_equal(a[k].numpy(), b[k].numpy()), k
    lines = (tmp_path / "interrupted" / "metrics.jsonl").read_text().splitlines()
    assert sum('"loss"' in l for l in lines) == 4, "each of the 2 × 2 steps is logged once"


def test_stop_at_builds_a_run_in_legs(dataset, tmp_path):
    """Legs that stop at absolute steps, one of them rerun, end with the weights of one straight run."""
    run(dataset, tmp_path / "straight")
    legs = tmp_path / "legs"
    for stop in ("1", "3", "3"):
        run(dataset, legs, "--stop-at", stop)
        assert max(losses(legs)) == int(stop)
    run(dataset, legs)
    a = load_file(str(tmp_path / "straight" / "last.safetensors"))
    b = load_file(str(legs / "last.safetensors"))
    for k in a:
        assert np.array_equal(a[k].numpy(), b[k].numpy()), k
    lines = (legs / "metrics.jsonl").read_text().splitlines()
    assert sum('"loss"' in l for l in lines) == 4, "the rerun leg trained nothing"


def losses(run_dir):
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    return {r["step"]: r for r in map(json.loads, lines) if "loss" in r}


def test_continue_from_snapshot(dataset, tmp_path):
    """A run started from a mid-epoch snapshot takes the next step on the same pair with the same weights."""
    run(dataset, tmp_path / "straight")
    snapshot = tmp_path / "straight" / "snapshots" / "step-000003.safetensors"
    run(dataset, tmp_path / "continued", "--init-weights", str(snapshot))
    straight, continued = losses(tmp_path / "straight"), losses(tmp_path / "continued")
    assert sorted(continued) == [4], "only the epoch's remaining step is trained"
    assert continued[4]["epoch"] == 1 and continued[4]["scene"] == straight[4]["scene"]
    assert continued[4]["loss"] == pytest.approx(straight[4]["loss"], rel=1e-6)


def test_runs_share_a_fragment_cache(dataset, tmp_path):
    """With --fragment-cache the thinned fragments live there, and a second run reads them without rewriting."""
    shared = tmp_path / "thinned"
    run(dataset, tmp_path / "first", "--fragment-cache", str(shared))
    cached = sorted((shared / "fragments-0.0125-1000").rglob("*.npy"))
    assert len(cached) == 4, "two fragments in each of the two scenes"
    written = [f.stat().st_mtime_ns for f in cached]
    run(dataset, tmp_path / "second", "--fragment-cache", str(shared))
    assert [f.stat().st_mtime_ns for f in cached] == written
    assert not list((tmp_path / "second").glob("fragments-*")), "nothing is thinned into the run directory"
    a = load_file(str(tmp_path / "first" / "last.safetensors"))
    b = load_file(str(tmp_path / "second" / "last.safetensors"))
    for k in a:
        assert np.array_equal(a[k].numpy(), b[k].numpy()), k


def test_low_overlap_pairs_repeat(dataset):
    high, low = list_pairs(dataset)
    low = dataclasses.replace(low, benchmark="3DLoMatch")
    assert train.repeat_low_overlap([high, low], 1) == [high, low]
    assert train.repeat_low_overlap([high, low], 3) == [high, low, low, low]
    with pytest.raises(SystemExit):
        train.repeat_low_overlap([high, low], 0)


def test_unconstrained_pairs_are_left_out(dataset, tmp_path):
    """Pairs below --min-constraint go, the others stay in order; a pair without a row is an error."""
    pairs = list_pairs(dataset)
    assert len(pairs) >= 2
    table = tmp_path / "e1.tsv"
    rows = ["scene\ti\tj\te1"] + [f"{q.scene}\t{q.ref_id}\t{q.src_id}\t{0.003 if k == 0 else 0.02}"
                                  for k, q in enumerate(pairs)]
    table.write_text("\n".join(rows) + "\n")
    assert train.drop_unconstrained(pairs, [table], 0.005) == pairs[1:]
    assert train.drop_unconstrained(pairs, [table], 0.0) == pairs
    run(dataset, tmp_path / "run", "--constraint-tables", str(table))
    trained = losses(tmp_path / "run")
    assert len(trained) == 2 * (len(pairs) - 1), "each of the 2 epochs trains only the constrained pairs"
    assert {r["scene"] for r in trained.values()} == {q.scene for q in pairs[1:]}
    table.write_text("\n".join(rows[:-1]) + "\n")
    with pytest.raises(SystemExit, match="no row for"):
        train.drop_unconstrained(pairs, [table], 0.005)


def test_extra_data_is_mixed_in_with_its_repeats(dataset, tmp_path):
    """--extra-data ROOT:2 lists each pair of ROOT twice per epoch, reads its fragments from ROOT and thins them in
    the run directory; a scene name found in two roots is refused."""
    extra = tmp_path / "extra"
    (extra / "fragments" / "real0").mkdir(parents=True)
    (extra / "benchmarks" / "3DLoMatch" / "real0").mkdir(parents=True)
    ref, src, t = overlapping_pair(seed=30, n_points=1200)
    write_ply(extra / "fragments" / "real0" / "cloud_bin_0.ply", ref)
    write_ply(extra / "fragments" / "real0" / "cloud_bin_1.ply", src)
    rows = "\n".join("\t".join(f"{v:.12e}" for v in r) for r in t)
    (extra / "benchmarks" / "3DLoMatch" / "real0" / "gt.log").write_text(f"0\t1\t2\n{rows}\n")
    run(dataset, tmp_path / "mixed", "--epochs", "1", "--extra-data", f"{extra}:2")
    scenes = [json.loads(l)["scene"] for l in (tmp_path / "mixed" / "metrics.jsonl").read_text().splitlines()
              if '"loss"' in l]
    assert sorted(scenes) == ["real0", "real0", "scene0", "scene1"]
    assert (tmp_path / "mixed" / "extra-extra" / "fragments-0.0125-1000" / "real0" / "0.npy").exists()
    with pytest.raises(SystemExit, match="also in another training root"):
        run(dataset, tmp_path / "clash", "--extra-data", str(dataset))
    with pytest.raises(SystemExit, match="REPEATS"):
        run(dataset, tmp_path / "bad", "--extra-data", f"{extra}:0")


def test_stop_seconds_exports_the_last_step(dataset, tmp_path):
    """A time budget ends the run after the step that used it up, with that step's snapshot and checkpoint,
    and a rerun resumes from there."""
    out = tmp_path / "burst"
    run(dataset, out, "--stop-seconds", "1e-9")
    assert max(losses(out)) == 1, "the first step ends a budget already spent"
    assert (out / "snapshots" / "step-000001.safetensors").exists()
    run(dataset, out)
    assert sorted(losses(out)) == [1, 2, 3, 4]
