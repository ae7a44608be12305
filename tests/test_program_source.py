"""The task program flown over the wire (aquawam_edge.run_cli.ProgramSource): the program runs on the
companion from its own telemetry, the object's centre from the wire's gripper-frame pose, a new goal
replans at once, the release opens the gripper, the plans hold still once done; and in lock-step
against the SITL, the planner (toy predictors: no onnxruntime here) is fed what the in-process policy
would be fed. The shipped bundle's grasp over the wire is the slow test at the end."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from aquawam_edge import layout
from aquawam_edge.planner import Planner, PlannerConfig
from aquawam_edge.run_cli import ProgramSource, quat_from_rpy
from firmware_bridge.bridge import ARM_TELEMETRY_RATES_HZ, BridgeConfig, DecisionInput, VehicleState
from sim.tasks.geometry import quat_to_matrix, rpy_from_quat
from sim.tasks.program import TaskProgram
from sim.tasks.schema import GRASP_TARGET_ABOVE_M, HOLD_CHECK_S
from sim.tasks.worlds import trial_spec
from tests.fakes.inline_worker import inline
from tests.fakes.lockstep import Lockstep
from tests.fakes.runtime_fakes import FakeEstimator, FakeOutcome, ToyPredictor, play_library
from tests.fakes.sitl_world import make_bridge, make_sitl

ROOT = Path(__file__).resolve().parents[1]
TASK = "pick red shallow"


def _planner() -> Planner:
    return Planner(ToyPredictor(19), ToyPredictor(35), play_library(), estimator=FakeEstimator(lambda: np.zeros(3)),
                   outcome=FakeOutcome(), config=PlannerConfig())


def _source(task: str = TASK) -> ProgramSource:
    p = _planner()
    spec = trial_spec(task, 0)
    return ProgramSource(p, TaskProgram(spec.subgoals, gripper_offset_body_m=p.config.gripper_in_body_m))


def _state(t_s: float, position=(0.0, 0.0, 7.0), yaw: float = 0.3, gripper: float = 0.0, obj=None, **kw) -> VehicleState:
    cmd = layout.neutral_command()
    cmd[layout.JOINT_TARGETS.start] = gripper
    nan3 = (math.nan,) * 3
    return VehicleState(
        t_s=t_s, armed=True, mode="MANUAL", vehicle_age_s=0.1, attitude_rad=(0.0, 0.0, yaw),
        angular_rate_rad_s=(0.0, 0.0, 0.0), accel_body_m_s2=(0.0, 0.0, -9.81), depth_m=position[2], altitude_m=1.0,
        velocity_body_m_s=(0.0, 0.0, 0.0), dvl_valid=kw.pop("dvl_valid", True), position_ned_m=tuple(position),
        velocity_ned_m_s=(0.0, 0.0, 0.0), last_command=cmd, joint_position=layout.READY_POSE,
        joint_velocity=(0.0,) * 5, object_position_gripper_m=nan3 if obj is None else tuple(obj[:3]),
        object_rotvec_gripper_rad=nan3 if obj is None else tuple(obj[3:]), **kw)


def _decide(src: ProgramSource, st: VehicleState):
    note = src.observe_tick(st)
    return note, src(DecisionInput(st, np.zeros((16, 32), np.float32), note.context))


def test_sim_tasks_program_imports_no_simulator():
    code = ("import sys, aquawam_edge.run_cli, sim.tasks.program, sim.tasks.trajectory, sim.tasks.geometry, "
            "sim.tasks.worlds; print(sorted(m for m in sys.modules if m.split('.')[0] in ('mujoco', 'torch')))")
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "[]", res.stderr


def test_quaternion_from_roll_pitch_yaw_inverts_the_programs_reading():
    for rpy in ((0.0, 0.0, 0.0), (0.1, -0.2, 2.5), (-0.3, 0.25, -3.0)):
        np.testing.assert_allclose(rpy_from_quat(quat_from_rpy(rpy)), rpy, atol=1e-12)


def test_first_tick_plans_then_the_cadence_is_the_bridges():
    src = _source()
    note, plan = _decide(src, _state(0.0))
    assert note.replan and plan is not None and plan.commands.shape == (layout.K, 13)
    step, obs, _ = note.context
    assert step.kind == "grasp" and step.index == 0 and obs.state.shape == (35,)
    assert not obs.object_visible and np.isnan(obs.state[layout.FULL.object_pos]).all()
    np.testing.assert_allclose(obs.goal_velocity_body_m_s, step.goal_velocity_body_m_s)
    assert obs.goal_yaw_error_rad == pytest.approx(step.yaw_error_rad)  # a grasp aligns the jaws
    assert not src.observe_tick(_state(0.1)).replan  # same goal: the bridge's K-tick cadence decides


def test_the_object_centre_comes_from_the_gripper_frame_pose():
    src = _source()
    p_rel = np.array([0.05, -0.02, 0.30])
    yaw = 0.7
    note = src.observe_tick(_state(0.0, yaw=yaw, obj=np.concatenate([p_rel, [0.0, 0.0, 0.1]])))
    step = note.context[0]
    r = quat_to_matrix(quat_from_rpy((0.0, 0.0, yaw)))
    # target = object − 1.2 cm up, from the gripper point: the hull's position cancels out
    np.testing.assert_allclose(step.displacement_ned_m, r @ p_rel - [0.0, 0.0, GRASP_TARGET_ABOVE_M], atol=1e-9)
    assert note.context[1].object_visible


def test_closing_lifts_and_replans_at_once_and_the_hold_completes_the_grasp():
    src = _source()
    _decide(src, _state(0.0))
    assert not src.observe_tick(_state(0.1)).replan
    t, note = 0.2, src.observe_tick(_state(0.2, gripper=layout.GRIPPER_CLOSED_M))  # the plan closed the gripper
    assert note.replan and note.context[0].lift
    src(DecisionInput(_state(t), np.zeros((16, 32), np.float32), note.context))
    while not src.done and t < 0.2 + HOLD_CHECK_S + 0.5:
        t = round(t + 0.1, 10)
        note = src.observe_tick(_state(t, gripper=layout.GRIPPER_CLOSED_M))
    assert src.done and src.advances == [(pytest.approx(0.2 + HOLD_CHECK_S), 1)] and note.replan
    plan = src(DecisionInput(_state(t), np.zeros((16, 32), np.float32), note.context))
    assert np.all(plan.commands[:, layout.THRUSTERS] == 0)  # done: hold still, the object still held
    assert np.all(plan.commands[:, layout.JOINT_TARGETS.start] == layout.GRIPPER_CLOSED_M)
    assert not src.observe_tick(_state(t + 0.1, gripper=layout.GRIPPER_CLOSED_M)).replan


def test_without_a_position_the_program_holds_its_step():
    src = _source()
    src.observe_tick(_state(0.0))
    note = src.observe_tick(_state(0.1, position=(math.nan, math.nan, 7.0)))
    assert src.holds == 1 and note.context[0].index == 0 and not note.context[0].advanced


def test_a_held_step_turns_with_the_hull():
    # "pick red shallow": the first sub-goal's v_g and heading error from the pose at yaw 0.3
    src = _source()
    first = src.observe_tick(_state(0.0, yaw=0.3)).context[0]
    assert np.linalg.norm(first.goal_velocity_world_m_s) > 0.01
    for yaw in (1.0, 2.0, -3.0):  # the position is lost and the hull turns
        held = src.observe_tick(_state(0.1, position=(math.nan, math.nan, 7.0), yaw=yaw)).context[0]
        r = quat_to_matrix(quat_from_rpy((0.0, 0.0, yaw)))
        np.testing.assert_allclose(held.goal_velocity_world_m_s, first.goal_velocity_world_m_s)
        np.testing.assert_allclose(r @ held.goal_velocity_body_m_s, first.goal_velocity_world_m_s, atol=1e-12)
        expect = src.program.subgoals[0].yaw_error_rad(yaw) if src.program.subgoals[0].heading_rad is not None \
            else (0.0 if first.goal_yaw_rad is None else float(np.angle(np.exp(1j * (first.goal_yaw_rad - yaw)))))
        assert held.yaw_error_rad == pytest.approx(expect)
    assert src.holds == 3


def test_a_decision_after_the_program_moved_on_is_told_the_goal_changed():
    # the program advances at a tick whose decision request found the bridge's worker busy; the
    # decision asked a tick later (``advanced`` false by then) is still the first on the new goal
    from aquawam_edge.feed import ProgramFeed

    feed = ProgramFeed(_planner())
    feed.observe(np.zeros(layout.FULL.dim, np.float32))
    step0 = src_step = _source().observe_tick(_state(0.0)).context[0]
    assert feed.observation(step0, np.zeros(3), True).goal_changed is False  # the first decision: no old goal
    feed.goal_key = (step0.index, step0.lift, step0.release)  # as decide() records it
    later = replace(src_step, index=step0.index + 1, advanced=False)
    assert feed.observation(later, np.zeros(3), True).goal_changed is True
    assert feed.observation(replace(later, index=step0.index), np.zeros(3), True).goal_changed is False


def test_no_attitude_no_plan():
    src = _source()
    st = replace(_state(0.0), attitude_rad=(math.nan,) * 3)
    note, plan = _decide(src, st)
    assert note.context is None and plan is None


def test_a_plan_carries_the_decisions_later_steps_as_its_continuation():
    """The bridge's missed-deadline rule needs them: Plan.then is the decision's plan[K:]."""
    src = _source()
    decided = []
    decide = src.feed.decide
    src.feed.decide = lambda step, obs: decided.append(decide(step, obs)) or decided[-1]
    _, plan = _decide(src, _state(0.0))
    d = decided[-1]
    assert d.mode != "rejected" and plan.fresh
    np.testing.assert_array_equal(plan.commands, d.plan[:layout.K])
    np.testing.assert_array_equal(plan.then, d.plan[layout.K:])


def test_the_release_opens_the_gripper_in_every_command():
    src = _source("transfer red shallow")
    deliver = replace(src.program.update(np.zeros(3), np.array([1.0, 0, 0, 0]), 0.0), kind="deliver", release=True)
    src.program.update = lambda *a, **k: deliver
    _, plan = _decide(src, _state(0.0, gripper=layout.GRIPPER_CLOSED_M))
    assert np.all(plan.commands[:, layout.JOINT_TARGETS.start] == layout.GRIPPER_OPEN_M)


def test_over_the_wire_the_planner_is_fed_the_sitls_state_every_tick():
    with make_sitl(task=TASK, episode=None) as sitl:
        src = _source()
        bridge = inline(make_bridge(sitl, src, telemetry_rates_hz=BridgeConfig().telemetry_rates_hz + ARM_TELEMETRY_RATES_HZ))
        truth_program = TaskProgram(trial_spec(TASK, 0).subgoals)
        try:
            ls = Lockstep(sitl, bridge)
            ls.call(lambda: bridge.prepare(arm=True, mode="MANUAL"))
            seen = []

            def after_tick() -> None:  # the bridge has ticked at t on everything the SITL sent at t
                truth = sitl.env.truth()
                ref = truth_program.update(truth.position_ned_m, truth.quat_wxyz, truth.time_s,
                                           gripper_position_ned_m=truth.tcp_position_ned_m,
                                           object_position_ned_m=truth.objects["red"][0])
                seen.append((src.feed.state.copy(), src.step, ref, sitl.telemetry.frame))

            ls.run(3.0, on_step=after_tick)
            assert ls.sync_misses == 0 and bridge.late_plans == 0 and bridge.observe_errors == 0
            assert src.feed.filled == 30 and len(src.timings) == 6  # a decision every 0.5 s from tick 0
            assert src.planner.events["rejected_input"] == 0 and src.modes.get("cruise", 0) == 6
            state, step, ref, frame = seen[-1]
            np.testing.assert_allclose(state[layout.FULL.joint_pos], frame.joint_pos, atol=1e-6)
            np.testing.assert_allclose(state[layout.FULL.velocity], frame.dvl.velocity_body_m_s, atol=1e-6)
            assert np.isnan(state[layout.FULL.object_pos]).all()  # 3 m away: the camera sees nothing yet
            # the companion's program (dead-reckoned pose, ready-pose lever) agrees with truth's to cm
            assert step.index == ref.index == 0
            np.testing.assert_allclose(step.displacement_ned_m, ref.displacement_ned_m, atol=0.05)
            hist = src.feed.history
            np.testing.assert_array_equal(hist[-1, :35], seen[-2][0])  # the row (s_{t-1}, a_{t-1})
            assert any(np.any(r.thrusters != 0) for r in sitl.trace)
        finally:
            bridge.close()


SLOW_SCRIPT = r"""
import json, sys
import numpy as np
from aquawam_edge.run_cli import build_program_source
from firmware_bridge.bridge import ARM_TELEMETRY_RATES_HZ, BridgeConfig
from firmware_bridge.commands import CommandConfig
from sim.tasks.judges import get_judge
from tests.fakes.inline_worker import inline
from tests.fakes.lockstep import Lockstep
from tests.fakes.sitl_world import make_bridge, make_sitl

