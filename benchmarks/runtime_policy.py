"""The on-vehicle runtime as a benchmark policy: `aquawam eval --policy aquawam`.

Closed loop in one process: the SITL's sensor state and the shared task program's goal velocity
go into :class:`aquawam_edge.planner.Planner`; a decision every K = 5 steps (0.5 s), its five
commands executed at 10 Hz. The object pose channel comes from the simulator's truth (the
perception heads do not exist yet). Ablations with their own bundles register as
``aquawam-<variant>`` when the bundle folder ``models/aquawam-v1-<variant>`` exists.
"""

from __future__ import annotations

import os
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from aquawam_edge import layout
from aquawam_edge.bundle import load_bundle
from aquawam_edge.imagination import networks_from_bundle
from aquawam_edge.planner import Observation, Planner, PlannerConfig
from aquawam_edge.run_cli import pad_to_full
from sim.policies import register
from sim.tasks.geometry import rpy_from_quat
from sim.tasks.program import ProgramStep
from sim.tasks.worlds import TrialSpec

ROOT = Path(__file__).resolve().parents[1]
#: The bundle the `aquawam` policy flies; AQUAWAM_BUNDLE overrides it.
DEFAULT_BUNDLE = ROOT / "models" / "aquawam-v1"
ABLATIONS = ("noplay", "notoken", "amortized")
#: Sub-goals whose heading the hull must hold (App. C: a node is faced within 0.8 / 0.4 rad, a grasp
#: aligns the jaws); waypoints and the boat leave the heading to the cruise (it turns toward v_g).
HEADING_GOALS = ("scan_node", "inspect_node", "grasp")
#: The truth-fed object pose channel is given only as far as a wrist camera would see the object.
OBJECT_VISIBLE_M = 2.0


@lru_cache(maxsize=4)
def _networks(path: str):
    """Sessions are built once per process and bundle (warm-up included)."""
    return networks_from_bundle(load_bundle(path))


class RuntimePolicy:
    """The planner in the loop; one instance per trial (it keeps the history and the plan)."""

    name = "aquawam"

    def __init__(self, bundle: str | os.PathLike | None = None, config: PlannerConfig | None = None) -> None:
        self.bundle = str(bundle or os.environ.get("AQUAWAM_BUNDLE", DEFAULT_BUNDLE))
        self.base_config = config or PlannerConfig()

    def reset(self, spec: TrialSpec, env) -> None:
        nets = _networks(self.bundle)
        first = spec.subgoals[0]
        cfg = replace(self.base_config, score=replace(self.base_config.score, v_max_m_s=first.rule.v_max_m_s))
        self.planner = Planner(nets.vehicle, nets.full, nets.library, nets.estimator, nets.outcome, cfg)
        self.history = np.zeros((layout.HISTORY, layout.FULL.dim + layout.COMMAND_DIM), np.float32)
        self.state = np.zeros(layout.FULL.dim, np.float32)
        self.plan: np.ndarray | None = None
        self.k = 0
        self.last_command = layout.neutral_command()
        self.filled = 0
        self.has_object = env.layout.has_arm
        self.decisions = []
        self.goal_key = None

    def _full_state(self, obs: dict) -> np.ndarray:
        s = obs["state"]
        if s.shape[0] == layout.FULL.dim:
            out = s.astype(np.float32)
            if not np.linalg.norm(out[layout.FULL.object_pos]) <= OBJECT_VISIBLE_M:  # out of the wrist camera's view
                out[layout.FULL.object_pos.start: layout.FULL.object_rot.stop] = np.nan
            return out
        return pad_to_full(s[None])[0]

    def act(self, obs: dict, info: dict, step: ProgramStep) -> np.ndarray:
        state = self._full_state(obs)
        if self.filled:  # the row (s_{t-1}, a_{t-1}): the command that was applied after s_{t-1}
            self.history[:-1] = self.history[1:]
            self.history[-1, : layout.FULL.dim] = self.state
            self.history[-1, layout.FULL.dim:] = self.last_command
        else:  # before any history, repeat the present state at rest
            self.history[:, : layout.FULL.dim] = state
            self.history[:, layout.FULL.dim:] = self.last_command
        self.filled += 1
        self.state = state
        # A new goal from the program (next sub-goal, the lift after a closing, the release) makes
        # the rest of the old plan stale: decide again at once instead of finishing it.
        goal_key = (step.index, step.lift, step.release)
        if self.plan is None or self.k >= layout.K or goal_key != self.goal_key:
            self.goal_key = goal_key
            imu = info["sensors"].imu
            d = self.planner.decide(Observation(
                state=state, history=self.history, attitude_rad=rpy_from_quat(imu.attitude_wxyz),
                goal_velocity_body_m_s=np.asarray(step.goal_velocity_body_m_s, np.float64),
                dvl_valid=bool(obs["dvl_valid"][0]),
                object_visible=self.has_object and bool(np.all(np.isfinite(state[layout.FULL.object_pos]))),
                goal_changed=bool(step.advanced),
                goal_yaw_error_rad=float(step.yaw_error_rad) if step.kind in HEADING_GOALS and step.goal_yaw_rad is not None
                else None))
            self.decisions.append(d.timings)
            self.plan, self.k = d.commands, 0
        cmd = np.asarray(self.plan[self.k], np.float64)
        self.k += 1
        if step.kind == "deliver" and step.release:
            cmd = cmd.copy()
            cmd[layout.JOINT_TARGETS.start] = layout.GRIPPER_OPEN_M
        self.last_command = cmd.astype(np.float32)
        return np.clip(cmd, layout.COMMAND_LOW, layout.COMMAND_HIGH)


register("aquawam", RuntimePolicy)
for _variant in ABLATIONS:
    _path = ROOT / "models" / f"aquawam-v1-{_variant}"
    if _path.exists():
        register(f"aquawam-{_variant}", lambda p=_path: RuntimePolicy(p))
