"""One trial under the DVL dropout protocol, traced from the loss on: how far the pose the runtime
dead-reckons (``aquawam_edge.deadreckon.BlindPosition``, what the task program moves on) is from
the truth, and the body velocity the planner planned with (blind, the estimator's v̂) beside the
true one.

    .venv/bin/python -m benchmarks.blind_trace "goto charge station" 0 [--truth-program] [--lines 12] [--json PATH]

``--truth-program`` moves the task program on the true position, as every dropout run before
2026-12-24 did (the dead-reckoned pose is still computed and traced): it tells an estimate that is
wrong in any blind loop from one made wrong by where the dead-reckoned goal sends the hull.
``--oracle-estimator`` flies the trial with the estimator's velocity replaced by the truth
(:class:`OracleEstimator`): what the runtime would do with a perfect estimator, the rest of blind
flight (the carried current, the dead reckoning, the trust bound) as it is.

Prints evenly spaced lines from the loss to the end, then the verdict, the final position error and
the mean |v_true − v_plan| per body axis (the velocity error that the position error integrates),
and how much of that error the water's current (in the body frame) accounts for; with a
through-water estimator (bundle ``estimator_velocity_frame``), the current the planner carried
from before the loss beside the water's own.
"""

from __future__ import annotations

import argparse
import json

import numpy as np


class OracleEstimator:
    """A planner's velocity estimator with its velocity replaced by the truth: the hull's body
    velocity, through the water (less the water's current, turned into the body frame) where the
    bundle's estimator is (``through_water``), else over ground. Its spread σ is the real one's, so
    the trust statistic runs as it would. The policy sets ``now`` (the truth at this control step)
    before each step and ``at_decision`` after a step that decided: the current carried is sampled on
    the last DVL decision's history (the planner's ``_current_h``) at the next decision, so that call
    gets the truth of when that history was read. The centre of mass's velocity, not the DVL's point
    (v + ω × r, with r = 12.5 cm: at most about 1 cm/s in a turn)."""

    def __init__(self, real, planner) -> None:
        self.real, self.planner = real, planner
        self.through_water = bool(getattr(real, "through_water", False))
        self.now: np.ndarray | None = None
        self.at_decision: np.ndarray | None = None

    def truth(self, velocity_body_m_s, current_world_m_s, world_from_body) -> np.ndarray:
        v = np.asarray(velocity_body_m_s, np.float64)
        if self.through_water:
            v = v - np.asarray(world_from_body).T @ np.asarray(current_world_m_s, np.float64)
        return v

    def estimate(self, history: np.ndarray):
        _, sigma = self.real.estimate(history)
        sample = history is getattr(self.planner, "_current_h", None) and self.at_decision is not None
        v = self.at_decision if sample else self.now
        if v is None:
            raise RuntimeError("OracleEstimator: no truth set before the estimator was asked")
        return np.asarray(v, np.float32).copy(), sigma


