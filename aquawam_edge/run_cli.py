"""`aquawam run --connect URL`: the runtime flying a vehicle (or the SITL) through the MAVLink bridge.

The composition root of the companion computer, and the one aquawam_edge module that imports
``firmware_bridge`` (DESIGN.md §2). State from telemetry and the DVL socket, a decision every
0.5 s on the bridge's decision thread, commands at 10 Hz; the runtime's DEGRADED state and the
failsafe events go to the vehicle as STATUSTEXT. Goals are NED waypoints (``--waypoint``), or a
benchmark task's program (``--task``: sim.tasks, numpy only, imported only then) run on the
companion from its own telemetry, the object pose from the wire (the perception heads that would
supply goals do not exist yet).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np

from aquawam_edge import layout
from aquawam_edge.atomic import atomic_write_text, json_finite
from aquawam_edge.budgets import Health, LatencyMonitor
from aquawam_edge.bundle import PRECISIONS
from aquawam_edge.cli_args import count, host_port, positive_float, positive_int, seconds, unwritable_file
from aquawam_edge.deadreckon import BlindPosition
from aquawam_edge.errors import AquawamError
from aquawam_edge.feed import ProgramFeed, goal_key, next_history, release
from aquawam_edge.planner import Observation, Planner, PlannerConfig
from aquawam_edge.validation import InputBounds

#: Waypoint reach (the task schema's goto rule) and the goal speed law min(v_max, d / 2 s).
REACH_M = 0.9
ARRIVAL_TIME_S = 2.0


class WaypointGoal:
    """Ordered NED waypoints → the goal velocity v_g in the body frame (App. C's goto schema)."""

    def __init__(self, waypoints_ned_m, v_max_m_s: float = 0.25) -> None:
        self.waypoints = np.atleast_2d(np.asarray(waypoints_ned_m, dtype=np.float64))
        self.v_max, self.index = v_max_m_s, 0
        self._world = np.zeros(3)  # the last v_g in NED

    @property
    def done(self) -> bool:
        return self.index >= len(self.waypoints)

    def update(self, position_ned_m, yaw_rad: float) -> tuple[np.ndarray, bool]:
        """(v_g body (3,), goal changed). Without a position the last v_g is kept in NED, so it is
        still turned with the hull's present yaw (held in the body frame it would turn with the hull,
        and a hull that turned half round would be driven away from the goal); without a yaw, zero."""
        if not math.isfinite(yaw_rad):
            return np.zeros(3), False
        p = np.asarray(position_ned_m, dtype=np.float64)
        changed = False
        if np.all(np.isfinite(p)):
            while not self.done and np.linalg.norm(self.waypoints[self.index] - p) <= REACH_M:
                self.index += 1
                changed = True
            if self.done:
                self._world = np.zeros(3)
            else:
                d = self.waypoints[self.index] - p
                n = float(np.linalg.norm(d))
                self._world = d / n * min(self.v_max, n / ARRIVAL_TIME_S)
        v, c, s = self._world, math.cos(yaw_rad), math.sin(yaw_rad)
        return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]]), changed  # level-hull body frame


def pad_to_full(vehicle_rows: np.ndarray) -> np.ndarray:
    """(n, 19 [+13]) vehicle rows → (n, 35 [+13]): arm at its ready pose, object unseen (NaN)."""
    n = vehicle_rows.shape[0]
    out = np.full((n, layout.FULL.dim + vehicle_rows.shape[1] - layout.VEHICLE.dim), np.nan, np.float32)
    out[:, : layout.VEHICLE.dim] = vehicle_rows[:, : layout.VEHICLE.dim]
    out[:, layout.FULL.joint_pos] = layout.READY_POSE
    out[:, layout.FULL.joint_vel] = 0.0
    out[:, layout.FULL.dim:] = vehicle_rows[:, layout.VEHICLE.dim:]
    return out


