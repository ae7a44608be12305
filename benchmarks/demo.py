"""`aquawam demo` (`make demo`, the README's main job): the shipped bundle flying the SITL over the wire.

The SITL (real time) speaks ArduSub's MAVLink on UDP and the A50 DVL's JSON on TCP; the companion
side (`firmware_bridge` + the runtime, as `aquawam run` composes them) flies through it:
1. a goto task (waypoints from the trial's sub-goals), commands as pilot input (RC override);
2. a grasp task: the task program runs on the companion from its own telemetry; the object pose
   in the gripper frame comes over MAVLink (LANDING_TARGET, published by the SITL from truth
   within 2 m as a stand-in for the wrist camera), the joint encoders as NAMED_VALUE_FLOAT, the
   arm's targets go out as DO_SET_SERVO, the thrusters by RC passthrough (the planner's exact
   values; pilot input would rebuild them through the mixer).
A ground station on UDP 14550 sees the submarine meanwhile; its traffic is written as a ``.tlog``
per flight. Each flight is judged by the official judge on the SITL's own recorded trajectory
(truth, the gripper command the physics applied); latency statistics, trace plots and
``demo.json`` are written to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: After a program is done, keep flying (holding still) this long, so the SITL's record covers the
#: judge's 2 s hold check although its clock and the companion's are not the same.
SETTLE_S = 0.5


def fly_over_mavlink(kind: str, task: str, trial: int, bundle: str, out: Path, limit_s: float | None = None,
                     shards: int | None = None, pin: bool = True) -> dict:
    """Fly ``task`` #``trial`` through the real-time SITL; ``kind``: "goto" (waypoints) or "grasp"
    (the task program with the arm and the object on the wire); ``limit_s``: wall seconds at most
    (None: the trial's episode length, where the judge stops looking); ``shards``: the predictors'
    batch shards (None: the runtime's default, imagination.DEFAULT_SHARDS); ``pin``: each shard on its own
    CPU, as `aquawam run` (networks_from_bundle)."""
    from aquawam_edge.run_cli import build_program_source, build_source
    from benchmarks.eval_tasks import plot_trace
    from firmware_bridge.bridge import ARM_TELEMETRY_RATES_HZ, Bridge, BridgeConfig
    from firmware_bridge.commands import CommandConfig
    from firmware_bridge.link import Link, LinkConfig
    from firmware_bridge.telemetry import DvlClient
    from sim.sitl_server import Sitl, SitlConfig
    from sim.tasks.judges import get_judge
    from sim.tasks.worlds import trial_spec

    spec = trial_spec(task, trial)
    limit_s = spec.episode_s if limit_s is None else limit_s
    if kind == "goto":
        source = build_source(bundle, [g.position_ned_m for g in spec.subgoals], spec.subgoals[0].rule.v_max_m_s,
                              shards, pin=pin)
        config, done = BridgeConfig(), (lambda: source.goal.done)
    elif kind == "grasp":
        source = build_program_source(bundle, task, trial, shards=shards, pin=pin)
        # thruster passthrough: pilot input rebuilds the planner's 8 values through the mixer, off by
        # up to 0.14 (p90 0.06) within reach, where the jaws' window is ±0.7 cm
        config = BridgeConfig(command=CommandConfig(mode="thrusters"),
                              telemetry_rates_hz=BridgeConfig().telemetry_rates_hz + ARM_TELEMETRY_RATES_HZ)
        done = lambda: source.done  # noqa: E731
    else:
        raise ValueError(f"kind must be 'goto' or 'grasp', found {kind!r}")
    tlog = out / f"{kind}.tlog"
    cfg = SitlConfig(task=task, trial=trial, companion_bind=("127.0.0.1", 0), dvl_bind=("127.0.0.1", 0),
                     record_truth=True, tlog_path=str(tlog))
    done_at: list[float] = []

    def finished() -> bool:
        if done() and not done_at:
            done_at.append(time.monotonic())
        return bool(done_at) and time.monotonic() - done_at[0] >= SETTLE_S

    with Sitl(cfg) as sitl:
        stop = threading.Event()
        server = threading.Thread(target=sitl.serve, kwargs={"duration_s": limit_s + 30, "should_stop": stop.is_set},
                                  daemon=True)
        server.start()
        host, port = sitl.companion.address
        dvl = DvlClient(*sitl.dvl.address)
        bridge = Bridge(Link(LinkConfig(f"udpout:{host}:{port}")), source, config, dvl=dvl)
        t0 = time.monotonic()
        try:
            bridge.prepare(arm=True, mode="MANUAL")
            bridge.run(limit_s, should_stop=finished)
        finally:
            bridge.close()
            stop.set()
            server.join(timeout=5)
        wall = time.monotonic() - t0
        traj = sitl.recorded_trajectory()
        overruns = sitl.overruns
    verdict = get_judge("official")(spec, traj)
    sent = np.array([r.command for r in bridge.log if r.command is not None])
    period = np.diff(np.array(bridge.tick_starts)) * 1e3
    plot = plot_trace(spec, traj, sent, out / f"{kind}_trace.png",
                      f"{task} #{trial} over MAVLink: {'success' if verdict.success else 'failure'}")
    report = {"task": task, "trial": trial, "success": verdict.success, "details": verdict.details,
              "sim_time_s": traj.duration_s, "wall_s": wall, "decision_latency": source.latency_ms(),
              "modes": source.modes, "token_runs": source.token_runs(), "late_plans": bridge.late_plans,
              "busy_skips": bridge.busy_skips, "continued_steps": bridge.continued,
              "replans": bridge.replans, "sitl_overruns": overruns,
              "command_period_ms": {"p50": float(np.percentile(period, 50)), "p99": float(np.percentile(period, 99))},
              "dvl": {"reconnects": dvl.reconnects, "disconnects": dvl.disconnects},
              "plot": str(plot), "tlog": str(tlog)}
    if kind == "goto":
        report["waypoints_reached"] = source.goal.index
    else:
        report["program_done"] = source.done
        report["advances"] = [(round(t - t0, 2), i) for t, i in source.advances]  # s since the flight began
        report["planner_events"] = source.planner.events
    return report


def add_arguments(p: argparse.ArgumentParser) -> None:
    from aquawam_edge.cli_args import count, positive_int, seconds
    from sim.sitl import task_name

    p.add_argument("--bundle", default=str(ROOT / "models" / "aquawam-v1"))
    p.add_argument("--goto", type=task_name, default="goto charge station", help="goto task flown over MAVLink")
    p.add_argument("--grasp", type=task_name, default="pick red shallow", help="grasp task flown over MAVLink")
    p.add_argument("--trial", type=count, default=0, help="trial index of both tasks (≥ 0)")
    p.add_argument("--limit", type=seconds, default=None,
                   help="wall seconds per flight at most (default: the trial's episode length, 180 s)")
    p.add_argument("--out", type=Path, default=Path("out") / "demo")
    p.add_argument("--shards", type=positive_int, default=None,
                   help="cores each imagine() uses: the predictors' batch shards (default: 2 where there are two)")
    p.add_argument("--no-pin", action="store_true",
                   help="leave the shards' threads unpinned (default: each on its own CPU, as `aquawam run`)")


def _print(name: str, r: dict) -> None:
    lat = r["decision_latency"]
    print(f"[demo]   verdict: {'SUCCESS' if r['success'] else 'FAILURE'} {r['details']}")
    print(f"[demo]   {r['sim_time_s']:.1f} s flown in {r['wall_s']:.1f} s wall; decisions {lat['decisions']}, "
          f"p50/p99/max {lat['p50_ms']:.1f}/{lat['p99_ms']:.1f}/{lat['max_ms']:.1f} ms; command period p50/p99 "
          f"{r['command_period_ms']['p50']:.1f}/{r['command_period_ms']['p99']:.1f} ms; late plans {r['late_plans']} "
          f"({r.get('continued_steps', 0)} steps of a plan's continuation offered instead), replans {r['replans']}"
          + (f"; tokens whole/from the prepared rows {r['token_runs']['whole']}/{r['token_runs']['rest']}, "
             f"{r['token_runs'].get('ahead', 0)} of them found by a decision, computed the tick before it"
             if r.get("token_runs") else "")
          + f"; prepare() between decisions p50/max {lat['prepare_p50_ms']:.1f}/{lat['prepare_max_ms']:.1f} ms, "
          f"{lat.get('prepare_cut', 0)} stopped early (a request, or the end)"
          + (f"; the tick before a decision p50/max {lat['ahead_p50_ms']:.1f}/{lat['ahead_max_ms']:.1f} ms"
             if "ahead_p50_ms" in lat else ""))


def _check_bundle(bundle: str) -> None:
    """Verify ``--bundle`` (hashes, contract; no sessions yet) before anything is written or flown."""
    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.errors import BundleError, BundleMismatchError

    try:
        load_bundle(bundle, open_sessions=False)
    except BundleMismatchError as exc:
        raise SystemExit(f"aquawam demo: --bundle {exc.path}: {'; '.join(exc.differences)} (check it with "
                         "`aquawam check-bundle`, rebuild it with `aquawam export`)") from None
    except (BundleError, OSError) as exc:
        raise SystemExit(f"aquawam demo: --bundle {bundle}: {exc}") from None


def run(args: argparse.Namespace) -> int:
    _check_bundle(args.bundle)
    try:
        args.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:  # a file there, or under a file, or not ours to write
        raise SystemExit(f"aquawam demo: --out {args.out}: cannot make the folder ({exc.strerror})") from None
    where = "MAVLink (UDP) + A50 DVL (TCP), real time; a ground station on UDP 14550 sees it"
    print(f"[demo] {args.goto!r} over {where}")
    goto = fly_over_mavlink("goto", args.goto, args.trial, args.bundle, args.out, args.limit, args.shards,
                            not args.no_pin)
    _print("goto", goto)
    print(f"[demo] {args.grasp!r} over {where}; object pose and encoders on MAVLink")
    grasp = fly_over_mavlink("grasp", args.grasp, args.trial, args.bundle, args.out, args.limit, args.shards,
                             not args.no_pin)
    _print("grasp", grasp)
    report = {"goto_over_mavlink": goto, "grasp_over_mavlink": grasp}
    (args.out / "demo.json").write_text(json.dumps(report, indent=1, default=str) + "\n")
    print(f"[demo] wrote {args.out / 'demo.json'}, {goto['plot']}, {grasp['plot']}, {goto['tlog']}, {grasp['tlog']}")
    return 0
