"""Which way the hull faced while it flew a recorded trial: the heading against the course over ground,
and for "follow boat" against the boat's heading, from a trajectory ``aquawam eval`` saved.

    .venv/bin/python -m benchmarks.heading_trace runs/eval/RUN "follow boat" TRIAL [--every 10]

Prints a line every ``--every`` seconds (distance to the task's standoff point when following,
speed over ground, yaw − course, yaw − boat heading), then the medians while faster than 0.15 m/s.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np


def _wrap_deg(a: np.ndarray) -> np.ndarray:
    return np.degrees(np.angle(np.exp(1j * a)))


def trace(run: Path, task: str, trial: int, every_s: float = 10.0, verbose: bool = True) -> dict:
    from sim.tasks.judges import _rel_t, standoff_point
    from sim.tasks.trajectory import load_trajectory
    from sim.tasks.worlds import trial_spec

    spec = trial_spec(task, trial)
    traj = load_trajectory(run / "trajectories" / f"{task.replace(' ', '_')}__{trial:04d}.npz")
    t, p = _rel_t(traj), traj.position_ned_m
    v = np.gradient(p[:, :2], t, axis=0)
    speed = np.linalg.norm(v, axis=1)
    off_course = _wrap_deg(traj.yaw_rad - np.arctan2(v[:, 1], v[:, 0]))
    boat = getattr(spec, "boat", None)
    if boat is not None:
        poses = [boat.pose_at(ti) for ti in t]
        off_boat = _wrap_deg(traj.yaw_rad - np.array([h for _, h in poses]))
        error = np.linalg.norm(p - np.array([standoff_point(*ph) for ph in poses]), axis=1)
    step = max(1, int(round(every_s / float(np.median(np.diff(t))))))
    if verbose:
        for k in range(0, len(t), step):
            extra = f"  standoff error {error[k]:5.2f} m  yaw − boat {off_boat[k]:6.1f}°" if boat is not None else ""
            print(f"t {t[k]:6.1f} s  speed {speed[k]:4.2f} m/s  yaw − course {off_course[k]:6.1f}°{extra}")
    fast = speed > 0.15
    out = {"task": task, "trial": trial, "median_yaw_minus_course_deg": float(np.median(off_course[fast])),
           "median_speed_m_s": float(np.median(speed[fast]))}
    if boat is not None:
        out["median_yaw_minus_boat_deg"] = float(np.median(off_boat))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.heading_trace", description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="an `aquawam eval --out` folder")
    p.add_argument("task")
    p.add_argument("trial", type=int)
    p.add_argument("--every", type=float, default=10.0, help="seconds between printed lines")
    a = p.parse_args(argv)
    print(trace(a.run, a.task, a.trial, a.every))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
