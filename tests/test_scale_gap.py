"""export.scale_gap: both scales' predictors scored on the same (35-dim) windows."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from export import scale_gap as G  # noqa: E402
from export import train as T  # noqa: E402
from export.dataset import EpisodeSet, make_windows, synthetic_episodes  # noqa: E402


def _trained(es: EpisodeSet, S: int):
    cfg = T.TrainConfig(steps=4, batch_size=8, width=32, token_dim=8, progress=False)
    return T.train_predictor(es, S, cfg)[0]


def test_the_19_dim_predictor_reads_the_vehicle_block_of_the_full_windows(tmp_path):
    """On the same episodes the 19-dim predictor scores on the full windows' vehicle view exactly what it
    scores on its own windows (the rows coincide where no channel is missing); the 35-dim predictor is
    scored on the full windows; the command line takes the two from different checkpoints."""
    es = synthetic_episodes(5, 70, 35, seed=2)
    m19, m35 = _trained(es, 19), _trained(es, 35)
    w35 = make_windows(es)
    view = G.vehicle_view(w35)
    w19 = make_windows(es.at_scale(19))
    np.testing.assert_array_equal(view.rows, w19.rows)
    np.testing.assert_array_equal(view.history, w19.history)
    np.testing.assert_array_equal(view.future, w19.future)
    got = G.same_windows({"predictor_19": m19, "predictor_35": m35}, w35)
    assert got["predictor_19"] == G.scores(T.predicted_velocity(m19, w19), w19)
    assert got["nominal_35"] == G.scores(T.predicted_velocity(m35, w35, residual=False), w35)
    assert got["predictor_35"] != got["predictor_19"] and got["n_windows"] == len(w35)
    ck = tmp_path / "c35.pt"
    T.save_checkpoint(ck, {"predictor_35": m35}, es.fingerprint, {"report": {"config": {"seed": 0}}})
    with pytest.raises(SystemExit, match="holds predictor_19"):
        G.main([str(ck), "--data", str(tmp_path / "none")])
    held = G.scale_gap({"predictor_19": m19, "predictor_35": m35}, es, {"held_out_fraction": 0.4}, train_sample=50)
    assert held["training_sample"]["n_windows"] == 50
    _, part = es.split(0.4, 0)
    assert held["held_out"]["n_windows"] == len(make_windows(part))
    assert set(G.table({**held}).splitlines()[2].split("|")[2].split()) == {"predictor_35"}
