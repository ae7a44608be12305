"""The session helper and the onnxruntime-backed networks, on tiny ONNX graphs built here (CPU)."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from aquawam_edge import sessions as SS  # noqa: E402
from aquawam_edge.imagination import OnnxEstimator, OnnxOutcome, OnnxPredictor  # noqa: E402
from aquawam_edge.layout import FULL, VEHICLE, H  # noqa: E402
from aquawam_edge.errors import (GraphContractError, NotReadyError, ProviderMismatchError,  # noqa: E402
                                         ProviderUnavailableError, ThreadPoolConflictError)

RNG = np.random.default_rng(0)


def _model(nodes, inputs, outputs, inits) -> bytes:
    g = helper.make_graph(nodes, "tiny", inputs, outputs, [numpy_helper.from_array(v, k) for k, v in inits.items()])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)])
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m.SerializeToString()


def tiny_predictor(s: int) -> tuple[bytes, np.ndarray, np.ndarray]:
    """states = state + actions @ W + mean_t(history) @ W2, shapes as the bundle contract."""
    w = (0.01 * RNG.standard_normal((13, s))).astype(np.float32)
    w2 = (0.01 * RNG.standard_normal((s + 13, s))).astype(np.float32)
    f = TensorProto.FLOAT
    nodes = [
        helper.make_node("MatMul", ["actions", "W"], ["am"]),
        helper.make_node("ReduceMean", ["history"], ["hm"], axes=[1], keepdims=1),
        helper.make_node("MatMul", ["hm", "W2"], ["hw"]),
        helper.make_node("Unsqueeze", ["state", "ax1"], ["su"]),
        helper.make_node("Add", ["su", "hw"], ["base"]),
        helper.make_node("Add", ["am", "base"], ["states"]),
    ]
    ins = [helper.make_tensor_value_info("state", f, [1, s]),
           helper.make_tensor_value_info("history", f, [1, 16, s + 13]),
           helper.make_tensor_value_info("actions", f, ["B", H, 13])]
    outs = [helper.make_tensor_value_info("states", f, ["B", H, s])]
    return _model(nodes, ins, outs, {"W": w, "W2": w2, "ax1": np.array([1], np.int64)}), w, w2


def tiny_estimator() -> tuple[bytes, np.ndarray]:
    w = (0.1 * RNG.standard_normal((32, 3))).astype(np.float32)
    f = TensorProto.FLOAT
    nodes = [helper.make_node("ReduceMean", ["history"], ["hm"], axes=[1], keepdims=0),
             helper.make_node("MatMul", ["hm", "W"], ["velocity"]),
             helper.make_node("Mul", ["velocity", "zero"], ["vz"]),
             helper.make_node("Add", ["vz", "floor"], ["sigma"])]
    ins = [helper.make_tensor_value_info("history", f, ["B", 16, 32])]
    outs = [helper.make_tensor_value_info("velocity", f, ["B", 3]), helper.make_tensor_value_info("sigma", f, ["B", 3])]
    return _model(nodes, ins, outs, {"W": w, "zero": np.zeros(1, np.float32), "floor": np.full(1, 0.01, np.float32)}), w


def tiny_outcome() -> tuple[bytes, np.ndarray]:
    w = (0.1 * RNG.standard_normal((35, 1))).astype(np.float32)
    f = TensorProto.FLOAT
    nodes = [helper.make_node("MatMul", ["state", "W"], ["logit"]),
             helper.make_node("Sigmoid", ["logit"], ["p"]),
             helper.make_node("Squeeze", ["p", "ax1"], ["p_hold"])]
    ins = [helper.make_tensor_value_info("state", f, ["B", 35])]
    outs = [helper.make_tensor_value_info("p_hold", f, ["B"])]
    return _model(nodes, ins, outs, {"W": w, "ax1": np.array([1], np.int64)}), w


# Per-session pools here: once the global pool exists, onnxruntime refuses every other kind of session in
# the process, which would break other test files. The global pool is tested in a fresh interpreter.
CPU_ONLY = SS.SessionConfig(providers=("CPUExecutionProvider",), warmup_runs=2, global_thread_pool=False,
                            intra_op_threads=1)


def test_session_uses_exactly_the_requested_providers_and_is_ready_after_warm_up():
    model, _, _ = tiny_predictor(VEHICLE.dim)
    s = SS.create_session(model, CPU_ONLY, name="pred19", warmup_dims={"B": 128})
    assert s.ready and s.providers == ("CPUExecutionProvider",)
    assert tuple(s.session.get_providers()) == s.providers
    assert s.model_sha256 == hashlib.sha256(model).hexdigest()


def test_session_is_not_ready_without_warm_up():
    model, _, _ = tiny_predictor(VEHICLE.dim)
    s = SS.create_session(model, SS.SessionConfig(providers=("CPUExecutionProvider",), warmup_runs=0,
                                                  global_thread_pool=False))
    with pytest.raises(NotReadyError, match="warm-up"):
        s.run({})
    s.warm_up(1, {"B": 4})
    assert s.ready


def test_providers_resolve_in_order_tensorrt_cuda_cpu():
    avail = ("CPUExecutionProvider", "CUDAExecutionProvider", "TensorrtExecutionProvider")
    assert SS.resolve_providers(SS.SessionConfig(), avail) == SS.PREFERENCE
    assert SS.resolve_providers(SS.SessionConfig(), ("CPUExecutionProvider",)) == ("CPUExecutionProvider",)
    cfg = SS.SessionConfig(providers=("CUDAExecutionProvider",))
    assert SS.resolve_providers(cfg, avail) == ("CUDAExecutionProvider", "CPUExecutionProvider")


def test_an_unavailable_provider_fails_start_up():
    with pytest.raises(ProviderUnavailableError, match="CUDAExecutionProvider"):
        SS.create_session(tiny_predictor(19)[0], SS.SessionConfig(providers=("CUDAExecutionProvider",)),
                          available=("CPUExecutionProvider",))


def test_a_provider_fallback_fails_start_up():
    with pytest.raises(ProviderMismatchError) as info:
        SS.check_providers("pred", ("TensorrtExecutionProvider", "CPUExecutionProvider"), ("CPUExecutionProvider",))
    assert info.value.active == ("CPUExecutionProvider",) and "TensorrtExecutionProvider" in str(info.value)


def test_engine_cache_is_keyed_on_model_hash_and_runtime_versions(tmp_path):
    v = {"onnxruntime": "1.32.0", "cuda": "12", "tensorrt": "10.1"}
    a = SS.engine_cache_dir(tmp_path, b"model-a", v)
    assert a == SS.engine_cache_dir(tmp_path, b"model-a", dict(v))
    assert a != SS.engine_cache_dir(tmp_path, b"model-b", v)
    assert a != SS.engine_cache_dir(tmp_path, b"model-a", {**v, "tensorrt": "10.2"})
    assert a.parent == tmp_path and "onnxruntime" in SS.runtime_versions()


GLOBAL_POOL_SCRIPT = """
import sys
sys.path.insert(0, "tests")
import pytest
from aquawam_edge import sessions as SS
from aquawam_edge.errors import ThreadPoolConflictError
from test_runtime_sessions import tiny_predictor
cfg = SS.SessionConfig(providers=("CPUExecutionProvider",), intra_op_threads=2, inter_op_threads=1)
assert not cfg.spin_control_effective
s1 = SS.create_session(tiny_predictor(19)[0], cfg, warmup_dims={"B": 8})
s2 = SS.create_session(tiny_predictor(35)[0], cfg, warmup_dims={"B": 8})
assert s1.ready and s2.ready and SS.global_thread_pool_sizes() == (2, 1)
assert SS.ensure_global_thread_pool(2, 1) == (2, 1)
with pytest.raises(ThreadPoolConflictError, match="already created"):
    SS.ensure_global_thread_pool(1, 1)
