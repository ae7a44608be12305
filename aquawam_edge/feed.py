"""The planner fed from a task program, one 10 Hz control step at a time: one place for every loop.

Both the in-process policy (`export/runtime_policy.py`: evaluation, blind flights) and the companion flying
over MAVLink (`aquawam_edge.run_cli.ProgramSource`) keep the planner's inputs here: the full
state s_t, the history rows (s_{t-1}, a_{t-1}) (the command that was applied after s_{t-1}), the
program step's goal velocity and heading error, a new plan at once when the program's goal
changes (next sub-goal, the lift after a closing, the release), and the gripper opened while the
program releases over the box. A program step is read by duck typing (``index``, ``kind``,
``advanced``, ``lift``, ``release``, ``goal_velocity_body_m_s``, ``goal_yaw_rad``,
``yaw_error_rad``: sim.tasks.program.ProgramStep), so this module imports no simulator.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .layout import (COMMAND_DIM, COMMAND_HIGH, COMMAND_LOW, DT_S, FULL, GRIPPER_OPEN_M, HISTORY, JOINT_TARGETS, K,
                     neutral_command)
from .planner import Decision, Observation, Planner

#: Sub-goals whose heading the hull must hold (App. C: a node is faced within 0.8 / 0.4 rad, a grasp
#: aligns the jaws); waypoints and the boat leave the heading to the cruise (it turns toward v_g).
HEADING_GOALS = ("scan_node", "inspect_node", "grasp")
#: Sub-goals that move: blind, the planner keeps pace with them instead of braking (planner.Observation).
MOVING_GOALS = ("follow",)


def goal_key(step: Any) -> tuple:
    """What makes a program goal new for the planner: the sub-goal, the lift, the release."""
    return (step.index, step.lift, step.release)


def release(commands: np.ndarray, step: Any) -> np.ndarray:
    """``commands`` (..., 13) with the gripper open while the program releases over the box (a copy
    then; otherwise the same array)."""
    if step.kind == "deliver" and step.release:
        commands = np.array(commands, copy=True)
        commands[..., JOINT_TARGETS.start] = GRIPPER_OPEN_M
    return commands


def next_history(history: np.ndarray, state: np.ndarray, command: np.ndarray,
                 out: np.ndarray | None = None) -> np.ndarray:
    """The history (16, 48) an observation one tick on will bring if ``command`` (13,) is applied
    after ``state`` (35,): ``history``'s rows moved up by one, the last (state, command). Into
    ``out`` (``history`` itself: in place, as :meth:`ProgramFeed.observe` pushes its row), else a
    new array."""
    out = np.empty_like(history) if out is None else out
    out[:-1] = history[1:]
    out[-1, : FULL.dim] = state
    out[-1, FULL.dim:] = command
    return out


class ProgramFeed:
    """The planner's inputs, kept step by step; one instance per episode.

    :meth:`act` is the whole in-process loop (observe, decide when the plan ran out or the goal
    changed, the next command). A loop whose plans are executed elsewhere (the MAVLink bridge)
    uses the parts: :meth:`observe` every step, :meth:`goal_changed` to ask for a decision at once,
    :meth:`observation` and :meth:`decide` for the decision, :func:`release` on its commands.
    """

    def __init__(self, planner: Planner, has_object: bool = True) -> None:
        self.planner, self.has_object = planner, has_object
        self.history = np.zeros((HISTORY, FULL.dim + COMMAND_DIM), np.float32)  # (16, 48)
        self.state = np.zeros(FULL.dim, np.float32)  # s_t (35,)
        self.last_command = neutral_command()  # a_{t-1} (13,) float32
        self.filled = 0
        self.goal_key: tuple | None = None  # the goal the current plan was made for
        self.plan: np.ndarray | None = None  # (K, 13), the in-process loop's
        self.k = 0
        self.decisions: list = []  # DecisionTimings, one per decision
        self._decided_at: int | None = None  # ``filled`` when the last decision's state was observed

    def observe(self, state: np.ndarray, applied_command: np.ndarray | None = None) -> None:
        """Take s_t (35,) float32; pushes the row (s_{t-1}, a_{t-1}). ``applied_command``: a_{t-1} as
        the loop knows it was applied (default: the last command :meth:`finish` returned)."""
        a = self.last_command if applied_command is None else applied_command
        if self.filled:
            next_history(self.history, self.state, a, out=self.history)
        else:  # before any history, repeat the present state at rest
            self.history[:, : FULL.dim] = state
            self.history[:, FULL.dim:] = a
        self.filled += 1
        self.state = state

    def goal_changed(self, step: Any) -> bool:
        return goal_key(step) != self.goal_key

    def observation(self, step: Any, attitude_rad: np.ndarray, dvl_valid: bool, copy: bool = False) -> Observation:
        """The planner's Observation for ``step`` at the current state; ``copy``: of the state and
        history (for a decision made on another thread while the next steps are observed)."""
        state, history = (self.state.copy(), self.history.copy()) if copy else (self.state, self.history)
        steps = K if self._decided_at is None else self.filled - self._decided_at  # early on a goal change
        return Observation(
            dt_s=steps * DT_S,
            state=state, history=history, attitude_rad=attitude_rad,
            goal_velocity_body_m_s=np.asarray(step.goal_velocity_body_m_s, np.float64),
            dvl_valid=bool(dvl_valid),
            object_visible=self.has_object and bool(np.all(np.isfinite(state[FULL.object_pos]))),
            # the program moved on at this step, or since the last decision (a decision asked at the
            # tick it advanced can come later, when the bridge's decision worker was busy then)
            goal_changed=bool(step.advanced) or (self.goal_key is not None and step.index != self.goal_key[0]),
            goal_yaw_error_rad=float(step.yaw_error_rad) if step.kind in HEADING_GOALS and step.goal_yaw_rad is not None
            else None,
            goal_moving=step.kind in MOVING_GOALS)

    def decide(self, step: Any, obs: Observation) -> Decision:
        """One decision for ``step``'s goal (remembered: :meth:`goal_changed` compares with it)."""
        self.goal_key = goal_key(step)
        self._decided_at = self.filled if self._decided_at is None else self._decided_at + round(obs.dt_s / DT_S)
        d = self.planner.decide(obs)
        self.decisions.append(d.timings)
        return d

    def act(self, state: np.ndarray, step: Any, attitude_rad: np.ndarray, dvl_valid: bool) -> np.ndarray:
        """The in-process loop's step: observe s_t, decide if the plan ran out or the goal changed
        (the rest of the old plan is stale then), and return the command (13,) float64, clipped."""
        self.observe(state)
        if self.plan is None or self.k >= K or self.goal_changed(step):
            self.plan, self.k = self.decide(step, self.observation(step, attitude_rad, dvl_valid)).commands, 0
        cmd = np.asarray(self.plan[self.k], np.float64)
        self.k += 1
        return self.finish(cmd, step)

    def finish(self, command: np.ndarray, step: Any) -> np.ndarray:
        """The command to apply: the release, remembered as a_t, clipped to the command bounds."""
        cmd = release(command, step)
        self.last_command = cmd.astype(np.float32)
        return np.clip(cmd, COMMAND_LOW, COMMAND_HIGH)
