"""`aquawam run`: the waypoint goal, the runtime source's state/history padding and its DEGRADED state."""

import time
from types import SimpleNamespace

import numpy as np
import pytest

from aquawam_edge import layout
from aquawam_edge.planner import Planner
from aquawam_edge.run_cli import REACH_M, RuntimeSource, WaypointGoal, pad_to_full
from fakes.runtime_fakes import ToyPredictor, play_library
from firmware_bridge.bridge import Bridge, VehicleState


def test_goal_velocity_points_at_the_waypoint_capped_and_advances():
    g = WaypointGoal([(10.0, 0.0, 5.0), (10.0, 10.0, 5.0)], v_max_m_s=0.25)
    v, changed = g.update((0.0, 0.0, 5.0), yaw_rad=0.0)
    np.testing.assert_allclose(v, [0.25, 0.0, 0.0])
    assert not changed
    v, _ = g.update((0.0, 0.0, 5.0), yaw_rad=np.pi / 2)  # facing east: north is to port
    np.testing.assert_allclose(v, [0.0, -0.25, 0.0], atol=1e-12)
    v, changed = g.update((10.0 - REACH_M / 2, 0.0, 5.0), yaw_rad=0.0)
    assert changed and g.index == 1 and v[1] > 0
    v, changed = g.update((10.0, 10.0, 5.0), yaw_rad=0.0)
    assert g.done and changed and np.all(v == 0)


def test_goal_keeps_last_velocity_without_position():
    g = WaypointGoal([(5.0, 0.0, 1.0)])
    v0, _ = g.update((0.0, 0.0, 1.0), 0.0)
    v1, changed = g.update((np.nan, np.nan, np.nan), 0.0)
    np.testing.assert_array_equal(v0, v1)
    assert not changed


def test_without_a_position_the_goal_stays_put_in_the_world_as_the_hull_turns():
    g = WaypointGoal([(0.0, -5.0, 1.0)])  # due west
    v, _ = g.update((0.0, 0.0, 1.0), 0.0)
    np.testing.assert_allclose(v, [0.0, -0.25, 0.0], atol=1e-12)
    for yaw, body in ((np.pi / 2, [-0.25, 0.0, 0.0]), (np.pi, [0.0, 0.25, 0.0]), (-np.pi / 2, [0.25, 0.0, 0.0])):
        v, changed = g.update((np.nan, np.nan, np.nan), yaw)  # facing east the goal is astern, ...
        np.testing.assert_allclose(v, body, atol=1e-12)
        assert not changed
    v, _ = g.update((0.0, 0.0, 1.0), np.nan)
    assert np.all(v == 0)  # no heading, no direction


def _tick_state(t: int) -> VehicleState:
    """A state and an applied command that name their tick t."""
    cmd = layout.neutral_command()
    cmd[0] = 0.01 * (t - 1)  # the command sent at tick t − 1, applied after s_{t-1}
    return VehicleState(t_s=0.1 * t, armed=True, mode="MANUAL", vehicle_age_s=0.0, attitude_rad=(0.0, 0.0, 0.0),
                        angular_rate_rad_s=(0.0, 0.0, 0.0), accel_body_m_s2=(0.0, 0.0, -9.81), depth_m=float(t),
                        altitude_m=3.0, velocity_body_m_s=(0.1, 0.0, 0.0), dvl_valid=True,
                        position_ned_m=(0.0, 0.0, 5.0), velocity_ned_m_s=(0.1, 0.0, 0.0), last_command=cmd)


