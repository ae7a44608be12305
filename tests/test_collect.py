"""Collection (issue 4 item 1, DESIGN.md §11.10): tiny datasets, atomic writes, resume after a kill,
fingerprints; and the shipped bundle passes check-bundle."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")

from aquawam_edge import layout as L  # noqa: E402
from export.collect import (CollectConfig, SettingsMismatchError, collect, plan, plan_fingerprint,  # noqa: E402
                            write_atomic)
from export.dataset import EpisodeSet  # noqa: E402
from aquawam_edge.mixer import mix, unmix  # noqa: E402
from export.play import DEAD_BAND, BodyOU, Disturbance  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
BUNDLE = ROOT / "models" / "aquawam-v1"


def _make(**overrides) -> CollectConfig:
    """A tiny collection: a few short episodes of the cheap kinds."""
    kw = {"counts": {"play_ou": 2, "play_grasp": 1, "demo": 1},
          "seconds": {"play_ou": 6.0, "play_grasp": 30.0, "demo": 6.0}, "seed": 3}
    kw.update(overrides)
    return CollectConfig(**kw)


def _digests(folder: Path) -> dict[str, str]:
    return {e.name: e.digest for e in EpisodeSet.load(folder).episodes}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reference")
    collect(out, _make(), progress=False)
    return out


def test_tiny_collection_is_a_dataset(reference):
    es = EpisodeSet.load(reference)
    assert sorted(e.name for e in es.episodes) == sorted(n for n, _, _ in plan(_make()))
    assert es.state_dim == L.FULL.dim
    for e in es.episodes:
        assert np.all(e.commands >= L.COMMAND_LOW - 1e-6) and np.all(e.commands <= L.COMMAND_HIGH + 1e-6)
        assert len(e.states) >= L.HISTORY + L.H + 1
    assert {e.kind for e in es.episodes} == {"play_ou", "play_scenes", "demo"}
    grasp = next(e for e in es.episodes if e.name.startswith("play_grasp"))
    assert len(grasp.closure_steps) == 1 and grasp.closure_held.dtype == bool
    assert json.loads((reference / "generator.json").read_text()) == _make().settings()
    assert (reference / "FINGERPRINT").read_text().strip() == es.fingerprint


def test_ou_play_spans_dead_band_glide_and_full_thrust():
    ou = BodyOU(np.random.default_rng(0))
    body = np.array([ou() for _ in range(20000)])
    assert "top" not in ou.regimes
    peak = np.abs(body[:, :3]).max(axis=1)
    thr = np.abs(mix(body)).max(axis=1)
    assert (peak == 0).mean() > 0.1, "coasts after pulses and between regimes"
    assert ((peak > 0) & (peak < DEAD_BAND)).mean() > 0.15, "commands inside the dead band"
    assert ((peak >= DEAD_BAND) & (peak <= 0.6)).mean() > 0.15, "glide-scale commands beyond it"
    assert (thr >= 0.99).mean() > 0.01, "full thrust at the thrusters"
    # ... but the mixer scales a saturated group down by its largest output, so the OU alone seldom
    # gives full thrust along an axis; the top regime (top_share) does
    along = np.abs(unmix(mix(body))[:, :3]).max(axis=1)
    assert (along >= 0.9).mean() < 0.01
    top = BodyOU(np.random.default_rng(0), top_share=0.08)
    body = np.array([top() for _ in range(20000)])
    along = np.abs(unmix(mix(body))[:, :3]).max(axis=1)
    assert (along >= 0.9).mean() > 0.01, "full thrust along a translational axis"
    peak = np.abs(body[:, :3]).max(axis=1)
    assert ((peak > 0) & (peak < DEAD_BAND)).mean() > 0.15 and (peak == 0).mean() > 0.1  # the rest as before
    with pytest.raises(ValueError, match="top_share"):
        CollectConfig(top_share=1.0)
    # a collection without it keeps the settings (and the episodes) of before the option
    assert "top_share" not in CollectConfig().settings() and CollectConfig(top_share=0.08).settings()["top_share"] == 0.08
    assert ((thr > 0) & (thr < DEAD_BAND)).mean() > 0.05, "dead band at the thrusters too"


def test_resume_after_kill_loses_and_duplicates_nothing(tmp_path, reference):
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "export.collect", str(out), "--play-ou", "2", "--play-grasp", "1", "--demo", "1",
           "--play-scenes", "0", "--play-deploy", "0", "--seed", "3", "--no-progress"]
    # same settings as _make(): resuming below with cfg would refuse anything else
    cfg = _make()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd + ["--seconds-json", json.dumps(cfg.seconds)], cwd=ROOT, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 40
    while time.monotonic() < deadline and len(list(out.glob("[!.]*.npz"))) < 2 and proc.poll() is None:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    written = sorted(p.name for p in out.glob("[!.]*.npz"))
    assert 1 <= len(written) < len(plan(cfg)), proc.stderr.read().decode()[-2000:]
    for p in out.glob("[!.]*.npz"):  # whatever the kill left is complete
        np.load(p)["states"]
    (out / ".play_ou_00001.999.tmp.npz").write_bytes(b"half a file")  # as if killed mid-write
    summary = collect(out, cfg, progress=False)
    assert summary["already_there"] == len(written) and summary["written"] == len(plan(cfg)) - len(written)
    assert not list(out.glob(".*.tmp.npz"))
    assert _digests(out) == _digests(reference)
    assert summary["dataset_fingerprint"] == EpisodeSet.load(reference).fingerprint
    again = collect(out, cfg, progress=False)
    assert again["written"] == 0 and _digests(out) == _digests(reference)


def test_workers_change_nothing_but_speed(tmp_path, reference):
    collect(tmp_path, _make(), workers=2, progress=False)
    assert _digests(tmp_path) == _digests(reference)


def test_fingerprint_changes_with_settings(tmp_path, reference):
    base = plan_fingerprint(_make())
    assert plan_fingerprint(_make()) == base
    assert plan_fingerprint(_make(seed=4)) != base
    assert plan_fingerprint(_make(counts={"play_ou": 3, "play_grasp": 1, "demo": 1})) != base
    assert plan_fingerprint(_make(current_max_m_s=0.1)) != base
    with pytest.raises(SettingsMismatchError, match="seed"):
        collect(reference, _make(seed=4), progress=False)
    # the dataset fingerprint hashes the same episodes under other settings differently
    (tmp_path / "generator.json").write_text(json.dumps({**_make().settings(), "seed": 99}))
    for p in reference.glob("*.npz"):
        (tmp_path / p.name).write_bytes(p.read_bytes())
    assert EpisodeSet.load(tmp_path).fingerprint != EpisodeSet.load(reference).fingerprint


def test_write_atomic_leaves_nothing_on_failure(tmp_path):
    class Boom:
        def __array__(self, *a, **k):
            raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        write_atomic(tmp_path / "x.npz", {"states": np.zeros(3), "bad": Boom()})
    assert list(tmp_path.iterdir()) == []


def test_disturbance_ranges():
    rng = np.random.default_rng(0)
    draws = [Disturbance().draw(rng) for _ in range(400)]
    eff = np.array([e for _, e in draws])
    speed = np.array([np.hypot(c[0], c[1]) for c, _ in draws])
    assert eff[:, 0].min() >= 0.7 and eff[:, 2].min() < 0.5 < eff[:, 2].max()
    assert speed.max() <= 0.15 and speed.min() < 0.02
    with pytest.raises(ValueError, match="0.7"):
        Disturbance(others=(0.5, 1.0))
    with pytest.raises(ValueError, match="0.5"):
        Disturbance(thruster3=(0.6, 1.0))


def test_shipped_bundle_passes_check_bundle():
    if not (BUNDLE / "manifest.json").exists():
        pytest.skip(f"no shipped bundle at {BUNDLE} yet: run `python -m export.make_bundle`")
    from aquawam_edge.cli import main

    assert main(["check-bundle", str(BUNDLE)]) == 0
    size = sum(p.stat().st_size for p in BUNDLE.iterdir())
    assert size < 50e6, f"bundle is {size / 1e6:.1f} MB"
    report = BUNDLE.parent / "training_report.json"
    if report.exists():
        manifest = json.loads((BUNDLE / "manifest.json").read_text())
        assert json.loads(report.read_text())["dataset_fingerprint"] == manifest["dataset_fingerprint"]
    trust = json.loads((BUNDLE / "manifest.json").read_text())["trust"]  # calibrated at export (--data)
    assert trust["achieved_false_alarm_rate"] <= trust["false_alarm_rate"] and trust["null_windows"] > 0


def test_a_collection_from_before_blind_flights_keeps_its_settings():
    s = CollectConfig().settings()
    assert "blind" not in s["counts"] and "blind" not in s["seconds"] and "blind_bundle" not in s
    with pytest.raises(ValueError, match="blind_bundle"):
        CollectConfig(counts={"blind": 1})


def test_blind_flights_record_their_bundle_by_identity_not_by_path(tmp_path):
    manifest = json.loads((BUNDLE / "manifest.json").read_text())
    for name, m in (("a", manifest), ("b", {**manifest, "created_utc": "another time", "code_revision": "x"}),
                    ("recalibrated", {**manifest, "trust": {**manifest["trust"], "kappa": 1.0}})):
        (tmp_path / name).mkdir()
        (tmp_path / name / "manifest.json").write_text(json.dumps(m))

    def cfg(folder):
        return _make(counts={"play_ou": 1, "blind": 1}, blind_bundle=str(folder))

    a = cfg(tmp_path / "a")
    assert "blind_bundle" not in a.settings() and len(a.settings()["blind_bundle_identity"]) == 64
    # where it lies, by whichever path, and when it was exported change nothing
    assert a.settings() == cfg((tmp_path / "a").resolve()).settings() == cfg(tmp_path / "b").settings()
    assert plan_fingerprint(a) == plan_fingerprint(cfg(tmp_path / "b"))
    # another trust calibration flies other commands: another identity
    assert a.settings() != cfg(tmp_path / "recalibrated").settings()
    # a collection whose settings named the bundle by path is refused by name, not silently re-flown
    out = tmp_path / "old"
    out.mkdir()
    old = {k: v for k, v in a.settings().items() if k != "blind_bundle_identity"}
    (out / "generator.json").write_text(json.dumps({**old, "blind_bundle": "runs/w/bundle-stage1",
                                                    "blind_bundle_files_sha256": "0" * 64}))
    with pytest.raises(SettingsMismatchError, match="by path"):
        collect(out, a, progress=False)


def test_extend_adds_episodes_and_keeps_the_old_ones(tmp_path, reference):
    for p in list(reference.glob("*.npz")) + [reference / "generator.json"]:
        (tmp_path / p.name).write_bytes(p.read_bytes())
    more = _make(counts={"play_ou": 3, "play_grasp": 1, "demo": 1, "blind": 1},
                 seconds={"play_ou": 6.0, "play_grasp": 30.0, "demo": 6.0, "blind": 8.0}, blind_bundle=str(BUNDLE))
    with pytest.raises(SettingsMismatchError, match="--extend"):
        collect(tmp_path, more, progress=False)
    with pytest.raises(SettingsMismatchError, match="seed"):  # not an extension: another seed
        collect(tmp_path, _make(seed=4, counts=more.counts, seconds=more.seconds, blind_bundle=str(BUNDLE)),
                progress=False, extend=True)
    # in a fresh interpreter: the blind flight's runtime makes onnxruntime's global thread pool, which
    # would refuse the private-pool sessions of other test files in this process
    argv = [sys.executable, "-m", "export.collect", str(tmp_path), "--play-ou", "3", "--play-scenes", "0",
            "--play-deploy", "0", "--play-grasp", "1", "--demo", "1", "--blind", "1", "--seed", "3",
            "--seconds-json", json.dumps(more.seconds), "--blind-bundle", str(BUNDLE), "--extend", "--no-progress"]
    res = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads(res.stdout)
    assert summary["written"] == 2 and summary["already_there"] == 4
    got = _digests(tmp_path)
    assert {k: got[k] for k in _digests(reference)} == _digests(reference)
    es = EpisodeSet.load(tmp_path)
    assert summary["dataset_fingerprint"] == es.fingerprint != EpisodeSet.load(reference).fingerprint
    flight = next(e for e in es.episodes if e.name == "blind_00000")
    assert flight.kind == "blind" and np.isfinite(flight.states[:, L.StateLayout.velocity]).all()
    settings = json.loads((tmp_path / "generator.json").read_text())
    assert settings == more.settings() and len(settings["blind_bundle_identity"]) == 64
    with pytest.raises(SettingsMismatchError):  # fewer episodes than the folder holds is no extension
        collect(tmp_path, _make(), progress=False, extend=True)


def test_adding_blind_flights_leaves_the_split_of_the_other_episodes(reference):
    es = EpisodeSet.load(reference)
    eps = list(es.episodes)
    flights = [type(e)(f"blind_{i:05d}", e.states, e.commands, "blind") for i, e in enumerate(eps * 3)]
    before = [tuple(e.name for e in part.episodes) for part in es.split(0.25, 0)]
    after = EpisodeSet(eps + flights).split(0.25, 0)
    names = [tuple(e.name for e in part.episodes if e.kind != "blind") for part in after]
    assert names == before
    assert all(any(e.kind == "blind" for e in part.episodes) for part in after)  # flights on both sides


BLIND_FLIGHT = """
import json, sys
from dataclasses import replace
import numpy as np
from aquawam_edge import layout as L
from export.runtime_policy import RuntimePolicy
from export.play import WithheldDvl
from sim.rollout import run_trial
from sim.tasks.worlds import trial_spec

