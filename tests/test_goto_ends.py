"""benchmarks.goto_ends: an eval run's gotos re-judged, with where each ended."""

from __future__ import annotations

import pytest

pytest.importorskip("mujoco")

from benchmarks.goto_ends import goto_ends, main  # noqa: E402


def test_the_end_error_is_the_judges_and_only_gotos_count(tmp_path, capsys):
    from benchmarks.eval_tasks import evaluate
    from sim.tasks.judges import get_judge
    from sim.tasks.records import RecordStore
    from sim.tasks.worlds import trial_spec

    evaluate("expert", [("goto charge station", 0), ("follow boat", 0)], tmp_path / "run", progress=False)
    r = goto_ends(tmp_path / "run")
    store = RecordStore(tmp_path / "run")
    rec = next(x for x in store.load() if x.task == "goto charge station")
    want = get_judge("official")(trial_spec(rec.task, 0), store.trajectory(rec)).details["end_error_m"]
    assert r["n"] == 1 and r["successes"] == 1 and r["end_error_m"] == [pytest.approx(want)]
    assert r["end_error_m"][0] <= 1.0
    assert main([str(tmp_path / "run")]) == 0
    assert "1/1 gotos within the 1.0 m ball" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="no records.jsonl"):
        goto_ends(tmp_path / "missing")
