"""Hardening of collect, train and export: `export --out` deletes nothing but an older bundle, a
failed write keeps the previous checkpoint, report and FINGERPRINT, verify() sees an episode that
lands during the load, blind flights are scored on each checkpoint's own split, and bad input to
`aquawam collect|train|export` is one line, not a traceback."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")
torch.set_num_threads(1)  # the machine is shared; tiny models gain nothing from more

import export.blind_flights as BF  # noqa: E402
import export.collect as C  # noqa: E402
import export.dataset as D  # noqa: E402
from aquawam_edge import bundle as B  # noqa: E402
from aquawam_edge import cli  # noqa: E402
from tests.fakes.cli import refused  # noqa: E402
from aquawam_edge import layout as L  # noqa: E402
from aquawam_edge.errors import AquawamError  # noqa: E402
from export import onnx_export as X  # noqa: E402
from export.dataset import DatasetChangedError, EpisodeSet, synthetic_episodes  # noqa: E402
from export.models import EstimatorConfig, VelocityEstimator  # noqa: E402
from export.random_bundle import random_bundle  # noqa: E402
from export.train import TrainConfig, held_out, save_checkpoint, train_all  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(width=16, token_dim=4)
FINGERPRINT = "FINGERPRINT"  #: collect's record of a complete collection's dataset fingerprint


def _save(es: EpisodeSet, folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for e in es.episodes:
        np.savez(folder / f"{e.name}.npz", states=e.states, commands=e.commands, kind=e.kind,
                 closure_steps=e.closure_steps, closure_held=e.closure_held)
    return folder


@pytest.fixture(scope="module")
def trained(tmp_path_factory) -> tuple[Path, Path]:
    """(checkpoint, the data folder it was trained on): every network, a few steps, tiny widths."""
    root = tmp_path_factory.mktemp("trained")
    data = _save(synthetic_episodes(6, 120, L.FULL.dim), root / "data")
    es = EpisodeSet.load(data)
    models, report = train_all(es, TrainConfig(steps=3, progress=False, held_out_fraction=0.34, width=16, token_dim=8))
    save_checkpoint(root / "checkpoint.pt", models, es.fingerprint, {"report": report})
    return root / "checkpoint.pt", data


@pytest.fixture()
def no_work(monkeypatch) -> None:
    """Fail, instead of simulating or training for hours, should bad input get past the checks."""
    import export.cli_train as T

    monkeypatch.setattr(C, "_job", lambda *_a: pytest.fail("an episode was simulated"))
    monkeypatch.setattr(T, "train_all", lambda *_a, **_k: pytest.fail("training started"))


# --- 1. export --out replaces nothing but a bundle ------------------------------------------------

def test_export_out_the_data_folder_is_refused_and_deletes_nothing(trained, tmp_path, capsys):
    ckpt, data = trained
    copy = _save(EpisodeSet.load(data), tmp_path / "copy")
    before = sorted(p.name for p in copy.iterdir())
    msg = refused(["export", ckpt, "--out", copy, "--data", copy, "--no-fp16"], capsys)
    assert "not a bundle" in msg
    assert sorted(p.name for p in copy.iterdir()) == before


def test_export_out_the_current_folder_is_refused_and_deletes_nothing(trained, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "precious.txt").write_text("keep")
    refused(["export", trained[0], "--out", ".", "--no-fp16"], capsys)
    assert (tmp_path / "precious.txt").read_text() == "keep"


def test_export_out_a_file_is_refused(trained, tmp_path, capsys):
    (tmp_path / "notes.txt").write_text("keep")
    assert "not a folder" in refused(["export", trained[0], "--out", tmp_path / "notes.txt"], capsys)
    assert (tmp_path / "notes.txt").read_text() == "keep"


def test_export_out_a_bundle_that_holds_the_checkpoint_or_the_data_is_refused(trained, tmp_path, capsys):
    ckpt, data = trained
    bundle = tmp_path / "bundle"
    bundle.mkdir()
    (bundle / B.MANIFEST).write_text("{}")
    (bundle / "checkpoint.pt").write_bytes(ckpt.read_bytes())
    assert "holds" in refused(["export", bundle / "checkpoint.pt", "--out", bundle], capsys)
    inner = _save(EpisodeSet.load(data), bundle / "data")
    assert "holds" in refused(["export", ckpt, "--out", bundle, "--data", inner], capsys)
    assert (bundle / "checkpoint.pt").is_file() and len(list(inner.glob("*.npz"))) == 6


def test_write_bundle_refuses_a_folder_that_is_not_a_bundle_before_exporting(tmp_path):
    (tmp_path / "episode.npz").write_bytes(b"data")
    with pytest.raises(AquawamError, match="not a bundle"):
        random_bundle(tmp_path, fp16=False, **TINY)
    assert [p.name for p in tmp_path.iterdir()] == ["episode.npz"]


def test_export_replaces_an_existing_bundle(trained, tmp_path, capsys):
    ckpt, data = trained
    out = tmp_path / "bundle"
    for n in (8, 12):
        assert cli.main(["export", str(ckpt), "--out", str(out), "--data", str(data), "--no-fp16",
                         "--n-candidates", str(n)]) == 0
    assert B.load_bundle(out).candidates.shape[0] == 12
    assert [p.name for p in tmp_path.iterdir()] == ["bundle"]  # no temporary or old copy left beside it


def test_a_failed_swap_keeps_the_old_bundle(tmp_path, monkeypatch):
    out = tmp_path / "bundle"
    old = random_bundle(out, seed=0, fp16=False, **TINY)
    real = Path.rename

    def rename(self, target):  # the finished new bundle cannot be moved into place (a full disk, a crash)
        if Path(target) == out and self.name.startswith(".bundle.") and ".old." not in self.name:
            raise OSError(28, "No space left on device")
        return real(self, target)

    monkeypatch.setattr(Path, "rename", rename)
    with pytest.raises(OSError):
        random_bundle(out, seed=1, fp16=False, **TINY)
    monkeypatch.undo()
    assert B.load_bundle(out).manifest["files"] == old["files"]
    assert [p.name for p in tmp_path.iterdir()] == ["bundle"]


def test_a_new_bundle_the_runtime_would_refuse_never_replaces_the_old_one(tmp_path, monkeypatch):
    """The verification runs on the finished folder before the swap, not on --out after it."""
    out = tmp_path / "bundle"
    old = random_bundle(out, seed=0, fp16=False, **TINY)
    monkeypatch.setattr(X, "ou_snippets", lambda n, seed: np.full((n, L.H, L.COMMAND_DIM), 0.02, np.float32))
    with pytest.raises(B.BundleMismatchError, match=r"candidates.npz(.|\n)*not installed"):
        random_bundle(out, seed=1, fp16=False, **TINY)
    assert B.load_bundle(out).manifest["files"] == old["files"]
    assert [p.name for p in tmp_path.iterdir()] == ["bundle"]


# --- 2. an episode that lands during the load -----------------------------------------------------

def test_an_episode_written_while_the_folder_loads_is_seen_by_verify(tmp_path, monkeypatch):
    src = synthetic_episodes(n=4, steps=80)
    _save(EpisodeSet(src.episodes[:3]), tmp_path)
    late = EpisodeSet(src.episodes[3:])
    real, calls = D._read_episode, []

    def reading(path):  # a running collection finishes an episode while training reads the folder
        calls.append(path)
        if len(calls) == 2:
            _save(late, tmp_path)
        return real(path)

    monkeypatch.setattr(D, "_read_episode", reading)
    es = EpisodeSet.load(tmp_path)
    monkeypatch.undo()
    assert len(es.episodes) == 3 and len(list(tmp_path.glob("*.npz"))) == 4
    with pytest.raises(DatasetChangedError, match="changed during the run"):
        es.verify()


def test_verify_passes_on_an_unchanged_folder(tmp_path):
    es = EpisodeSet.load(_save(synthetic_episodes(n=3, steps=60), tmp_path))
    es.verify()


# --- 3. a failed checkpoint or report write keeps the previous file -------------------------------

# Writes past 64 KiB fail with EFBIG, as they would with ENOSPC on a full disk; in a child process,
# so the limit touches nothing else.
_FULL_DISK = """
import resource, signal, sys
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
resource.setrlimit(resource.RLIMIT_FSIZE, (64 * 1024, resource.RLIM_INFINITY))
"""

_CHECKPOINT = """
from export.models import Predictor, PredictorConfig
from export.train import save_checkpoint
big = Predictor(PredictorConfig(state_dim=19, width=384, token_dim=96))
try:
    save_checkpoint(sys.argv[1], {"predictor_19": big}, "new-fp")