def trace(task: str, trial: int, truth_program: bool = False, episode_s: float | None = None,
          config=None, oracle_estimator: bool = False) -> dict:
    """The trace as plain data (``episode_s``: end the trial sooner, for a quick look; ``config``: a
    PlannerConfig to fly instead of the default; ``oracle_estimator``: fly with OracleEstimator)."""
    import benchmarks.runtime_policy  # noqa: F401 — registers the learned policies
    from export.runtime_policy import RuntimePolicy
    from sim.rollout import run_trial
    from sim.tasks.geometry import quat_to_matrix
    from sim.tasks.judges import get_judge
    from sim.tasks.worlds import trial_spec

    rows: list[tuple] = []

    class Traced(RuntimePolicy):
        def reset(self, spec, env):
            super().reset(spec, env)
            if oracle_estimator:
                if self.planner.estimator is None:
                    raise ValueError("--oracle-estimator: this bundle has no estimator to replace")
                self.oracle = self.planner.estimator = OracleEstimator(self.planner.estimator, self.planner)

        def act(self, obs, info, step):
            if not oracle_estimator:
                return super().act(obs, info, step)
            t = info["truth"]
            self.oracle.now = self.oracle.truth(t.velocity_body_m_s, t.current_world_m_s, quat_to_matrix(t.quat_wxyz))
            decided = len(self.feed.decisions)
            cmd = super().act(obs, info, step)
            if len(self.feed.decisions) > decided:
                self.oracle.at_decision = self.oracle.now
            return cmd

        def believed_position(self, obs, info):
            believed = super().believed_position(obs, info)
            if believed is not None:
                t = info["truth"]
                rot = quat_to_matrix(t.quat_wxyz)  # world from body
                current_body = rot.T @ np.asarray(t.current_world_m_s, np.float64)
                rows.append((t.time_s, *(believed - t.position_ned_m), *t.velocity_body_m_s,
                             *self.planner.velocity_body_m_s, *current_body,
                             *self.planner.current_world_m_s, *t.current_world_m_s, *rot.ravel()))
            return None if truth_program else believed

    spec = trial_spec(task, trial, "none", True)
    if episode_s is not None:
        from dataclasses import replace

        spec = replace(spec, episode_s=float(episode_s))
    ep_policy = Traced(config=config)
    ep = run_trial(ep_policy, spec)
    verdict = get_judge("official")(spec, ep.trajectory)
    a = np.array(rows, np.float64).reshape(-1, 28)
    return {"task": task, "trial": trial, "success": bool(verdict.success), "details": verdict.details,
            "t_s": a[:, 0].tolist(), "position_error_m": np.hypot(a[:, 1], a[:, 2]).tolist(),
            "velocity_true_m_s": a[:, 4:7].tolist(), "velocity_plan_m_s": a[:, 7:10].tolist(),
            "current_body_m_s": a[:, 10:13].tolist(),
            "world_from_body": a[:, 19:28].reshape(-1, 3, 3).tolist(),
            "current_carried_world_m_s": a[0, 13:16].tolist() if len(a) else None,
            "current_carried_world_steps_m_s": a[:, 13:16].tolist(),
            "current_world_at_loss_m_s": a[0, 16:19].tolist() if len(a) else None,
            "carries_current": bool(getattr(ep_policy.planner, "_carry", False)),
            "oracle_estimator": bool(oracle_estimator)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.blind_trace", description=__doc__.splitlines()[0])
    p.add_argument("task")
    p.add_argument("trial", type=int)
    p.add_argument("--truth-program", action="store_true", help="the program on the true position (as before 2026-12-24)")
    p.add_argument("--oracle-estimator", action="store_true", help="the estimator's velocity replaced by the truth")
    p.add_argument("--lines", type=int, default=12)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.trial < 0 or a.lines < 1:
        raise SystemExit("blind_trace: trial must be >= 0 and --lines >= 1")
    r = trace(a.task, a.trial, a.truth_program, oracle_estimator=a.oracle_estimator)
    t, err = np.array(r["t_s"]), np.array(r["position_error_m"])
    vt, vp = np.array(r["velocity_true_m_s"]).reshape(-1, 3), np.array(r["velocity_plan_m_s"]).reshape(-1, 3)
    if not len(t):
        print(f"{a.task} #{a.trial}: the DVL was never lost in this trial")
        return 0
    for i in np.unique(np.linspace(0, len(t) - 1, a.lines).round().astype(int)):
        print(f"t {t[i]:6.1f} s  position error {err[i]:6.2f} m  v_true ({vt[i, 0]:+.3f}, {vt[i, 1]:+.3f}) "
              f"v_plan ({vp[i, 0]:+.3f}, {vp[i, 1]:+.3f}) m/s")
    if r["oracle_estimator"]:
        print("the estimator's velocity replaced by the truth (--oracle-estimator)")
    print(f"{a.task} #{a.trial}: {'success' if r['success'] else 'failure'}; position error at the end "
          f"{err[-1]:.2f} m; mean |v_true - v_plan| (x, y, z) {np.abs(vt - vp).mean(axis=0).round(3).tolist()} m/s")
    e, c = vt - vp, np.array(r["current_body_m_s"]).reshape(-1, 3)
    corr = [float(np.corrcoef(e[:, i], c[:, i])[0, 1]) if np.std(c[:, i]) > 0 and np.std(e[:, i]) > 0 else float("nan")
            for i in range(3)]
    print(f"the water's current in the body frame: mean {c.mean(axis=0).round(3).tolist()} m/s; the velocity "
          f"error's correlation with it {np.round(corr, 2).tolist()}; RMS error {np.sqrt((e ** 2).mean(axis=0)).round(3).tolist()}"
          f", less the current {np.sqrt(((e - c) ** 2).mean(axis=0)).round(3).tolist()} m/s")
    if r["carries_current"]:
        print(f"the current carried from before the loss (world frame) {np.round(r['current_carried_world_m_s'], 3).tolist()} m/s; "
              f"the water's at the loss {np.round(r['current_world_at_loss_m_s'], 3).tolist()} m/s")
    else:
        print("this bundle's estimator is over ground: no current is carried")
    if a.json:
        with open(a.json, "w", encoding="utf-8") as f:
            json.dump(r, f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