def test_the_waypoint_runtime_reads_the_history_the_networks_were_trained_on():
    # rows (s_τ, a_τ), τ = t−16 … t−1, a_τ applied after s_τ (export.models, feed.ProgramFeed); the
    # bridge's own rows pair s_τ with a_{τ−1} and end at s_t
    seen = []

    class _Planner(SimpleNamespace):
        def decide(self, obs):
            seen.append(obs)
            return SimpleNamespace(timings=SimpleNamespace(total_ms=1.0), mode="cruise", reason="",
                                   commands=np.zeros((5, 13), np.float32), plan=np.zeros((20, 13), np.float32))

    source = RuntimeSource(_Planner(), WaypointGoal([(50.0, 0.0, 5.0)]))
    for t in range(30):
        note = source.observe_tick(_tick_state(t))
    from firmware_bridge.bridge import DecisionInput

    st = _tick_state(29)
    source(DecisionInput(st, np.zeros((16, 32), np.float32), note.context))
    obs = seen[-1]
    depth = layout.FULL.depth
    assert obs.state[depth] == 29.0
    np.testing.assert_array_equal(obs.history[:, depth], np.arange(13, 29))  # s_13 … s_28
    np.testing.assert_allclose(obs.history[:, layout.FULL.dim], 0.01 * np.arange(13, 29))  # a_13 … a_28
    assert np.isnan(obs.history[:, layout.FULL.object_pos]).all()


def test_the_next_history_foreseen_a_tick_early_is_the_one_the_next_tick_brings():
    """feed.next_history(history, s_t, a_t) is the history the feed holds after observing s_{t+1}
    with a_t applied: what the bridge's tick before a decision computes the decision's token on."""
    from aquawam_edge.feed import ProgramFeed, next_history

    feed = ProgramFeed(Planner(ToyPredictor(19), ToyPredictor(35), play_library(16)), has_object=False)
    for t in range(20):
        st = _tick_state(t)
        feed.observe(pad_to_full(st.vehicle_vector()[None])[0], applied_command=st.last_command)
    foreseen = next_history(feed.history, feed.state, _tick_state(20).last_command)
    kept = feed.history.copy()
    st = _tick_state(20)
    feed.observe(pad_to_full(st.vehicle_vector()[None])[0], applied_command=st.last_command)
    np.testing.assert_array_equal(foreseen, feed.history)
    np.testing.assert_array_equal(foreseen[:-1], kept[1:])


def test_the_waypoint_runtimes_tick_before_a_decision_hands_the_planner_the_next_history():
    """RuntimeSource.ahead (the bridge's DecisionWorker.ahead): the planner's prepare_next gets the
    history the next tick's observation brings, from this tick's context and the command sent."""
    from aquawam_edge.feed import next_history

    got = []

    class _Planner(SimpleNamespace):
        def prepare_next(self, history):
            got.append(history.copy())
            return True

    source = RuntimeSource(_Planner(), WaypointGoal([(50.0, 0.0, 5.0)]))
    for t in range(20):
        note = source.observe_tick(_tick_state(t))
    sent = _tick_state(20).last_command
    source.ahead(note.context, sent)
    after = source.observe_tick(_tick_state(20)).context[1]
    np.testing.assert_array_equal(got[0], after)
    np.testing.assert_array_equal(got[0], next_history(note.context[1], note.context[0], sent))
    assert source.aheads_used == 1 and len(source.ahead_ms) == 1 and source.latency_ms()["aheads"] == 1


def testpad_to_full_pad_the_arm_at_ready_and_the_object_unseen():
    rows = np.arange(5 * 32, dtype=np.float32).reshape(5, 32)
    out = pad_to_full(rows)
    assert out.shape == (5, 48)
    np.testing.assert_array_equal(out[:, :19], rows[:, :19])
    np.testing.assert_array_equal(out[:, 35:], rows[:, 19:])
    np.testing.assert_allclose(out[:, layout.FULL.joint_pos], np.tile(layout.READY_POSE, (5, 1)))
    assert np.isnan(out[:, layout.FULL.object_pos]).all()
    assert pad_to_full(rows[:, :19]).shape == (5, 35)


def test_waypoint_argument_is_validated():
    import argparse

    from aquawam_edge.run_cli import _point

    assert _point("1,2,3") == (1.0, 2.0, 3.0)
    with pytest.raises(argparse.ArgumentTypeError, match="N,E,D"):
        _point("1,2")


