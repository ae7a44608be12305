"""The paper's "w/o imagination" ablation (Table 4): one forward pass of an amortized action head in
place of the imagined candidates.

The head (export.models.AmortizedPolicy, trained by ``aquawam train --amortized``) maps the present
state, the history and a goal g, the mean body velocity wanted over the horizon, to the next K
commands. :class:`AmortizedPlanner` asks it where :class:`~aquawam_edge.planner.Planner` imagines:

- cruise: g = v_g, the same goal velocity the two rounds are scored against (J, Eq. 3);
- within reach: g = δ / (H·dt), the displacement to the target point above the object (Eq. 4's
  target) spread over the horizon;
- the gripper: the same rule (closure window, at rest, aligned, p(hold) ≥ 0.7), read on the present
  state, since nothing is imagined: the planner's "future" is the present state held.

Everything else is the Planner's, unchanged: the input checks, the blind estimate, dead reckoning,
the trust bound, the attitude guard, the final range check. The arm's joint targets stay those of the
present command (as in every imagined candidate); the steps after the K the head gives coast.
"""

from __future__ import annotations

import time
from typing import Protocol

import numpy as np

from .layout import COMMAND_DIM, DT_S, FULL, JOINT_TARGETS, THRUSTERS, H, K, neutral_command
from .planner import S_FULL, S_VEH, Estimator, OutcomeModel, Planner, PlannerConfig
from .scores import pulse_target_body


class ActionHead(Protocol):
    """act: state (S,), history (16, S+13), goal (3,) body m/s → commands (K, 13)."""

    state_dim: int

    def act(self, state: np.ndarray, history: np.ndarray, goal: np.ndarray) -> np.ndarray: ...


class AmortizedPlanner(Planner):
    """Planner whose cruise and pulse decisions are one forward pass of an action head per scale.

    heads: {19: head, 35: head}. Decision timings: the forward pass is round 1; round 2 and scoring
    are 0. A head's commands that are non-finite reject the plan like a predictor's bad states."""

    def __init__(self, heads: dict[int, ActionHead], estimator: Estimator | None = None,
                 outcome: OutcomeModel | None = None, config: PlannerConfig = PlannerConfig()) -> None:
        if set(heads) != {S_VEH, S_FULL} or any(heads[s].state_dim != s for s in heads):
            raise ValueError(f"action heads must be given for S = {S_VEH} and {S_FULL}, "
                             f"got {sorted((s, h.state_dim) for s, h in heads.items())}")
        # The Planner's candidate sets are built and never used: a one-snippet library (a coast) suffices.
        library = np.tile(neutral_command(), (1, H, 1)).astype(np.float32)
        super().__init__(heads[S_VEH], heads[S_FULL], library, estimator, outcome, config)
        self.heads = heads

    def _act(self, s: int, state: np.ndarray, history: np.ndarray, goal: np.ndarray,
             command: np.ndarray) -> bool:
        """The head's K commands into the plan, the joints kept, a coast after them; False if non-finite."""
        a = np.asarray(self.heads[s].act(state, history, goal), np.float32)
        if a.shape != (K, COMMAND_DIM) or not np.isfinite(a).all():
            return False
        plan = self._plan
        plan[:K] = a
        plan[K:, THRUSTERS] = self._neutral[THRUSTERS]
        plan[:, JOINT_TARGETS] = command[JOINT_TARGETS]
        self._future[:] = self._state  # nothing imagined: the present state, held
        return True

    def _cruise_decision(self, command: np.ndarray, vg: np.ndarray, level: np.ndarray, holding: bool = False,
                         yaw_error_rad: float | None = None):
        self._p_last, self._close_last = float("nan"), False
        t = time.perf_counter()
        if holding:
            ok = self._act(S_FULL, self._state, self._history, vg, command)
        else:
            ok = self._act(S_VEH, self._state[:S_VEH], self._hist_veh_from_full(), vg, command)
        return ((time.perf_counter() - t) * 1e3, 0.0, 0.0) if ok else None

    def _pulse_decision(self, command: np.ndarray, level: np.ndarray, yaw_cmd: float = 0.0,
                        yaw_err: float | None = None, tilt_rad: float = 0.0):
        t = time.perf_counter()
        delta = pulse_target_body(self._state[FULL.object_pos], self.config.pulse_score)
        if not self._act(S_FULL, self._state, self._history, delta / (H * DT_S), command):
            return None
        t1 = time.perf_counter()
        self._gripper(command, level, yaw_cmd, yaw_err)
        return (t1 - t) * 1e3, 0.0, (time.perf_counter() - t1) * 1e3
