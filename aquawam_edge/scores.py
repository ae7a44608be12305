"""The scores of imagined futures: J (paper Eq. 3) for cruise and J_pulse (Eq. 4, App. B) within reach.

Both are vectorised over the candidate batch: states (B, H, S), actions (B, H, 13) → scores (B,).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .layout import FULL, THRUSTERS, H

#: Speed cap v_max per task family, m/s (App. B).
TASK_V_MAX_M_S = {"goto": 0.25, "scan": 0.22, "inspect": 0.20, "follow": 0.25}


@dataclass(frozen=True)
class ScoreConfig:
    """Weights of J (Eq. 3, App. B): λ_g goal tracking, λ_u thrust, λ_s excess speed, λ_ω spin;
    v_max_m_s the task's soft speed cap."""

    lambda_g: float = 5.0
    lambda_u: float = 0.02
    lambda_s: float = 0.4
    lambda_omega: float = 0.5
    v_max_m_s: float = 0.25
    #: ω_g = clip(yaw_gain · yaw error, ±yaw_rate_max): how fast a heading goal asks the hull to turn.
    yaw_gain_per_s: float = 0.5
    yaw_rate_max_rad_s: float = 0.3

    def goal_yaw_rate(self, yaw_error_rad: float) -> float:
        return float(np.clip(self.yaw_gain_per_s * yaw_error_rad, -self.yaw_rate_max_rad_s, self.yaw_rate_max_rad_s))

    def __post_init__(self) -> None:
        if min(self.lambda_g, self.lambda_u, self.lambda_s, self.lambda_omega) < 0 or self.v_max_m_s <= 0:
            raise ValueError(f"weights must be >= 0 and v_max_m_s > 0, got {self}")

    @classmethod
    def for_task(cls, family: str, **overrides: float) -> "ScoreConfig":
        """The score for a task family ("goto", "scan", "inspect", "follow")."""
        if family not in TASK_V_MAX_M_S:
            raise ValueError(f"unknown task family {family!r}; known: {sorted(TASK_V_MAX_M_S)}")
        return cls(v_max_m_s=TASK_V_MAX_M_S[family], **overrides)


def J(states: np.ndarray, actions: np.ndarray, goal_velocity_body_m_s: np.ndarray,
      config: ScoreConfig = ScoreConfig(), out: np.ndarray | None = None,
      goal_yaw_rate_rad_s: float = 0.0) -> np.ndarray:
    """Eq. 3: λ_g Σ_k ‖v̂_{t+k} − v_g‖ + λ_u Σ_k ‖a_{t+k}‖² + λ_s [max_k ‖v̂_{t+k}‖ − v_max]_+
    + λ_ω Σ_k ‖ω̂_{t+k} − ω_g‖.

    states: (B, H, S) predicted ŝ_{t+1..t+H} (S = 19 or 35); actions: (B, H, 13) a_{t..t+H-1};
    goal_velocity_body_m_s: v_g (3,) body frame. Returns (B,).
    goal_yaw_rate_rad_s: ω_g = (0, 0, r_g), the turn toward a sub-goal's heading (an inspection or
    scan node must be faced within 0.4 / 0.8 rad, App. C); 0 gives the paper's spin penalty.
    ‖a‖² is taken over the thruster channels: joint targets are equal across cruise candidates and
    would only add a constant.
    """
    v = states[:, :, FULL.velocity]
    w = states[:, :, FULL.angular_rate]
    a = actions[:, :, THRUSTERS]
    g = np.asarray(goal_velocity_body_m_s, np.float32)
    # Norms written per component: einsum's set-up costs more than its arithmetic on (128, 20, 3).
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    speed = np.sqrt(vx * vx + vy * vy + vz * vz)  # (B, H)
    dx, dy, dz = vx - g[0], vy - g[1], vz - g[2]
    goal = np.sqrt(dx * dx + dy * dy + dz * dz).sum(axis=1)
    thrust = np.square(a).reshape(a.shape[0], -1).sum(axis=1)
    excess = np.maximum(speed.max(axis=1) - config.v_max_m_s, 0.0)
    wx, wy, wz = w[..., 0], w[..., 1], w[..., 2]
    if goal_yaw_rate_rad_s:
        wz = wz - np.float32(goal_yaw_rate_rad_s)
    spin = np.sqrt(wx * wx + wy * wy + wz * wz).sum(axis=1)
    res = config.lambda_g * goal + config.lambda_u * thrust + config.lambda_s * excess + config.lambda_omega * spin
    if out is None:
        return res
    out[:] = res
    return out


