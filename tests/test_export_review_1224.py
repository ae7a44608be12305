"""Export review findings, each with a test that fails without its fix: parity sees a NaN in any output
and a missing output; the bundle folder's mode follows the umask; a killed export's build folder is
removed (never an aside bundle, which is named when out_dir is gone); code_revision sees untracked files
and git failures; the inference form refuses a batch of states; load_checkpoint refuses a bad
normalisation; the estimator's blind parity case covers every masked channel, recorded blind ones too."""

from __future__ import annotations

import argparse
import logging
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")
torch.set_num_threads(1)  # the machine is shared; tiny models gain nothing from more

import export.cli_export as CE  # noqa: E402
from aquawam_edge import bundle as B  # noqa: E402
from aquawam_edge import layout as L  # noqa: E402
from export import onnx_export as X  # noqa: E402
from export.dataset import EpisodeSet, NormStats, synthetic_episodes  # noqa: E402
from export.inference_form import InferencePredictor  # noqa: E402
from export.models import (EstimatorConfig, OutcomeConfig, OutcomeHead, Predictor, PredictorConfig,  # noqa: E402
                           VelocityEstimator)
from export.random_bundle import random_bundle  # noqa: E402
from export.train import CheckpointError, load_checkpoint, save_checkpoint  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(width=16, token_dim=4)


def _bundle(out: Path) -> dict:
    return random_bundle(out, fp16=False, **TINY)


def _predictor(S: int, es: EpisodeSet | None = None) -> Predictor:
    torch.manual_seed(S)
    m = Predictor(PredictorConfig(state_dim=S, **TINY))
    m.set_normalization(NormStats.from_episodes(es.at_scale(S) if es else synthetic_episodes(2, 60, S)))
    return m.eval()


def _estimator(es: EpisodeSet | None = None) -> VelocityEstimator:
    torch.manual_seed(0)
    e = VelocityEstimator(EstimatorConfig(head_width=8, **TINY))
    e.set_normalization(NormStats.from_episodes(es.at_scale(L.VEHICLE.dim) if es else synthetic_episodes(2, 60)))
    return e.eval()


@pytest.fixture(scope="module")
def estimator_graph(tmp_path_factory) -> tuple[VelocityEstimator, Path]:
    e = _estimator()
    path = tmp_path_factory.mktemp("est") / "estimator.onnx"
    X.export_estimator(e, path)
    return e, path


# --- 1. max_abs_error ---------------------------------------------------------------------------------

def test_parity_sees_a_nan_in_the_second_output(estimator_graph):
    e, path = estimator_graph
    feeds = {"history": X._random_history(e, 3, L.VEHICLE.dim, np.random.default_rng(1))}

    def sigma_nan(h):
        v, s = e(h)
        return v, s * float("nan")

    err = X.max_abs_error(path, sigma_nan, feeds)
    assert np.isnan(err)
    with pytest.raises(X.ParityError, match="nan"):
        X._check(path.name, err, X.PARITY_TOL)
    assert X.max_abs_error(path, e, feeds) <= X.PARITY_TOL  # the graph itself still passes


def test_parity_refuses_a_different_number_of_outputs(estimator_graph):
    e, path = estimator_graph
    feeds = {"history": X._random_history(e, 2, L.VEHICLE.dim, np.random.default_rng(2))}
    with pytest.raises(X.ParityError, match="2 outputs, torch 3"):
        X.max_abs_error(path, lambda h: (*e(h), e(h)[1]), feeds)
    with pytest.raises(X.ParityError, match="2 outputs, torch 1"):
        X.max_abs_error(path, lambda h: e(h)[0], feeds)


# --- 2. the bundle folder's mode ----------------------------------------------------------------------