class _PlannerSource:
    """What the bridge's decision sources share: a decision → a Plan, latency and mode counts."""

    def __init__(self, planner: Planner, monitor: LatencyMonitor | None, deadline_s: float) -> None:
        """``deadline_s``: the bridge's wait for a plan (BridgeConfig.decision_wait_s); later is a miss."""
        self.planner, self.deadline_s = planner, deadline_s
        self.monitor = monitor or LatencyMonitor()
        self.timings: list = []
        self.prepare_ms: list[float] = []  # each idle()'s Planner.prepare, ms
        self.ahead_ms: list[float] = []  # each ahead()'s Planner.prepare_next, ms
        self.aheads_used = 0  # ahead() calls that computed a token (Planner.prepare_next said so)
        # prepares stopped early: a request came (the decision did the rest), or the worker closed
        self.prepare_cut = 0
        self.modes: dict[str, int] = {}

    @property
    def degraded(self) -> bool:
        """The monitor's DEGRADED state; the bridge reads it also when a plan came too late to be read."""
        return self.monitor.health is Health.DEGRADED

    def _plan(self, d, commands: np.ndarray, started: float, then: np.ndarray | None = None):
        """``started``: time.perf_counter when the bridge asked (DecisionInput.requested_s); the
        deadline counts from there, as the bridge's wait does (a request that waited for an
        ``idle()`` piece already running, the decision, this source's own work before and after
        it), so every plan the bridge drops as late is a miss here too. ``then``: the plan's steps
        after ``commands`` (the decision's plan[K:]), which the bridge continues with if the next
        plan is late (the missed-deadline rule, aquawam_edge.budgets); none for a rejected plan."""
        from firmware_bridge.bridge import Plan

        self.timings.append(d.timings)
        self.modes[d.mode] = self.modes.get(d.mode, 0) + 1
        took_s = time.perf_counter() - started
        health = self.monitor.record(d.timings, missed=took_s > self.deadline_s)
        events = (f"plan rejected ({d.reason})",) if d.mode == "rejected" else ()
        rejected = d.mode == "rejected"
        return Plan(np.asarray(commands, np.float32), fresh=not rejected, degraded=health is Health.DEGRADED,
                    events=events, then=None if rejected or then is None else np.asarray(then, np.float32))

    def dropped(self) -> None:
        """The bridge stopped waiting before the last plan came (the worker's notice): it was
        never flown, so the planner does not keep it as the blind flight's reference."""
        self.planner.withdraw()

    def idle(self, pending=None) -> None:
        """After the plan is handed over (the bridge's decision worker): the next decision's
        observation-free work (Planner.prepare), timed. ``pending``: the worker's check for a
        request come meanwhile (an early decision on a goal change); the prepare stops at its next
        piece and the decision does the rest, so the request waits at most for the piece running."""
        t0 = time.perf_counter()
        if not self.planner.prepare(pending):
            self.prepare_cut += 1
        self.prepare_ms.append((time.perf_counter() - t0) * 1e3)

    def ahead(self, context, command: np.ndarray) -> None:
        """The tick before a decision (the bridge's decision worker, DecisionWorker.ahead): the
        next decision's history from this tick's context and the command just sent (feed.next_history),
        its token computed now (Planner.prepare_next), timed."""
        rows = self._rows(context)
        if rows is None:
            return
        t0 = time.perf_counter()
        self.aheads_used += int(self.planner.prepare_next(next_history(rows[1], rows[0], command)))
        self.ahead_ms.append((time.perf_counter() - t0) * 1e3)

    def _rows(self, context) -> tuple[np.ndarray, np.ndarray] | None:
        """(s_t (35,), the history (16, 48)) of a tick's context, None where it has none to plan
        from (each source's own context; here, none)."""
        return None

    def token_runs(self) -> dict[str, int] | None:
        """Tokens the planner's predictors computed since start-up (imagination.token_runs)."""
        from aquawam_edge.imagination import token_runs

        return token_runs((self.planner.vehicle, self.planner.full))

    def latency_ms(self) -> dict[str, float | int]:
        tot = np.array([t.total_ms for t in self.timings]) if self.timings else np.zeros(1)
        prep = np.array(self.prepare_ms) if self.prepare_ms else np.zeros(1)
        ahead = np.array(self.ahead_ms) if self.ahead_ms else np.zeros(1)
        return {"decisions": len(self.timings), "prepare_p50_ms": float(np.percentile(prep, 50)),
                "prepare_max_ms": float(prep.max()), "prepare_cut": self.prepare_cut,
                "ahead_p50_ms": float(np.percentile(ahead, 50)), "ahead_max_ms": float(ahead.max()),
                "aheads": self.aheads_used,
                "p50_ms": float(np.percentile(tot, 50)), "p99_ms": float(np.percentile(tot, 99)),
                "max_ms": float(tot.max())}