@dataclass(frozen=True)
class PulseScoreConfig:
    """Weights of J_pulse (Eq. 4, App. B).

    q_diag: Q on the world-frame offset e = (x, y, z), 1/0.02², 1/0.007², 1/0.02² (the ±0.7 cm window
        on y dominates); lambda_v: λ_v on the predicted velocity at step t+H; n_end: the last ⌊H/3⌋
        steps whose e^T Q e is averaged; target_above_m: the target point's height above the object;
    gripper_to_body: rotation R_bg (3, 3, row-major) from the gripper frame to the body frame; the
        identity assumes the wrist camera's gripper frame is aligned with FRD in the ready pose.
    """

    q_diag: tuple[float, float, float] = (1 / 0.02**2, 1 / 0.007**2, 1 / 0.02**2)
    lambda_v: float = 400.0
    n_end: int = H // 3
    target_above_m: float = 0.012
    gripper_to_body: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if not 1 <= self.n_end <= H:
            raise ValueError(f"n_end must be in [1, {H}], got {self.n_end}")
        if min(self.q_diag) <= 0 or self.lambda_v < 0:
            raise ValueError(f"q_diag must be > 0 and lambda_v >= 0, got {self.q_diag}, {self.lambda_v}")
        r = np.asarray(self.gripper_to_body, np.float64).reshape(3, 3) if len(self.gripper_to_body) == 9 else None
        if r is None or not np.allclose(r @ r.T, np.eye(3), atol=1e-6):
            raise ValueError(f"gripper_to_body must be 9 numbers of a rotation, got {self.gripper_to_body}")

    @property
    def r_bg(self) -> np.ndarray:
        return np.asarray(self.gripper_to_body, np.float64).reshape(3, 3)


def pulse_target_body(object_pos_gripper_m: np.ndarray, config: PulseScoreConfig = PulseScoreConfig()) -> np.ndarray:
    """δ (3,): body-frame displacement from the gripper to the target point above the object.

    'Above' is −z of a level hull (the attitude guard keeps it level).
    """
    delta = config.r_bg @ np.asarray(object_pos_gripper_m, np.float64)
    delta[2] -= config.target_above_m
    return delta


def J_pulse(states: np.ndarray, config: PulseScoreConfig = PulseScoreConfig(),
            out: np.ndarray | None = None) -> np.ndarray:
    """Eq. 4: mean over the last n_end steps of e^T Q e + λ_v ‖v̂_{t+H}‖².

    states: (B, H, 35) predicted full states; their object_pos is the object in the gripper frame.
    e is the offset from the gripper to the target point 1.2 cm above the object in the level
    heading frame of the hull (x forward, y lateral, z vertical), rotated gripper → body by R_bg:
    App. B takes e "with x and y horizontal as in the judge", and the judge's ±0.7 cm window is
    lateral in the vehicle's heading frame, so Q's tight y axis is the hull's lateral axis at each
    predicted step, read in the body frame (the hull is held level). Taking it in the level frame
    of the present roll and pitch instead, as App. B's wording would have it, grasped 461 of the 480
    trials against 467 (`aquawam eval --policy aquawam --tasks grasping`, 2026-12-15, lost 11 and
    gained 5, p = 0.21; most losses on cubes pressed at a tilt, where the jaws close in the body
    frame), so the body frame stays. Returns (B,).
    """
    c = config
    n = c.n_end
    p_b = states[:, -n:, FULL.object_pos] @ c.r_bg.T.astype(np.float32)  # (B, n, 3)
    ex, ey = p_b[..., 0], p_b[..., 1]
    ez = p_b[..., 2] - c.target_above_m
    q = c.q_diag
    offset = (q[0] * ex * ex + q[1] * ey * ey + q[2] * ez * ez).mean(axis=1)
    v_end = states[:, -1, FULL.velocity]
    res = offset + c.lambda_v * np.square(v_end).sum(axis=1)
    if out is None:
        return res
    out[:] = res
    return out