@pytest.mark.parametrize("umask, mode", [(0o022, 0o755), (0o027, 0o750)])
def test_bundle_folder_mode_follows_the_umask(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        _bundle(tmp_path / "b")  # new
        assert stat.S_IMODE((tmp_path / "b").stat().st_mode) == mode
        _bundle(tmp_path / "b")  # replacing a bundle
        assert stat.S_IMODE((tmp_path / "b").stat().st_mode) == mode
    finally:
        os.umask(old)
    B.load_bundle(tmp_path / "b")


# --- 3. stale build folders, an aside bundle ----------------------------------------------------------

_KILLED = """
import os, sys
sys.path.insert(0, {root!r})
import torch; torch.set_num_threads(1)
from export import onnx_export as X
from export.random_bundle import random_bundle
X.export_outcome = lambda *a, **k: os._exit(137)  # killed mid-export: no finally runs
random_bundle({out!r}, fp16=False, width=16, token_dim=4)
"""


def test_a_killed_exports_build_folder_is_removed_but_aside_bundles_are_kept(tmp_path):
    out = tmp_path / "b"
    _bundle(out)
    res = subprocess.run([sys.executable, "-c", _KILLED.format(root=str(ROOT), out=str(out))], capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 137, res.stderr
    killed = [p for p in tmp_path.iterdir() if p.name.startswith(".b.")]
    assert len(killed) == 1 and killed[0].is_dir()  # the half-written build folder it left
    (tmp_path / ".b.k3j_x9a2").mkdir()  # an earlier version's (tempfile.mkdtemp) leftover
    (tmp_path / ".b.k3j_x9a2" / "predictor_19.onnx").write_bytes(b"half")
    keep = {
        ".b.old.abc12345": True,  # the previous bundle, put aside by an interrupted swap: the load hint names it
        ".b.zz9_8765": True,  # a finished bundle that missed its rename
        f".b.{os.getppid()}.0123abcd": False,  # a running export's (its process is alive)
        ".bx.k3j_x9a2": False, ".b.x.k3j_x9a2": False,  # other bundles' (bx, b.x)
    }
    for name, with_manifest in keep.items():
        (tmp_path / name).mkdir()
        if with_manifest:
            shutil.copy(out / B.MANIFEST, tmp_path / name / B.MANIFEST)
    _bundle(out)
    left = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("."))
    assert left == sorted(keep)
    B.load_bundle(out)


def test_a_missing_bundle_with_an_aside_one_is_named_when_a_new_one_is_written(tmp_path, caplog):
    out = tmp_path / "b"
    _bundle(out)
    aside = tmp_path / ".b.old.abc12345"
    out.rename(aside)  # what an export killed between _swap_in's two renames leaves
    with caplog.at_level(logging.WARNING, logger=X.__name__):
        _bundle(out)
    assert any(str(aside) in r.getMessage() and r.levelno == logging.WARNING for r in caplog.records)
    assert (aside / B.MANIFEST).is_file()  # kept: the user may still want it back
    B.load_bundle(out)


# --- 4. code_revision ---------------------------------------------------------------------------------

@pytest.fixture
def repo(tmp_path) -> tuple[Path, str]:
    def git(*args):
        subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", *args], cwd=tmp_path, check=True,
                       capture_output=True)

    git("init", "-q")
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / ".gitignore").write_text("*.ignored\n")
    git("add", "a.py", ".gitignore")
    git("commit", "-q", "-m", "a")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=tmp_path, capture_output=True, text=True).stdout.strip()
    return tmp_path, head


def test_code_revision_counts_an_untracked_source_file_but_not_an_ignored_one(repo):
    root, head = repo
    assert X.code_revision(root) == head
    (root / "scratch.ignored").write_text("excluded by .gitignore\n")
    assert X.code_revision(root) == head
    (root / "new_module.py").write_text("def f(): ...\n")  # a module the code imports, not yet added
    assert X.code_revision(root) == head + "+dirty"


def test_code_revision_says_dirty_unknown_when_git_fails(repo, monkeypatch):
    root, head = repo
    real = subprocess.run

    def failing(cmd, *a, **k):
        if cmd[:2] == ["git", "diff"]:
            return subprocess.CompletedProcess(cmd, 128, b"", b"fatal: something")
        return real(cmd, *a, **k)

    monkeypatch.setattr(X.subprocess, "run", failing)
    assert X.code_revision(root) == head + "+dirty?"


# --- 5. the inference form's one state ----------------------------------------------------------------

