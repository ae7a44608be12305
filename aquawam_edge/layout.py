"""The state and command layout (paper Table 7, DESIGN.md §3–§4), defined once for every part.

Frames: body FRD (x forward, y starboard, z down), world NED, depth positive down. SI units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Timing contract (DESIGN.md §3).
DT_S = 0.1  #: control step, s (10 Hz)
K = 5  #: steps predicted per predictor call and executed per decision (0.5 s)
H = 20  #: imagination horizon, steps (2 s) = 4 chained calls of K
HISTORY = 16  #: history length, steps (1.6 s)

N_THRUSTERS = 8
N_JOINTS = 5
GRIPPER_OPEN_M = 0.0
GRIPPER_CLOSED_M = 0.015
#: Ready pose of the arm: gripper (open), shoulder, elbow, wrist pitch, base yaw (paper App. C).
READY_POSE = (0.0, 0.50, 0.50, 0.51, 0.0)
#: The wrist camera's range: beyond it the object pose channels are not observed (NaN).
OBJECT_VISIBLE_M = 2.0


@dataclass(frozen=True)
class Channel:
    """One named channel of a vector that crosses a boundary."""

    name: str
    unit: str
    source: str


def _xyz(prefix: str, unit: str, source: str, suffix: str) -> tuple[Channel, ...]:
    return tuple(Channel(f"{prefix}_{a}_{suffix}", unit, source) for a in "xyz")


JOINT_NAMES = ("gripper", "shoulder", "elbow", "wrist", "base_yaw")
JOINT_UNITS = ("m", "rad", "rad", "rad", "rad")

VEHICLE_CHANNELS: tuple[Channel, ...] = (
    *_xyz("velocity", "m/s", "dvl", "m_s"),  # body-frame velocity over ground
    *_xyz("angular_rate", "rad/s", "imu", "rad_s"),
    # Accelerometer specific force in the body frame, gravity included, as an IMU reports it
    # (about (0, 0, -9.81) at rest, level): it carries roll and pitch, which the state has no
    # other channel for.
    *_xyz("accel", "m/s^2", "imu", "m_s2"),
    Channel("depth_m", "m", "pressure"),
    Channel("altitude_m", "m", "dvl"),
    *(Channel(f"thruster_{i + 1}", "1", "own_output") for i in range(N_THRUSTERS)),
)

ARM_CHANNELS: tuple[Channel, ...] = (
    *(Channel(f"joint_{n}_pos", u, "encoder") for n, u in zip(JOINT_NAMES, JOINT_UNITS)),
    *(Channel(f"joint_{n}_vel", u + "/s", "encoder") for n, u in zip(JOINT_NAMES, JOINT_UNITS)),
    # Object pose in the gripper frame: position and rotation vector (axis * angle).
    *_xyz("object_pos", "m", "wrist_camera", "m"),
    *_xyz("object_rot", "rad", "wrist_camera", "rad"),
)

COMMAND_CHANNELS: tuple[Channel, ...] = (
    *(Channel(f"thruster_{i + 1}", "1", "command") for i in range(N_THRUSTERS)),
    *(Channel(f"{n}_target", u, "command") for n, u in zip(JOINT_NAMES, JOINT_UNITS)),
)

#: Command bounds: thrusters in [-1, 1]; joint targets within their travel (DESIGN.md §4).
JOINT_TARGET_LOW = np.array([GRIPPER_OPEN_M, -0.30, -0.30, -0.30, -0.19], dtype=np.float32)
JOINT_TARGET_HIGH = np.array([GRIPPER_CLOSED_M, 1.40, 1.40, 1.60, 0.19], dtype=np.float32)
COMMAND_LOW = np.concatenate([-np.ones(N_THRUSTERS, np.float32), JOINT_TARGET_LOW])
COMMAND_HIGH = np.concatenate([np.ones(N_THRUSTERS, np.float32), JOINT_TARGET_HIGH])
COMMAND_DIM = len(COMMAND_CHANNELS)
THRUSTERS = slice(0, N_THRUSTERS)
JOINT_TARGETS = slice(N_THRUSTERS, N_THRUSTERS + N_JOINTS)


def neutral_command() -> np.ndarray:
    """The safe command (13,): thrusters at zero, the arm in its ready pose, gripper open."""
    c = np.zeros(COMMAND_DIM, np.float32)
    c[JOINT_TARGETS] = READY_POSE
    return c


@dataclass(frozen=True)
class StateLayout:
    """Names, units and slices of one scale of the state: 19 (vehicle) or 35 (full)."""

    channels: tuple[Channel, ...]

    @property
    def dim(self) -> int:
        return len(self.channels)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.channels)

    @property
    def has_arm(self) -> bool:
        return self.dim > len(VEHICLE_CHANNELS)

    # Slices of the vehicle block, identical at both scales.
    velocity = slice(0, 3)
    angular_rate = slice(3, 6)
    accel = slice(6, 9)
    depth = 9
    altitude = 10
    thrusters = slice(11, 19)
    # Slices of the arm and object block (full scale only).
    joint_pos = slice(19, 24)
    joint_vel = slice(24, 29)
    object_pos = slice(29, 32)
    object_rot = slice(32, 35)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no channel {name!r} in the {self.dim}-dim state") from None

    def to_dict(self) -> dict:
        """The layout as plain data (for bundle manifests and ONNX metadata)."""
        return {
            "dim": self.dim,
            "channels": [{"name": c.name, "unit": c.unit, "source": c.source} for c in self.channels],
        }


VEHICLE = StateLayout(VEHICLE_CHANNELS)
FULL = StateLayout(VEHICLE_CHANNELS + ARM_CHANNELS)


#: Standard gravity (m/s²): what a level IMU at rest reads as specific force, upward (−z in FRD).
STANDARD_GRAVITY_M_S2 = 9.80665


def hover_state(dim: int = FULL.dim, depth_m: float = 5.0, altitude_m: float = 3.0) -> np.ndarray:
    """s_t (dim,) float32 of a level hull at rest: its IMU reading gravity, at ``depth_m`` and
    ``altitude_m``, thrusters at zero, at 35 dims the arm still in its ready pose and no object."""
    s = np.zeros(layout_for(dim).dim, np.float32)
    s[FULL.accel] = (0.0, 0.0, -STANDARD_GRAVITY_M_S2)
    s[FULL.depth], s[FULL.altitude] = depth_m, altitude_m
    if dim == FULL.dim:
        s[FULL.joint_pos] = READY_POSE
    return s


def steady_history(state: np.ndarray) -> np.ndarray:
    """The history (HISTORY, S + 13) float32 of a hull that has been in ``state`` under the neutral
    command for all of it."""
    return np.tile(np.concatenate([np.asarray(state, np.float32), neutral_command()]), (HISTORY, 1))


def layout_for(dim: int) -> StateLayout:
    """The layout of a ``dim``-dimensional state; raises for any other width."""
    for lay in (VEHICLE, FULL):
        if lay.dim == dim:
            return lay
    raise ValueError(f"state dimension {dim} is neither {VEHICLE.dim} (vehicle) nor {FULL.dim} (full)")


def command_layout_dict() -> dict:
    return {
        "dim": COMMAND_DIM,
        "channels": [{"name": c.name, "unit": c.unit} for c in COMMAND_CHANNELS],
        "low": COMMAND_LOW.tolist(),
        "high": COMMAND_HIGH.tolist(),
    }
