"""ONNX export: parity with torch, the graph contract, the fp16 variant, the bundle writer and CLIs."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
torch.set_num_threads(1)  # the machine is shared; tiny models gain nothing from more

import onnxruntime as ort  # noqa: E402

from aquawam_edge import bundle as B  # noqa: E402
from aquawam_edge import cli  # noqa: E402
from aquawam_edge import layout as L  # noqa: E402
from aquawam_edge.sessions import CHECK_CONFIG, create_session, following_process  # noqa: E402
from export import onnx_export as X  # noqa: E402
from export.dataset import NormStats, make_windows, synthetic_episodes  # noqa: E402
from export.models import (EstimatorConfig, OutcomeConfig, OutcomeHead, Predictor, PredictorConfig,  # noqa: E402
                           VelocityEstimator)
from export.random_bundle import random_bundle  # noqa: E402

TINY = dict(width=16, token_dim=4)


def _check_session(path) -> ort.InferenceSession:
    """A session that joins the runtime's global thread pool if an earlier test in this process made
    one (onnxruntime then refuses private pools), as the export's own parity check does."""
    return create_session(path, following_process(CHECK_CONFIG), name=str(path)).session


def _predictor(S: int) -> Predictor:
    torch.manual_seed(S)
    m = Predictor(PredictorConfig(state_dim=S, **TINY))
    m.set_normalization(NormStats.from_episodes(synthetic_episodes(2, 60, S)))
    return m.eval()


@pytest.mark.parametrize("S", [L.VEHICLE.dim, L.FULL.dim])
def test_predictor_parity_on_random_and_recorded_inputs(S, tmp_path):
    m, path = _predictor(S), tmp_path / "p.onnx"
    recorded = make_windows(synthetic_episodes(2, 80, S, seed=1), stride=7)
    err = X.export_predictor(m, path, recorded=recorded)
    assert err <= X.PARITY_TOL
    sess = _check_session(str(path))
    assert [(i.name, i.shape) for i in sess.get_inputs()] == [
        ("state", [1, S]), ("history", [1, L.HISTORY, S + 13]), ("actions", ["B", L.H, 13])]
    assert [(o.name, o.shape) for o in sess.get_outputs()] == [("states", ["B", L.H, S])]
    # the file itself declares the contract's shape (the tracer left the state width symbolic)
    dims = onnx.load(str(path)).graph.output[0].type.tensor_type.shape.dim
    assert [d.dim_param or d.dim_value for d in dims] == ["B", L.H, S]
    for b in (1, 64):  # dynamic batch
        a = X.random_actions(b, np.random.default_rng(b))
        out = sess.run(None, {"state": recorded.state[:1], "history": recorded.history[:1], "actions": a})[0]
        assert out.shape == (b, L.H, S)


def test_gelu_stays_one_op_at_opset_20(tmp_path):
    X.export_predictor(_predictor(19), tmp_path / "p.onnx")
    model = onnx.load(str(tmp_path / "p.onnx"))
    ops = {n.op_type for n in model.graph.node}
    assert "Gelu" in ops and "Erf" not in ops and "GRU" in ops
    assert {o.domain: o.version for o in model.opset_import}[""] == X.OPSET


def test_metadata_props_carry_the_contract(tmp_path):
    X.export_predictor(_predictor(35), tmp_path / "p.onnx")
    meta = _check_session(str(tmp_path / "p.onnx")).get_modelmeta()
    props = meta.custom_metadata_map
    assert props == B.contract_metadata("predictor", 35, "float32")
    assert json.loads(props["state_names"]) == list(L.FULL.names) and props["K"] == "5" and props["H"] == "20"


def test_fp16_variant_keeps_float32_io_and_is_close(tmp_path):
    m = _predictor(19)
    err = X.export_predictor(m, tmp_path / "h.onnx", fp16=True)
    assert err <= X.FP16_TOL
    sess = _check_session(str(tmp_path / "h.onnx"))
    assert {i.type for i in sess.get_inputs()} == {"tensor(float)"}
    assert sess.get_modelmeta().custom_metadata_map["dtype"] == "float16"
    inits = {t.data_type for t in onnx.load(str(tmp_path / "h.onnx")).graph.initializer}
    assert onnx.TensorProto.FLOAT16 in inits


