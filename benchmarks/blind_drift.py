"""How far blind flight's dead reckoning drifts over many dropout trials, and why: for each trial
(``benchmarks.blind_trace.trace``) the verdict, the goto's end error, the dead-reckoned pose's
horizontal error at the end, and the velocity error it integrates split into what the estimator's
velocity through the water contributed and what the carried current's error did (each integrated
in the world frame over the blind leg, as the dead reckoning integrates; the two vectors sum to
∫ R (v_plan − v_true) dt, and the lengths printed do not add), and the hull's mean sideways speed
through the water.

    .venv/bin/python -m benchmarks.blind_drift [--tasks "goto charge station,goto water tower"]
        [--trials 40] [--first 0] [--workers 2] [--set NAME=VALUE ...] [--oracle-estimator] [--json PATH]

``--set`` flies a PlannerConfig field changed (a number or true/false: ``--set
blind_face_water_m_s=0``, ``--set blind_keep_pace=false``);
``--first 40`` flies trials past the benchmark's own 40, a set no setting was chosen on;
``--oracle-estimator`` flies them with the estimator's velocity replaced by the truth
(``blind_trace.OracleEstimator``): the most a better estimator could give, the rest as it is.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import fields

import numpy as np

from aquawam_edge.atomic import atomic_write_text, json_finite

GOTOS = ("goto charge station", "goto water tower")


def drift(r: dict) -> dict:
    """One trace (blind_trace.trace) summarised: the drift at the end of the blind leg and its parts."""
    if not r["t_s"]:
        return {"task": r["task"], "trial": r["trial"], "success": r["success"], "blind_s": 0.0}
    t = np.asarray(r["t_s"], np.float64)
    dt = np.diff(t, prepend=t[0])  # the first step's position is the fix itself
    rot = np.asarray(r["world_from_body"], np.float64)
    v_true, v_plan = np.asarray(r["velocity_true_m_s"]), np.asarray(r["velocity_plan_m_s"])
    c_body = np.asarray(r["current_body_m_s"])
    carried_body = np.einsum("nji,nj->ni", rot, np.asarray(r["current_carried_world_steps_m_s"], np.float64))
    through_water = v_true - c_body
    estimator = np.einsum("nij,nj->ni", rot, v_plan - carried_body - through_water)
    current = np.einsum("nij,nj->ni", rot, carried_body - c_body)
    part = lambda e: float(np.linalg.norm((e[:, :2] * dt[:, None]).sum(axis=0)))  # noqa: E731
    return {"task": r["task"], "trial": r["trial"], "success": r["success"], "blind_s": float(t[-1] - t[0]),
            "end_error_m": r["details"].get("end_error_m"), "pose_error_m": float(r["position_error_m"][-1]),
            "from_estimator_m": part(estimator), "from_current_m": part(current),
            "sideways_through_water_m_s": float(np.abs(through_water[:, 1]).mean())}


def _one(job: tuple) -> dict:
    task, trial, overrides, oracle = job
    from aquawam_edge.planner import PlannerConfig

    from .blind_trace import trace

    return drift(trace(task, trial, config=PlannerConfig(**overrides), oracle_estimator=oracle))


def _overrides(pairs: list[str]) -> dict:
    from aquawam_edge.planner import PlannerConfig

    kinds = {f.name: str(f.type) for f in fields(PlannerConfig) if str(f.type) in ("float", "bool")}
    out: dict = {}
    for p in pairs:
        name, _, value = p.partition("=")
        if name not in kinds or not value:
            raise SystemExit(f"blind_drift: --set wants NAME=VALUE with NAME a PlannerConfig field that is a "
                             f"number or true/false ({', '.join(sorted(kinds))}); got {p!r}")
        if kinds[name] == "bool":
            if value.lower() not in ("true", "false", "1", "0"):
                raise SystemExit(f"blind_drift: --set {name}: {value!r} is not true or false")
            out[name] = value.lower() in ("true", "1")
            continue
        try:
            out[name] = float(value)
        except ValueError:
            raise SystemExit(f"blind_drift: --set {name}: {value!r} is not a number") from None
    try:
        PlannerConfig(**out)  # a bad value is refused before any trial runs
    except ValueError as e:
        raise SystemExit(f"blind_drift: {e}") from None
    return out


def summary(rows: list[dict]) -> dict:
    blind = [r for r in rows if r["blind_s"] > 0]
    q = lambda k: np.quantile([r[k] for r in blind], [0.25, 0.5, 0.75]).tolist() if blind else None  # noqa: E731
    ends = [r["end_error_m"] for r in blind if r.get("end_error_m") is not None]
    return {"trials": len(rows), "successes": sum(bool(r["success"]) for r in rows), "blind": len(blind),
            "pose_error_m": q("pose_error_m"), "pose_within_1m": sum(r["pose_error_m"] < 1.0 for r in blind),
            "end_error_m": np.quantile(ends, [0.25, 0.5, 0.75]).tolist() if ends else None,
            "from_estimator_m": q("from_estimator_m"), "from_current_m": q("from_current_m"),
            "sideways_through_water_m_s": float(np.mean([r["sideways_through_water_m_s"] for r in blind])) if blind else None}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.blind_drift", description=__doc__.splitlines()[0])
    p.add_argument("--tasks", default=",".join(GOTOS), help="task names separated by ','")
    p.add_argument("--trials", type=int, default=40, help="trials per task")
    p.add_argument("--first", type=int, default=0, help="the first trial index")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="a PlannerConfig field")
    p.add_argument("--oracle-estimator", action="store_true", help="the estimator's velocity replaced by the truth")
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.trials < 1 or a.first < 0 or a.workers < 1:
        raise SystemExit("blind_drift: --trials and --workers must be >= 1 and --first >= 0")
    from sim.tasks.registry import TASKS

    tasks = [t.strip() for t in a.tasks.split(",") if t.strip()]
    unknown = sorted(set(tasks) - set(TASKS))
    if unknown:
        raise SystemExit(f"blind_drift: unknown task(s) {unknown}")
    overrides = _overrides(a.set)
    jobs = [(t, a.first + i, overrides, a.oracle_estimator) for t in tasks for i in range(a.trials)]
    if a.workers == 1:
        rows = [_one(j) for j in jobs]
    else:
        from multiprocessing import get_context

        with get_context("spawn").Pool(a.workers) as pool:
            rows = pool.map(_one, jobs, chunksize=1)
    s = summary(rows)
    fmt = lambda v: "–" if v is None else " / ".join(f"{x:.2f}" for x in v)  # noqa: E731
    print(f"{len(rows)} trials ({', '.join(tasks)}; trials {a.first}–{a.first + a.trials - 1}"
          f"{'; ' + ', '.join(a.set) if a.set else ''}{'; the estimator replaced by the truth' if a.oracle_estimator else ''}"
          f"): {s['successes']} successes")
    print(f"blind in {s['blind']}: dead-reckoned pose off at the end {fmt(s['pose_error_m'])} m (quartiles), "
          f"{s['pose_within_1m']} within 1 m; goto end error {fmt(s['end_error_m'])} m")
    side = s["sideways_through_water_m_s"]
    print(f"  drift from the estimator's velocity through the water {fmt(s['from_estimator_m'])} m, from the "
          f"carried current's error {fmt(s['from_current_m'])} m; mean sideways speed through the water "
          f"{'–' if side is None else f'{side:.3f}'} m/s")
    if a.json:
        atomic_write_text(a.json, json.dumps(json_finite({"settings": vars(a), "summary": s, "trials": rows})))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