def test_shards_argument_is_a_positive_count_and_reaches_the_predictors(tmp_path):
    import argparse

    from aquawam_edge.cli_args import positive_int as _positive_int
    from aquawam_edge.run_cli import add_arguments

    assert _positive_int("2") == 2
    for bad in ("0", "-1", "two"):
        with pytest.raises(argparse.ArgumentTypeError, match="positive"):
            _positive_int(bad)
    p = argparse.ArgumentParser()
    add_arguments(p)
    assert p.parse_args(["--waypoint", "1,2,3"]).shards is None  # the runtime's default
    pytest.importorskip("torch")
    import subprocess
    import sys
    from pathlib import Path

    # In a fresh interpreter: the runtime's sessions create onnxruntime's process-wide thread pool,
    # which would then refuse the private pools other tests ask for.
    code = """
import sys
from export.random_bundle import random_bundle
from aquawam_edge.run_cli import build_source
random_bundle(sys.argv[1], seed=0, width=16, token_dim=4, fp16=False)
for n in (1, 3):
    src = build_source(sys.argv[1], [(1.0, 0.0, 1.0)], shards=n)
    assert src.planner.vehicle.shards == n and src.planner.full.shards == n, n
print("ok")
"""
    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, "-c", code, str(tmp_path / "b")], cwd=root, capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.strip().endswith("ok"), res.stderr[-3000:]


class _Slow(ToyPredictor):
    """Two cruise rounds of ≥ 60 ms: every plan misses the bridge's 50 ms wait."""

    def imagine(self, state, history, actions):
        time.sleep(0.03)
        return super().imagine(state, history, actions)


class _TextLink:
    """The part of a Link the bridge's decision path uses; STATUSTEXTs kept."""

    def __init__(self) -> None:
        self.config, self.listeners, self.texts = SimpleNamespace(target_system=1), [], []

    def send_statustext(self, text, severity) -> None:
        self.texts.append(text)


def _level_state() -> VehicleState:
    return VehicleState(t_s=0.0, armed=True, mode="MANUAL", vehicle_age_s=0.0, attitude_rad=(0.0, 0.0, 0.0),
                        angular_rate_rad_s=(0.0, 0.0, 0.0), accel_body_m_s2=(0.0, 0.0, -9.81), depth_m=5.0,
                        altitude_m=3.0, velocity_body_m_s=(0.1, 0.0, 0.0), dvl_valid=True,
                        position_ned_m=(0.0, 0.0, 5.0), velocity_ned_m_s=(0.1, 0.0, 0.0))


def test_a_request_that_waited_for_an_idle_piece_is_a_miss_as_the_bridge_counts_it():
    planner = Planner(ToyPredictor(19), ToyPredictor(35), play_library(16))
    planner.prepare = lambda pending=None: time.sleep(0.2) or True  # one long piece of next-decision work
    source = RuntimeSource(planner, WaypointGoal([(50.0, 0.0, 5.0)]))
    bridge = Bridge(_TextLink(), source)
    st = _level_state()
    try:
        for _ in range(5):  # 3 warm-up decisions, then on time (each after the last one's piece ended)
            bridge._decide(st, source.observe_tick(st).context)
            time.sleep(0.3)
        assert bridge.late_plans == 0
        bridge._decide(st, source.observe_tick(st).context)  # on time; its idle piece starts
        bridge._decide(st, source.observe_tick(st).context)  # taken when the piece ends: late for the bridge
        time.sleep(0.4)
        assert source.monitor.misses >= bridge.late_plans >= 1
    finally:
        bridge.worker.close()