spec = replace(trial_spec("goto charge station", 50000), episode_s=8.0)
runtime = RuntimePolicy(sys.argv[1])
ep = run_trial(WithheldDvl(runtime, 3.0), spec)
print(json.dumps({"events": runtime.planner.events, "dvl_valid": bool(ep.dvl_valid.all()),
                  "finite": bool(np.isfinite(ep.states[:, : L.StateLayout.altitude + 1]).all())}))
"""


def test_a_blind_flight_flies_blind_on_the_runtime_and_records_what_the_dvl_measured():
    res = subprocess.run([sys.executable, "-c", BLIND_FLIGHT, str(BUNDLE)], cwd=ROOT, capture_output=True,
                         text=True, timeout=300)  # a fresh interpreter: the runtime's global thread pool
    assert res.returncode == 0, res.stderr[-2000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    ev = out["events"]
    # a decision every 0.5 s: those at 0 … 2.5 s with the DVL, every later one blind
    assert ev["decisions"] - ev["blind_decisions"] == 6 and ev["blind_decisions"] >= 9, ev
    # the recording keeps the DVL's velocity and altitude (and every IMU channel) throughout
    assert out["dvl_valid"] and out["finite"]


def test_make_bundle_records_what_the_datasets_bits_depend_on():
    """The timing file's machine: the CPU's family and model, numpy's SIMD paths, the library
    versions (a dataset is the same bit for bit only where these are; models/README.md)."""
    import mujoco

    from export.make_bundle import machine

    m = machine()
    assert {"cpu", "cpu_id", "numpy_simd_found", "cpus", "python", "numpy", "mujoco", "torch"} <= set(m)
    assert m["numpy"] == np.__version__ and m["mujoco"] == mujoco.__version__
    assert isinstance(m["numpy_simd_found"], list)
    json.dumps(m)  # it goes into make_bundle_timing.json


def test_make_bundle_passes_top_share_to_both_collections(monkeypatch, tmp_path):
    import export.make_bundle as M

    stages = []
    monkeypatch.setattr(M, "aquawam", lambda argv: stages.append(argv) or 0)
    (tmp_path / "b").mkdir()
    info = M.make_bundle(tmp_path / "b", tmp_path / "d", tmp_path / "w", 2, 1, False, blind=3, top_share=0.08)
    collects = [a for a in stages if a[0] == "collect"]
    assert len(collects) == 2 and all(a[a.index("--top-share") + 1] == "0.08" for a in collects)
    assert info["top_share"] == 0.08
    stages.clear()
    M.make_bundle(tmp_path / "b", tmp_path / "d", tmp_path / "w", 2, 1, False, blind=3)
    assert not any("--top-share" in a for a in stages)  # the default collects as before the option


def test_make_bundle_passes_the_token_teaching_to_both_trainings(monkeypatch, tmp_path):
    """The shipped recipe teaches the token (`aquawam train --teach-token 1`); `python -m export.make_bundle
    --teach-token W` gives both stages weight W instead, and `--teach-token 0` the untaught recipe, whose
    argv has no teaching option at all (so it trains as before teaching existed)."""
    import export.make_bundle as M

    assert M.RECIPE["teach_token"] == 1.0
    seen = []
    monkeypatch.setattr(M, "make_bundle", lambda *a: seen.append(a[7]) or {})
    M.main(["--teach-token", "0.5", "--out", str(tmp_path / "b")])
    M.main(["--out", str(tmp_path / "b")])
    M.main(["--teach-token", "0", "--out", str(tmp_path / "b")])
    untaught = {k: v for k, v in M.RECIPE.items() if k != "teach_token"}
    assert seen == [{**M.RECIPE, "teach_token": 0.5}, M.RECIPE, untaught]
    argv = M._train_argv(tmp_path, tmp_path / "w", tmp_path / "r.json", seen[0], 1)
    assert argv[argv.index("--teach-token") + 1] == "0.5"
    shipped = M._train_argv(tmp_path, tmp_path / "w", tmp_path / "r.json", seen[1], 1)
    assert shipped[shipped.index("--teach-token") + 1] == "1.0"
    assert "--teach-token" not in M._train_argv(tmp_path, tmp_path / "w", tmp_path / "r.json", seen[2], 1)
    import argparse

    from export.cli_train import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args(argv[1:]).teach_token == 0.5
    assert parser.parse_args(shipped[1:]).teach_token == 1.0


def test_make_bundle_passes_the_estimators_episodes_to_both_trainings(monkeypatch, tmp_path):
    """`python -m export.make_bundle --estimator-thrusters nominal` gives both trainings `aquawam train
    --estimator-thrusters nominal`; without the flag the recipe's argv has no such option."""
    import argparse

    import export.make_bundle as M
    from export.cli_train import add_arguments

    real, seen, stages = M.make_bundle, [], []
    monkeypatch.setattr(M, "make_bundle", lambda *a: seen.append(a[7]) or {})
    M.main(["--estimator-thrusters", "nominal", "--out", str(tmp_path / "b")])
    M.main(["--out", str(tmp_path / "b")])
    assert seen == [{**M.RECIPE, "estimator_thrusters": "nominal"}, M.RECIPE]
    monkeypatch.setattr(M, "aquawam", lambda argv: stages.append(argv) or 0)
    (tmp_path / "b").mkdir()
    real(tmp_path / "b", tmp_path / "d", tmp_path / "w", 2, 1, False, 3, seen[0])
    trains = [a for a in stages if a[0] == "train"]
    assert len(trains) == 2 and all(a[a.index("--estimator-thrusters") + 1] == "nominal" for a in trains)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args(trains[0][1:]).estimator_thrusters == "nominal"
    assert "--estimator-thrusters" not in M._train_argv(tmp_path, tmp_path / "w", tmp_path / "r.json", seen[1], 1)


