"""`aquawam eval`: plans, resume without loss or duplication, re-scoring, the JSON."""

import json

import pytest

from aquawam_edge.cli import main
from benchmarks.eval_tasks import evaluate, plan_trials, records_for
from sim.tasks.records import RecordStore


def test_paper_protocol_is_700_trials():
    plan, skipped = plan_trials("all", None)
    assert len(plan) == 700 and not skipped
    plan, skipped = plan_trials("all", 2, "tight_endpoint")
    assert {t for t, _ in plan} == {"goto charge station", "goto water tower"} and len(skipped) == 18


def test_resume_loses_and_duplicates_nothing(tmp_path):
    plan = [("pick red factory", 0), ("goto charge station", 0)]
    evaluate("expert", plan[:1], tmp_path, progress=False)  # an "interrupted" run: first trial only
    store = evaluate("expert", plan, tmp_path, progress=False)
    keys = [r.key for r in store.load()]
    assert sorted(keys) == sorted(plan) and len(keys) == len(set(keys))
    again = evaluate("expert", plan, tmp_path, progress=False)  # nothing left to run
    assert [r.key for r in again.load()] == keys


@pytest.mark.parametrize("other", [dict(policy="law"), dict(dvl_dropout=True), dict(perturbation="heading")])
def test_a_run_folder_of_other_trials_is_refused_not_reported_as_these(tmp_path, other, capsys):
    """Resuming keys trials by (task, trial): another policy's, perturbation's or DVL protocol's run
    in the same folder would otherwise be reported as this one's without a trial being flown."""
    from benchmarks.eval_tasks import RunFolderMismatchError

    plan = [("goto charge station", 0)]
    evaluate("expert", plan, tmp_path, progress=False)
    args = {"policy": "expert", "perturbation": "none", "dvl_dropout": False, **other}
    with pytest.raises(RunFolderMismatchError, match="holds trials of policy 'expert'"):
        evaluate(args["policy"], plan, tmp_path, args["perturbation"], args["dvl_dropout"], progress=False)
    assert [r.policy for r in RecordStore(tmp_path).load()] == ["expert"]


def test_stricter_judge_rescores_saved_trajectories(tmp_path):
    plan = [("goto charge station", 1)]
    store = evaluate("expert", plan, tmp_path, progress=False)
    official = records_for(store, plan, "official")
    strict = records_for(RecordStore(tmp_path), plan, "strict-0.25")
    assert official[0].judge == "official" and strict[0].judge == "strict-0.25"
    assert strict[0].success <= official[0].success


def test_cli_json_and_plot(tmp_path, capsys):
    out = tmp_path / "eval.json"
    rc = main(["eval", "--tasks", "follow boat", "--trials", "1", "--workers", "1", "--no-progress",
               "--out", str(tmp_path / "run"), "--json", str(out), "--plot", "follow boat:0"])
    assert rc == 0
    doc = json.loads(out.read_text())
    rec = doc["trials"][0]
    assert {"task", "family", "trial", "success", "duration_s", "path_length_m", "stages_done", "stages_total"} <= set(rec)
    assert doc["summary"]["trials"] == 1 and rec["success"] is True
    assert (tmp_path / "run" / "plots" / "follow_boat__0000.png").stat().st_size > 1000
    assert "Overall SR" in capsys.readouterr().out


def test_unknown_policy_is_a_clear_error():
    from sim.policies import make_policy

    with pytest.raises(KeyError, match="registered"):
        make_policy("nope")


def test_expert_one_trial_per_task(tmp_path):
    """The always-on protocol: one trial of each of the 20 tasks (the target is ≥ 90 % per family
    over the full 700; the seeded first trials all succeed)."""
    from sim.tasks.metrics import family_rows

    plan, _ = plan_trials("all", 1)
    store = evaluate("expert", plan, tmp_path, workers=2, progress=False)
    recs = store.load()
    assert len(recs) == 20
    rows = family_rows(recs)
    assert all(row.successes == row.trials for row in rows.values()), rows


def test_grasp_breakdown_sorts_every_grasp_trial(tmp_path):
    from benchmarks.eval_tasks import grasp_breakdown
    from sim.tasks.judges import grasp_attempts

    plan = [("pick red factory", 0), ("goto charge station", 0)]
    ok = records_for(evaluate("expert", plan, tmp_path / "expert", progress=False), plan, "official")
    store = evaluate("law-p", plan[:1], tmp_path / "lawp", progress=False)  # the P-only law: fails
    bad = records_for(store, plan[:1], "official")
    assert grasp_breakdown(RecordStore(tmp_path / "expert"), ok) == {"success": 1, "never_closed": 0,
                                                                      "outside_window": 0, "not_held": 0}
    b = grasp_breakdown(store, bad)
    assert sum(b.values()) == 1 and b["success"] == 0 and not bad[0].success
    first = next(iter(grasp_attempts(store.trajectory(bad[0]))), None)
    want = "never_closed" if first is None else "outside_window" if not first["in_window"] else "not_held"
    assert b[want] == 1


def test_a_learned_policys_run_folder_is_resumed_only_with_its_bundle(tmp_path, monkeypatch):
    """The folder records the bundle's identity: resuming with AQUAWAM_BUNDLE pointing elsewhere
    would have mixed two bundles' trials in one table."""
    import shutil

    from benchmarks import eval_tasks as E
    from export.runtime_policy import DEFAULT_BUNDLE

    plan = [("goto charge station", 0)]
    monkeypatch.setattr(E, "_run_one_star", lambda job: pytest.fail("a trial was flown"))
    E._check_bundle(tmp_path, "aquawam", False)  # as evaluate() does before the first trial
    doc = json.loads((tmp_path / E.RUN_FILE).read_text())
    assert doc["bundle"] == str(DEFAULT_BUNDLE) and len(doc["bundle_identity"]) == 64
    other = tmp_path / "other-bundle"
    shutil.copytree(DEFAULT_BUNDLE, other)
    m = json.loads((other / "manifest.json").read_text())
    m["trust"] = {**m["trust"], "kappa": m["trust"]["kappa"] + 1.0}  # another calibration: another bundle
    (other / "manifest.json").write_text(json.dumps(m))
    monkeypatch.setenv("AQUAWAM_BUNDLE", str(other))
    with pytest.raises(E.RunFolderMismatchError, match="another bundle"):
        evaluate("aquawam", plan, tmp_path, progress=False)
    monkeypatch.delenv("AQUAWAM_BUNDLE")
    E._check_bundle(tmp_path, "aquawam", True)  # the same bundle: accepted


def test_a_trial_that_raises_is_reported_and_the_others_are_recorded(tmp_path, monkeypatch, capsys):
    from benchmarks import eval_tasks as E

    real = E.run_one

    def flaky(policy, task, trial, *rest):
        if trial == 0:
            raise RuntimeError("physics diverged")
        return real(policy, task, trial, *rest)

    monkeypatch.setattr(E, "run_one", flaky)
    store = evaluate("expert", [("goto charge station", 0), ("goto charge station", 1)], tmp_path, progress=False)
    assert [r.key for r in store.load()] == [("goto charge station", 1)]
    assert store.errors == [(("goto charge station", 0), "RuntimeError: physics diverged")]
