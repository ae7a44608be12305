"""benchmarks.compare_runs: two eval runs trial by trial, with the sign test."""

from __future__ import annotations

import json

import pytest

from benchmarks.compare_runs import compare, main, sign_test


def _run(folder, outcomes):
    """An eval run folder with one record per (task, trial, success, duration)."""
    folder.mkdir()
    lines = []
    for task, trial, ok, dur in outcomes:
        fam = "grasping" if task.startswith("pick") else "navigation"
        lines.append(json.dumps({"task": task, "family": fam, "trial": trial, "success": ok, "duration_s": dur,
                                 "path_length_m": 1.0, "stages_done": int(ok), "stages_total": 1,
                                 "judge": "official", "perturbation": "none", "dvl_dropout": False,
                                 "shortest_path_m": 1.0, "policy": "x", "trajectory": f"{task}_{trial}.npz"}))
    (folder / "records.jsonl").write_text("\n".join(lines) + "\n")
    return folder


def test_sign_test_matches_the_binomial_tails():
    assert sign_test(0, 0) == 1.0
    assert sign_test(3, 3) == 1.0
    assert sign_test(0, 5) == pytest.approx(2 / 32)
    assert sign_test(21, 43) == pytest.approx(0.00815, abs=1e-4)


def test_compare_counts_only_shared_trials_and_who_won(tmp_path, capsys):
    a = _run(tmp_path / "a", [("pick x", 0, True, 20.0), ("pick x", 1, True, 50.0), ("goto y", 0, False, 90.0),
                              ("goto y", 1, True, 40.0)])
    b = _run(tmp_path / "b", [("pick x", 0, True, 25.0), ("pick x", 1, False, 180.0), ("goto y", 0, True, 60.0)])
    r = compare(a, b, before_s=30.0, rejudge=False)  # these records have no trajectories
    assert r["trials"] == 3  # ("goto y", 1) is only in a
    assert r["families"]["grasping"] == {"a": 2, "b": 1, "n": 2}
    assert r["lost"] == [("pick x", 1)] and r["gained"] == [("goto y", 0)]
    assert r["sign_test_p"] == 1.0
    assert r["successes_before_s"]["grasping"] == {"a": 1, "b": 1}
    assert main([str(a), str(b), "--as-recorded"]) == 0
    assert "lost   pick x #1" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no records.jsonl"):
        main([str(a), str(tmp_path / "missing")])


def test_compare_rejudges_saved_trajectories_by_default(tmp_path):
    """A run's recorded verdict is its judge's of the time; the comparison judges as the code does now."""
    from benchmarks.eval_tasks import evaluate

    plan = [("goto charge station", 0)]
    evaluate("expert", plan, tmp_path / "a", progress=False)
    evaluate("expert", plan, tmp_path / "b", progress=False)
    lines = (tmp_path / "b" / "records.jsonl").read_text().replace('"success": true', '"success": false')
    (tmp_path / "b" / "records.jsonl").write_text(lines)  # as if an older judge had failed it
    assert compare(tmp_path / "a", tmp_path / "b", rejudge=False)["lost"] == plan
    assert compare(tmp_path / "a", tmp_path / "b")["lost"] == []