def test_a_runtime_whose_every_plan_is_late_still_reports_degraded():
    source = RuntimeSource(Planner(_Slow(19), ToyPredictor(35), play_library(16)), WaypointGoal([(50.0, 0.0, 5.0)]))
    link = _TextLink()
    bridge = Bridge(link, source)
    st = _level_state()
    try:
        for _ in range(8):  # 3 warm-up decisions, then misses only (DEGRADED is judged from 5)
            bridge._decide(st, source.observe_tick(st).context)  # as a tick asks
            time.sleep(0.1)  # the late plan lands before the next request
        bridge._decide(st, source.observe_tick(st).context)
        assert bridge.late_plans == 9 and source.monitor.misses >= 5 and source.degraded
        assert [t for t in link.texts if "DEGRADED" in t] == ["AQW DEGRADED: missed decision deadlines"]
    finally:
        bridge.worker.close()


def test_bad_run_arguments_are_refused_by_name():
    import argparse

    from aquawam_edge.run_cli import add_arguments

    p = argparse.ArgumentParser(exit_on_error=False)
    add_arguments(p)
    for bad in (["--waypoint", "nan,0,0"], ["--waypoint", "1,2,3", "--v-max", "0"],
                ["--waypoint", "1,2,3", "--v-max", "inf"], ["--waypoint", "1,2,3", "--duration", "-1"],
                ["--task", "pick red shallow", "--trial", "-1"],
                ["--waypoint", "1,2,3", "--v-max", "5"]):  # beyond the runtime's 3 m/s: every plan rejected
        with pytest.raises(argparse.ArgumentError):
            p.parse_args(bad)
    assert p.parse_args(["--waypoint", "1,2,3", "--duration", "inf"]).duration == float("inf")
    assert p.parse_args(["--waypoint", "1,2,3", "--v-max", "3"]).v_max == 3.0


def test_run_refuses_an_argument_its_goal_would_ignore():
    import argparse

    from aquawam_edge.run_cli import add_arguments, run

    p = argparse.ArgumentParser()
    add_arguments(p)
    with pytest.raises(SystemExit, match="--v-max is for --waypoint"):
        run(p.parse_args(["--task", "pick red shallow", "--v-max", "0.1"]))
    with pytest.raises(SystemExit, match="--trial is for --task"):
        run(p.parse_args(["--waypoint", "1,2,3", "--trial", "2"]))


def test_run_with_a_missing_bundle_or_a_bad_dvl_port_exits_with_a_message_not_a_traceback(tmp_path):
    import argparse

    from aquawam_edge.run_cli import add_arguments, run

    p = argparse.ArgumentParser()
    add_arguments(p)
    with pytest.raises(SystemExit, match=r"(?s)aquawam run: .*manifest.json"):
        run(p.parse_args(["--waypoint", "1,2,3", "--dvl", "none", "--bundle", str(tmp_path / "none")]))
    with pytest.raises(SystemExit, match="port 1–65535"):
        run(p.parse_args(["--waypoint", "1,2,3", "--dvl", "127.0.0.1:70000"]))


def test_the_sources_idle_prepares_the_next_decision_and_times_it():
    """The bridge's decision worker calls idle() after handing a plan over: Planner.prepare, timed
    (a request that comes meanwhile stops it at its next piece: counted in prepare_cut), and reported
    beside the decisions' latency."""
    from aquawam_edge.run_cli import _PlannerSource

    class Prepares:
        vehicle = full = None
        prepared = 0

        def prepare(self, stop=None):
            Prepares.prepared += 1
            return not (stop is not None and stop())

    src = _PlannerSource(Prepares(), None, 0.05)
    assert src.latency_ms()["prepare_max_ms"] == 0.0 and src.token_runs() is None
    src.idle()
    src.idle(lambda: False)
    assert src.prepare_cut == 0
    src.idle(lambda: True)  # a request came: the prepare stopped, and the source counts it
    assert Prepares.prepared == 3 and len(src.prepare_ms) == 3 and all(t >= 0 for t in src.prepare_ms)
    assert src.prepare_cut == 1 and src.latency_ms()["prepare_cut"] == 1
    lat = src.latency_ms()
    assert lat["prepare_max_ms"] == max(src.prepare_ms) and lat["prepare_p50_ms"] <= lat["prepare_max_ms"]