def test_the_recorded_current_is_the_waters_velocity_in_the_body_frame():
    """A hull heading east (yaw 90°, FRD) in a northward current sees the water go to port (−y)."""
    from export.play import current_body
    from sim.env import rpy_to_quat

    q = [rpy_to_quat((0.0, 0.0, 0.0)), rpy_to_quat((0.0, 0.0, np.pi / 2)), rpy_to_quat((0.0, 0.0, np.pi))]
    got = current_body(q, [(0.1, 0.0, 0.0)] * 3)
    np.testing.assert_allclose(got, [[0.1, 0.0, 0.0], [0.0, -0.1, 0.0], [-0.1, 0.0, 0.0]], atol=1e-7)
    assert got.dtype == np.float32 and current_body([], []).shape == (0, 3)


def test_make_bundle_passes_the_share_the_velocity_weight_and_the_token_reads_to_both_trainings(monkeypatch, tmp_path):
    """`python -m export.make_bundle --grasp-share S` trains both stages with `aquawam train --grasp-share
    S`, and `--full-velocity-weight W` with that option; `--grasp-share 0` and `--full-velocity-weight 1`
    leave their option out of the argv (the recipe before them, as it was). The shipped recipe draws a
    third at grasp scale and weighs the 35-dim velocity 3 (since session 38). `--full-token-reads
    vehicle` passes that option the same way, and its default ("all") leaves it out."""
    import argparse

    import export.make_bundle as M
    from export.cli_train import add_arguments

    seen = []
    monkeypatch.setattr(M, "make_bundle", lambda *a: seen.append(a[7]) or {})
    M.main(["--grasp-share", "0.25", "--out", str(tmp_path / "b")])
    M.main(["--grasp-share", "0", "--out", str(tmp_path / "b")])
    assert seen[0]["grasp_share"] == 0.25 and "grasp_share" not in seen[1]
    argv = M._train_argv(tmp_path, tmp_path / "w", tmp_path / "r.json", seen[0], 1)
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert parser.parse_args(argv[1:]).grasp_share == 0.25
    assert "--grasp-share" not in M._train_argv(tmp_path, tmp_path / "w", tmp_path / "r.json", seen[1], 1)
    with pytest.raises(SystemExit):
        parser.parse_args([str(tmp_path), "--grasp-share", "1"])
    M.main(["--full-velocity-weight", "3", "--out", str(tmp_path / "b")])
    M.main(["--full-velocity-weight", "1", "--out", str(tmp_path / "b")])
    assert seen[2]["full_velocity_weight"] == 3.0 and "full_velocity_weight" not in seen[3]
    argv = M._train_argv(tmp_path, tmp_path / "w", tmp_path / "r.json", seen[2], 1)
    assert parser.parse_args(argv[1:]).full_velocity_weight == 3.0
    M.main(["--out", str(tmp_path / "b")])
    M.main(["--grasp-share", "0", "--full-velocity-weight", "1", "--out", str(tmp_path / "b")])
    assert seen[4] == M.RECIPE and seen[5] == {k: v for k, v in M.RECIPE.items()
                                               if k not in ("grasp_share", "full_velocity_weight")}
    shipped = parser.parse_args(M._train_argv(tmp_path, tmp_path / "w", tmp_path / "r.json", seen[4], 1)[1:])
    assert shipped.grasp_share == pytest.approx(1 / 3, abs=1e-15) and shipped.full_velocity_weight == 3.0
    assert shipped.full_token_reads == "all"
    M.main(["--full-token-reads", "vehicle", "--out", str(tmp_path / "b")])
    M.main(["--full-token-reads", "all", "--out", str(tmp_path / "b")])
    assert seen[6] == {**M.RECIPE, "full_token_reads": "vehicle"} and seen[7] == M.RECIPE
    argv = M._train_argv(tmp_path, tmp_path / "w", tmp_path / "r.json", seen[6], 1)
    assert parser.parse_args(argv[1:]).full_token_reads == "vehicle"
    assert "--full-token-reads" not in M._train_argv(tmp_path, tmp_path / "w", tmp_path / "r.json", seen[7], 1)


