"""ArduSub protocol facts as plain data (DESIGN.md §10) and the pilot-input scaling both ways.

Facts follow ArduSub 4.x (``ArduSub/joystick.cpp``, ``mode_manual.cpp``, ``GCS_MAVLink_Sub.cpp``,
``RC_Channel``); where DESIGN.md §10 fixes a value (base_mode bits, FS_GCS timeout) it wins. The
base_mode bits of §10 are those of ``GCS_MAVLINK_Sub::base_mode()`` on ArduPilot's master branch
(stabilize, manual input and custom mode always; guided in AUTO/GUIDED/CIRCLE/POSHOLD; armed).
Its ``handle_message`` counts a MANUAL_CONTROL from the GCS as a GCS heartbeat and as pilot
input; an RC_CHANNELS_OVERRIDE from the GCS is pilot input there and GCS traffic in ArduPilot's
``GCS_MAVLINK::handle_rc_channels_override`` (``sysid_mygcs_seen``; DESIGN.md §10 names only
MANUAL_CONTROL). So while the companion sends control, neither failsafe of the autopilot can act: it
must stop sending control for them to (DESIGN.md §11 item 1), and it sends its own HEARTBEAT (2 Hz)
so that the GCS failsafe stays away while it sends none.
The last section is this project's own vehicle configuration (aux servo outputs of the arm).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from types import MappingProxyType
from typing import Callable

import numpy as np

from aquawam_edge.layout import JOINT_NAMES, JOINT_TARGET_HIGH, JOINT_TARGET_LOW, N_JOINTS

# --- identity -------------------------------------------------------------------------------
MAV_TYPE_SUBMARINE = 12
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
VEHICLE_SYSID = 1  #: SYSID_THISMAV default
VEHICLE_COMPID = 1  #: MAV_COMP_ID_AUTOPILOT1
GCS_SYSID = 255  #: SYSID_MYGCS default: the only system whose pilot input is accepted
COMPANION_COMPID = 191  #: MAV_COMP_ID_ONBOARD_COMPUTER
#: STATUSTEXT's text field, bytes; MAVLink 2 sends a longer text in chunks (``id``, ``chunk_seq``), the last shorter
STATUSTEXT_BYTES = 50

# --- HEARTBEAT base_mode (DESIGN.md §10) -------------------------------------------------------
MODE_FLAG_CUSTOM_MODE_ENABLED = 0x01
MODE_FLAG_GUIDED_ENABLED = 0x08
MODE_FLAG_STABILIZE_ENABLED = 0x10
MODE_FLAG_MANUAL_INPUT_ENABLED = 0x40
MODE_FLAG_SAFETY_ARMED = 0x80
BASE_MODE_ALWAYS = MODE_FLAG_CUSTOM_MODE_ENABLED | MODE_FLAG_STABILIZE_ENABLED | MODE_FLAG_MANUAL_INPUT_ENABLED

#: custom_mode numbers of ArduSub's flight modes.
MODES: MappingProxyType[str, int] = MappingProxyType(
    {
        "STABILIZE": 0,
        "ACRO": 1,
        "ALT_HOLD": 2,
        "AUTO": 3,
        "GUIDED": 4,
        "CIRCLE": 7,
        "SURFACE": 9,
        "POSHOLD": 16,
        "MANUAL": 19,
    }
)
MODE_NAMES: MappingProxyType[int, str] = MappingProxyType({v: k for k, v in MODES.items()})
GUIDED_FLAG_MODES = frozenset({"AUTO", "GUIDED", "CIRCLE", "POSHOLD"})
#: Modes ArduSub refuses without a position estimate (the SITL emulator has none).
POSITION_MODES = GUIDED_FLAG_MODES
BOOT_MODE = "MANUAL"

# MAV_STATE values carried in HEARTBEAT.system_status.
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5


def base_mode_for(mode: str, armed: bool) -> int:
    """HEARTBEAT base_mode ArduSub reports for ``mode`` (a key of :data:`MODES`)."""
    bits = BASE_MODE_ALWAYS
    if mode in GUIDED_FLAG_MODES:
        bits |= MODE_FLAG_GUIDED_ENABLED
    if armed:
        bits |= MODE_FLAG_SAFETY_ARMED
    return bits


def mode_name(custom_mode: int) -> str:
    """Name of an ArduSub custom_mode number, or ``UNKNOWN(n)``."""
    return MODE_NAMES.get(int(custom_mode), f"UNKNOWN({int(custom_mode)})")


# --- RC channels (1-based, as ArduSub numbers them) ----------------------------------------
RC_PITCH, RC_ROLL, RC_THROTTLE, RC_YAW, RC_FORWARD, RC_LATERAL = 1, 2, 3, 4, 5, 6
RC_CAM_PAN, RC_CAM_TILT, RC_LIGHTS = 7, 8, 9
#: The six pilot channels in channel order 1..6.
PILOT_CHANNELS = (RC_PITCH, RC_ROLL, RC_THROTTLE, RC_YAW, RC_FORWARD, RC_LATERAL)
N_OVERRIDE_CHANNELS = 18

PWM_MIN_US, PWM_NEUTRAL_US, PWM_MAX_US = 1100, 1500, 1900
PWM_HALF_SPAN_US = 400

# RC_CHANNELS_OVERRIDE values with a meaning (MAVLink spec, ArduPilot GCS_Common).
OVERRIDE_IGNORE = 65535  #: UINT16_MAX: leave this channel as it is (all channels)
OVERRIDE_RELEASE_LOW = 0  #: channels 1..8: hand back to the radio; channels 9..18: ignore
OVERRIDE_RELEASE_HIGH = 65534  #: channels 9..18: hand back to the radio


class OverrideAction(enum.Enum):
    IGNORE = "ignore"
    RELEASE = "release"
    SET = "set"


def override_action(channel: int, value: int) -> OverrideAction:
    """What one RC_CHANNELS_OVERRIDE field does on ``channel`` (1..18)."""
    if not 1 <= channel <= N_OVERRIDE_CHANNELS:
        raise ValueError(f"RC override channel must be 1..{N_OVERRIDE_CHANNELS}, found {channel}")
    if value == OVERRIDE_IGNORE:
        return OverrideAction.IGNORE
    if channel <= 8:
        return OverrideAction.RELEASE if value == OVERRIDE_RELEASE_LOW else OverrideAction.SET
    if value == OVERRIDE_RELEASE_LOW:
        return OverrideAction.IGNORE
    return OverrideAction.RELEASE if value == OVERRIDE_RELEASE_HIGH else OverrideAction.SET


# --- timeouts, failsafe options and defaults -------------------------------------------------
FS_GCS_TIMEOUT_S = 2.5  #: GCS heartbeat lost while armed (DESIGN.md §10)
FS_PILOT_TIMEOUT_S = 3.0  #: FS_PILOT_TIMEOUT default
RC_OVERRIDE_TIME_S = 3.0  #: RC_OVERRIDE_TIME default
PILOT_GAIN_DEFAULT = 0.5  #: JS_GAIN_DEFAULT
THROTTLE_GAIN_DEFAULT = 1.0  #: JS_THR_GAIN
THROTTLE_GAIN_RANGE = (0.5, 4.0)  #: JS_THR_GAIN's documented range
FS_GCS_DISABLED, FS_GCS_WARN_ONLY, FS_GCS_DISARM, FS_GCS_DEPTH_HOLD, FS_GCS_SURFACE = 0, 1, 2, 3, 4
FS_GCS_ENABLE_DEFAULT = FS_GCS_DISARM
FS_PILOT_INPUT_DISABLED, FS_PILOT_INPUT_WARN_ONLY, FS_PILOT_INPUT_DISARM = 0, 1, 2
FS_PILOT_INPUT_DEFAULT = FS_PILOT_INPUT_DISARM
ARM_MAGIC_FORCE = 21196  #: param2 of MAV_CMD_COMPONENT_ARM_DISARM that skips checks

# --- SERVOn_FUNCTION values -------------------------------------------------------------------
SERVO_FUNCTION_DISABLED = 0  #: output free for MAV_CMD_DO_SET_SERVO
SERVO_FUNCTION_MOTOR1 = 33  #: Motor1..Motor8 are 33..40
SERVO_FUNCTION_RCIN1 = 51  #: RCIN1..RCIN16 passthrough are 51..66
N_SERVO_OUTPUTS = 16


def motor_function(motor: int) -> int:
    """SERVOn_FUNCTION value of ArduSub's Motor ``motor`` (1..8)."""
    return SERVO_FUNCTION_MOTOR1 + motor - 1


