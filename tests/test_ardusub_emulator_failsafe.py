"""ArduSub's failsafes in the emulator, each timed on the injected clock (DESIGN.md §11 item 2)."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from firmware_bridge import ardusub as A
from sim.ardusub_emulator import ArduSubEmulator, EmulatorConfig
from tests.fakes import mavlink as F
from tests.fakes.clock import FakeClock

STEP_S = 0.01


def _armed(**overrides):
    clock = FakeClock()
    emu = ArduSubEmulator(None, EmulatorConfig(**overrides), clock)
    emu.handle(F.as_from(F.arm()))
    return emu, clock


def _run_until(emu, clock, predicate, limit_s):
    """Advance in 10 ms steps until ``predicate()``; returns the elapsed clock time (or None)."""
    start = clock()
    while clock() - start <= limit_s:
        texts = [m.text for m in emu.update() if m.get_type() == "STATUSTEXT"]
        if predicate():
            return clock() - start, texts
        clock.advance(STEP_S)
    return None, []


def _send(emu, msg):
    emu.handle(F.as_from(msg))


def test_gcs_heartbeat_loss_disarms_after_2_5_s():
    emu, clock = _armed(fs_pilot_input=A.FS_PILOT_INPUT_DISABLED)
    _send(emu, F.gcs_heartbeat())
    elapsed, texts = _run_until(emu, clock, lambda: not emu.armed, 5.0)
    assert elapsed is not None and 2.5 <= elapsed <= 2.5 + STEP_S + 1e-9
    assert "Lost GCS heartbeat" in texts and emu.failsafe.gcs
    assert emu.heartbeat().system_status == A.MAV_STATE_CRITICAL


def test_gcs_failsafe_not_triggered_while_heartbeats_flow_and_clears_after():
    emu, clock = _armed(fs_pilot_input=A.FS_PILOT_INPUT_DISABLED)
    for _ in range(50):  # 5 s of 1 Hz heartbeats
        _send(emu, F.gcs_heartbeat())
        for _ in range(10):
            emu.update()
            clock.advance(0.1)
    assert emu.armed and not emu.failsafe.gcs


def test_gcs_failsafe_warn_only_keeps_armed():
    emu, clock = _armed(fs_pilot_input=0, fs_gcs_enable=A.FS_GCS_WARN_ONLY)
    _send(emu, F.gcs_heartbeat())
    elapsed, _ = _run_until(emu, clock, lambda: emu.failsafe.gcs, 5.0)
    assert elapsed is not None and emu.armed


def test_manual_control_counts_as_gcs_heartbeat():
    emu, clock = _armed(fs_pilot_input=0)
    _send(emu, F.gcs_heartbeat())
    for _ in range(40):  # 4 s of MANUAL_CONTROL at 10 Hz, no HEARTBEAT
        _send(emu, F.manual_control(x=200))
        emu.update()
        clock.advance(0.1)
    assert emu.armed and not emu.failsafe.gcs


def test_rc_override_counts_as_gcs_traffic_and_pilot_input():
    # ArduSub: RC_CHANNELS_OVERRIDE from the GCS refreshes last_pilot_input_ms (its handler) and the
    # GCS-seen time the GCS failsafe reads (GCS_MAVLINK::handle_rc_channels_override): overrides
    # alone, no HEARTBEAT, hold off both failsafes, neutral ones too.
    emu, clock = _armed()
    _send(emu, F.gcs_heartbeat())
    for _ in range(40):  # 4 s of overrides at 10 Hz, longer than both timeouts
        _send(emu, F.rc_override({5: 1500}))
        emu.update()
        clock.advance(0.1)
    assert emu.armed and not emu.failsafe.gcs and not emu.failsafe.pilot_input
    # the GCS timeout then runs from the last override
    t_last = clock() - 0.1
    elapsed, _ = _run_until(emu, clock, lambda: not emu.armed, 5.0)
    assert elapsed is not None and emu.failsafe.gcs
    assert 2.5 <= clock() - t_last <= 2.5 + STEP_S + 1e-9


def test_rc_override_from_another_system_is_not_gcs_traffic():
    emu, clock = _armed(fs_pilot_input=0)
    _send(emu, F.gcs_heartbeat())
    stranger = F.as_from(F.rc_override({5: 1600}), sysid=42)  # not SYSID_MYGCS: ignored whole
    start = clock()
    while clock() - start < 4.0 and emu.armed:
        emu.handle(stranger)
        emu.update()
        clock.advance(0.1)
    assert emu.failsafe.gcs and not emu.armed
    assert 2.5 <= clock() - start <= 2.7


def test_pilot_input_loss_goes_neutral_then_disarms_after_3_s():
    emu, clock = _armed(fs_gcs_enable=0)
    _send(emu, F.manual_control(x=1000))
    assert emu.body_command()[0] > 0
    elapsed, texts = _run_until(emu, clock, lambda: not emu.armed, 5.0)
    assert elapsed is not None and 3.0 <= elapsed <= 3.0 + STEP_S + 1e-9
    assert "Lost manual control" in texts
    assert np.all(emu.body_command() == 0) and np.all(emu.servo_pwm()[:8] == 1500)


def test_pilot_input_failsafe_is_switchable():
    emu, clock = _armed(fs_gcs_enable=0, fs_pilot_input=A.FS_PILOT_INPUT_DISABLED)
    _send(emu, F.manual_control(x=1000))
    elapsed, _ = _run_until(emu, clock, lambda: not emu.armed, 5.0)
    assert elapsed is None and emu.armed
    # switched at run time through the parameter, as a GCS would
    emu.handle(F.as_from(mavlink2.MAVLink_param_set_message(1, 1, b"FS_PILOT_INPUT", 2, 2)))
    _send(emu, F.manual_control())
    elapsed, _ = _run_until(emu, clock, lambda: not emu.armed, 5.0)
    assert elapsed is not None and elapsed >= 3.0


def test_pilot_input_warn_only_goes_neutral_but_stays_armed():
    emu, clock = _armed(fs_gcs_enable=0, fs_pilot_input=A.FS_PILOT_INPUT_WARN_ONLY)
    _send(emu, F.rc_override({5: 1800}))
    elapsed, _ = _run_until(emu, clock, lambda: emu.failsafe.pilot_input, 5.0)
    assert elapsed is not None and emu.armed and emu.body_command()[0] == 0


def test_rc_override_times_out_after_3_s():
    emu, clock = _armed(fs_gcs_enable=0, fs_pilot_input=0)
    _send(emu, F.rc_override({5: 1900, 9: 1700}))
    clock.advance(2.99)
    assert emu.rc_channels()[4] == 1900 and emu.rc_channels()[8] == 1700
    clock.advance(0.02)
    assert emu.rc_channels()[4] == 1500 and emu.rc_channels()[8] == 0
    assert emu.armed  # the override timeout alone does not disarm


def test_rc_override_time_parameter_is_honoured():
    emu, clock = _armed(fs_gcs_enable=0, fs_pilot_input=0, rc_override_time_s=0.5)
    _send(emu, F.rc_override({5: 1900}))
    clock.advance(0.51)
    assert emu.rc_channels()[4] == 1500


def test_passthrough_thrusters_fall_to_neutral_when_override_times_out():
    emu, clock = _armed(fs_gcs_enable=0, fs_pilot_input=0)
    for n in range(1, 9):
        emu.handle(F.as_from(mavlink2.MAVLink_param_set_message(1, 1, f"SERVO{n}_FUNCTION".encode(), 50 + n, 4)))
    _send(emu, F.rc_override({n: 1800 for n in range(1, 9)}))
    assert np.all(emu.thruster_outputs() > 0.7)
    clock.advance(3.01)
    assert np.all(emu.thruster_outputs() == 0)