def test_make_bundle_passes_the_training_precision_to_both_trainings(monkeypatch, tmp_path):
    """`python -m export.make_bundle --precision bfloat16` gives both trainings `aquawam train --precision
    bfloat16`; `--precision float32` leaves the option out of the argv (the recipe as before it);
    `--steps N` sets the predictors' steps of both, the recipe's other options kept."""
    import argparse

    import export.make_bundle as M
    from export.cli_train import add_arguments

    seen, stages = [], []
    real = M.make_bundle
    monkeypatch.setattr(M, "make_bundle", lambda *a: seen.append(a[7]) or {})
    M.main(["--precision", "bfloat16", "--out", str(tmp_path / "b")])
    M.main(["--precision", "float32", "--out", str(tmp_path / "b")])
    assert seen[0]["precision"] == "bfloat16" and "precision" not in seen[1]
    monkeypatch.setattr(M, "aquawam", lambda argv: stages.append(argv) or 0)
    (tmp_path / "b").mkdir()
    real(tmp_path / "b", tmp_path / "d", tmp_path / "w", 2, 1, False, 3, seen[0])
    trains = [a for a in stages if a[0] == "train"]
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert len(trains) == 2 and all(parser.parse_args(a[1:]).precision == "bfloat16" for a in trains)
    plain = M._train_argv(tmp_path, tmp_path / "w", tmp_path / "r.json", seen[1], 1)
    assert "--precision" not in plain and parser.parse_args(plain[1:]).precision == "float32"
    M.main(["--steps", "6000", "--precision", "bfloat16", "--out", str(tmp_path / "b")])
    M.main(["--out", str(tmp_path / "b")])
    assert seen[2] == {**M.RECIPE, "steps": 6000, "precision": "bfloat16"} and seen[3] == M.RECIPE
    with pytest.raises(SystemExit):
        M.main(["--steps", "0", "--out", str(tmp_path / "b")])


