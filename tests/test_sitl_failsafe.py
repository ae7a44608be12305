"""Failsafes timed on the SITL clock (lock-step, 10 ms ticks): the bridge killed, the planner stalled."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from firmware_bridge.simple_pilot import GotoPilot
from firmware_bridge.failsafe import Action
from sim.ardusub_emulator import EmulatorConfig
from tests.fakes.lockstep import Lockstep
from tests.fakes.sitl_world import make_bridge, make_sitl

FAR = (20.0, 0.0, 5.0)
TOL_S = 0.1


def _fly(sitl, source, seconds: float = 2.0):
    bridge = make_bridge(sitl, source)
    send = bridge.link.send_heartbeat
    bridge.heartbeats_sent_s = []  # SITL times of the companion's HEARTBEATs

    def send_heartbeat(*args, **kwargs):
        bridge.heartbeats_sent_s.append(sitl.clock())
        return send(*args, **kwargs)

    bridge.link.send_heartbeat = send_heartbeat
    ls = Lockstep(sitl, bridge)
    ls.call(lambda: bridge.prepare(arm=True, mode="MANUAL"))
    ls.run(seconds)
    assert sitl.emulator.armed and np.any(sitl.emulator.thruster_outputs() != 0)
    return bridge, ls


def _ticks_until(sitl, predicate, limit_s: float) -> float | None:
    """Advance tick by tick; the SITL time at which ``predicate`` first holds."""
    for _ in range(int(round(limit_s / sitl.config.tick_s))):
        if predicate():
            return sitl.clock()
        sitl.advance(sitl.config.tick_s)
    return sitl.clock() if predicate() else None


@pytest.mark.parametrize("emulator, timeout_s, since", [
    # GCS traffic lost → FS_GCS_ENABLE default: disarm. Timed from the companion's last HEARTBEAT or
    # RC override, whichever came later: an override from the GCS counts as GCS traffic (ArduSub).
    (EmulatorConfig(), 2.5, "gcs"),
    (EmulatorConfig(fs_gcs_enable=0), 3.0, "tick"),  # pilot input lost (FS_PILOT_TIMEOUT default)
    (EmulatorConfig(fs_gcs_enable=0, fs_pilot_timeout_s=1.0), 1.0, "tick"),  # a configured timeout
], ids=["gcs_heartbeat", "pilot_input", "pilot_input_1s"])
def test_bridge_killed_sitl_goes_neutral_then_disarms_within_timeout(emulator, timeout_s, since):
    with make_sitl(emulator=emulator) as sitl:
        bridge, ls = _fly(sitl, GotoPilot(FAR))
        # the bridge's last tick (its last override), or its last HEARTBEAT, at the SITL time handled
        t_last = bridge.log[-1].t_s if since == "tick" else max(bridge.log[-1].t_s, bridge.heartbeats_sent_s[-1])
        ls.ticking = False
        # killed: no close() (which would send neutral), no more heartbeats, no more commands
        bridge.worker.close()
        bridge.link.close()
        em = sitl.emulator
        t_neutral = _ticks_until(sitl, lambda: not np.any(em.thruster_outputs() != 0), timeout_s + 1.0)
        t_disarm = _ticks_until(sitl, lambda: not em.armed, timeout_s + 1.0)
        assert t_neutral is not None and t_disarm is not None
        assert t_neutral <= t_disarm <= t_last + timeout_s + TOL_S + 1e-9
        assert t_disarm >= t_last + timeout_s - 1e-9  # not before the configured timeout
        ls.sitl.advance(0.2)
        assert np.all(sitl.trace[-1].thrusters == 0) and not sitl.trace[-1].armed


class StallingSource:
    """A decision source that stops returning after ``n`` plans (until released)."""

    def __init__(self, inner, n: int) -> None:
        self.inner, self.n, self.calls = inner, n, 0
        self.release = threading.Event()

    def __call__(self, inp):
        self.calls += 1
        if self.calls > self.n:
            self.release.wait(30.0)
            return None
        return self.inner(inp)


def test_planner_stalled_neutral_within_100ms_and_last_command_never_repeated():
    with make_sitl() as sitl:
        source = StallingSource(GotoPilot(FAR), n=6)
        bridge, ls = _fly(sitl, source, seconds=2.5)
        try:
            thrust_seen: list[tuple[float, np.ndarray]] = []
            ls.run(3.0, on_step=lambda: thrust_seen.append((sitl.clock(), sitl.emulator.thruster_outputs().copy())))
            log = list(bridge.log)
            sends = [r for r in log if r.action is Action.SEND and np.any(r.command[:8] != 0)]
            last = sends[-1]
            t_plan = last.t_s - 0.4  # the last plan's 5th command went out 0.4 s after it was taken
            neutral = [r for r in log if r.t_s > last.t_s and r.action is Action.NEUTRAL]
            assert neutral and neutral[0].t_s <= t_plan + 1.0 + TOL_S + 1e-9
            after = [r for r in log if r.t_s > last.t_s]
            assert after and all(r.command is None or not np.any(r.command[:8] != 0) for r in after)
            assert not any(r.command is not None and np.array_equal(r.command, last.command) for r in after)
            silent = [r for r in after if r.action is Action.NOTHING]
            assert silent and silent[0].t_s <= t_plan + 2.0 + TOL_S + 1e-9
            # the SITL's thrusters followed: zero from the tick after the last plan ran out
            assert all(not np.any(u != 0) for t, u in thrust_seen if t >= t_plan + 0.5 + 1e-9)
            texts = [t for _, t in sitl.statustexts]
            assert "AQW failsafe active->neutral" in texts and "AQW failsafe neutral->silent" in texts
            assert bridge.late_plans == 1 and bridge.busy_skips >= 3
        finally:
            source.release.set()
            bridge.close()


def test_planner_process_sigstopped_neutral_within_100ms_and_never_repeated():
    import os
    import signal

    from tests.fakes.process_source import ProcessSource

    source = ProcessSource(FAR)
    try:
        with make_sitl() as sitl:
            bridge = make_bridge(sitl, source, decision_wait_s=0.09)
            try:
                ls = Lockstep(sitl, bridge)
                ls.call(lambda: bridge.prepare(arm=True, mode="MANUAL"))
                ls.run(2.5)
                assert np.any(sitl.emulator.thruster_outputs() != 0)
                os.kill(source.pid, signal.SIGSTOP)
                ls.run(2.5)
                log = list(bridge.log)
                last = [r for r in log if r.action is Action.SEND and np.any(r.command[:8] != 0)][-1]
                after = [r for r in log if r.t_s > last.t_s]
                # the last plan was taken at most 0.4 s before its last command went out
                neutral = [r for r in after if r.action is Action.NEUTRAL]
                assert neutral and neutral[0].t_s <= last.t_s + 1.0 + TOL_S
                assert all(r.command is None or not np.any(r.command[:8]) for r in after)
                assert any(r.action is Action.NOTHING for r in after)
                assert np.all(sitl.emulator.thruster_outputs() == 0)
            finally:
                os.kill(source.pid, signal.SIGCONT)
                bridge.close()
    finally:
        source.close()
