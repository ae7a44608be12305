"""benchmarks/op_profile: onnxruntime's profile of the shipped predictor's rollout graph (or of its
token part), by operator."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_profile_of_the_shipped_rollout_names_its_operators_and_shares():
    pytest.importorskip("onnx")
    code = """
from benchmarks.op_profile import profile
from pathlib import Path
r = profile(Path("models/aquawam-v1"), dim=35, batch=8, runs=2)
shares = [s for _, s in r["by_type"].values()]
assert r["operators"] > 0 and "Gemm" in r["by_type"] and abs(sum(shares) - 1.0) < 1e-9, r
t = profile(Path("models/aquawam-v1"), dim=19, runs=2, part="token")  # E_phi: its GRU, no candidate layer
assert t["part"] == "token" and t["batch"] is None and "GRU" in t["by_type"] and "GRU" not in r["by_type"], t
print("ok")
"""
    # A fresh interpreter: profiling sessions have private pools, which a global pool would refuse.
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-3000:]