def rcin_function(channel: int) -> int:
    """SERVOn_FUNCTION value that passes RC input ``channel`` (1..16) straight to the output."""
    return SERVO_FUNCTION_RCIN1 + channel - 1


def rcin_channel_of(function: int) -> int | None:
    """RC channel passed through by a SERVOn_FUNCTION value, or None if it is no RCIN function."""
    k = int(function) - SERVO_FUNCTION_RCIN1 + 1
    return k if 1 <= k <= 16 else None


# --- pilot-input scaling (ArduSub joystick.cpp, mode_manual.cpp) ------------------------------
# MANUAL_CONTROL: x (forward), y (lateral), r (yaw) in [-1000, 1000]; z (throttle) in [0, 1000]
# with 500 neutral. ArduSub writes RC overrides:
#   ch5 = x·0.4·g + 1500, ch6 = y·0.4·g + 1500, ch4 = r·0.4·g + 1500,
#   ch3 = z·0.8·g·tg + (1500 − 500·0.8·g·tg), ch1/ch2 = trims only (1500),
# each truncated to an integer (C float→int16) and constrained to 1100..1900, computed in
# float32. MANUAL mode then uses norm_input = (pwm − 1500)/400 per channel as the mixer input.
# So MANUAL_CONTROL cannot command roll or pitch, and its authority is ±g.