def test_inference_form_refuses_a_batch_of_states():
    m = _predictor(L.VEHICLE.dim)
    inf = InferencePredictor.from_predictor(m)
    rng = np.random.default_rng(0)
    state = torch.from_numpy(X._random_state(m, 2, rng))
    history = torch.from_numpy(X._random_history(m, 1, L.VEHICLE.dim, rng))
    actions = torch.from_numpy(X.random_actions(2, rng))
    with torch.no_grad():
        for bad in (state, state[0]):
            with pytest.raises(ValueError, match=r"one state \[1, 19\]"):
                inf(bad, history, actions)
            with pytest.raises(ValueError, match=r"one state \[1, 19\]"):
                inf.rollout(bad, actions, inf.residual_bias(history))
        got = inf(state[:1], history, actions)
        want = m(state[:1], history, actions)
    assert torch.allclose(got, want, atol=X.PARITY_TOL)


# --- 6. load_checkpoint -------------------------------------------------------------------------------

@pytest.mark.parametrize("buffer, value", [("state_std", 0.0), ("delta_std", -1.0), ("command_std", float("inf")),
                                           ("state_mean", float("nan"))])
def test_load_checkpoint_refuses_a_bad_normalisation(tmp_path, buffer, value):
    m = _predictor(L.VEHICLE.dim)
    getattr(m, buffer)[2] = value  # past set_normalization's check, as a corrupted or hand-edited file would be
    save_checkpoint(tmp_path / "c.pt", {"predictor_19": m}, "fp")
    with pytest.raises(CheckpointError, match=rf"predictor_19's normalisation {buffer} .*channels \[2\]"):
        load_checkpoint(tmp_path / "c.pt")


def test_load_checkpoint_accepts_a_sound_normalisation(tmp_path):
    save_checkpoint(tmp_path / "c.pt", {"predictor_19": _predictor(L.VEHICLE.dim), "estimator": _estimator()}, "fp")
    models, fp, _ = load_checkpoint(tmp_path / "c.pt")
    assert set(models) == {"predictor_19", "estimator"} and fp == "fp"


# --- 7. the estimator's blind parity ------------------------------------------------------------------

def test_estimator_blind_parity_blanks_every_masked_channel(tmp_path):
    e = _estimator()
    e.mask[L.StateLayout.altitude] = False  # the graph reads the altitude its metadata calls masked
    assert L.StateLayout.altitude in e.config.masked
    with pytest.raises(X.ParityError, match="nan"):
        X.export_estimator(e, tmp_path / "estimator.onnx")


def test_export_checks_the_estimator_on_recorded_windows_with_dvl_dropouts(tmp_path, monkeypatch):
    es = synthetic_episodes(4, 120, L.FULL.dim, seed=3)
    masked = list(EstimatorConfig().masked)
    for e in es.episodes[:2]:  # the DVL lost in two episodes, inside each window's history (stride 50)
        e.states[np.ix_([5, 55], masked)] = np.nan
    data = tmp_path / "data"
    data.mkdir()
    for e in es.episodes:
        np.savez(data / f"{e.name}.npz", states=e.states, commands=e.commands, kind=e.kind,
                 closure_steps=e.closure_steps, closure_held=e.closure_held)
    es = EpisodeSet.load(data)
    torch.manual_seed(0)
    outcome = OutcomeHead(OutcomeConfig())
    outcome.set_normalization(NormStats.from_episodes(es))
    models = {"predictor_19": _predictor(19, es), "predictor_35": _predictor(35, es), "estimator": _estimator(es),
              "outcome": outcome}
    save_checkpoint(tmp_path / "c.pt", models, es.fingerprint, {"report": {}})
    seen, real = [], X.export_estimator

    def spy(model, path, *, recorded=None, **kw):
        seen.append(recorded)
        return real(model, path, recorded=recorded, **kw)

    monkeypatch.setattr(X, "export_estimator", spy)
    args = argparse.Namespace(checkpoint=tmp_path / "c.pt", out=tmp_path / "b", data=data, n_candidates=8,
                              no_fp16=True, seed=0, paper_form=False)
    assert CE.run(args) == 0
    (rec,) = seen
    hist = rec.history
    blind = np.isnan(hist[..., masked]).any(axis=(1, 2))
    assert blind.any() and (~blind).any()  # recorded blind windows, and sighted ones
    unmasked = np.ones(hist.shape[2], bool)
    unmasked[masked] = False
    assert not np.isnan(hist[..., unmasked]).any()
    manifest = B.load_bundle(tmp_path / "b").manifest
    assert manifest["parity"]["estimator.onnx"]["inputs"] == "random + recorded"
