"""The link cut by a userspace UDP relay between companion and SITL: both sides' failsafes act,
timed on the SITL clock; restoring the link does not re-arm anything."""

from __future__ import annotations

import numpy as np

from firmware_bridge.failsafe import Action, FailsafeState
from firmware_bridge.simple_pilot import GotoPilot
from tests.fakes.lockstep import Lockstep
from tests.fakes.sitl_world import make_bridge, make_sitl
from tests.fakes.udp_relay import UdpRelay

TOL_S = 0.1


def test_link_cut_by_relay_trips_both_failsafes():
    with make_sitl() as sitl:
        relay = UdpRelay(sitl.companion.address)
        bridge = make_bridge(sitl, GotoPilot((20.0, 0.0, 5.0)), url=relay.url)
        try:
            ls = Lockstep(sitl, bridge, relay=relay)
            ls.call(lambda: bridge.prepare(arm=True, mode="MANUAL"))
            ls.run(2.0)
            assert sitl.emulator.armed and relay.up_out > 0 and relay.down_out > 0
            t_cut = sitl.clock()
            relay.cut = True
            armed_until = []
            ls.run(3.5, on_step=lambda: armed_until.append((sitl.clock(), sitl.emulator.armed)))
            # vehicle side: GCS traffic lost 2.5 s → disarm. The RC overrides that crossed until the cut
            # count as GCS traffic (ArduSub), so the clock runs from the last of them, at most one of
            # the companion's ticks before the cut.
            t_disarm = next(t for t, armed in armed_until if not armed)
            tick = bridge.config.period_s
            assert t_cut + 2.5 - tick - 1e-9 <= t_disarm <= t_cut + 2.5 + TOL_S + 1e-9
            assert "gcs" in sitl.emulator.failsafe.events
            # companion side: telemetry stale → no plan → neutral by 1 s, silent by 2 s
            after = [r for r in bridge.log if r.t_s >= t_cut]
            first_neutral = next(r.t_s for r in after if r.action is not Action.SEND or not np.any(r.command[:8]))
            assert first_neutral <= t_cut + 1.0 + TOL_S
            assert not any(r.action is Action.SEND and np.any(r.command[:8]) for r in after if r.t_s >= first_neutral)
            assert any(r.state is FailsafeState.SILENT for r in after)
            assert np.isnan(bridge.state().position_ned_m[0])
            # link back: the vehicle stays disarmed, the bridge sees it and sends nothing non-neutral
            relay.cut = False
            ls.level()
            ls.run(1.5)
            assert not sitl.emulator.armed and not bridge.state().armed
            assert np.all(sitl.emulator.thruster_outputs() == 0)
            assert ls.sync_misses == 0
        finally:
            bridge.close()
            relay.close()
