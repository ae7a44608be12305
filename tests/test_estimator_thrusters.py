"""The estimator trained on the episodes whose thrusters all ran at full efficiency
(TrainConfig.estimator_thrusters "nominal"), and export.swap_estimator, which puts a retrained
estimator into a copy of a bundle and changes nothing else."""

import json
from collections import Counter

import numpy as np
import pytest

pytest.importorskip("torch")

from aquawam_edge import layout as L  # noqa: E402
from export.dataset import EpisodeSet, NormStats, synthetic_episodes  # noqa: E402

TINY = dict(width=16, token_dim=4)


def _with_efficiencies(es: EpisodeSet, weak: set[int]) -> EpisodeSet:
    """``es`` with a recorded disturbance: a small current, and thruster 3 at 0.6 in the episodes
    whose index is in ``weak`` (every thruster at 1 in the others)."""
    from dataclasses import replace

    from export.dataset import DISTURBANCE_DIM

    out = []
    for i, e in enumerate(es.episodes):
        d = np.zeros((len(e.states), DISTURBANCE_DIM), np.float32)
        d[:, :3] = (0.02, -0.01, 0.0)
        d[:, 3:] = 1.0
        if i in weak:
            d[:, 3 + 2] = 0.6
        out.append(replace(e, disturbance=d))
    return EpisodeSet(out, es.settings)


def test_nominal_thrusters_keeps_the_episodes_at_full_efficiency_and_refuses_what_it_cannot_tell():
    from export.train import TrainConfig, nominal_thrusters

    es = _with_efficiencies(synthetic_episodes(5, 40), weak={1, 3})
    assert [e.name for e in nominal_thrusters(es).episodes] == ["synthetic_000", "synthetic_002", "synthetic_004"]
    with pytest.raises(ValueError, match="none of the 2 episodes"):
        nominal_thrusters(EpisodeSet([es.episodes[1], es.episodes[3]]))
    with pytest.raises(ValueError, match="synthetic_000 has none"):
        nominal_thrusters(synthetic_episodes(2, 40))
    with pytest.raises(ValueError, match="estimator_thrusters"):
        TrainConfig(estimator_thrusters="some")


def test_the_nominal_estimator_trains_on_the_nominal_episodes_alone():
    from export.train import TrainConfig, train_estimator

    es = _with_efficiencies(synthetic_episodes(4, 60, seed=3), weak={0, 1})
    kept = EpisodeSet(es.episodes[2:]).at_scale(L.VEHICLE.dim)
    every = es.at_scale(L.VEHICLE.dim)
    for thrusters, expected in (("nominal", kept), ("all", every)):
        cfg = TrainConfig(steps=2, estimator_thrusters=thrusters, progress=False, **TINY)
        model, losses = train_estimator(es, cfg)
        # its normalisation is of the episodes it trained on
        np.testing.assert_allclose(model.state_mean.numpy(), NormStats.from_episodes(expected).state_mean, rtol=1e-6)
    assert not np.allclose(NormStats.from_episodes(kept).state_mean, NormStats.from_episodes(every).state_mean)


def _save(es: EpisodeSet, folder) -> None:
    folder.mkdir()
    for e in es.episodes:
        np.savez(folder / f"{e.name}.npz", states=e.states, commands=e.commands, kind=e.kind,
                 closure_steps=e.closure_steps, closure_held=e.closure_held,
                 truth_current_body_m_s=e.disturbance[:, :3], thruster_efficiency=e.disturbance[0, 3:])
    (folder / "generator.json").write_text(json.dumps(es.settings))


def test_swap_estimator_writes_a_bundle_that_differs_only_in_its_estimator(tmp_path, capsys):
    from aquawam_edge.bundle import load_bundle
    from export.models import Predictor, PredictorConfig
    from export.random_bundle import random_bundle
    from export.swap_estimator import main
    from export.train import save_checkpoint

    es = _with_efficiencies(synthetic_episodes(6, 80, seed=4), weak={1, 4})
    _save(es, tmp_path / "data")
    random_bundle(tmp_path / "rb", fp16=False, **TINY)
    manifest = json.loads((tmp_path / "rb" / "manifest.json").read_text())
    manifest["trust"] = {"gamma": 0.9, "kappa": 2.5, "eta": 0.16, "sigma0": 0.05, "source": "this test"}
    (tmp_path / "rb" / "manifest.json").write_text(json.dumps(manifest))
    p = Predictor(PredictorConfig(state_dim=L.VEHICLE.dim, **TINY))
    p.set_normalization(NormStats.from_episodes(es.at_scale(L.VEHICLE.dim)))
    save_checkpoint(tmp_path / "ckpt.pt", {"predictor_19": p}, "f" * 64)
    args = ["--checkpoint", str(tmp_path / "ckpt.pt"), "--bundle", str(tmp_path / "rb"), "--out", str(tmp_path / "new"),
            "--estimator-steps", "3", "--estimator-thrusters", "nominal", "--threads", "1", "--no-progress"]
    assert main([str(tmp_path / "data"), *args]) == 0
    assert "thrusters nominal, 3 steps" in capsys.readouterr().out
    old = json.loads((tmp_path / "rb" / "manifest.json").read_text())
    new = json.loads((tmp_path / "new" / "manifest.json").read_text())
    changed = {n for n in old["files"] if old["files"][n]["sha256"] != new["files"][n]["sha256"]}
    assert changed == {"estimator.onnx"}
    for name in old["files"]:
        same = (tmp_path / "rb" / name).read_bytes() == (tmp_path / "new" / name).read_bytes()
        assert same == (name != "estimator.onnx"), name
    src = new["estimator_source"]
    assert src["estimator_thrusters"] == "nominal" and src["estimator_steps"] == 3
    from export.train import TrainConfig, nominal_thrusters

    train, _ = EpisodeSet.load(tmp_path / "data").split(TrainConfig().held_out_fraction, 0)
    kept = nominal_thrusters(train).episodes
    assert src["training_episodes"] == dict(sorted(Counter(e.kind for e in kept).items()))
    assert 0 < len(kept) < len(train.episodes)  # a weak episode was left out
    assert src["dataset_fingerprint"] == EpisodeSet.load(tmp_path / "data").fingerprint
    assert src["checkpoint_dataset_fingerprint"] == "f" * 64
    assert new["trust"] == old["trust"] and new["trust"]["source"] == "this test"
    load_bundle(tmp_path / "new")  # the runtime accepts it
    # an existing folder is never replaced, and no build folder is left beside it
    assert main([str(tmp_path / "data"), *args]) == 2
    assert "exists" in capsys.readouterr().err
    assert sorted(x.name for x in tmp_path.iterdir()) == ["ckpt.pt", "data", "new", "rb"]
    # a checkpoint without a 19-dim predictor is refused before any training
    save_checkpoint(tmp_path / "empty.pt", {}, "f" * 64)
    bad = [a if a != str(tmp_path / "ckpt.pt") else str(tmp_path / "empty.pt") for a in args]
    bad[bad.index("--out") + 1] = str(tmp_path / "other")
    assert main([str(tmp_path / "data"), *bad]) == 2
    assert "no 19-dim predictor" in capsys.readouterr().err and not (tmp_path / "other").exists()
