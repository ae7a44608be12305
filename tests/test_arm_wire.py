"""The arm and object on the wire (firmware_bridge.arm_wire): encoders as ten NAMED_VALUE_FLOATs per
sample, the object pose as LANDING_TARGET; the emulator streams them only when asked; the bridge
turns them into the arm block of its state; the lock-step SITL publishes the object only within 2 m."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import ardupilotmega as mavlink2  # noqa: E402

from aquawam_edge import layout  # noqa: E402
from firmware_bridge import arm_wire as W  # noqa: E402
from firmware_bridge.bridge import ARM_TELEMETRY_RATES_HZ, BridgeConfig  # noqa: E402
from firmware_bridge.telemetry import TelemetryStore  # noqa: E402
from sim.ardusub_emulator import STILL_WATER, ArduSubEmulator  # noqa: E402
from sim.sitl_vehicle import _visible  # noqa: E402
from tests.fakes.clock import FakeClock  # noqa: E402
from tests.fakes.lockstep import Lockstep  # noqa: E402
from tests.fakes.sitl_world import make_bridge, make_sitl  # noqa: E402


def _wire(msgs):
    """Pack and parse as a receiver would (float32 on the wire)."""
    tx, rx = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1), mavlink2.MAVLink(None)
    out = []
    for m in msgs:
        out += rx.parse_buffer(m.pack(tx)) or []
    return out


POSE = np.array([0.12, -0.03, 0.25, 0.1, -0.2, 2.9])


def test_rotation_vector_round_trips_through_the_quaternion():
    rng = np.random.default_rng(0)
    for _ in range(200):
        axis = rng.normal(size=3)
        rv = axis / np.linalg.norm(axis) * rng.uniform(0, math.pi - 1e-6)
        np.testing.assert_allclose(W.quat_to_rotvec(W.rotvec_to_quat(rv)), rv, atol=1e-9)
    np.testing.assert_allclose(W.quat_to_rotvec(-W.rotvec_to_quat(POSE[3:])), POSE[3:], atol=1e-9)  # q ~ -q
    with pytest.raises(ValueError, match="quaternion"):
        W.quat_to_rotvec([0.0, 0.0, 0.0, 0.0])


def test_object_pose_round_trips_as_landing_target():
    (msg,) = _wire([W.object_pose_message(1_500_000, POSE)])
    assert msg.get_type() == "LANDING_TARGET" and msg.frame == mavlink2.MAV_FRAME_BODY_FRD
    assert msg.position_valid == 1 and msg.type == mavlink2.LANDING_TARGET_TYPE_VISION_OTHER
    assert msg.distance == pytest.approx(np.linalg.norm(POSE[:3]), rel=1e-6)
    r = W.object_pose_from_message(msg, t_s=3.0)
    assert r.visible and r.time_usec == 1_500_000
    np.testing.assert_allclose(r.position_gripper_m, POSE[:3], atol=1e-6)
    np.testing.assert_allclose(r.rotvec_gripper_rad, POSE[3:], atol=1e-5)


def test_no_object_is_position_valid_zero_and_reads_unseen():
    for pose in (None, np.full(6, np.nan)):
        (msg,) = _wire([W.object_pose_message(0, pose)])
        r = W.object_pose_from_message(msg, 0.0)
        assert msg.position_valid == 0 and not r.visible and all(math.isnan(v) for v in r.position_gripper_m)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        W.object_pose_message(0, np.zeros(3))


def test_landing_targets_of_other_frames_or_types_are_ignored():
    m = W.object_pose_message(0, POSE)
    m.frame = mavlink2.MAV_FRAME_LOCAL_NED
    assert W.object_pose_from_message(m, 0.0) is None
    m = W.object_pose_message(0, POSE)
    m.type = mavlink2.LANDING_TARGET_TYPE_LIGHT_BEACON
    assert W.object_pose_from_message(m, 0.0) is None


def test_joint_sample_is_published_only_when_all_ten_values_arrived():
    pos, vel = np.array([0.01, 0.5, 0.4, 0.6, -0.1]), np.array([0.0, 0.1, -0.2, 0.3, 0.05])
    msgs = _wire(W.joint_state_messages(1234, pos, vel))
    assert [m.name for m in msgs] == list(W.JOINT_VALUE_NAMES)
    asm = W.JointAssembler()
    out = [asm.feed(m, 2.0) for m in msgs]
    assert out[:-1] == [None] * 9 and out[-1].time_boot_ms == 1234
    np.testing.assert_allclose(out[-1].position, pos, atol=1e-7)
    np.testing.assert_allclose(out[-1].velocity, vel, atol=1e-7)
    # a sample cut short by the next one is dropped, never mixed into it
    late = _wire(W.joint_state_messages(1334, pos + 1, vel))
    assert all(asm.feed(m, 2.1) is None for m in msgs[:4])
    got = [asm.feed(m, 2.1) for m in late]
    assert asm.incomplete == 1 and got[-1] is not None and got[-1].position[1] == pytest.approx(1.5)
    with pytest.raises(ValueError, match=r"shape \(5,\)"):
        W.joint_state_messages(0, np.zeros(4), np.zeros(5))


def test_store_ignores_other_named_values_and_other_systems():
    store = TelemetryStore(FakeClock())
    other = mavlink2.MAVLink_named_value_float_message(0, b"BATT_TEMP", 31.0)
    assert all(store.ingest(m) is None for m in _wire([other]))
    tx = mavlink2.MAVLink(None, srcSystem=7, srcComponent=1)
    rx = mavlink2.MAVLink(None)
    foreign = [rx.parse_buffer(m.pack(tx))[0] for m in W.joint_state_messages(5, np.zeros(5), np.zeros(5))]
    assert all(store.ingest(m) is None for m in foreign)
    readings = [store.ingest(m) for m in _wire(W.joint_state_messages(5, np.zeros(5), np.zeros(5)))]
    assert readings[-1] is not None and store.latest(W.JointStateReading) is readings[-1]


class _ArmVehicle:
    """Still water with an arm: the encoders at the ready pose and an object ``pose`` (or none)."""

    def __init__(self, pose=None) -> None:
        self.pose = pose

    def __getattr__(self, name):
        return getattr(STILL_WATER, name)

    def joint_state(self):
        return np.array(layout.READY_POSE), np.zeros(5)

    def object_pose_gripper(self):
        return self.pose


def test_emulator_streams_the_arm_only_when_asked():
    clock = FakeClock()
    em = ArduSubEmulator(_ArmVehicle(POSE), clock=clock)
    kinds = {m.get_type() for m in em.update()}
    assert "NAMED_VALUE_FLOAT" not in kinds and "LANDING_TARGET" not in kinds  # ArduSub streams neither
    for msg_id, hz in ARM_TELEMETRY_RATES_HZ:
        cmd = mavlink2.MAVLink_command_long_message(1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                    msg_id, 1e6 / hz, 0, 0, 0, 0, 0)
        (ack,) = em.handle(_wire([cmd])[0])
        assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    out = []
    for _ in range(10):
        clock.advance(0.1)
        out += em.update()
    names = [m.name for m in out if m.get_type() == "NAMED_VALUE_FLOAT"]
    targets = [m for m in out if m.get_type() == "LANDING_TARGET"]
    assert len(names) == 100 and names[:10] == list(W.JOINT_VALUE_NAMES) and len(targets) == 10
    assert all(t.position_valid == 1 for t in targets)
    em.vehicle.pose = None
    clock.advance(0.1)
    assert [m.position_valid for m in em.update() if m.get_type() == "LANDING_TARGET"] == [0]


def test_the_sitl_publishes_the_object_only_within_the_wrist_cameras_range():
    assert _visible(np.array([0.3, 0.0, 1.9, 0, 0, 0])) is not None
    assert _visible(np.array([0.3, 0.0, 2.1, 0, 0, 0])) is None
    assert _visible(np.array([np.nan] * 6)) is None and _visible(None) is None


def test_bridge_state_carries_encoders_and_reads_a_distant_object_as_unseen():
    with make_sitl(task="pick red shallow", episode=None) as sitl:
        bridge = make_bridge(sitl, lambda inp: None,
                             telemetry_rates_hz=BridgeConfig().telemetry_rates_hz + ARM_TELEMETRY_RATES_HZ)
        try:
            ls = Lockstep(sitl, bridge)
            ls.call(lambda: bridge.prepare())
            seen = []  # after each tick: what the bridge knows, and the sensor frame the SITL sent it
            ls.run(1.0, on_step=lambda: seen.append((bridge.state(), sitl.telemetry.frame)))
            s, frame = seen[-1]
            np.testing.assert_allclose(s.joint_position, frame.joint_pos, atol=1e-6)
            np.testing.assert_allclose(s.joint_velocity, frame.joint_vel, atol=1e-6)
            assert np.linalg.norm(sitl.env.vehicle.object_pose_in_gripper("red")[:3]) > layout.OBJECT_VISIBLE_M
            arm = s.arm_vector()
            assert arm.shape == (16,) and np.isfinite(arm[:10]).all() and np.isnan(arm[10:]).all()
            assert bridge.store.latest(W.ObjectPoseReading) is not None  # it came, saying "nothing seen"
            assert ls.sync_misses == 0
        finally:
            bridge.close()


def test_all_five_joint_targets_of_a_plan_reach_the_sitls_physics():
    from firmware_bridge.bridge import Plan

    target = np.array([layout.GRIPPER_CLOSED_M, 0.8, 0.2, 0.9, -0.1])
    cmd = layout.neutral_command()
    cmd[layout.JOINT_TARGETS] = target
    with make_sitl() as sitl:
        bridge = make_bridge(sitl, lambda inp: Plan(np.tile(cmd, (5, 1))), dvl=False)
        try:
            ls = Lockstep(sitl, bridge)
            ls.call(lambda: bridge.prepare(arm=True, mode="MANUAL"))
            ls.run(0.5)
            step = (layout.JOINT_TARGET_HIGH - layout.JOINT_TARGET_LOW) / 800.0  # one µs of aux PWM
            np.testing.assert_array_less(np.abs(sitl.emulator.joint_targets() - target), step)
            np.testing.assert_array_less(np.abs(sitl.trace[-1].joint_targets - target), step)  # applied
        finally:
            bridge.close()