def _signal_self(sig) -> None:
    import os

    os.kill(os.getpid(), sig)
    for _ in range(1000):  # the handler runs at the next bytecode boundary
        pass


def test_sigterm_and_sighup_take_the_ctrl_c_path_once_and_the_old_handlers_come_back():
    import signal

    from aquawam_edge.run_cli import _StopSignals

    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGINT):
        with pytest.raises(KeyboardInterrupt):
            with _StopSignals() as stops:
                _signal_self(sig)
        assert stops.caught == [sig.name]
    with _StopSignals() as stops:  # while the close runs: recorded, never raised
        stops.closing()
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            _signal_self(sig)
    assert stops.caught == ["SIGTERM", "SIGINT", "SIGHUP"]
    with pytest.raises(KeyboardInterrupt):  # one interrupt: a second signal during the unwinding is recorded
        with _StopSignals() as stops:
            try:
                _signal_self(signal.SIGTERM)
            finally:
                _signal_self(signal.SIGTERM)
    assert stops.caught == ["SIGTERM", "SIGTERM"]
    assert {s: signal.getsignal(s) for s in before} == before


RUN_SCRIPT = """
import sys
from aquawam_edge.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_a_killed_aquawam_run_leaves_the_vehicle_neutral_and_says_why(tmp_path):
    """`kill` (SIGTERM) during a flight: neutral at once, not after ArduSub's 3 s pilot timeout; the
    report is written and names the signal."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import time

    import numpy as np

    from tests.fakes.sitl_world import serving

    with serving(90.0) as sitl:
        host, port = sitl.companion.address
        dh, dp = sitl.dvl.address
        report = tmp_path / "run.json"
        proc = subprocess.Popen([sys.executable, "-c", RUN_SCRIPT, "run", "--waypoint", "20,0,5", "--arm",
                                 "--connect", f"udpout:{host}:{port}", "--dvl", f"{dh}:{dp}", "--json", str(report)],
                                cwd=os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            t0 = time.monotonic()
            while not (sitl.emulator.armed and np.any(sitl.emulator.body_command() != 0)):
                assert proc.poll() is None and time.monotonic() - t0 < 60, proc.stderr.read() if proc.poll() else ""
                time.sleep(0.05)
            time.sleep(1.0)
            os.kill(proc.pid, signal.SIGTERM)
            t_kill = time.monotonic()
            while np.any(sitl.emulator.body_command() != 0) and time.monotonic() - t_kill < 5.0:
                time.sleep(0.005)
            assert not np.any(sitl.emulator.body_command() != 0) and time.monotonic() - t_kill < 1.0
            proc.wait(timeout=20)
            assert json.loads(report.read_text())["stopped_by"] == "SIGTERM"
        finally:
            if proc.poll() is None:
                proc.kill()


def test_a_plan_the_bridge_dropped_is_not_the_blind_flights_reference():
    """Over the wire a late DVL plan is never flown: the worker tells the source, and the planner's
    trust reference stays the plan flown before it (blind decisions are bounded by what flew)."""
    slow = _Slow(19)
    planner = Planner(slow, ToyPredictor(35), play_library(16))
    source = RuntimeSource(planner, WaypointGoal([(50.0, 0.0, 5.0)]))
    bridge = Bridge(_TextLink(), source)
    st = _level_state()
    try:
        slow.imagine = ToyPredictor.imagine.__get__(slow)  # on time
        bridge._decide(st, source.observe_tick(st).context)
        assert bridge.late_plans == 0
        flown = planner._dvl_plan.copy()
        np.testing.assert_array_equal(flown[:layout.K], bridge._plan_commands)
        del slow.imagine  # late again: _Slow's 30 ms per round
        bridge._decide(st, source.observe_tick(st).context)
        assert bridge.late_plans == 1
        deadline = time.monotonic() + 3.0
        while bridge.worker.dropped < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert bridge.worker.dropped == 1
        np.testing.assert_array_equal(planner._dvl_plan, flown)
    finally:
        bridge.worker.close()