class RuntimeSource(_PlannerSource):
    """The bridge's decision source: ``DecisionInput`` → Algorithm 1 → ``Plan`` (K commands).

    Every tick (``observe_tick``) the state goes into a :class:`ProgramFeed`, whose history rows are
    the networks' (s_τ, a_τ), τ = t−16 … t−1, a_τ the command applied after s_τ; the bridge's own
    rows (``DecisionInput.history``) pair each state with the command before it and end at s_t,
    one tick later than the networks were trained on. A decision reads its own tick's snapshot."""

    def __init__(self, planner: Planner, goal: WaypointGoal, monitor: LatencyMonitor | None = None,
                 deadline_s: float = 0.05) -> None:
        super().__init__(planner, monitor, deadline_s)
        self.goal = goal
        self.feed = ProgramFeed(planner, has_object=False)
        self._last_t: float | None = None  # the bridge clock at the last decision's state

    def observe_tick(self, st):
        from firmware_bridge.bridge import TickNote

        self.feed.observe(pad_to_full(st.vehicle_vector()[None])[0], applied_command=st.last_command)
        return TickNote(False, (self.feed.state.copy(), self.feed.history.copy()))

    def _rows(self, context):
        return context

    def __call__(self, inp):
        started = inp.requested_s
        st = inp.state
        roll, pitch, yaw = st.attitude_rad
        if inp.context is None or not all(math.isfinite(a) for a in (roll, pitch, yaw)):
            return None  # not observed, or no attitude: no plan, the bridge's failsafe acts
        state, history = inp.context
        vg, changed = self.goal.update(st.position_ned_m, yaw)
        dt = st.t_s - self._last_t if self._last_t is not None else layout.K * layout.DT_S
        self._last_t = st.t_s
        obs = Observation(state=state, history=history,
                          attitude_rad=np.array([roll, pitch, yaw]), goal_velocity_body_m_s=vg,
                          dvl_valid=bool(st.dvl_valid), goal_changed=changed, dt_s=dt)
        d = self.planner.decide(obs)
        return self._plan(d, d.commands, started, then=d.plan[layout.K:])


def quat_from_rpy(rpy_rad) -> np.ndarray:
    """Roll, pitch, yaw (ZYX, rad) → quaternion (4,) w, x, y, z, body FRD → NED."""
    r, p, y = (0.5 * float(a) for a in rpy_rad)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])


