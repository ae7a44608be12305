"""Policies that drive a benchmark trial, and their registry (`aquawam eval --policy NAME`).

A policy sees the observation, the step's ``info`` (privileged ground truth in ``info["truth"]``,
which only experts may read) and the shared task program's :class:`ProgramStep`, and returns the
13-dim command. ``expert``: scripted, privileged, for demonstrations. ``law``: the hand-tuned
positioning law of App. B within reach of the object, with the expert's cruise outside it (the
learned cruise replaces it once the runtime exists), so it differs from the pulses only in how
the hull is positioned, as §4.2 requires.
"""

from __future__ import annotations

from typing import Callable, Protocol

import numpy as np

from aquawam_edge import layout
from aquawam_edge.mixer import mix
from sim.control import ExpertVelocityController, PlainVelocityController
from sim.tasks.geometry import quat_to_matrix, world_to_heading, yaw_from_quat
from sim.tasks.law import LawController
from sim.tasks.program import ProgramStep
from sim.tasks.schema import REACH_M
from sim.tasks.worlds import TrialSpec

#: Expert fine-positioning: gain (1/s), speed cap, and the window it closes in (heading frame,
#: gripper target point → object target) — inside the judge's ±0.7 cm / ±3 cm.
FINE_GAIN_PER_S = 0.5
FINE_SPEED_M_S = 0.03
CLOSE_WINDOW_M = (0.012, 0.004, 0.008)
CLOSE_REST_M_S = 0.01
CLOSE_YAW_RAD = 0.1
#: Following: the expert never asks for more than the vehicle's top speed (0.54 m/s).
CHASE_SPEED_M_S = 0.52


class Policy(Protocol):
    name: str

    def reset(self, spec: TrialSpec, env) -> None: ...

    def act(self, obs: dict, info: dict, step: ProgramStep) -> np.ndarray: ...


def _command(body: np.ndarray, gripper_m: float) -> np.ndarray:
    c = layout.neutral_command()
    c[layout.THRUSTERS] = mix(body)
    c[layout.JOINT_TARGETS.start] = gripper_m
    return c


class ExpertPolicy:
    """Scripted expert with privileged state for every task family."""

    name = "expert"

    def reset(self, spec: TrialSpec, env) -> None:
        self.spec = spec
        self.ctrl = ExpertVelocityController(env.config.vehicle)
        self.closed = False

    def _body(self, v_des_world: np.ndarray, yaw_err: float, truth) -> np.ndarray:
        rot = quat_to_matrix(truth.quat_wxyz)
        return self.ctrl.command(rot.T @ v_des_world, truth.velocity_body_m_s, rot,
                                 truth.angular_rate_body_rad_s, yaw_err, truth.current_world_m_s)

    def fine_velocity(self, step: ProgramStep, truth) -> tuple[np.ndarray, bool]:
        """Within reach: a slow P approach to the grasp point; True when it may close."""
        e = step.displacement_ned_m
        v = e * FINE_GAIN_PER_S
        n = np.linalg.norm(v)
        if n > FINE_SPEED_M_S:
            v *= FINE_SPEED_M_S / n
        eh = np.abs(world_to_heading(e, yaw_from_quat(truth.quat_wxyz)))
        at_rest = np.linalg.norm(truth.velocity_body_m_s) < CLOSE_REST_M_S
        ok = bool(np.all(eh < CLOSE_WINDOW_M) and at_rest and abs(step.yaw_error_rad) < CLOSE_YAW_RAD)
        return v, ok

    def act(self, obs: dict, info: dict, step: ProgramStep) -> np.ndarray:
        truth = info["truth"]
        if step.done:
            return _command(self._body(np.zeros(3), 0.0, truth), self._gripper())
        v_des, yaw_err = step.goal_velocity_world_m_s, step.yaw_error_rad
        if step.kind == "follow":
            v_des, yaw_err = self._chase(v_des, step, truth)
        if step.kind == "grasp" and not self.closed:
            if step.distance_m <= REACH_M:
                v_des, close = self.fine_velocity(step, truth)
                self.closed = close
            else:
                v_des = step.goal_velocity_world_m_s  # the program's approach from above
        elif step.kind == "deliver" and step.release:
            self.closed = False
        return _command(self._body(v_des, yaw_err, truth), self._gripper())

    def _chase(self, v_des: np.ndarray, step: ProgramStep, truth) -> tuple[np.ndarray, float]:
        """Following: at most the top speed, and face the way to go while far off the standoff."""
        n = np.linalg.norm(v_des[:2])
        if n > CHASE_SPEED_M_S:
            v_des = v_des * (CHASE_SPEED_M_S / n)
        if step.distance_m > 1.0 and n > 0.05:
            want = float(np.arctan2(v_des[1], v_des[0]))
            yaw_err = float(np.angle(np.exp(1j * (want - yaw_from_quat(truth.quat_wxyz)))))
            return v_des * max(0.1, np.cos(yaw_err)) ** 2, yaw_err  # turn before running sideways
        return v_des, step.yaw_error_rad

    def _gripper(self) -> float:
        return layout.GRIPPER_CLOSED_M if self.closed else layout.GRIPPER_OPEN_M


class LawPolicy(ExpertPolicy):
    """The hand-tuned positioning law (App. B) within reach; the expert's cruise elsewhere.

    Its velocity loop is PI (``law``) or proportional only (``law-p``, ``ki_per_m = 0``): the
    paper does not say which loop its law ran on, so both are registered and reported."""

    name = "law"
    ki_per_m = 1.5

    def reset(self, spec: TrialSpec, env) -> None:
        super().reset(spec, env)
        self.law = LawController(PlainVelocityController(ki_per_m=self.ki_per_m, dt_s=env.config.ctrl_dt_s))
        self.law_active = False

    def act(self, obs: dict, info: dict, step: ProgramStep) -> np.ndarray:
        truth = info["truth"]
        if step.kind != "grasp" or self.closed or (step.distance_m > REACH_M and not self.law_active):
            return super().act(obs, info, step)
        self.law_active = True
        offset = world_to_heading(step.displacement_ned_m, yaw_from_quat(truth.quat_wxyz))
        body, gripper_m, _ = self.law.command(offset, truth.velocity_body_m_s, step.yaw_error_rad)
        self.closed = gripper_m >= layout.GRIPPER_CLOSED_M
        return _command(body, gripper_m)


class ProportionalLawPolicy(LawPolicy):
    name = "law-p"
    ki_per_m = 0.0


REGISTRY: dict[str, Callable[[], Policy]] = {"expert": ExpertPolicy, "law": LawPolicy, "law-p": ProportionalLawPolicy}


def register(name: str, factory: Callable[[], Policy]) -> None:
    """Add a policy (the runtime registers ``aquawam`` and its ablations)."""
    REGISTRY[name] = factory


def make_policy(name: str) -> Policy:
    try:
        return REGISTRY[name]()
    except KeyError:
        raise KeyError(f"unknown policy {name!r}; registered: {sorted(REGISTRY)}") from None