MANUAL_XYR_RANGE = (-1000, 1000)
MANUAL_Z_RANGE = (0, 1000)
MANUAL_Z_NEUTRAL = 500


@dataclass(frozen=True)
class ManualControlAxes:
    """MANUAL_CONTROL axes: x forward, y lateral (right), z throttle (500 neutral, up > 500), r yaw."""

    x: int
    y: int
    z: int
    r: int


def _f32(v: float) -> np.float32:
    return np.float32(v)


def _trunc_constrain(v: np.float32) -> int:
    # C converts float to int16 by truncation toward zero; then constrain_int16(…, 1100, 1900).
    return int(min(max(int(np.trunc(v)), PWM_MIN_US), PWM_MAX_US))


def manual_control_to_rc(
    axes: ManualControlAxes, gain: float = PILOT_GAIN_DEFAULT, throttle_gain: float = THROTTLE_GAIN_DEFAULT
) -> tuple[int, int, int, int, int, int]:
    """ArduSub's MANUAL_CONTROL → RC override PWM (µs) of channels 1..6 (pitch … lateral)."""
    rpy_scale = _f32(0.4) * _f32(gain)
    thr_scale = _f32(0.8) * _f32(gain) * _f32(throttle_gain)
    thr_base = np.float32(int(np.trunc(_f32(1500) - _f32(500) * thr_scale)))
    center = _f32(PWM_NEUTRAL_US)
    return (
        PWM_NEUTRAL_US,  # pitch: trim only
        PWM_NEUTRAL_US,  # roll: trim only
        _trunc_constrain(_f32(axes.z) * thr_scale + thr_base),
        _trunc_constrain(_f32(axes.r) * rpy_scale + center),
        _trunc_constrain(_f32(axes.x) * rpy_scale + center),
        _trunc_constrain(_f32(axes.y) * rpy_scale + center),
    )


def _invert_axis(target_us: int, forward: Callable[[int], int], lo: int, hi: int, guess: float) -> int:
    """Axis value in [lo, hi] whose forward map lands nearest ``target_us`` (ties: nearest guess)."""
    g = int(round(min(max(guess, lo), hi)))
    best, best_err = g, abs(forward(g) - target_us)
    for d in range(1, 8):  # float32 truncation moves the answer by a few units at most
        for cand in (g - d, g + d):
            if lo <= cand <= hi and abs(forward(cand) - target_us) < best_err:
                best, best_err = cand, abs(forward(cand) - target_us)
    return best