class ProgramSource(_PlannerSource):
    """A task program (sim.tasks.program.TaskProgram, or anything with its ``update``) flown over the
    bridge, fed by :class:`aquawam_edge.feed.ProgramFeed` like the in-process policy.

    Every tick, on the command loop (``observe_tick``, cheap): the full state from the companion's
    telemetry (encoders; without a fresh sample the arm is taken at its ready pose, as
    :func:`pad_to_full` does), the history row, and the program updated from the companion's own
    pose: LOCAL_POSITION_NED and ATTITUDE (while the DVL is lost, the position dead-reckoned from
    the last one known with it, ``deadreckon.BlindPosition``, as in process: the autopilot's EKF
    position without its DVL is not trusted), the gripper point at ``gripper_in_body_m`` (the
    planner's ready-pose lever), the object's centre from the wire's object pose in the gripper
    frame (``R_bg`` of the planner's pulse score) and a transport's box likewise (the wire's target
    1, while seen), "closed" from the gripper command last sent. A
    new program goal asks the bridge for a decision at once. Without a position or attitude the
    program holds its last step. Each decision (on the bridge's decision thread) uses the snapshot
    of its own tick; after the program is done the plans hold still (thrusters neutral, the arm
    where it is). ``advances``: (t_s, sub-goal index) each time the program moved on.
    """

    def __init__(self, planner: Planner, program, monitor: LatencyMonitor | None = None,
                 deadline_s: float = 0.05) -> None:
        super().__init__(planner, monitor, deadline_s)
        from sim.tasks.geometry import quat_to_matrix  # sim.tasks is numpy only (a test checks it)
        from sim.tasks.trajectory import GRIPPER_CLOSED_THRESHOLD_M

        self._rotation = quat_to_matrix
        self.program = program
        self.feed = ProgramFeed(planner, has_object=True)
        self._lever = np.asarray(planner.config.gripper_in_body_m, np.float64)
        self._r_bg = planner.config.pulse_score.r_bg
        self._closed_m = GRIPPER_CLOSED_THRESHOLD_M
        self.step = None  #: the program's latest step
        self.advances: list[tuple[float, int]] = []
        self.holds = 0  #: ticks the program held its step for want of a pose
        #: box readings farther than the planner's bound on a seen object (InputBounds.object_pos_m):
        #: not believed, the box stays where the task put it
        self.box_rejected = 0
        self._box_max_m = InputBounds().object_pos_m
        self._blind = BlindPosition()  # the pose the program moves on while the DVL is lost
        self._v_plan = np.zeros(3)  # the body velocity the last decision planned with (its thread sets it)
        self._last_t: float | None = None

    @property
    def done(self) -> bool:
        return self.step is not None and self.step.done

    def full_state(self, st) -> np.ndarray:
        """VehicleState → s_t (35,) float32 (NaN where unknown; the arm at its ready pose without encoders)."""
        s = np.concatenate([st.vehicle_vector(), st.arm_vector()]).astype(np.float32)
        if not np.all(np.isfinite(s[layout.FULL.joint_pos.start: layout.FULL.joint_vel.stop])):
            s[layout.FULL.joint_pos], s[layout.FULL.joint_vel] = layout.READY_POSE, 0.0
        return s

    def observe_tick(self, st):
        from dataclasses import replace

        from firmware_bridge.bridge import TickNote

        state = self.full_state(st)
        self.feed.observe(state, applied_command=st.last_command)
        att = np.asarray(st.attitude_rad, np.float64)
        pos = np.asarray(st.position_ned_m, np.float64)
        if np.all(np.isfinite(att)):  # blind: the pose dead-reckoned from the last one known with the DVL
            dt = 0.0 if self._last_t is None else st.t_s - self._last_t
            believed = self._blind.step(st.dvl_valid, pos, self._v_plan, *att, st.depth_m, dt)
            pos = pos if believed is None else believed
        self._last_t = st.t_s
        if np.all(np.isfinite(att)) and np.all(np.isfinite(pos)):
            q = quat_from_rpy(att)
            r = self._rotation(q)
            grip = pos + r @ self._lever

            def world(p_gripper: np.ndarray) -> np.ndarray:  # a point seen in the gripper frame, in NED
                return grip + r @ (self._r_bg @ p_gripper)

            p_obj = state[layout.FULL.object_pos].astype(np.float64)
            obj = world(p_obj) if np.all(np.isfinite(p_obj)) else None
            p_box = np.asarray(st.box_position_gripper_m, np.float64)
            box = None
            if np.all(np.isfinite(p_box)):
                if np.linalg.norm(p_box) <= self._box_max_m:
                    box = world(p_box)
                else:
                    self.box_rejected += 1
            closed = float(st.last_command[layout.JOINT_TARGETS.start]) >= self._closed_m
            self.step = self.program.update(pos, q, st.t_s, gripper_position_ned_m=grip,
                                            object_position_ned_m=obj, box_position_ned_m=box,
                                            gripper_closed=closed)
            if self.step.advanced:
                self.advances.append((st.t_s, self.step.index))
        elif self.step is not None:
            self.holds += 1
            self.step = replace(self.step, advanced=False)
            if np.all(np.isfinite(att)):  # the held goal, seen from the hull as it is now (a done step stays)
                self.step = self.program.reorient(self.step, quat_from_rpy(att))
        if self.step is None or not np.all(np.isfinite(att)):
            return TickNote(False, None)  # nothing to plan from yet: no plan, the bridge's failsafe acts
        obs = self.feed.observation(self.step, att, st.dvl_valid, copy=True)
        return TickNote(self.feed.goal_changed(self.step), (self.step, obs, st.last_command.copy()))

    def _rows(self, context):
        step, obs, _ = context
        return None if step.done else (obs.state, obs.history)

    def __call__(self, inp):
        started = inp.requested_s
        if inp.context is None:
            return None
        step, obs, last = inp.context
        if step.done:
            from firmware_bridge.bridge import Plan

            self.feed.goal_key = goal_key(step)
            hold = np.tile(layout.neutral_command(), (layout.K, 1))
            hold[:, layout.JOINT_TARGETS] = last[layout.JOINT_TARGETS]
            return Plan(release(hold, step))
        d = self.feed.decide(step, obs)
        self._v_plan = self.planner.velocity_body_m_s  # a new array: the command loop reads it whole
        return self._plan(d, release(d.commands, step), started, then=release(d.plan[layout.K:], step))