from sim.rollout import SETTLE_AFTER_DONE_S

task = sys.argv[1]
trial, dropout = (int(sys.argv[3]), sys.argv[4] == "dropout") if len(sys.argv) > 3 else (0, False)
src = build_program_source(sys.argv[2], task, trial)
with make_sitl(task=task, trial=trial, episode=None, record_truth=True, dvl_dropout=dropout) as sitl:
    bridge = inline(make_bridge(sitl, src, command=CommandConfig(mode="thrusters"),
                                telemetry_rates_hz=BridgeConfig().telemetry_rates_hz + ARM_TELEMETRY_RATES_HZ))
    ls = Lockstep(sitl, bridge)
    try:
        ls.call(lambda: bridge.prepare(arm=True, mode="MANUAL"))
        ls.run(sitl.spec.episode_s, until=lambda: src.done)
        ls.run(SETTLE_AFTER_DONE_S.get(sitl.spec.subgoals[-1].kind, 0.0))  # a drop falls into the box, as in process
        sent = np.array([r.command[:8] for r in bridge.log if r.command is not None])
        applied = np.array([r.thrusters for r in sitl.trace])[: len(sent)]
        verdict = get_judge("official")(sitl.spec, sitl.recorded_trajectory())
    finally:
        ls.call(bridge.close)  # the SITL serves while the bridge gives the thrusters back to the mixer