def test_parity_failure_raises(tmp_path, monkeypatch):
    monkeypatch.setattr(X, "PARITY_TOL", -1.0)
    with pytest.raises(X.ParityError, match="exceeds"):
        X.export_predictor(_predictor(19), tmp_path / "p.onnx")


def test_estimator_graph_handles_nan_velocity(tmp_path):
    torch.manual_seed(0)
    est = VelocityEstimator(EstimatorConfig(head_width=8, **TINY))
    est.set_normalization(NormStats.from_episodes(synthetic_episodes(2, 60, 19)))
    assert X.export_estimator(est.eval(), tmp_path / "e.onnx") <= X.PARITY_TOL
    sess = _check_session(str(tmp_path / "e.onnx"))
    h = np.random.default_rng(0).normal(size=(4, L.HISTORY, 32)).astype(np.float32)
    h[..., :3] = np.nan
    h[..., L.StateLayout.altitude] = np.nan  # bottom lock lost: the DVL gives neither
    v, s = sess.run(["velocity", "sigma"], {"history": h})
    assert v.shape == (4, 3) and s.shape == (4, 3) and np.isfinite(v).all() and (s >= 0).all()
    # the batch is dynamic, and each row is its own history's estimate
    assert [i.shape for i in sess.get_inputs()] == [["B", L.HISTORY, 32]]
    assert [o.shape for o in sess.get_outputs()] == [["B", 3], ["B", 3]]
    v1, s1 = sess.run(["velocity", "sigma"], {"history": h[2:3]})
    np.testing.assert_allclose(v1[0], v[2], atol=1e-6)
    np.testing.assert_allclose(s1[0], s[2], atol=1e-6)
    meta = sess.get_modelmeta().custom_metadata_map
    assert json.loads(meta["velocity_std_m_s"]) == pytest.approx(est.state_std[:3].tolist())
    assert json.loads(meta["masked_channels"]) == ["velocity_x_m_s", "velocity_y_m_s", "velocity_z_m_s", "altitude_m"]


def test_outcome_graph(tmp_path):
    torch.manual_seed(0)
    head = OutcomeHead(OutcomeConfig(width=8)).eval()
    assert X.export_outcome(head, tmp_path / "o.onnx") <= X.PARITY_TOL
    sess = _check_session(str(tmp_path / "o.onnx"))
    p = sess.run(["p_hold"], {"state": np.zeros((6, 35), np.float32)})[0]
    assert p.shape == (6,) and ((p >= 0) & (p <= 1)).all()


def test_candidates_from_play_or_ou():
    es = synthetic_episodes(4, 60, 19)
    snips = X.play_snippets(es, 10, seed=0)
    play = [e for e in es.episodes if e.kind.startswith("play")]
    assert snips.shape == (10, L.H, 13) and snips.dtype == np.float32
    assert any(np.array_equal(snips[0], e.commands[t : t + L.H]) for e in play for t in range(60 - L.H + 1))
    ou = X.ou_snippets(16, seed=1)
    assert ou.shape == (16, L.H, 13) and (np.abs(ou[..., :8]) <= 1).all()
    assert np.array_equal(ou, X.ou_snippets(16, seed=1))


def test_random_bundle_round_trips(tmp_path):
    m = random_bundle(tmp_path / "rb", width=16, token_dim=4, fp16=False)
    b = B.load_bundle(tmp_path / "rb")
    assert set(b.files) == set(m["files"]) and m["dataset_fingerprint"] is None
    rev = m["code_revision"]
    commit = rev.removesuffix("+dirty")  # a working tree with changes says so (test below)
    assert rev == "unknown" or (len(commit) == 40 and int(commit, 16) >= 0)


