"""Blind navigation (paper §3.5): the pose dead-reckoned from estimated body velocity, IMU attitude
and depth, and targets re-anchored in that frame. Frames: body FRD, world NED, depth down."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

GRAVITY_M_S2 = 9.81


def attitude_from_specific_force(f_body: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) in rad from the accelerometer's specific force f (3,) in the body frame.

    At rest f = g (sin θ, −sin φ cos θ, −cos φ cos θ), so θ = atan2(f_x, √(f_y² + f_z²)) and
    φ = atan2(−f_y, −f_z). Roll positive starboard down, pitch positive nose up (FRD, ZYX Euler).
    Valid while the hull's own acceleration is small against g (the gliding regime).
    """
    fx, fy, fz = float(f_body[0]), float(f_body[1]), float(f_body[2])
    return float(np.arctan2(-fy, -fz)), float(np.arctan2(fx, np.hypot(fy, fz)))


def rotation_world_from_body(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R (3, 3) with v_world = R @ v_body for ZYX (yaw, pitch, roll) Euler angles in rad."""
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


@dataclass(frozen=True)
class DeadReckonConfig:
    """max_step_s: the longest interval integrated in one step (a longer gap is clipped to it, so a
    stalled caller does not teleport the pose)."""

    max_step_s: float = 1.0

    def __post_init__(self) -> None:
        if not self.max_step_s > 0:
            raise ValueError(f"max_step_s must be > 0, got {self.max_step_s}")


class DeadReckoner:
    """Pose p (3,) in NED integrated from body velocity; the down axis is taken from depth.

    Horizontal position: p_{xy} += (R(φ, θ, ψ) v̂ Δt)_{xy}; vertical: p_z = depth (pressure sensor
    beats integration). Altitude while the DVL is lost: a_0 − (depth − depth_0), flat bottom assumed.
    """

    def __init__(self, config: DeadReckonConfig = DeadReckonConfig()) -> None:
        self.config = config
        self.position_ned_m = np.zeros(3)
        self._depth0_m = 0.0
        self._altitude0_m = float("nan")

    def reset(self, position_ned_m: np.ndarray, depth_m: float, altitude_m: float = float("nan")) -> None:
        """Anchor at the last pose known with the DVL (position NED (3,), depth, altitude in m)."""
        self.position_ned_m = np.array(position_ned_m, dtype=np.float64).reshape(3)
        self.position_ned_m[2] = depth_m
        self._depth0_m = float(depth_m)
        self._altitude0_m = float(altitude_m)

    def step(self, velocity_body_m_s: np.ndarray, roll: float, pitch: float, yaw: float,
             depth_m: float, dt_s: float, rotation: np.ndarray | None = None) -> np.ndarray:
        """Advance by dt_s with body velocity (3,) and attitude in rad; returns the position (3,).
        rotation: rotation_world_from_body(roll, pitch, yaw), where the caller has it already (here
        and in reanchor and to_world)."""
        dt = min(max(float(dt_s), 0.0), self.config.max_step_s)
        r = rotation_world_from_body(roll, pitch, yaw) if rotation is None else rotation
        v_world = r @ np.asarray(velocity_body_m_s, np.float64)
        self.position_ned_m[:2] += v_world[:2] * dt
        self.position_ned_m[2] = depth_m
        return self.position_ned_m.copy()

    def observe_altitude(self, altitude_m: float, depth_m: float) -> None:
        """Remember the last altitude measured by the DVL and the depth it was measured at."""
        self._altitude0_m, self._depth0_m = float(altitude_m), float(depth_m)

    def altitude_m(self, depth_m: float) -> float:
        """Altitude implied by the depth change since the anchor (NaN if none was known)."""
        return self._altitude0_m - (float(depth_m) - self._depth0_m)

    def reanchor(self, target_ned_m: np.ndarray, roll: float, pitch: float, yaw: float,
                 rotation: np.ndarray | None = None) -> np.ndarray:
        """A world target (3,) NED expressed in the body frame of the dead-reckoned pose (3,)."""
        r = rotation_world_from_body(roll, pitch, yaw) if rotation is None else rotation
        return r.T @ (np.asarray(target_ned_m, np.float64) - self.position_ned_m)

    def to_world(self, point_body_m: np.ndarray, roll: float, pitch: float, yaw: float,
                 rotation: np.ndarray | None = None) -> np.ndarray:
        """A body-frame point (3,) placed in NED at the dead-reckoned pose (3,): the inverse of reanchor."""
        r = rotation_world_from_body(roll, pitch, yaw) if rotation is None else rotation
        return self.position_ned_m + r @ np.asarray(point_body_m, np.float64)


class BlindPosition:
    """Where the vehicle believes it is while its DVL is lost, for whatever moves on its position (the
    task program): None while the DVL is valid (the position known with it then stands, a
    DVL-aided navigation's); from the loss on, the last such position dead-reckoned at each step
    from the body velocity the planner plans with (blind, the estimate v̂) turned by the attitude,
    the depth from the pressure sensor. A step that starts blind with no position ever known
    starts from the one given then."""

    def __init__(self) -> None:
        self.fix: np.ndarray | None = None  # the last position known with the DVL
        self.position: np.ndarray | None = None  # the believed one while blind

    def step(self, dvl_valid: bool, known_position_ned_m, velocity_body_m_s, roll: float, pitch: float,
             yaw: float, depth_m: float, dt_s: float) -> np.ndarray | None:
        known = np.asarray(known_position_ned_m, np.float64)
        if dvl_valid:
            if np.all(np.isfinite(known)):
                self.fix = known.copy()
            self.position = None
            return None
        if self.position is None:
            start = self.fix if self.fix is not None else known
            if not np.all(np.isfinite(start)):
                return None
            self.position = np.array(start, np.float64)
        else:
            v = rotation_world_from_body(roll, pitch, yaw) @ np.asarray(velocity_body_m_s, np.float64)
            if np.all(np.isfinite(v)):
                self.position[:2] += v[:2] * min(max(float(dt_s), 0.0), 1.0)
        if np.isfinite(depth_m):
            self.position[2] = float(depth_m)
        return self.position.copy()