def test_make_bundle_trains_in_float32_where_the_cpu_has_no_bfloat16(monkeypatch, tmp_path, capsys):
    """A recipe in bfloat16 on a CPU without bfloat16 instructions (emulated, slower than float32)
    trains both stages in float32 at FLOAT32_STEPS and says so; the timing file's recipe is the one
    that ran."""
    import export.make_bundle as M

    stages = []
    monkeypatch.setattr(M, "aquawam", lambda argv: stages.append(argv) or 0)
    monkeypatch.setattr(M, "bfloat16_is_fast", lambda: False)
    (tmp_path / "b").mkdir()
    info = M.make_bundle(tmp_path / "b", tmp_path / "d", tmp_path / "w", 2, 1, False, 3,
                         {**M.RECIPE, "steps": 6000, "precision": "bfloat16"})
    trains = [a for a in stages if a[0] == "train"]
    assert len(trains) == 2 and not any("--precision" in a for a in trains)
    assert all(a[a.index("--steps") + 1] == str(M.FLOAT32_STEPS) for a in trains) and M.FLOAT32_STEPS < 6000
    assert "precision" not in info["recipe"] and "no bfloat16 instructions" in capsys.readouterr().out
    monkeypatch.setattr(M, "bfloat16_is_fast", lambda: True)
    stages.clear()
    info = M.make_bundle(tmp_path / "b", tmp_path / "d", tmp_path / "w", 2, 1, False, 3,
                         {**M.RECIPE, "steps": 6000, "precision": "bfloat16"})
    trains = [a for a in stages if a[0] == "train"]
    assert all(a[a.index("--precision") + 1] == "bfloat16" for a in trains) and info["recipe"]["precision"] == "bfloat16"
    assert all(a[a.index("--steps") + 1] == "6000" for a in trains)
