"""benchmarks/prefix_ab: the decisions with and without the token's GRU run ahead (or the token
computed the tick before), in one process."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _prefix_ab(tmp_path, *args: str) -> tuple[dict, str]:
    """prefix_ab on the tiny bundle, 6 runs after 1 warm-up, in a fresh interpreter (the runtime's
    sessions share one process-wide thread pool): (its JSON, its stdout)."""
    pytest.importorskip("torch")
    from fakes.tiny_bundle import write_tiny_bundle

    bundle = write_tiny_bundle(tmp_path / "tiny")
    out = tmp_path / "ab.json"
    res = subprocess.run([sys.executable, "-m", "benchmarks.prefix_ab", "--bundle", str(bundle), "--runs", "6",
                          "--warmup", "1", *args, "--json", str(out)], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-3000:]
    return json.loads(out.read_text()), res.stdout


def test_prefix_ab_times_both_planners_on_the_same_decisions(tmp_path):
    doc, stdout = _prefix_ab(tmp_path)
    for name in ("cruise_decision", "pulse_decision"):
        r = doc[name]
        assert r["runs"] == 6 and 0 <= r["faster_calls"] <= 6 and r["p50_ms"] > 0 and r["without_p50_ms"] > 0
        assert name in stdout
    with_, without = doc["token_runs"]["true"], doc["token_runs"]["false"]
    assert without["rest"] == 0 and with_["rest"] >= 2 * 7 - 2  # all but each workload's first decision
    assert doc["lever"] == "prefix"


def test_prefix_ab_times_the_token_computed_the_tick_before_against_in_the_decision(tmp_path):
    doc, stdout = _prefix_ab(tmp_path, "--lever", "ahead")
    assert doc["lever"] == "ahead" and "ahead: tokens" in stdout
    with_, without = doc["token_runs"]["true"], doc["token_runs"]["false"]
    assert with_["ahead"] == 2 * (7 - 1) and without["ahead"] == 0  # all but each workload's first decision
    assert without["rest"] >= 2 * 7 - 2  # both prepare the rows ahead
