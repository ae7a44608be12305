"""benchmarks.blind_trace on a short dropout trial: the trace starts at the loss, from the last fix.

In a fresh interpreter: the runtime builds onnxruntime's process-wide thread pool, which other
tests' sessions must not meet."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import json, sys
from benchmarks.blind_trace import trace
r = trace("goto charge station", 0, episode_s=11.0)  # the dropout protocol loses the DVL at 8 s
json.dump(r, open(sys.argv[1], "w"))
"""


def test_the_trace_starts_at_the_loss_from_the_last_fix_and_carries_the_current(tmp_path):
    out = tmp_path / "trace.json"
    res = subprocess.run([sys.executable, "-c", SCRIPT, str(out)], cwd=ROOT, capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    r = json.loads(out.read_text())
    t, err = np.array(r["t_s"]), np.array(r["position_error_m"])
    assert len(t) and 8.0 <= t[0] < 8.2 and t[-1] <= 11.0 + 1e-9
    assert err[0] < 0.05  # from the last position known with the DVL
    assert np.all(np.diff(t) > 0) and np.all(np.isfinite(err))
    assert np.array(r["current_body_m_s"]).shape == (len(t), 3)