with pytest.raises(ThreadPoolConflictError, match="own thread pools"):
    SS.create_session(tiny_predictor(19)[0], SS.SessionConfig(global_thread_pool=False))
print("ok")
"""


def test_sessions_share_one_global_thread_pool_in_a_fresh_process():
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, "-c", GLOBAL_POOL_SCRIPT], cwd=root, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-2000:]


def test_config_validates():
    with pytest.raises(ValueError, match="optimization_level"):
        SS.SessionConfig(optimization_level="max")
    with pytest.raises(ValueError):
        SS.SessionConfig(providers=())


@pytest.mark.parametrize("s", [VEHICLE.dim, FULL.dim])
def test_onnx_predictor_matches_the_graph_math_at_any_batch(s):
    model, w, w2 = tiny_predictor(s)
    pred = OnnxPredictor(SS.create_session(model, CPU_ONLY, warmup_dims={"B": 128}), s, max_batch=256)
    state = RNG.standard_normal(s).astype(np.float32)
    hist = RNG.standard_normal((16, s + 13)).astype(np.float32)
    for b in (128, 7, 101):
        acts = RNG.uniform(-1, 1, (b, H, 13)).astype(np.float32)
        out = pred.imagine(state, hist, acts)
        want = state + acts @ w + hist.mean(axis=0) @ w2
        assert out.shape == (b, H, s) and out.dtype == np.float32
        np.testing.assert_allclose(out, want, rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="batch"):
        pred.imagine(state, hist, np.zeros((257, H, 13), np.float32))


def test_onnx_predictor_refuses_a_graph_of_the_other_scale():
    with pytest.raises(GraphContractError, match="shape"):
        OnnxPredictor(SS.create_session(tiny_predictor(19)[0], CPU_ONLY), FULL.dim)


def test_a_fixed_batch_where_the_contract_has_a_free_one_is_refused():
    s = SS.create_session(tiny_predictor(19)[0], CPU_ONLY)
    with pytest.raises(GraphContractError, match="actions"):
        s.expect({"state": (1, 19), "history": (1, 16, 32), "actions": (128, H, 13)}, {"states": (None, H, 19)})
    s.expect({"state": (1, 19), "history": (1, 16, 32), "actions": ("B", H, 13)}, {"states": (None, H, 19)})


def test_onnx_estimator_and_outcome_heads():
    em, we = tiny_estimator()
    om, wo = tiny_outcome()
    est = OnnxEstimator(SS.create_session(em, CPU_ONLY))
    out = OnnxOutcome(SS.create_session(om, CPU_ONLY, warmup_dims={"B": 20}))
    h = RNG.standard_normal((16, 32)).astype(np.float32)
    v, sig = est.estimate(h)
    np.testing.assert_allclose(v, h.mean(axis=0) @ we, rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(sig, 0.01, rtol=1e-6)
    st = RNG.standard_normal((5, 35)).astype(np.float32)
    np.testing.assert_allclose(out.p_hold(st), 1 / (1 + np.exp(-(st @ wo)[:, 0])), rtol=1e-4)
    with pytest.raises(GraphContractError, match="names"):
        OnnxEstimator(SS.create_session(om, CPU_ONLY, warmup_dims={"B": 1}))


def test_runtime_errors_share_the_project_hierarchy():
    from aquawam_edge.errors import AquawamError, BundleMismatchError, RuntimeStartupError

    for err in (GraphContractError, NotReadyError, ProviderMismatchError, ProviderUnavailableError,
                ThreadPoolConflictError, BundleMismatchError):
        assert issubclass(err, AquawamError)
    assert issubclass(ThreadPoolConflictError, RuntimeStartupError) and issubclass(NotReadyError, RuntimeError)
    assert "hint:" in str(NotReadyError("pred19"))
