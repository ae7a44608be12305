"""Per-decision trace of the runtime within reach on one grasp trial: where it thought the object
would be after the executed half second, where it was, the trim, the hull's pitch, the chosen command
and the outcome head's p(hold) (nan where the gripper rule did not ask it).

    .venv/bin/python -m benchmarks.pulse_trace "pick pipe0 shallow" 0 [--no-kinematics] [--no-trim] [--dvl-dropout]

``--no-kinematics`` imagines the object with the network's own object channels
(``PlannerConfig.object_from_kinematics=False``), ``--no-trim`` uses the paper's pulse set without
the station-keeping trim (``PulseConfig(trim_steps=())``), ``--dvl-dropout`` flies the trial under
the dropout protocol (the velocity printed is then the one the planner used: the estimator's once
blind). Prints one line per pulse decision, then a summary: the median error of the chosen
future's object offset at t + 0.5 s (the K executed steps, whose commands are the plan's) against
the recorded one, the largest |trim|, the median pitch, and the verdict.
"""

from __future__ import annotations

import argparse
from dataclasses import replace

import numpy as np

from aquawam_edge import layout as L
from aquawam_edge.mixer import unmix
from aquawam_edge.planner import PlannerConfig


def trace(task: str, trial: int, kinematics: bool = True, trim: bool = True, verbose: bool = True,
          dvl_dropout: bool = False) -> dict:
    import benchmarks.runtime_policy as rp
    from sim.rollout import run_trial
    from sim.tasks.judges import get_judge
    from sim.tasks.worlds import trial_spec

    base = PlannerConfig()
    cfg = replace(base, object_from_kinematics=kinematics,
                  pulse=base.pulse if trim else replace(base.pulse, trim_steps=()))
    spec = trial_spec(task, trial, "none", dvl_dropout)
    policy = rp.RuntimePolicy(config=cfg)
    states, decisions = [], []
    act = policy.act

    def logging_act(obs, info, step):
        n = len(policy.feed.decisions) if hasattr(policy, "feed") else 0
        cmd = act(obs, info, step)
        feed, planner = policy.feed, policy.planner
        states.append(feed.state.copy())
        if len(feed.decisions) > n and np.linalg.norm(np.nan_to_num(feed.state[L.FULL.object_pos], nan=1.0)) < \
                cfg.reach_radius_m and feed.plan[0, L.JOINT_TARGETS.start] < 0.5 * L.GRIPPER_CLOSED_M:
            seen = feed.state.copy()
            seen[L.FULL.velocity] = planner._state[L.FULL.velocity]  # the DVL's, or the estimate when blind
            decisions.append((len(states) - 1, seen, planner._future.copy(), feed.plan[0].copy(),
                              planner.trim_body.copy(), planner._p_last))
        return cmd

    policy.act = logging_act
    ep = run_trial(policy, spec)
    verdict = get_judge("official")(spec, ep.trajectory)
    op, acc = L.FULL.object_pos, L.FULL.accel
    errors, pitches, trims = [], [], []
    for k, s, future, command, trim_body, p_hold in decisions:
        pitch = float(np.degrees(np.arcsin(np.clip(s[acc][0] / 9.81, -1.0, 1.0))))
        later = states[k + L.K] if k + L.K < len(states) else None
        err = None if later is None else float(np.linalg.norm(future[L.K - 1, op] - later[op]))
        if err is not None:
            errors.append(err)
        pitches.append(pitch)
        trims.append(float(np.abs(trim_body).max()))
        if verbose:
            print(f"t {k / 10:6.1f} s  offset {np.round(s[op] * 100, 1)} cm  v {np.round(s[L.FULL.velocity] * 100, 1)} cm/s"
                  f"  pitch {pitch:5.1f}°  trim {np.round(trim_body, 2)}  body {np.round(unmix(command[:8])[:3], 2)}"
                  f"  p {p_hold:.2f}"
                  + ("" if err is None else f"  0.5-s object error {100 * err:.1f} cm"))
    return {"task": task, "trial": trial, "success": bool(verdict.success), "pulse_decisions": len(decisions),
            "object_error_0p5s_median_m": float(np.median(errors)) if errors else None,
            "trim_max": max(trims) if trims else 0.0, "pitch_median_deg": float(np.median(pitches)) if pitches else None}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("task")
    p.add_argument("trial", type=int)
    p.add_argument("--no-kinematics", action="store_true")
    p.add_argument("--no-trim", action="store_true")
    p.add_argument("--quiet", action="store_true")
    p.add_argument("--dvl-dropout", action="store_true", help="the DVL dropout protocol (lock lost for good)")
    a = p.parse_args(argv)
    print(trace(a.task, a.trial, not a.no_kinematics, not a.no_trim, not a.quiet, a.dvl_dropout))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
