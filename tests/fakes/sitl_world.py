"""Factories for the SITL tests: a lock-step SITL on ephemeral loopback ports, and a bridge wired to
it on the SITL's clock (``_make(**overrides)`` style)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager

from firmware_bridge.bridge import Bridge, BridgeConfig
from firmware_bridge.link import Link, LinkConfig
from firmware_bridge.telemetry import DvlClient, DvlReconnect
from sim.env import EpisodeSpec
from sim.sitl_server import Sitl, SitlConfig

#: a steady, weak current so trajectories do not depend on the seed's draw
CALM = EpisodeSpec(current_world_m_s=(0.03, 0.0, 0.0), current_wander=False)


def make_sitl(**overrides) -> Sitl:
    kw = dict(gcs_peer=None, companion_bind=("127.0.0.1", 0), dvl_bind=("127.0.0.1", 0), lockstep=True,
              episode=CALM)
    kw.update(overrides)
    return Sitl(SitlConfig(**kw))


@contextmanager
def serving(duration_s: float, **overrides) -> Iterator[Sitl]:
    """A real-time SITL (``make_sitl(lockstep=False, **overrides)``) served from a background thread
    for at most ``duration_s``; stopped, joined and closed on exit."""
    sitl = make_sitl(lockstep=False, **overrides)
    stop = threading.Event()
    server = threading.Thread(target=sitl.serve, kwargs={"duration_s": duration_s, "should_stop": stop.is_set},
                              daemon=True)
    server.start()
    try:
        yield sitl
    finally:
        stop.set()
        server.join(timeout=5)
        sitl.close()


def make_bridge(sitl: Sitl, source, url: str | None = None, dvl: bool = True,
                signing_key_path: str | None = None, dvl_reconnect: DvlReconnect = DvlReconnect(),
                **config) -> Bridge:
    host, port = sitl.companion.address
    link = Link(LinkConfig(url or f"udpout:{host}:{port}", heartbeat_timeout_s=10.0,
                           signing_key_path=signing_key_path))
    client = DvlClient(*sitl.dvl.address, clock=sitl.clock, reconnect=dvl_reconnect) if dvl else None
    return Bridge(link, source, BridgeConfig(**config), dvl=client, clock=sitl.clock)
