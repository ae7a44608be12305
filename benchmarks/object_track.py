"""Where the object is after 2 s of an imagined approach: the network's object channels against
rigid-body kinematics on the network's own predicted motion (aquawam_edge.kinematics).

On recorded expert approaches within 10 cm of the object (windows every 3 steps from 60 to 20
steps before the first closing), each window's recorded commands are imagined by the bundle's
full-state predictor; the object's position at t + 2 s is taken (1) from the predicted object
channels, (2) from ``track_static_object`` on the predicted velocities and rates, and (3) from
``track_static_object`` on the recorded velocities and rates (the kinematic floor: sensor noise),
each against the recorded object position. Prints medians and p90s, optionally writes JSON.

    .venv/bin/python -m benchmarks.object_track [--data data/aquawam-v1] [--bundle models/aquawam-v1] [--json PATH]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from aquawam_edge import layout as L
from aquawam_edge.atomic import atomic_write_text
from aquawam_edge.bundle import load_bundle
from aquawam_edge.imagination import networks_from_bundle
from aquawam_edge.kinematics import track_static_object
from aquawam_edge.planner import PlannerConfig


def measure(data: str | Path, bundle: str | Path, reach_m: float = 0.10) -> dict:
    from export.dataset import EpisodeSet

    es = EpisodeSet.load(data)
    full = networks_from_bundle(load_bundle(bundle)).full
    cfg = PlannerConfig()
    lever, r_bg = np.asarray(cfg.gripper_in_body_m), cfg.pulse_score.r_bg
    op, vel, w = L.FULL.object_pos, L.FULL.velocity, L.FULL.angular_rate
    err = {"network_object_channels": [], "kinematics_on_predicted_motion": [], "kinematics_on_recorded_motion": []}
    pos = np.zeros((1, L.H, 3))
    for e in es.episodes:
        if e.states.shape[1] != L.FULL.dim or not len(e.closure_steps):
            continue
        s, a = e.states.astype(np.float64), e.commands
        c = int(e.closure_steps[0])
        for t in range(max(L.HISTORY, c - 60), c - L.H, 3):
            if not np.linalg.norm(s[t, op]) < reach_m:
                continue
            hist = np.concatenate([s[t - L.HISTORY:t], a[t - L.HISTORY:t]], axis=1).astype(np.float32)
            x = full.imagine(s[t].astype(np.float32), hist, a[None, t:t + L.H].astype(np.float32))
            truth = s[t + L.H, op]
            err["network_object_channels"].append(np.linalg.norm(x[0, -1, op] - truth))
            track_static_object(s[t, op], s[t, L.FULL.object_rot], s[t, vel], s[t, w], x[:, :, vel], x[:, :, w],
                                lever, r_bg, pos)
            err["kinematics_on_predicted_motion"].append(np.linalg.norm(pos[0, -1] - truth))
            track_static_object(s[t, op], s[t, L.FULL.object_rot], s[t, vel], s[t, w], s[None, t + 1:t + L.H + 1, vel],
                                s[None, t + 1:t + L.H + 1, w], lever, r_bg, pos)
            err["kinematics_on_recorded_motion"].append(np.linalg.norm(pos[0, -1] - truth))
    return {k: {"n": len(v), "median_m": float(np.median(v)) if v else None,
                "p90_m": float(np.percentile(v, 90)) if v else None} for k, v in err.items()}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", type=Path, default=Path("data/aquawam-v1"))
    p.add_argument("--bundle", type=Path, default=Path("models/aquawam-v1"))
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)
    res = measure(args.data, args.bundle)
    for k, v in res.items():
        print(f"{k:32s} n={v['n']:5d}  median {100 * v['median_m']:.2f} cm  p90 {100 * v['p90_m']:.2f} cm")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.json, json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
