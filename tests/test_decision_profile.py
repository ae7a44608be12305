"""benchmarks/decision_profile: the pieces of a decision, timed inside decide() only."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from aquawam_edge.planner import Planner, PlannerConfig
from benchmarks.decision_profile import Profiler, profile_workload
from benchmarks.latency import rolling_histories, scene
from fakes.runtime_fakes import FakeEstimator, FakeOutcome, ToyPredictor, play_library

ROOT = Path(__file__).resolve().parents[1]


def _planner() -> Planner:
    return Planner(ToyPredictor(19), ToyPredictor(35), play_library(), FakeEstimator(lambda: np.zeros(3)),
                   FakeOutcome(), PlannerConfig())


def test_the_pieces_are_timed_in_decide_only_and_the_wrappers_come_off():
    import aquawam_edge.planner as planner_module

    planner = _planner()
    before = (planner_module.J, planner_module.track_static_object, type(planner)._load)
    prof = Profiler(planner)
    r = profile_workload(prof, rolling_histories(scene(True), 8), "pulse", runs=5, warmup=1, gap_s=0.0)
    pieces = r["pieces"]
    # The toy predictors have no onnxruntime parts: no token, no rollout; the rest is the planner's own.
    assert {"input check", "candidates", "object track", "scores", "output check", "gripper"} <= set(pieces)
    assert "token" not in pieces and "rollout" not in pieces
    assert pieces["object track"]["calls_per_decision"] == 2  # every candidate's position, the chosen one's rotation
    assert pieces["input check"]["calls_per_decision"] == 1
    assert sum(p["p50_ms"] for p in pieces.values()) <= r["decision_p50_ms"] * 1.5
    assert all(0 < p["share"] < 1 for p in pieces.values())
    prof.decide(rolling_histories(scene(True), 8)[0])
    prof.record = False
    planner.prepare()  # outside decide(): not counted
    assert prof.calls["input check"] == 1
    prof.close()
    assert (planner_module.J, planner_module.track_static_object) == before[:2]
    assert "_load" not in vars(planner) and type(planner)._load is before[2]
    assert "build" not in vars(planner.pulses)


def test_decision_profile_runs_on_a_bundle_and_writes_its_table(tmp_path):
    pytest.importorskip("torch")
    from fakes.tiny_bundle import write_tiny_bundle

    bundle = write_tiny_bundle(tmp_path / "tiny")
    out = tmp_path / "profile.json"
    # A fresh interpreter: the runtime's sessions share one process-wide thread pool.
    res = subprocess.run([sys.executable, "-m", "benchmarks.decision_profile", "--bundle", str(bundle), "--runs", "6",
                          "--warmup", "1", "--gap-ms", "0", "--json", str(out)], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
    doc = json.loads(out.read_text())
    for name, rollouts in (("cruise_decision", 2), ("pulse_decision", 1)):
        r = doc[name]
        assert r["runs"] == 6 and r["decision_p50_ms"] > 0 and name in res.stdout
        assert r["pieces"]["rollout"]["calls_per_decision"] == rollouts
        assert "token" not in r["pieces"]  # each timed decision's token was computed the tick before it
    assert doc["shards"] >= 1 and doc["token_ahead"] is True
    assert doc["token_runs"]["rest"] > 0 and doc["token_runs"]["ahead"] == 2 * (6 + 1 - 1)  # all but each first
