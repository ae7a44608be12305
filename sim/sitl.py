"""`aquawam sitl`: the simulated BlueROV2 Heavy behind ArduSub's MAVLink, an A50 DVL and cameras.

Like a BlueOS vehicle: MAVLink 2 streams to a ground station on 127.0.0.1:14550 (commands back on
that socket), the companion writes to its own UDP port (``udpout:127.0.0.1:14551`` by default),
the DVL speaks A50 JSON on TCP 16171; with ``--cameras`` the images go as raw RGB frames in UDP
datagrams to port 5610 (``firmware_bridge.camera_stream``: lossless, no codec dependency, late frames
dropped; not BlueOS's RTP/H.264 on 5600, so QGroundControl's video never misreads them). The
server itself is :class:`sim.sitl_server.Sitl`.
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import socket

from aquawam_edge.cli_args import host_port
from sim.ardusub_emulator import EmulatorConfig
from firmware_bridge.camera_stream import CAMERA_PORT
from sim.sitl_server import Sitl, SitlConfig, SigningKeyFileError, load_key_file

log = logging.getLogger("aquawam.sitl")


def _host_port(text: str) -> tuple[str, int]:
    """``--gcs HOST:PORT``; anything else is a ValueError, which :func:`run` reports in one line
    (exit 2), not a traceback."""
    return host_port(text, "--gcs")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--gcs", default="127.0.0.1:14550",
                   help="ground station to stream to, commands accepted back (HOST:PORT, or 'none')")
    p.add_argument("--host", default="127.0.0.1", help="address the companion, DVL and camera ports use")
    p.add_argument("--companion-port", type=int, default=14551, help="UDP port the companion writes to")
    p.add_argument("--dvl-port", type=int, default=16171, help="TCP port of the A50 DVL JSON stream")
    p.add_argument("--cameras", default="", help="comma-separated cameras to stream (front,wrist)")
    p.add_argument("--camera-port", type=int, default=CAMERA_PORT, help="UDP port the frames go to")
    p.add_argument("--camera-hz", type=float, default=5.0, help="frames per second per camera")
    p.add_argument("--task", default=None, help="start a benchmark trial's world, e.g. 'goto charge station'")
    p.add_argument("--trial", type=int, default=0, help="trial index of --task")
    p.add_argument("--dvl-dropout", action="store_true", help="apply the trial's DVL dropout protocol")
    p.add_argument("--seed", type=int, default=0, help="seed of the empty-scene world (no --task)")
    p.add_argument("--lockstep", action="store_true",
                   help="sim time is the clock; one control step per companion command "
                        "(or per --lockstep-wait-s without one)")
    p.add_argument("--lockstep-wait-s", type=float, default=0.5)
    p.add_argument("--signing-key", default=None, metavar="PATH",
                   help="MAVLink 2 signing key file (32 bytes or 64 hex characters)")
    p.add_argument("--no-pilot-failsafe", action="store_true", help="FS_PILOT_INPUT = 0")
    p.add_argument("--tlog", default=None, metavar="PATH",
                   help="write the ground-station traffic as a .tlog (MAVExplorer, QGroundControl)")
    p.add_argument("--duration", type=float, default=math.inf, help="stop after this many seconds")


def config_from_args(args: argparse.Namespace) -> SitlConfig:
    cameras = tuple(n for n in args.cameras.split(",") if n)
    key = load_key_file(args.signing_key) if args.signing_key else None
    return SitlConfig(
        gcs_peer=None if args.gcs.lower() == "none" else _host_port(args.gcs),
        companion_bind=(args.host, args.companion_port),
        dvl_bind=(args.host, args.dvl_port),
        camera_peer=(args.host, args.camera_port) if cameras else None,
        cameras=cameras, camera_hz=args.camera_hz,
        signing_key=key, lockstep=args.lockstep,
        emulator=EmulatorConfig(fs_pilot_input=0) if args.no_pilot_failsafe else EmulatorConfig(),
        task=args.task, trial=args.trial, dvl_dropout=args.dvl_dropout, seed=args.seed, tlog_path=args.tlog,
    )


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    try:
        config = config_from_args(args)
    except (SigningKeyFileError, ValueError) as exc:
        log.error("aquawam sitl: %s", exc)
        return 2
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    try:
        sitl = Sitl(config)
    except socket.gaierror as exc:  # an OSError, but a wrong name rather than a busy port
        log.error("aquawam sitl: cannot resolve the ground station %s:%d (%s)", *config.gcs_peer, exc)
        return 2
    except OSError as exc:
        log.error("aquawam sitl: cannot open a port (%s); is another SITL running?", exc)
        return 1
    with sitl:
        host, port = sitl.companion.address
        log.info("SITL up: companion udpout:%s:%d, GCS %s, DVL tcp %s:%d%s%s", host, port,
                 "%s:%d" % config.gcs_peer if config.gcs_peer else "off", *sitl.dvl.address,
                 ", signing on" if config.signing_key else "", ", lock-step" if config.lockstep else "")
        try:
            if config.lockstep:
                sitl.serve_lockstep_paced(args.duration, args.lockstep_wait_s, lambda: stop["now"])
            else:
                sitl.serve(args.duration, lambda: stop["now"])
        except KeyboardInterrupt:
            pass
        log.info("SITL stopped at sim time %.1f s (%d control messages, %d overruns)",
                 sitl.vehicle_time_s, sitl.control_messages, sitl.overruns)
    return 0