def _planner(bundle: str | os.PathLike, v_max_m_s: float, shards: int | None = None,
             precision: str = "float32", pin: bool = False) -> Planner:
    from dataclasses import replace

    from aquawam_edge.bundle import load_bundle
    from aquawam_edge.imagination import DEFAULT_SHARDS, networks_from_bundle

    nets = networks_from_bundle(load_bundle(bundle), shards=DEFAULT_SHARDS if shards is None else shards,
                                precision=precision, pin=pin)
    base = PlannerConfig()
    return nets.planner(replace(base, score=replace(base.score, v_max_m_s=v_max_m_s)))


def build_source(bundle: str | os.PathLike, waypoints, v_max_m_s: float = 0.25,
                 shards: int | None = None, precision: str = "float32", pin: bool = False) -> RuntimeSource:
    """Load and verify the bundle, build its sessions once, and wrap the planner (``shards``: the
    predictors' batch shards, imagination.OnnxPredictor; None = DEFAULT_SHARDS; ``precision``: the
    predictors' graphs, bundle.PRECISIONS, checked against the fp32 ones at start-up; ``pin``: each
    shard on its own CPU, the thread that decides on the first, networks_from_bundle)."""
    return RuntimeSource(_planner(bundle, v_max_m_s, shards, precision, pin), WaypointGoal(waypoints, v_max_m_s))


def build_program_source(bundle: str | os.PathLike, task: str, trial: int = 0,
                         shards: int | None = None, precision: str = "float32", pin: bool = False) -> ProgramSource:
    """The bundle's planner and the program of benchmark trial (``task``, ``trial``) (its sub-goals;
    v_max of the first, as the in-process policy)."""
    from sim.tasks.program import TaskProgram
    from sim.tasks.worlds import trial_spec

    spec = trial_spec(task, trial)
    planner = _planner(bundle, spec.subgoals[0].rule.v_max_m_s, shards, precision, pin)
    return ProgramSource(planner, TaskProgram(spec.subgoals, gripper_offset_body_m=planner.config.gripper_in_body_m))


def _v_max(text: str) -> float:
    """--v-max: positive and no faster than the runtime takes a velocity to be (InputBounds): a
    goal velocity beyond it would have every plan rejected as out of range."""
    from aquawam_edge.validation import InputBounds

    v, top = positive_float(text), InputBounds().velocity_m_s
    if v > top:
        raise argparse.ArgumentTypeError(f"at most {top:g} m/s (the runtime's bound on a velocity), got {text!r}")
    return v