print(json.dumps({"done": src.done, "advances": src.advances, "success": verdict.success, "details": verdict.details,
                  "t_s": sitl.clock(), "sync_misses": ls.sync_misses, "events": src.planner.events,
                  "replans": bridge.replans,
                  "thrust_error": float(np.abs(applied[1:] - sent[1 : len(applied)]).max())}, default=str))
"""


@pytest.mark.slow
def test_the_shipped_bundle_completes_a_grasp_over_the_wire_in_lockstep():
    """The whole chain with the shipped bundle, thrusters by passthrough. The policy is sensitive
    (pilot input's mixer round trip, or starting 1 s later, flips this trial's outcome); if it
    fails after planner work, compare `aquawam eval --policy aquawam --tasks "pick red shallow"
    --trials 1` (in process) to tell the wire from the planner."""
    res = subprocess.run([sys.executable, "-c", SLOW_SCRIPT, TASK, str(ROOT / "models" / "aquawam-v1")], cwd=ROOT,
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["done"] and out["advances"] and out["success"], out
    assert out["sync_misses"] == 0 and out["events"]["grasp_closures"] >= 1 and out["replans"] >= 1
    assert out["thrust_error"] < 0.0013  # the planner's thrust reached the physics to the µs


@pytest.mark.slow
def test_the_shipped_bundle_delivers_a_transfer_blind_over_the_wire_in_lockstep():
    """A transport under the DVL dropout protocol, over the wire: the box is read from the wire's
    LANDING_TARGET target 1 within the wrist camera's range, so the drop lands in it whatever the
    dead reckoning's drift (before the box was seen, this trial grasped and then missed the box;
    2026-12-24, README "The runtime within reach", departure 8)."""
    res = subprocess.run([sys.executable, "-c", SLOW_SCRIPT, "transfer red shallow", str(ROOT / "models" / "aquawam-v1"),
                          "1", "dropout"], cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["done"] and len(out["advances"]) == 2 and out["success"], out
    assert out["events"]["blind_decisions"] > 0 and out["sync_misses"] == 0


def test_blind_the_program_moves_on_the_dead_reckoned_pose_not_the_autopilots():
    """While the DVL is lost the autopilot's LOCAL_POSITION_NED is not trusted (an EKF without its
    DVL drifts, the SITL's does not): the program's pose is the last one known with the DVL,
    dead-reckoned with the velocity the planner planned with (as in process, sim.rollout)."""
    src = _source()
    _decide(src, _state(0.0, position=(0.0, 0.0, 7.0)))
    src._v_plan = np.array([0.5, 0.0, 0.0])  # as if the last decision planned at 0.5 m/s forward
    seen = []
    for k, east in enumerate((3.0, 6.0, 9.0)):  # the autopilot says the hull jumped east each tick
        note = src.observe_tick(_state(0.1 * (k + 1), position=(0.0, east, 7.0), yaw=0.0, dvl_valid=False))
        seen.append(np.array(note.context[0].displacement_ned_m))
    with_dvl = src.observe_tick(_state(0.5, position=(0.0, 0.0, 7.0), yaw=0.0))
    # blind: from the fix at the origin, 0.05 m north per 0.1 s, never the autopilot's 3-9 m east
    np.testing.assert_allclose(seen[1] - seen[2], (0.05, 0.0, 0.0), atol=1e-6)
    np.testing.assert_allclose(seen[0] - np.array(with_dvl.context[0].displacement_ned_m), (0.0, 0.0, 0.0), atol=1e-6)


def test_over_the_wire_each_scheduled_decision_finds_its_token_computed_the_tick_before(tmp_path):
    """The bridge offers the tick before each scheduled decision to the source's ahead(): the next
    history from that tick's context and the command just sent (feed.next_history), its token
    computed there (Planner.prepare_next). Every decision after the first finds it: the feed's next
    history is the one foreseen, bit for bit."""
    pytest.importorskip("torch")
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import networks_from_bundle
    from aquawam_edge.sessions import SessionConfig
    from tests.fakes.tiny_bundle import write_tiny_bundle

    # as build_program_source builds it, on sessions of their own (no process-wide thread pool: this
    # process's other tests make theirs)
    config = SessionConfig(providers=("CPUExecutionProvider",), warmup_runs=1, global_thread_pool=False,
                           intra_op_threads=1)
    planner = networks_from_bundle(load_bundle(write_tiny_bundle(tmp_path / "tiny")), config).planner()
    src = ProgramSource(planner, TaskProgram(trial_spec(TASK, 0).subgoals,
                                             gripper_offset_body_m=planner.config.gripper_in_body_m))
    with make_sitl(task=TASK, episode=None) as sitl:
        bridge = inline(make_bridge(sitl, src, telemetry_rates_hz=BridgeConfig().telemetry_rates_hz + ARM_TELEMETRY_RATES_HZ))
        try:
            ls = Lockstep(sitl, bridge)
            ls.call(lambda: bridge.prepare(arm=True, mode="MANUAL"))
            before = dict(src.token_runs())
            ls.run(3.0)
            # the first tick with a pose asks at once (a new goal), then every 5 ticks
            assert ls.sync_misses == 0 and bridge.replans == 1 and len(src.timings) == 6
            assert src.modes == {"cruise": 6} and bridge.worker.aheads == 5 and bridge.worker.idle_errors == 0
            runs = src.token_runs()
            assert runs["ahead"] - before["ahead"] == 5 and src.aheads_used == 5
            assert src.latency_ms()["aheads"] == 5 and len(src.ahead_ms) == 5
        finally:
            bridge.close()


def test_ahead_has_nothing_to_do_once_the_program_is_done():
    src = _source()
    done = SimpleNamespace(done=True)
    assert src._rows((done, None, None)) is None
    src.ahead((done, None, None), layout.neutral_command())
    assert src.aheads_used == 0 and src.ahead_ms == []
