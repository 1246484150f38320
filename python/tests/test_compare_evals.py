"""scripts/compare-evals: the ship rule on hand-made evaluation reports."""
import pytest

SCRIPT_NAME = "compare-evals"


def report(sets):
    """`sets`: label -> list of (rr, pairs, inlier ratio) per scene; the set's ratio is the mean over scenes."""
    out = {}
    for label, scenes in sets.items():
        rows = [{"scene": f"s{i}", "rr": rr, "pairs": n, "inlier_ratio": ir} for i, (rr, n, ir) in enumerate(scenes)]
        out[label] = {"scenes": rows, "overall": {"inlier_ratio": sum(ir for _, _, ir in scenes) / len(scenes)}}
    return {"sets": out}


BASE = {"a": [(1.0, 4, 0.10), (0.5, 4, 0.08), (0.5, 2, 0.06)], "b": [(0.0, 3, 0.02), (1.0, 3, 0.04)]}


def shifted(shift_a, shift_b, rr_first=1.0):
    """BASE with every inlier ratio of set a and b moved by the given per-scene shifts."""
    a = [(rr_first if i == 0 else rr, n, ir + d) for i, ((rr, n, ir), d) in enumerate(zip(BASE["a"], shift_a))]
    b = [(rr, n, ir + d) for (rr, n, ir), d in zip(BASE["b"], shift_b)]
    return report({"a": a, "b": b})


def test_uniform_gain_passes(script):
    row = script.compare(report(BASE), shifted([0.01, 0.01, 0.01], [0.002, 0.002]))
    assert row["passes"], row["reasons"]
    assert row["total"] == 4 + 2 + 1 + 0 + 3
    mean, se, wins, n = row["cells"][0][3:]
    assert mean == pytest.approx(1.0) and se == pytest.approx(0.0, abs=1e-12) and (wins, n) == (3, 3)


def test_a_set_lower_beyond_its_noise_fails_even_with_a_higher_mean(script):
    row = script.compare(report(BASE), shifted([0.05, 0.05, 0.05], [-0.004, -0.006]))
    assert not row["passes"]
    assert row["reasons"] == ["b: more than one standard error lower"]


def test_a_set_lower_within_its_noise_passes(script):
    # Differences -0.4 and +0.2 points: mean -0.1, standard error 0.3.
    row = script.compare(report(BASE), shifted([0.01, 0.01, 0.01], [-0.004, 0.002]))
    assert row["passes"], row["reasons"]


def test_fewer_pairs_fail(script):
    row = script.compare(report(BASE), shifted([0.01, 0.01, 0.01], [0.002, 0.002], rr_first=0.5))
    assert row["reasons"] == ["synthetic pairs 8 < 10"]


def test_reports_of_different_scenes_are_refused(script):
    other = report({"a": BASE["a"][:2], "b": BASE["b"]})
    with pytest.raises(ValueError, match="different scenes"):
        script.compare(report(BASE), other)


REAL = {"real val 3DMatch": [(0.5, 4, 0.20), (0.5, 4, 0.10)], "real val 3DLoMatch": [(0.25, 4, 0.05), (0.5, 4, 0.04)]}


def with_real(synthetic, real_rr_first=0.5):
    """A report of `synthetic` plus the real validation sets, the first real scene at the given recall."""
    out = dict(synthetic["sets"])
    rows = dict(REAL)
    rows["real val 3DMatch"] = [(real_rr_first, 4, 0.20), rows["real val 3DMatch"][1]]
    out.update(report(rows)["sets"])
    return {"sets": out}


def test_more_real_pairs_pass_despite_a_lower_synthetic_set(script):
    row = script.compare(with_real(report(BASE)), with_real(shifted([0.05, 0.05, 0.05], [-0.004, -0.006]), 0.75))
    assert row["passes"] and row["real"] == 3 + 2 + 1 + 2


def test_fewer_real_pairs_fail_despite_a_better_synthetic_split(script):
    row = script.compare(with_real(report(BASE)), with_real(shifted([0.01, 0.01, 0.01], [0.002, 0.002]), 0.25))
    assert row["reasons"] == ["real pairs 6 < 7"]


def test_equal_real_pairs_fall_back_to_the_synthetic_rule(script):
    passing = script.compare(with_real(report(BASE)), with_real(shifted([0.01, 0.01, 0.01], [0.002, 0.002])))
    failing = script.compare(with_real(report(BASE)), with_real(shifted([0.05, 0.05, 0.05], [-0.004, -0.006])))
    assert passing["passes"] and failing["reasons"] == ["b: more than one standard error lower"]