except OSError as exc:
    print("failed:", exc)
"""


def test_a_failed_checkpoint_write_keeps_the_previous_checkpoint(tmp_path):
    from export.models import Predictor, PredictorConfig
    from export.train import load_checkpoint

    ck = tmp_path / "checkpoint.pt"
    save_checkpoint(ck, {"predictor_19": Predictor(PredictorConfig(state_dim=19, width=16, token_dim=8))}, "good-fp")
    res = subprocess.run([sys.executable, "-c", _FULL_DISK + _CHECKPOINT, str(ck)], cwd=ROOT, capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0 and "failed:" in res.stdout, res.stderr[-2000:]
    assert load_checkpoint(ck)[1] == "good-fp"
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.pt"]  # no temporary left


_REPORT = """
import export.cli_train as T
from aquawam_edge import cli
T.save_checkpoint = lambda *a, **k: None  # the report alone is written here
big = {"predictor_19": {"all": {"predictor": {"velocity_rmse_2s_m_s": 0.1}}, "ratio_to_best_baseline": 1.0,
                        "losses": [0.5] * 50000}}
T.train_all = lambda *a, **k: ({}, big)
cli.main(["train", sys.argv[1], "--out", sys.argv[2], "--report", sys.argv[3], "--scales", "19", "--no-progress"])
"""


def test_a_failed_report_write_keeps_the_previous_report(tmp_path):
    data = _save(synthetic_episodes(3, 60), tmp_path / "data")
    report = tmp_path / "report.json"
    report.write_text('{"old": true}')
    res = subprocess.run([sys.executable, "-c", _FULL_DISK + _REPORT, str(data), str(tmp_path / "run"), str(report)],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode != 0 and "aquawam train:" in res.stderr and "Traceback" not in res.stderr, res.stderr
    assert json.loads(report.read_text()) == {"old": True}
    assert not list(tmp_path.glob(".report*"))


# --- 4. bad input is one line ---------------------------------------------------------------------

@pytest.mark.parametrize("extra", [["--play-ou", "-1"], ["--seconds-json", "{bad"], ["--seconds-json", "[6]"],
                                   ["--seconds-json", '{"play_ou": NaN}'], ["--seconds-json", '{"nope": 6}'],
                                   ["--seconds-scale", "0.01"], ["--seconds-scale", "-1"], ["--limit", "-1"],
                                   ["--workers", "0"], ["--blind", "1", "--blind-bundle", "nobundle"]])
def test_collect_refuses_bad_settings_before_anything_is_written(extra, tmp_path, capsys, no_work):
    refused(["collect", tmp_path / "c", *extra, "--no-progress"], capsys)
    assert not (tmp_path / "c").exists()


def test_collect_resume_with_other_settings_is_a_message_and_keeps_the_folder(tmp_path, capsys, no_work):
    (tmp_path / C.SETTINGS_FILE).write_text(json.dumps(C.CollectConfig().settings(), indent=1, sort_keys=True))
    (tmp_path / FINGERPRINT).write_text("abc\n")
    assert "other settings" in refused(["collect", tmp_path, "--seed", "7", "--limit", "0", "--no-progress"], capsys)
    assert (tmp_path / FINGERPRINT).read_text() == "abc\n"  # refused: the folder is as it was


def test_collect_refuses_a_negative_limit(tmp_path, monkeypatch):
    monkeypatch.setattr(C, "_job", _fake_job)
    with pytest.raises(ValueError, match="limit"):  # it used to collect all but the last episode
        C.collect(tmp_path / "c", _ou(2), progress=False, limit=-1)
    assert not (tmp_path / "c").exists()


@pytest.mark.parametrize("extra", [["--scales", "19,x"], ["--scales", "20"], ["--scales", "19,19"],
                                   ["--held-out", "0"], ["--held-out", "1"], ["--steps", "0"], ["--lr", "0"],
                                   ["--batch-size", "0"], ["--estimator-steps", "-1"], ["--seed", "-1"],
                                   ["--teach-token", "-1"], ["--teach-token", "nan"]])
def test_train_refuses_bad_arguments(extra, trained, tmp_path, capsys, no_work):
    refused(["train", trained[1], "--out", tmp_path / "run", *extra, "--no-progress"], capsys)
    assert not (tmp_path / "run").exists()


def test_train_refuses_missing_or_unsplittable_or_too_narrow_data(tmp_path, capsys, no_work):
    assert "no *.npz episodes" in refused(["train", tmp_path / "nodata", "--no-progress"], capsys)
    one = _save(synthetic_episodes(1, 60, L.FULL.dim), tmp_path / "one")
    assert "need ≥ 2 episodes" in refused(["train", one, "--no-progress"], capsys)
    narrow = _save(synthetic_episodes(3, 60, L.VEHICLE.dim), tmp_path / "narrow")
    assert "19-dim states" in refused(["train", narrow, "--scales", "19,35", "--no-progress"], capsys)
    # teaching the token needs the simulator's recorded disturbance, which these episodes lack
    assert "recorded no disturbance" in refused(["train", narrow, "--scales", "19", "--teach-token", "1",
                                                  "--no-progress"], capsys)


def test_train_stops_with_a_message_when_the_dataset_changes_mid_run(trained, tmp_path, monkeypatch, capsys):
    import export.cli_train as T

    def changed(*_a, **_k):
        raise DatasetChangedError("dataset x changed during the run: fingerprint was a…, is now b…")

    monkeypatch.setattr(T, "train_all", changed)
    assert "changed during the run" in refused(["train", trained[1], "--out", tmp_path / "run", "--no-progress"],
                                                capsys)
    assert not (tmp_path / "run" / "checkpoint.pt").exists()


def test_export_refuses_bad_input_before_exporting(trained, tmp_path, capsys):
    ckpt, data = trained
    out = tmp_path / "b"
    assert "no checkpoint at" in refused(["export", tmp_path / "nockpt.pt", "--out", out], capsys)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    assert "not a checkpoint" in refused(["export", tmp_path / "junk.pt", "--out", out], capsys)
    assert "no *.npz episodes" in refused(["export", ckpt, "--out", out, "--data", tmp_path / "nodata"], capsys)
    other = _save(EpisodeSet(EpisodeSet.load(data).episodes[:5]), tmp_path / "other")
    assert "fingerprint" in refused(["export", ckpt, "--out", out, "--data", other], capsys)
    assert "--n-candidates" in refused(["export", ckpt, "--out", out, "--n-candidates", "-1"], capsys)
    assert not out.exists()


def test_write_bundle_refuses_no_candidates_before_the_graphs(tmp_path, monkeypatch):
    monkeypatch.setattr(X, "export_predictor", lambda *a, **k: pytest.fail("exported before checking n_candidates"))
    from export.models import OutcomeConfig, OutcomeHead, Predictor, PredictorConfig

    preds = {S: Predictor(PredictorConfig(state_dim=S, **TINY)) for S in (L.VEHICLE.dim, L.FULL.dim)}
    with pytest.raises(ValueError, match="n_candidates"):
        X.write_bundle(tmp_path / "b", preds, VelocityEstimator(EstimatorConfig(**TINY)), OutcomeHead(OutcomeConfig()),
                       n_candidates=-1)


# --- 6. FINGERPRINT names a complete collection only ----------------------------------------------

def _fake_job(args):
    """A synthetic episode in place of the simulator (collect's bookkeeping is under test)."""
    _settings, name, kind, trial, out, _bundle = args
    e = synthetic_episodes(1, 60, L.FULL.dim, seed=trial).episodes[0]
    C.write_atomic(Path(out) / f"{name}.npz", {"states": e.states, "commands": e.commands, "kind": kind,
                                               "closure_steps": e.closure_steps, "closure_held": e.closure_held})
    return name, len(e.states), len(e.closure_steps)


def _ou(n: int) -> C.CollectConfig:
    return C.CollectConfig(counts={"play_ou": n, "play_scenes": 0, "play_deploy": 0, "play_grasp": 0, "demo": 0},
                           seconds={"play_ou": 6.0}, seed=3)


def test_an_interrupted_extend_leaves_no_stale_fingerprint(tmp_path, monkeypatch):
    monkeypatch.setattr(C, "_job", _fake_job)
    first = C.collect(tmp_path, _ou(1), progress=False)
    assert (tmp_path / FINGERPRINT).read_text().strip() == first["dataset_fingerprint"]
    part = C.collect(tmp_path, _ou(3), progress=False, extend=True, limit=1)  # stopped: 2 of 3 there
    assert "dataset_fingerprint" not in part and not (tmp_path / FINGERPRINT).exists()
    done = C.collect(tmp_path, _ou(3), progress=False, extend=True)
    assert (tmp_path / FINGERPRINT).read_text().strip() == done["dataset_fingerprint"] \
        == EpisodeSet.load(tmp_path).fingerprint


def test_a_failed_fingerprint_write_leaves_none_not_half_of_one(tmp_path, monkeypatch):
    monkeypatch.setattr(C, "_job", _fake_job)
    C.collect(tmp_path, _ou(1), progress=False)

    def full_disk(*_a):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr("aquawam_edge.atomic.os.replace", full_disk)
    with pytest.raises(OSError):
        C.collect(tmp_path, _ou(1), progress=False)  # nothing left to collect: only FINGERPRINT is written
    monkeypatch.undo()
    assert not (tmp_path / FINGERPRINT).exists() and not list(tmp_path.glob(".FINGERPRINT*"))


def test_an_episode_file_that_is_no_episode_is_named_before_anything_is_collected(tmp_path, monkeypatch):
    """A partial copy put into the folder by hand: resume names it (it used to count as done, then the
    run ended in a BadZipFile traceback), and loading the folder names it too."""
    monkeypatch.setattr(C, "_job", _fake_job)
    C.collect(tmp_path, _ou(2), progress=False)
    first = sorted(tmp_path.glob("*.npz"))[0]
    whole = first.read_bytes()
    first.write_bytes(whole[: len(whole) // 2])
    monkeypatch.setattr(C, "_job", lambda *_a: pytest.fail("an episode was simulated before the check"))
    with pytest.raises(D.EpisodeReadError, match=rf"{first.name}.*move them away"):
        C.collect(tmp_path, _ou(3), progress=False, extend=True)
    with pytest.raises(D.EpisodeReadError, match=rf"episode {first}.*cannot be read"):
        EpisodeSet.load(tmp_path)
    first.write_bytes(whole)
    assert len(EpisodeSet.load(tmp_path).episodes) == 2


def test_a_dataset_that_becomes_unreadable_mid_run_is_a_changed_dataset(tmp_path):
    loaded = EpisodeSet.load(_save(synthetic_episodes(n=3, steps=60), tmp_path))
    (tmp_path / "late.npz").write_bytes(b"PK\x03\x04 half a copy")
    with pytest.raises(DatasetChangedError, match="can no longer be read.*late.npz"):
        loaded.verify()


# --- 7. blind flights on each checkpoint's own split ----------------------------------------------

def _with_blind_flights() -> EpisodeSet:
    base = synthetic_episodes(n=12, steps=60)
    return EpisodeSet([replace(e, kind="blind", name=f"blind_{i:05d}") if i >= 2 else e
                       for i, e in enumerate(base.episodes)], base.settings)


def test_blind_flights_are_scored_on_the_checkpoint_s_own_held_out_split(tmp_path, monkeypatch):
    data = _save(_with_blind_flights(), tmp_path / "data")
    es = EpisodeSet.load(data)
    config = dataclasses.asdict(TrainConfig(seed=1))  # `aquawam train --seed 1`, as its report records it
    trained_on = {e.name for e in es.split(config["held_out_fraction"], config["seed"])[0].episodes}
    ck = tmp_path / "checkpoint.pt"
    save_checkpoint(ck, {"estimator": VelocityEstimator(EstimatorConfig(**TINY))}, es.fingerprint,
                    {"report": {"config": config}})
    scored = []
    monkeypatch.setattr(BF, "estimator_report", lambda _m, flights, **_k: scored.append(flights) or {})
    assert BF.main([str(ck), "--data", str(data), "--json", str(tmp_path / "r.json")]) == 0
    names = {e.name for e in scored[0].episodes}
    assert names and not names & trained_on
    assert names == {e.name for e in held_out(es, config).episodes if e.kind == "blind"}
    assert json.loads((tmp_path / "r.json").read_text())["checkpoints"][str(ck)]["n_flights"] == len(names)


def test_a_rewritten_truth_stops_a_run_though_the_dataset_fingerprint_stays(tmp_path):
    """The recorded disturbance (what --teach-token reads) is outside the episodes' digest, so the
    dataset fingerprint cannot see it change; verify() checks its own fingerprint too."""
    es = synthetic_episodes(n=3, steps=60, seed=2)
    rng = np.random.default_rng(0)

    def save(scale: float) -> None:
        for e in es.episodes:
            np.savez(tmp_path / f"{e.name}.npz", states=e.states, commands=e.commands, kind=e.kind,
                     closure_steps=e.closure_steps, closure_held=e.closure_held,
                     truth_current_body_m_s=np.full((len(e.states), 3), 0.05 * scale, np.float32),
                     thruster_efficiency=rng.uniform(0.6, 1.0, L.N_THRUSTERS).astype(np.float32))

    save(1.0)
    loaded = EpisodeSet.load(tmp_path)
    plain = EpisodeSet(es.episodes)  # the same episodes without a recorded truth
    assert loaded.truth_fingerprint is not None and loaded.fingerprint == plain.fingerprint
    assert plain.truth_fingerprint is None
    loaded.verify()
    save(2.0)  # the same states and commands, another current
    again = EpisodeSet.load(tmp_path)
    assert again.fingerprint == loaded.fingerprint and again.truth_fingerprint != loaded.truth_fingerprint
    with pytest.raises(DatasetChangedError, match="recorded truth"):
        loaded.verify()


def test_a_taught_tokens_truth_is_in_the_manifest_and_export_refuses_other_truth(tmp_path, capsys):
    """The dataset fingerprint leaves the recorded truth out; a checkpoint whose token was taught it
    carries the truth's own fingerprint into the bundle, and `export --data` compares it."""
    es = synthetic_episodes(n=6, steps=120, state_dim=L.FULL.dim, seed=4)
    data = tmp_path / "data"
    data.mkdir()
    rng = np.random.default_rng(0)
    eff = [rng.uniform(0.6, 1.0, L.N_THRUSTERS).astype(np.float32) for _ in es.episodes]

    def save(scale: float) -> None:
        for e, k in zip(es.episodes, eff):
            np.savez(data / f"{e.name}.npz", states=e.states, commands=e.commands, kind=e.kind,
                     closure_steps=e.closure_steps, closure_held=e.closure_held,
                     truth_current_body_m_s=np.full((len(e.states), 3), 0.05 * scale, np.float32),
                     thruster_efficiency=k)

    save(1.0)
    loaded = EpisodeSet.load(data)
    models, report = train_all(loaded, TrainConfig(steps=3, progress=False, held_out_fraction=0.34, width=16,
                                                   token_dim=8, teach_token=1.0))
    ckpt = tmp_path / "checkpoint.pt"
    save_checkpoint(ckpt, models, loaded.fingerprint, {"report": report})
    out = tmp_path / "bundle"
    assert cli.main(["export", str(ckpt), "--out", str(out), "--data", str(data), "--no-fp16"]) == 0
    assert B.load_bundle(out).manifest["dataset_truth_fingerprint"] == loaded.truth_fingerprint
    save(2.0)  # the same states and commands (the same dataset fingerprint), another current
    assert "recorded truth" in refused(["export", ckpt, "--out", tmp_path / "b2", "--data", data, "--no-fp16"],
                                        capsys)


# --- 8. review of 2026-12-24: collection, dataset and training edges ------------------------------

def test_an_episode_replaced_with_one_of_the_same_size_and_mtime_is_a_changed_dataset(tmp_path):
    """What ``cp -p`` / ``rsync -t`` do: same name, same length (np.savez does not compress), the old
    mtime put back. verify() compared name, size and mtime only, so the run went on."""
    a = _save(synthetic_episodes(2, 60, L.FULL.dim, seed=0), tmp_path / "a")
    b = _save(synthetic_episodes(2, 60, L.FULL.dim, seed=9), tmp_path / "b")
    es = EpisodeSet.load(a)
    target = sorted(a.glob("*.npz"))[0]
    st = target.stat()
    other = b / target.name
    assert other.stat().st_size == st.st_size
    os.replace(other, target)
    os.utime(target, ns=(st.st_atime_ns, st.st_mtime_ns))
    with pytest.raises(DatasetChangedError, match="fingerprint was"):
        es.verify()


def test_a_touched_but_equal_dataset_is_read_again_once_not_at_every_check(tmp_path, monkeypatch):
    data = _save(synthetic_episodes(2, 60, L.FULL.dim), tmp_path / "d")
    es = EpisodeSet.load(data)
    for p in data.glob("*.npz"):
        os.utime(p)
    reads = []
    real = D._read_episode
    monkeypatch.setattr(D, "_read_episode", lambda p: reads.append(p) or real(p))
    for _ in range(5):
        es.verify()
    assert len(reads) == 2  # one re-read of each episode, then the listing matches again


@pytest.mark.parametrize("text", ["", "[1, 2]", '"x"', "{bad json"])
def test_a_corrupt_generator_json_is_a_message_naming_it(text, tmp_path, monkeypatch, capsys, no_work):
    monkeypatch.setattr(C, "_job", _fake_job)
    C.collect(tmp_path / "g", _ou(1), progress=False)
    (tmp_path / "g" / C.SETTINGS_FILE).write_text(text)
    with pytest.raises(D.EpisodeReadError, match="generator.json"):
        EpisodeSet.load(tmp_path / "g")
    with pytest.raises(D.EpisodeReadError, match="generator.json"):
        C.collect(tmp_path / "g", _ou(2), progress=False, extend=True)
    assert "generator.json" in refused(["train", tmp_path / "g", "--no-progress"], capsys)


def test_a_collection_of_nothing_is_refused_before_the_folder_is_made(tmp_path, capsys, no_work):
    zero = ["--play-ou", "0", "--play-scenes", "0", "--play-deploy", "0", "--play-grasp", "0", "--demo", "0"]
    assert "nothing to collect" in refused(["collect", tmp_path / "z", *zero, "--no-progress"], capsys)
    with pytest.raises(ValueError, match="nothing to collect"):
        C.collect(tmp_path / "z", C.CollectConfig(counts={k: 0 for k in C.TRIAL0}), progress=False)
    assert not (tmp_path / "z").exists()


def test_an_extend_refused_for_an_unreadable_episode_leaves_settings_and_fingerprint(tmp_path, monkeypatch):
    """--extend used to record the larger settings (and drop FINGERPRINT) before the episodes there
    were checked: the refusal left a folder whose settings planned what it did not hold."""
    monkeypatch.setattr(C, "_job", _fake_job)
    C.collect(tmp_path, _ou(2), progress=False)
    settings, fp = (tmp_path / C.SETTINGS_FILE).read_text(), (tmp_path / FINGERPRINT).read_text()
    first = sorted(tmp_path.glob("*.npz"))[0]
    whole = first.read_bytes()
    first.write_bytes(whole[:100])
    with pytest.raises(D.EpisodeReadError):
        C.collect(tmp_path, _ou(3), progress=False, extend=True)
    assert (tmp_path / C.SETTINGS_FILE).read_text() == settings and (tmp_path / FINGERPRINT).read_text() == fp


def test_episode_files_the_settings_do_not_plan_are_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(C, "_job", _fake_job)
    C.collect(tmp_path / "small", _ou(2), progress=False)
    C.collect(tmp_path / "big", _ou(4), progress=False)
    for name in ("play_ou_00003.npz",):
        (tmp_path / "small" / name).write_bytes((tmp_path / "big" / name).read_bytes())
    with pytest.raises(C.SettingsMismatchError, match="do not plan: play_ou_00003.npz"):
        C.collect(tmp_path / "small", _ou(2), progress=False)
    assert (tmp_path / "small" / FINGERPRINT).exists()  # refused: the folder is as it was
    C.collect(tmp_path / "small", _ou(4), progress=False, extend=True)  # the plan that has it: fine


def _full_disk_job(args):
    """play_ou_00000 fails on a full disk; the others are mid-write, for longer than the test runs."""
    name = args[1]
    if name == "play_ou_00000":
        time.sleep(0.3)  # the others are mid-write by then
        raise OSError(28, "No space left on device")
    (Path(args[4]) / f".{name}.123.tmp.npz").write_bytes(b"half")
    time.sleep(30)  # still writing when the pool is terminated
    return name, 0, 0


def test_a_full_disk_in_one_worker_leaves_no_temporaries_of_the_others(tmp_path, monkeypatch):
    """The pool ends with SIGTERM when a worker fails, which skips the other workers' clean-up."""
    monkeypatch.setattr(C, "_job", _full_disk_job)
    with pytest.raises(OSError, match="No space"):
        C.collect(tmp_path, _ou(3), workers=3, progress=False)
    assert not list(tmp_path.glob(".*.tmp.npz"))


def test_train_refuses_an_out_or_report_under_a_file_before_training(trained, tmp_path, capsys, no_work):
    (tmp_path / "afile").write_text("x")
    assert "--out" in refused(["train", trained[1], "--out", tmp_path / "afile" / "run", "--no-progress"], capsys)
    assert "--out" in refused(["train", trained[1], "--out", tmp_path / "afile", "--no-progress"], capsys)
    assert "--report" in refused(["train", trained[1], "--out", tmp_path / "run", "--report",
                                  tmp_path / "afile" / "r.json", "--no-progress"], capsys)
    assert "--report" in refused(["train", trained[1], "--out", tmp_path / "run", "--report", tmp_path,
                                  "--no-progress"], capsys)


def test_blind_flights_refuses_a_checkpoint_that_trained_on_flights_of_the_split(tmp_path, monkeypatch):
    """A checkpoint trained on a collection, scored on that collection with more flights: the split
    there can hold flights it trained on. Known from its report's blind_trained (since 2026-12-24);
    a report without it is scored only on its own dataset or that dataset before its flights."""
    es = _with_blind_flights()
    data = _save(es, tmp_path / "data")
    loaded = EpisodeSet.load(data)
    config = dataclasses.asdict(TrainConfig())
    held = {e.name for e in held_out(loaded, config).episodes if e.kind == "blind"}
    monkeypatch.setattr(BF, "estimator_report", lambda *_a, **_k: {})
    est = {"estimator": VelocityEstimator(EstimatorConfig(**TINY))}

    def score(name, fp, report):
        ck = tmp_path / f"{name}.pt"
        save_checkpoint(ck, est, fp, {"report": {"config": config, **report}})
        return BF.main([str(ck), "--data", str(data)])

    assert score("own", loaded.fingerprint, {}) == 0  # its own dataset
    assert score("listed", "other", {"episodes": {"blind_trained": ["blind_09999"]}}) == 0
    with pytest.raises(SystemExit, match="trained on 1 of these held-out flights"):
        score("seen", "other", {"episodes": {"blind_trained": [sorted(held)[0]]}})
    with pytest.raises(SystemExit, match="not list the flights"):
        score("unknown", "f" * 64, {})
    first = EpisodeSet([e for e in loaded.episodes if e.kind != "blind"], loaded.settings)
    assert score("first", first.fingerprint, {}) == 0  # the collection before its flights: none seen


def test_the_training_report_lists_the_blind_flights_it_trained_on():
    es = _with_blind_flights()
    _, report = train_all(es, TrainConfig(steps=1, progress=False, width=16, token_dim=4, estimator_steps=1,
                                          outcome_steps=1), scales=(es.state_dim,))
    train, _ = es.split(TrainConfig().held_out_fraction, TrainConfig().seed)
    assert report["episodes"]["blind_trained"] == sorted(e.name for e in train.episodes if e.kind == "blind")
    assert report["episodes"]["blind_trained"]
