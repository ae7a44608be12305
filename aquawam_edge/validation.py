"""Input and output validation of one decision (DESIGN.md §11.8): anything non-finite or out of range
rejects the plan before it reaches the thrusters. Masks and ranges are resolved at construction."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .layout import COMMAND_HIGH, COMMAND_LOW, FULL

S_FULL = FULL.dim
_DVL = np.zeros(S_FULL, bool)
_DVL[FULL.velocity] = True
_DVL[FULL.altitude] = True
_OBJ = np.zeros(S_FULL, bool)
_OBJ[FULL.object_pos.start:FULL.object_rot.stop] = True


def _finite_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and bool(np.isfinite(v))


@dataclass(frozen=True)
class InputBounds:
    """Plausible ranges of the inputs; anything outside rejects the plan (DESIGN.md §11.8)."""

    velocity_m_s: float = 3.0
    angular_rate_rad_s: float = 10.0
    accel_m_s2: float = 100.0
    depth_m: tuple[float, float] = (-2.0, 1000.0)
    altitude_m: tuple[float, float] = (0.0, 1000.0)
    joint_pos: float = 2 * np.pi
    joint_vel: float = 50.0
    object_pos_m: float = 5.0
    object_rot_rad: float = 2 * np.pi
    command_tol: float = 1e-3

    def __post_init__(self) -> None:
        # NaN fails every comparison, here and in InputCheck: a NaN bound would reject every input, silently
        for key, value in vars(self).items():
            pair = key in ("depth_m", "altitude_m")
            parts = tuple(value) if pair and isinstance(value, (tuple, list)) else (value,)
            if len(parts) != (2 if pair else 1) or not all(_finite_number(v) for v in parts):
                want = "(low, high), two finite numbers" if pair else "a finite number"
                raise ValueError(f"InputBounds {key}: expected {want}, found {value!r}")
        if min(self.velocity_m_s, self.angular_rate_rad_s, self.accel_m_s2, self.joint_pos, self.joint_vel,
               self.object_pos_m, self.object_rot_rad) <= 0 or self.depth_m[0] >= self.depth_m[1] \
                or self.altitude_m[0] >= self.altitude_m[1] or self.command_tol < 0:
            raise ValueError(f"invalid input bounds: {self}")

    def state_range(self) -> tuple[np.ndarray, np.ndarray]:
        """(low, high) (35,) of the full state."""
        hi = np.zeros(S_FULL)
        hi[FULL.velocity], hi[FULL.angular_rate], hi[FULL.accel] = self.velocity_m_s, self.angular_rate_rad_s, self.accel_m_s2
        hi[FULL.thrusters] = 1.0 + self.command_tol
        hi[FULL.joint_pos], hi[FULL.joint_vel] = self.joint_pos, self.joint_vel
        hi[FULL.object_pos], hi[FULL.object_rot] = self.object_pos_m, self.object_rot_rad
        lo = -hi
        lo[FULL.depth], hi[FULL.depth] = self.depth_m
        lo[FULL.altitude], hi[FULL.altitude] = self.altitude_m
        return lo.astype(np.float32), hi.astype(np.float32)


class InputCheck:
    """Validates a state (35,) and a history (16, 48) in place; masks resolved at construction."""

    def __init__(self, bounds: InputBounds) -> None:
        self.low, self.high = bounds.state_range()
        tol = bounds.command_tol
        self.cmd_low, self.cmd_high = COMMAND_LOW - tol, COMMAND_HIGH + tol
        # required[dvl_valid][object_visible]: channels that must be finite and in range.
        self.required = [[~(_DVL | _OBJ), ~_DVL], [~_OBJ, np.ones(S_FULL, bool)]]
        self.hist_required = ~(_DVL | _OBJ)

    def _within(self, x: np.ndarray) -> np.ndarray:
        """x's values within their ranges (the ranges are finite: NaN and ±inf are not within)."""
        return (x >= self.low) & (x <= self.high)

    def _in_range(self, x: np.ndarray, required: np.ndarray, within: np.ndarray) -> bool:
        """Every ``required`` channel finite, every finite value within its range (``within``: _within(x))."""
        finite = np.isfinite(x)
        if not finite[..., required].all():
            return False
        return bool((within | ~finite).all())

    def state(self, state: np.ndarray, dvl_valid: bool, object_visible: bool) -> bool:
        ok = self._within(state)
        if ok.all():  # every channel finite and in range: the usual case, one pass
            return True
        return self._in_range(state, self.required[int(dvl_valid)][int(object_visible)], ok)

    def history(self, history: np.ndarray, state: np.ndarray, dvl_valid: bool) -> bool:
        """Check the rows; with the DVL, fill a missing velocity/altitude with the present one."""
        cmd = history[:, S_FULL:]
        if not ((cmd >= self.cmd_low) & (cmd <= self.cmd_high)).all():  # NaN fails both: finite too
            return False
        rows = history[:, :S_FULL]
        ok = self._within(rows)
        if ok.all():  # every row finite and in range: nothing to fill
            return True
        if not self._in_range(rows, self.hist_required, ok):
            return False
        if dvl_valid:
            np.copyto(rows, state, where=_DVL & ~np.isfinite(rows))
        return True


class OutputCheck:
    """Every predicted channel finite and within the input bounds (+1 unit; speed by its own limit)."""

    def __init__(self, check: InputCheck, predicted_speed_limit_m_s: float) -> None:
        self.low, self.high = check.low - 1.0, check.high + 1.0
        self.low[FULL.velocity], self.high[FULL.velocity] = -predicted_speed_limit_m_s, predicted_speed_limit_m_s

    def __call__(self, x: np.ndarray) -> bool:
        """x (B, H, S) predicted states, S = 19 or 35."""
        s = x.shape[-1]
        return bool(np.logical_and(x >= self.low[:s], x <= self.high[:s]).all())


def load_observation(obs, bounds: InputBounds, check: InputCheck, state: np.ndarray, history: np.ndarray) -> bool:
    """Copy ``obs`` (planner.Observation) into ``state`` (35,) and ``history`` (16, 48) if it is valid.

    Shapes, finiteness and ranges of the state, the history, the attitude, the goal velocity, the
    waypoint and dt_s; with the DVL, a missing velocity/altitude in the history is filled from the state.
    Returns False (buffers then partly written, never used) on anything invalid.
    """
    st, hi = np.asarray(obs.state), np.asarray(obs.history)
    if st.shape != (S_FULL,) or hi.shape != history.shape or np.shape(obs.attitude_rad) != (3,) \
            or np.shape(obs.goal_velocity_body_m_s) != (3,):
        return False
    # |x| ≤ a finite bound holds for finite x only (NaN and ±inf fail it): finite and in range at once
    if not ((np.abs(obs.attitude_rad) <= 2 * np.pi).all() and (np.abs(obs.goal_velocity_body_m_s)
                                                               <= bounds.velocity_m_s).all()
            and np.isfinite(obs.dt_s)):
        return False
    if obs.waypoint_ned_m is not None and not (np.shape(obs.waypoint_ned_m) == (3,)
                                               and np.isfinite(obs.waypoint_ned_m).all()):
        return False
    state[:] = st
    if not check.state(state, obs.dvl_valid, obs.object_visible):
        return False
    history[:] = hi
    return check.history(history, state, obs.dvl_valid)
