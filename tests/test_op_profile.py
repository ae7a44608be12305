"""benchmarks/op_profile: onnxruntime's profile of the shipped predictor's rollout graph, by operator."""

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
print("ok")
"""
    # A fresh interpreter: profiling sessions have private pools, which a global pool would refuse.
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-3000:]