def rc_to_manual_control(
    pwm_us: tuple[int, int, int, int, int, int] | np.ndarray,
    gain: float = PILOT_GAIN_DEFAULT,
    throttle_gain: float = THROTTLE_GAIN_DEFAULT,
) -> ManualControlAxes:
    """Inverse of :func:`manual_control_to_rc` for channels 3..6 (pitch/roll are ignored).

    Targets beyond the ±400·gain µs that MANUAL_CONTROL can reach saturate at the axis limits.
    """
    p = [int(v) for v in pwm_us]
    neutral = {"x": 0, "y": 0, "z": MANUAL_Z_NEUTRAL, "r": 0}

    def channel_of(axis: str, channel: int) -> Callable[[int], int]:
        def pwm(v: int) -> int:
            axes = ManualControlAxes(**{**neutral, axis: v})
            return manual_control_to_rc(axes, gain, throttle_gain)[channel - 1]

        return pwm

    rpy_us, thr_us = 400.0 * gain, 400.0 * gain * throttle_gain
    lo, hi = MANUAL_XYR_RANGE

    def xyr(axis: str, channel: int) -> int:
        return _invert_axis(p[channel - 1], channel_of(axis, channel), lo, hi, (p[channel - 1] - 1500) * 1000.0 / rpy_us)

    z_guess = MANUAL_Z_NEUTRAL + (p[RC_THROTTLE - 1] - 1500) * 500.0 / thr_us
    return ManualControlAxes(
        x=xyr("x", RC_FORWARD),
        y=xyr("y", RC_LATERAL),
        z=_invert_axis(p[RC_THROTTLE - 1], channel_of("z", RC_THROTTLE), *MANUAL_Z_RANGE, z_guess),
        r=xyr("r", RC_YAW),
    )


def rc_norm(pwm_us: np.ndarray | float) -> np.ndarray:
    """RC_Channel::norm_input with min 1100, trim 1500, max 1900: (pwm − 1500)/400 in [-1, 1]."""
    return np.clip((np.asarray(pwm_us, dtype=np.float64) - PWM_NEUTRAL_US) / PWM_HALF_SPAN_US, -1.0, 1.0)


def norm_to_rc(norm: np.ndarray | float) -> np.ndarray:
    """Inverse of :func:`rc_norm`: values in [-1, 1] → integer PWM µs in 1100..1900."""
    u = np.clip(np.nan_to_num(np.asarray(norm, dtype=np.float64)), -1.0, 1.0)
    return np.rint(PWM_NEUTRAL_US + PWM_HALF_SPAN_US * u).astype(np.int32)


def body_to_pilot_norms(body_frd: np.ndarray) -> np.ndarray:
    """FRD body command (surge, sway, heave(+down), roll, pitch, yaw) (6,) → norms of RC 1..6.

    ArduSub's channels are (pitch, roll, throttle(+up), yaw, forward, lateral): throttle = −heave.
    """
    b = np.asarray(body_frd, dtype=np.float64)
    return np.array([b[4], b[3], -b[2], b[5], b[0], b[1]])


def pilot_norms_to_body(norms: np.ndarray) -> np.ndarray:
    """Inverse of :func:`body_to_pilot_norms`: RC 1..6 norms → FRD body command (6,)."""
    n = np.asarray(norms, dtype=np.float64)
    return np.array([n[4], n[5], -n[2], n[1], n[0], n[3]])


# --- depth and the DVL rangefinder -------------------------------------------------------------
SURFACE_PRESSURE_HPA = 1013.25
WATER_DENSITY_KG_M3 = 997.0  #: fresh water; ArduSub scales by BARO_SPEC_GRAV (default 1.0)
GRAVITY_M_S2 = 9.80665


def depth_to_pressure_hpa(depth_m: float) -> float:
    """Absolute pressure (hPa) the external depth sensor reads at ``depth_m`` (positive down)."""
    return SURFACE_PRESSURE_HPA + WATER_DENSITY_KG_M3 * GRAVITY_M_S2 * depth_m / 100.0