def _save(es, folder) -> None:
    folder.mkdir()
    for e in es.episodes:
        np.savez(folder / f"{e.name}.npz", states=e.states, commands=e.commands, kind=e.kind,
                 closure_steps=e.closure_steps, closure_held=e.closure_held)
    (folder / "generator.json").write_text(json.dumps(es.settings))


def test_train_then_export_cli_writes_a_verified_bundle(tmp_path, capsys):
    es = synthetic_episodes(3, 200, 35, seed=2)
    _save(es, tmp_path / "data")
    rc = cli.main(["train", str(tmp_path / "data"), "--out", str(tmp_path / "run"), "--report",
                   str(tmp_path / "report.json"), "--steps", "8", "--width", "16", "--token-dim", "4",
                   "--held-out", "0.34", "--amortized", "--no-progress"])
    assert rc == 0
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["dataset_fingerprint"] == es.fingerprint
    rc = cli.main(["export", str(tmp_path / "run" / "checkpoint.pt"), "--out", str(tmp_path / "bundle"),
                   "--data", str(tmp_path / "data"), "--n-candidates", "12"])
    assert rc == 0
    b = B.load_bundle(tmp_path / "bundle")
    assert b.dataset_fingerprint == es.fingerprint and b.candidates.shape == (12, L.H, 13)
    assert "amortized_35.onnx" in b.files or "amortized_19.onnx" in b.files
    out = capsys.readouterr().out
    # the synthetic play never holds its velocity for 10 s: no null window, so the trust statistic is
    # left at the runtime's defaults, and export says why (tests/test_trust_calibration.py calibrates)
    assert "trust" not in b.manifest
    assert "trust not calibrated: no held-out window of 10 s" in out and "the runtime's default κ, η" in out
    assert cli.main(["check-bundle", str(tmp_path / "bundle")]) == 0
    assert "OK" in capsys.readouterr().out


def test_ablation_graphs_keep_the_contract(tmp_path):
    from export.models import AmortizedConfig, AmortizedPolicy

    torch.manual_seed(0)
    no_token = Predictor(PredictorConfig(state_dim=19, use_token=False, **TINY)).eval()
    assert X.export_predictor(no_token, tmp_path / "nt.onnx") <= X.PARITY_TOL
    sess = _check_session(str(tmp_path / "nt.onnx"))
    assert [i.name for i in sess.get_inputs()] == ["state", "history", "actions"]  # history kept, unused
    amo = AmortizedPolicy(AmortizedConfig(**TINY)).eval()
    assert X.export_amortized(amo, tmp_path / "a.onnx") <= X.PARITY_TOL
    sess = _check_session(str(tmp_path / "a.onnx"))
    assert [o.shape for o in sess.get_outputs()] == [["B", L.K, 13]]


@pytest.mark.slow
def test_full_size_random_bundle_passes_check_bundle(tmp_path):
    m = random_bundle(tmp_path / "full")
    assert cli.main(["check-bundle", str(tmp_path / "full")]) == 0
    assert {"predictor_19_fp16.onnx", "predictor_35_fp16.onnx"} <= set(m["files"])
    assert all(p["max_error"] <= p["tolerance"] for p in m["parity"].values())


def test_code_revision_names_the_commit_and_says_when_the_tree_differs(tmp_path):
    import subprocess

    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
                       capture_output=True)

    assert X.code_revision(tmp_path) == "unknown"  # not a checkout
    git("init", "-q")
    (tmp_path / "a.py").write_text("x = 1\n")
    git("add", "a.py")
    git("commit", "-q", "-m", "a")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True).stdout.strip()
    assert X.code_revision(tmp_path) == head
    (tmp_path / "notes.txt").write_text("untracked, not part of the code\n")
    assert X.code_revision(tmp_path) == head
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "b.py").write_text("y = 1  # a module not yet added: the bundle may come from it\n")
    assert X.code_revision(tmp_path) == head + "+dirty"
    (tmp_path / "pkg" / "b.py").unlink()
    (tmp_path / "a.py").write_text("x = 2\n")
    assert X.code_revision(tmp_path) == head + "+dirty"