def _point(text: str) -> tuple[float, float, float]:
    vals = tuple(float(x) for x in text.split(","))
    if len(vals) != 3 or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"a waypoint is N,E,D in metres (three finite numbers), got {text!r}")
    return vals


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--connect", default="udpout:127.0.0.1:14551", help="pymavlink URL of the vehicle")
    p.add_argument("--dvl", default="127.0.0.1:16171",
                   help="A50 DVL HOST:PORT, or 'none': no DVL, so every decision is a blind one (the velocity "
                        "estimator's, §3.5: the autopilot's EKF velocity is not taken for a DVL's)")
    p.add_argument("--bundle", default=str(Path(__file__).resolve().parents[1] / "models" / "aquawam-v1"))
    p.add_argument("--mode", choices=("pilot", "thrusters"), default=None,
                   help="how commands go out: pilot input (stock ArduSub) or thruster passthrough; default "
                        "pilot for --waypoint, thrusters for --task (a grasp needs the planner's exact thrust: "
                        "pilot input rebuilds it through the mixer)")
    goal = p.add_mutually_exclusive_group(required=True)
    goal.add_argument("--waypoint", type=_point, action="append", help="N,E,D (m); repeat in order")
    goal.add_argument("--task", default=None, help="fly this benchmark task's program (e.g. 'pick red shallow'); "
                      "the vehicle must be the SITL of the same task and trial (`aquawam sitl --task`)")
    p.add_argument("--trial", type=count, default=None, help="trial of --task (default 0)")
    p.add_argument("--v-max", type=_v_max, default=None,
                   help="speed cap of the goal velocity (m/s), --waypoint (default 0.25; a task's program has its own)")
    p.add_argument("--duration", type=seconds, default=math.inf, help="seconds to fly")
    p.add_argument("--arm", action="store_true", help="arm and set MANUAL (otherwise the pilot must)")
    p.add_argument("--signing-key", default=None, help="32-byte MAVLink 2 signing key file")
    p.add_argument("--surface-pressure-hpa", type=positive_float, default=1013.25,
                   help="air pressure at the surface, hPa: depth is the pressure above it (ArduSub zeroes at boot)")
    p.add_argument("--water-density", type=positive_float, default=997.0,
                   help="kg/m³ for depth from pressure: 997 fresh water, ~1025 sea water (ArduSub: BARO_SPEC_GRAV)")
    p.add_argument("--json", type=Path, default=None, help="write latency and counters here")
    p.add_argument("--shards", type=positive_int, default=None,
                   help="cores each imagine() uses: the predictors' batch shards (default: 2 where there are "
                        "2 cores; 1 leaves a core to the autopilot or a simulator on the same computer)")
    p.add_argument("--precision", choices=PRECISIONS, default="float32",
                   help="the predictors' graphs: float32, or the bundle's float16 variant (for a GPU; checked "
                        "against the fp32 graphs on the CPU at start-up, which refuses a mismatch)")
    p.add_argument("--no-pin", action="store_true",
                   help="leave the shards' threads where the OS puts them (default: each shard on its own CPU, "
                        "the decision thread on the first; unpinned, Linux may run both on one core after the "
                        "cores idled between decisions)")