def pressure_hpa_to_depth_m(press_abs_hpa: float, surface_pressure_hpa: float = SURFACE_PRESSURE_HPA,
                            water_density_kg_m3: float = WATER_DENSITY_KG_M3) -> float:
    """Depth (m, positive down) from SCALED_PRESSURE2.press_abs (hPa): the pressure above the surface's
    (the day's air pressure, as ArduSub zeroes its depth at boot) over ρ g (sea water ≈ 1025 kg/m³)."""
    return (press_abs_hpa - surface_pressure_hpa) * 100.0 / (water_density_kg_m3 * GRAVITY_M_S2)


MAV_SENSOR_ROTATION_PITCH_270 = 25  #: DISTANCE_SENSOR orientation: pointing down
DVL_MIN_RANGE_CM = 5  #: Water Linked A50: 0.05 m
DVL_MAX_RANGE_CM = 5000  #: Water Linked A50: 50 m
DVL_TCP_PORT = 16171

# --- this project's vehicle configuration: the arm on auxiliary outputs ------------------------
#: Joint driven by each aux output through MAV_CMD_DO_SET_SERVO (param1 = output, param2 = µs).
#: 1100 µs is the joint's lower target bound and 1900 µs its upper (aquawam_edge.layout), linear:
#:
#: | output  | Pixhawk | SERVOn_FUNCTION | joint    | 1100 µs  | 1900 µs  |
#: |---------|---------|-----------------|----------|----------|----------|
#: | SERVO9  | AUX1    | 0 (disabled)    | gripper  | 0 m open | 0.015 m closed |
#: | SERVO10 | AUX2    | 0               | shoulder | -0.30 rad | 1.40 rad |
#: | SERVO11 | AUX3    | 0               | elbow    | -0.30 rad | 1.40 rad |
#: | SERVO12 | AUX4    | 0               | wrist    | -0.30 rad | 1.60 rad |
#: | SERVO13 | AUX5    | 0               | base_yaw | -0.19 rad | 0.19 rad |
#: (tests/test_bridge_commands.py checks this table against the layout's bounds.)
ARM_SERVO_OUTPUTS: tuple[int, ...] = (9, 10, 11, 12, 13)
assert len(ARM_SERVO_OUTPUTS) == N_JOINTS == len(JOINT_NAMES)

#: Direct thruster control: SERVOn_FUNCTION = RCINn for n = 1..8, so thruster n follows RC
#: channel n (1500 + 400·value µs). ArduSub outputs passthrough channels even when disarmed;
#: the bridge never sends a non-neutral value unless armed (DESIGN.md §11 item 3).
THRUSTER_PASSTHROUGH_FUNCTIONS: tuple[int, ...] = tuple(rcin_function(n) for n in range(1, 9))


def joint_targets_to_pwm(targets: np.ndarray) -> np.ndarray:
    """Joint targets (5,) in layout units → aux PWM µs (5,), clipped to the joint bounds."""
    t = np.clip(np.nan_to_num(np.asarray(targets, dtype=np.float64)), JOINT_TARGET_LOW, JOINT_TARGET_HIGH)
    frac = (t - JOINT_TARGET_LOW) / (JOINT_TARGET_HIGH - JOINT_TARGET_LOW)
    return np.rint(PWM_MIN_US + frac * (PWM_MAX_US - PWM_MIN_US)).astype(np.int32)


def pwm_to_joint_targets(pwm_us: np.ndarray) -> np.ndarray:
    """Aux PWM µs (5,) → joint targets (5,) in layout units (inverse of :func:`joint_targets_to_pwm`)."""
    p = np.clip(np.asarray(pwm_us, dtype=np.float64), PWM_MIN_US, PWM_MAX_US)
    frac = (p - PWM_MIN_US) / (PWM_MAX_US - PWM_MIN_US)
    return (JOINT_TARGET_LOW + frac * (JOINT_TARGET_HIGH - JOINT_TARGET_LOW)).astype(np.float32)
