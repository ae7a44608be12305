"""The two scales' predictors on the same windows: where the 35-dim pulse figure loses to the 19-dim one.

    python -m export.scale_gap CHECKPOINT [CHECKPOINT …] --data DATASET [--train-sample N] [--json PATH]

The training report scores each predictor on its own scale's held-out windows, and the 35-dim
windows are fewer (a full state needs the arm's and the object's channels too). This scores both
on the 35-dim predictor's windows: the 35-dim predictor on them, the 19-dim one on their vehicle
block (the first 19 channels of a full state are the vehicle state: aquawam_edge.layout), each as a
whole and as its nominal network alone, on the report's held-out windows (the collection's held-out
episodes, blind flights apart) and on a seeded sample of the training windows. The checkpoints
give ``predictor_19`` and ``predictor_35`` (the first that holds each) and the split (the first's
recorded training config, as ``export.train.split_as_trained`` reads it). Figures: the 2-s velocity
RMSE, and the pulse end-position error's median on the grasp-scale windows and on Eq. 4's pulses
(``export.train.predictor_report``'s measures). models/README.md "The 35-dim token reads the vehicle".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from aquawam_edge import layout as L
from aquawam_edge.atomic import atomic_write_text, json_finite
from export.dataset import BLIND_KIND, EpisodeSet, Windows, make_windows
from export.train import (GRASP_SCALE, _VEL, TrainConfig, _subset, eq4_pulses, load_checkpoint,
                          median_end_position_error, predicted_velocity, rmse, split_as_trained)


def vehicle_view(w: Windows) -> Windows:
    """The same windows of a full state, read as the vehicle state (its first 19 channels)."""
    return Windows(w.rows, np.ascontiguousarray(w._s[:, : L.VEHICLE.dim]), w._a, w.n_history, w.horizon, w._z)


def scores(pred_v: np.ndarray, w: Windows) -> dict:
    true = w.future[:, :, _VEL]
    g, p = _subset(w, -1.0, GRASP_SCALE), eq4_pulses(w)
    return {"velocity_rmse_2s_m_s": rmse(pred_v, true), "pulse_end_median_m": median_end_position_error(pred_v, true, g),
            "n_grasp_scale": int(g.sum()), "eq4_pulse_end_median_m": median_end_position_error(pred_v, true, p),
            "n_eq4": int(p.sum())}


def same_windows(models: dict, w35: Windows) -> dict:
    """Both predictors, whole and nominal alone, on the full-state windows ``w35``."""
    out = {"n_windows": len(w35)}
    for name, w in (("predictor_35", w35), ("predictor_19", vehicle_view(w35))):
        out[name] = scores(predicted_velocity(models[name], w), w)
        out[name.replace("predictor", "nominal")] = scores(predicted_velocity(models[name], w, residual=False), w)
    return out


def scale_gap(models: dict, es: EpisodeSet, config: dict | None = None, train_sample: int = 40000) -> dict:
    """config: the training's recorded config (its split, export.train.split_as_trained)."""
    train, held = split_as_trained(es, config)
    held = held.select(lambda e: e.kind != BLIND_KIND)  # as the training report's predictor figures
    tr = make_windows(train.at_scale(L.FULL.dim))
    if train_sample and len(tr) > train_sample:
        seed = (config or {}).get("seed", TrainConfig.seed)
        tr = tr.take(np.sort(np.random.default_rng(seed).choice(len(tr), train_sample, replace=False)))
    return {"held_out": same_windows(models, make_windows(held.at_scale(L.FULL.dim))),
            "training_sample": same_windows(models, tr)}


def _cm(x) -> str:
    return "–" if x is None else f"{100 * x:.2f}"


def table(doc: dict) -> str:
    lines = ["| windows | network | 2-s velocity RMSE, cm/s | pulse end median, grasp scale, cm (n) | on Eq. 4's pulses, cm (n) |",
             "|---|---|---|---|---|"]
    for part in ("held_out", "training_sample"):
        for name in ("predictor_35", "predictor_19", "nominal_35", "nominal_19"):
            s = doc[part][name]
            lines.append(f"| {part.replace('_', ' ')} ({doc[part]['n_windows']}) | {name} | "
                         f"{_cm(s['velocity_rmse_2s_m_s'])} | {_cm(s['pulse_end_median_m'])} ({s['n_grasp_scale']}) | "
                         f"{_cm(s['eq4_pulse_end_median_m'])} ({s['n_eq4']}) |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m export.scale_gap", description=__doc__.splitlines()[0])
    p.add_argument("checkpoints", nargs="+", type=Path, help="aquawam train checkpoints holding predictor_19 and predictor_35")
    p.add_argument("--data", type=Path, required=True, help="the dataset they were trained on")
    p.add_argument("--train-sample", type=int, default=40000, help="training windows scored (seeded; 0: all)")
    p.add_argument("--json", type=Path, help="write the figures here")
    a = p.parse_args(argv)
    models, config = {}, None
    for ck in a.checkpoints:
        m, _fingerprint, extra = load_checkpoint(ck)
        for name in ("predictor_19", "predictor_35"):
            if name in m and name not in models:
                models[name] = m[name]
        config = config or (extra.get("report") or {}).get("config")
    missing = [n for n in ("predictor_19", "predictor_35") if n not in models]
    if missing:
        raise SystemExit(f"scale_gap: no checkpoint given holds {', '.join(missing)}")
    es = EpisodeSet.load(a.data)
    if es.state_dim != L.FULL.dim:
        raise SystemExit(f"scale_gap: {a.data} holds {es.state_dim}-dim episodes; the 35-dim windows need full states")
    doc = {"checkpoints": [str(c) for c in a.checkpoints], "data": str(a.data), "dataset_fingerprint": es.fingerprint,
           **scale_gap(models, es, config, a.train_sample)}
    print(table(doc))
    if a.json:
        atomic_write_text(a.json, json.dumps(json_finite(doc), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
