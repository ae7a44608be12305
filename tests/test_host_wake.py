"""benchmarks/host_wake: the shipped predictor's rollout timed back to back, after a sleep, after a spin
and beside a twin, with the core's GEMM rate (what the host does to a call, apart from its work)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_every_mode_is_timed_on_the_same_call_and_rated_against_back_to_back(tmp_path):
    pytest.importorskip("onnx")
    out = tmp_path / "wake.json"
    # A fresh interpreter: the tool's sessions have private pools, which a global pool would refuse.
    res = subprocess.run([sys.executable, "-m", "benchmarks.host_wake", "--dim", "35", "--batch", "8", "--runs", "3",
                          "--warmup", "1", "--gaps-ms", "0.2", "1", "--json", str(out)],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    import json

    doc = json.loads(out.read_text())
    modes = doc["modes"]
    assert list(modes) == ["back to back", "after sleep 0.2 ms", "after sleep 1 ms", "after spin 0.2 ms",
                           "after spin 1 ms", "beside a twin"]
    assert modes["back to back"]["p50_vs_back_to_back"] == 1.0
    assert modes["beside a twin"]["calls"] == 6 and all(m["calls"] == 3 for k, m in modes.items() if k != "beside a twin")
    assert doc["gflop_per_call"] > 0 and doc["core_gemm_gflops"]["best"] == max(doc["core_gemm_gflops"]["before"], doc["core_gemm_gflops"]["after"]) > 0
    assert all(m["p50_ms"] > 0 and m["gflops_at_p50"] > 0 for m in modes.values())
    assert "back to back" in res.stdout and "beside a twin" in res.stdout


def test_measure_refuses_a_pause_that_is_no_pause():
    from benchmarks.host_wake import measure

    with pytest.raises(ValueError, match="gaps > 0"):
        measure(None, {}, runs=1, gaps_s=(0.0,))
