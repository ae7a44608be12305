"""One process, one onnxruntime thread pool: bundle checks, the runtime's sessions and export parity
sessions coexist in either order (DESIGN.md §12), each case in a fresh interpreter."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(width=16, token_dim=4)

WRITE = """
import sys, torch
from export.models import EstimatorConfig, OutcomeConfig, OutcomeHead, Predictor, PredictorConfig, VelocityEstimator
from export.onnx_export import write_bundle
torch.manual_seed(0)
preds = {S: Predictor(PredictorConfig(state_dim=S, width=16, token_dim=4)) for S in (19, 35)}
write_bundle(sys.argv[1], preds, VelocityEstimator(EstimatorConfig(head_width=8, width=16, token_dim=4)),
             OutcomeHead(OutcomeConfig(width=8)), n_candidates=8, fp16=False)
"""

PLAN = """
import sys
from pathlib import Path
sys.path.insert(0, "tests")
import numpy as np
from aquawam_edge import sessions as SS
from aquawam_edge.bundle import load_bundle
from aquawam_edge.imagination import networks_from_bundle
from aquawam_edge.planner import Planner
from fakes.runtime_fakes import ToyWorld
path = sys.argv[1]
bundle = load_bundle(path)                       # check sessions before the global pool exists
nets = networks_from_bundle(bundle, SS.SessionConfig(providers=("CPUExecutionProvider",)))
assert SS.global_thread_pool_sizes() == (1, 1)  # one intra-op thread: the predictors shard instead
p = Planner(nets.vehicle, nets.full, nets.library, nets.estimator, nets.outcome)
d = p.decide(ToyWorld().observe((0.2, 0.0, 0.0)))
assert d.mode == "cruise" and np.isfinite(d.commands).all(), d.reason
load_bundle(path)                                # and after it: they join the pool
if len(sys.argv) > 2:                            # export's parity sessions in the same process
    import torch
    from export.models import OutcomeConfig, OutcomeHead
    from export.onnx_export import export_outcome
    export_outcome(OutcomeHead(OutcomeConfig(width=8)), Path(sys.argv[2]) / "o.onnx")
print("ok")
"""


def _run(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def bundle_dir(tmp_path_factory) -> Path:
    pytest.importorskip("torch")
    out = tmp_path_factory.mktemp("pool") / "tiny"
    res = _run(WRITE, str(out))
    assert res.returncode == 0, res.stderr[-2000:]
    return out


def test_load_bundle_then_planner_on_the_global_pool_then_load_again_in_one_process(bundle_dir):
    res = _run(PLAN, str(bundle_dir))
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-3000:]


def test_export_parity_sessions_join_an_existing_global_pool(bundle_dir, tmp_path):
    res = _run(PLAN, str(bundle_dir), str(tmp_path))
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-3000:]
    assert (tmp_path / "o.onnx").is_file()