def run(args: argparse.Namespace) -> int:
    from firmware_bridge.bridge import ARM_TELEMETRY_RATES_HZ, Bridge, BridgeConfig
    from firmware_bridge.commands import CommandConfig
    from firmware_bridge.errors import BridgeError
    from firmware_bridge.link import Link, LinkConfig
    from firmware_bridge.telemetry import DepthCalibration, DvlClient

    unknown_task: tuple[type[Exception], ...] = ()
    if args.task is not None:  # the simulator's task table, only when a task is flown
        from sim.tasks.registry import UnknownTaskError

        unknown_task = (UnknownTaskError,)
    if args.task is not None and args.v_max is not None:
        raise SystemExit("aquawam run: --v-max is for --waypoint; a task's program sets its own speed caps")
    if args.task is None and args.trial is not None:
        raise SystemExit("aquawam run: --trial is for --task")
    dvl_at = None if args.dvl == "none" else _host_port(args.dvl)
    try:
        link_config = LinkConfig(args.connect, signing_key_path=args.signing_key)
    except ValueError as exc:  # a port out of range, say
        raise SystemExit(f"aquawam run: --connect {exc}") from None
    try:
        depth = DepthCalibration(args.surface_pressure_hpa, args.water_density)
    except ValueError as exc:
        raise SystemExit(f"aquawam run: {exc}") from None
    if args.json is not None and unwritable_file(args.json):
        raise SystemExit(f"aquawam run: --json {args.json}: not a file path that can be written")  # before flying
    try:  # what an operator can get wrong: the bundle, the task, the key, the vehicle's address
        if args.task is not None:
            source = build_program_source(args.bundle, args.task, args.trial or 0, args.shards, args.precision,
                                          not args.no_pin)
            config = BridgeConfig(command=CommandConfig(mode=args.mode or "thrusters"), depth=depth,
                                  telemetry_rates_hz=BridgeConfig().telemetry_rates_hz + ARM_TELEMETRY_RATES_HZ)
        else:
            source = build_source(args.bundle, args.waypoint, 0.25 if args.v_max is None else args.v_max, args.shards,
                                  args.precision, not args.no_pin)
            config = BridgeConfig(command=CommandConfig(mode=args.mode or "pilot"), depth=depth)
        dvl = None if dvl_at is None else DvlClient(*dvl_at)
        bridge = Bridge(Link(link_config), source, config, dvl=dvl)
    except unknown_task as exc:
        raise SystemExit(f"aquawam run: {exc.args[0] if exc.args else exc}") from None
    except (AquawamError, BridgeError) as exc:
        raise SystemExit(f"aquawam run: {exc}") from None
    done = (lambda: source.done) if args.task is not None else (lambda: source.goal.done)
    stopped_by, failed = None, None
    with _StopSignals() as stops:  # SIGTERM, SIGHUP: the same safe ending as Ctrl-C
        try:
            bridge.prepare(arm=args.arm, mode="MANUAL" if args.arm else None)
            bridge.run(args.duration, should_stop=done)
        except KeyboardInterrupt:
            stopped_by = stops.caught[0] if stops.caught else "SIGINT"
        except BridgeError as exc:  # no vehicle, a refused mode or arm: the bridge has left it neutral
            failed = exc
        finally:
            stops.closing()  # a second signal cannot cut the close short
            bridge.close()
    if failed is not None:
        raise SystemExit(f"aquawam run: {failed}")
    report = {"latency": source.latency_ms(), "budgets": json_finite(source.monitor.summary()),
              "modes": source.modes, "token_runs": source.token_runs(), "late_plans": bridge.late_plans,
              "continued_steps": bridge.continued, "replans": bridge.replans, "done": done()}
    if dvl is not None:
        report["dvl"] = {"reconnects": dvl.reconnects, "disconnects": dvl.disconnects,
                         "connect_failures": dvl.connect_failures}
    if args.task is not None:
        report["program"] = {"task": args.task, "trial": args.trial or 0, "advances": source.advances,
                             "subgoals": len(source.program.subgoals)}
    else:
        report["waypoints_reached"], report["waypoints"] = source.goal.index, len(source.goal.waypoints)
    report["imu_rejected"] = bridge.store.rejected
    lost = getattr(bridge.link, "lost", None)
    if lost is not None:  # a TCP autopilot link closed by its far end: nothing could be sent after it
        report["link_lost"] = lost
    if stopped_by is not None:
        report["stopped_by"] = stopped_by
    text = json.dumps(report, indent=1)
    if args.json:  # first: after a hang-up (SIGHUP) the terminal is gone and printing fails
        try:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            atomic_write_text(args.json, text + "\n")
        except OSError as exc:  # the flight is over; say why the file is not there
            print(text)
            raise SystemExit(f"aquawam run: --json {args.json}: {exc} (the report is printed above)") from None
    try:
        print(text)
    except OSError:  # no terminal left (SIGHUP): the report is in --json, if one was asked for
        pass
    if lost is not None:
        raise SystemExit(f"aquawam run: the MAVLink link was lost ({lost}); the vehicle's own failsafe acts "
                         "(the report is above)")
    return 0 if done() else 1


class _StopSignals:
    """Within: SIGTERM and SIGHUP raise KeyboardInterrupt as Ctrl-C does, so a ``kill`` (or a closed
    terminal) takes that path: the bridge's close() leaves the vehicle neutral and gives its
    parameters back. One interrupt only: a second SIGINT, SIGTERM or SIGHUP, and every one after
    :meth:`closing`, is only recorded, so it cannot cut the close short. ``caught``: the signals'
    names. Outside the main thread (no handlers can be set there) it does nothing; the previous
    handlers come back on exit."""

    NAMES = ("SIGINT", "SIGTERM", "SIGHUP")

    def __init__(self) -> None:
        self.caught: list[str] = []
        self._raising = True
        self._previous: dict = {}

    def __enter__(self) -> "_StopSignals":
        if threading.current_thread() is threading.main_thread():
            for name in self.NAMES:
                if hasattr(signal, name):
                    num = getattr(signal, name)
                    self._previous[num] = signal.signal(num, self._handle)
        return self

    def _handle(self, signum, _frame) -> None:
        self.caught.append(signal.Signals(signum).name)
        if self._raising:
            self._raising = False
            raise KeyboardInterrupt

    def closing(self) -> None:
        """From now on signals are only recorded."""
        self._raising = False

    def __exit__(self, *_exc) -> None:
        for num, handler in self._previous.items():
            signal.signal(num, handler)


def _host_port(text: str) -> tuple[str, int]:
    try:
        return host_port(text, "--dvl")
    except ValueError as exc:
        raise SystemExit(f"{exc} (or 'none')") from None
