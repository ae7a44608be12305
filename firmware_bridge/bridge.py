"""The companion-side loop: telemetry + DVL → a typed vehicle state; plans → commands at 10 Hz.

A decision source (the runtime, or :mod:`firmware_bridge.simple_pilot`) is any callable
``source(inp: DecisionInput) -> Plan | None`` (the state now and the 10 Hz history); it runs on
its own thread, asked every K = 5 ticks (0.5 s), so a planner that stalls never stalls the
command stream. A source may also have ``observe_tick(state) -> TickNote``, called on the command
loop every tick (it must be cheap: a task program's bookkeeping, no inference): it sees every
10 Hz state, and ``TickNote(replan=True)`` asks for a decision at this tick (a new goal), after
which the K-tick cadence restarts. A source with ``ahead(context, command)`` has it called on its
decision thread after the tick before a scheduled decision, with that tick's context and the
command just sent (the next decision's last history row is then known; the runtime computes its
disturbance token there, off the decision's clock). Timing contract:

- each tick (``period_s``, 10 Hz) sends the next command of the current plan; a plan is taken
  only if it arrives within ``decision_wait_s`` of being asked for, otherwise it is dropped as
  stale (counted in ``late_plans``) and never published;
- a plan's K commands are sent once each; when they run out before the next plan (late,
  dropped, the source busy), the plan's continuation ``then`` goes on, if it has one (the
  runtime's missed-deadline rule: the steps it imagined after those K, coast-safe, the gripper
  target held, never refreshing the failsafe's clock); after that, or without one, neutral is
  sent (the last command is never held);
- :class:`~firmware_bridge.failsafe.CompanionFailsafe` decides every tick: no fresh plan for 1 s
  → neutral; a further 1 s → nothing, so ArduSub's own pilot-input failsafe acts; non-neutral
  only when armed in an allowed mode; the companion HEARTBEAT at 2 Hz in every state;
- failsafe transitions, the source's DEGRADED flag and its events, and the DVL client's drops and
  reconnections go out as STATUSTEXT; while the DVL is not connected its velocity is invalid;
- ``thrusters`` mode borrows SERVO1..8_FUNCTION (RCIN passthrough); :meth:`Bridge.close` (also
  ``with Bridge(...)``) leaves the thrusters neutral and gives the values read at prepare() back,
  within ``restore_timeout_s``, listing any it could not in ``params_not_restored``.
Neutral is thrusters only: the arm's aux outputs hold their last targets (the gripper does not
open on a failsafe). No sim, MuJoCo or torch here.
"""

from __future__ import annotations

import inspect
import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field, replace
from typing import Any, Callable, Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from aquawam_edge.layout import COMMAND_DIM, HISTORY, JOINT_TARGETS, K, N_THRUSTERS, THRUSTERS, VEHICLE, neutral_command
from firmware_bridge import arm_wire
from firmware_bridge import telemetry as T
from firmware_bridge.commands import (
    CommandConfig,
    CommandEncoder,
    CommandMode,
    motor_params,
    thruster_passthrough_params,
)
from firmware_bridge.errors import LinkTimeoutError, ProtocolError
from firmware_bridge.failsafe import Action, CompanionFailsafe, FailsafeConfig, FailsafeState, commands_ok
from firmware_bridge.link import Link
from firmware_bridge.params import BorrowedParams, read_param, set_param

log = logging.getLogger(__name__)
_NAN3 = (math.nan,) * 3
_NAN5 = (math.nan,) * 5
#: Telemetry a source that flies the arm asks for on top of BridgeConfig's defaults: the joint
#: encoders and the wrist camera's object pose (firmware_bridge.arm_wire), 10 samples/s each.
ARM_TELEMETRY_RATES_HZ: tuple[tuple[int, float], ...] = ((arm_wire.JOINT_STREAM_ID, 10.0),
                                                        (arm_wire.OBJECT_STREAM_ID, 10.0))


@dataclass(frozen=True)
class VehicleState:
    """What the companion knows at ``t_s`` (bridge clock). SI units, body FRD, world NED; a value
    older than the bridge's ``max_age_s`` (the DVL's: ``dvl_max_age_s``), or not measured (no DVL
    lock), is NaN."""

    t_s: float
    armed: bool
    mode: str
    vehicle_age_s: float  #: since ArduSub's last HEARTBEAT (inf: never)
    attitude_rad: tuple[float, float, float]  #: roll, pitch, yaw
    angular_rate_rad_s: tuple[float, float, float]
    accel_body_m_s2: tuple[float, float, float]  #: specific force, ≈ (0, 0, −9.81) at rest
    depth_m: float
    altitude_m: float
    velocity_body_m_s: tuple[float, float, float]  #: DVL (or LOCAL_POSITION_NED rotated, no DVL client)
    dvl_valid: bool
    position_ned_m: tuple[float, float, float]  #: ArduSub's LOCAL_POSITION_NED
    velocity_ned_m_s: tuple[float, float, float]
    last_command: np.ndarray = field(repr=False, default_factory=neutral_command)  #: (13,) last sent
    joint_position: tuple[float, ...] = _NAN5  #: encoders, layout units (NaN: no fresh sample)
    joint_velocity: tuple[float, ...] = _NAN5
    object_position_gripper_m: tuple[float, float, float] = _NAN3  #: NaN: no object seen
    object_rotvec_gripper_rad: tuple[float, float, float] = _NAN3
    box_position_gripper_m: tuple[float, float, float] = _NAN3  #: NaN: no destination box seen

    def arm_vector(self) -> np.ndarray:
        """The 16-dim arm and object block (aquawam_edge.layout.FULL order from joint_pos), NaN
        where unknown."""
        return np.array(self.joint_position + self.joint_velocity + self.object_position_gripper_m
                        + self.object_rotvec_gripper_rad, np.float32)

    def vehicle_vector(self) -> np.ndarray:
        """The 19-dim vehicle state (aquawam_edge.layout.VEHICLE order), NaN where unknown."""
        s = np.full(VEHICLE.dim, np.nan, np.float32)
        s[VEHICLE.velocity], s[VEHICLE.angular_rate] = self.velocity_body_m_s, self.angular_rate_rad_s
        s[VEHICLE.accel], s[VEHICLE.depth], s[VEHICLE.altitude] = self.accel_body_m_s2, self.depth_m, self.altitude_m
        s[VEHICLE.thrusters] = self.last_command[THRUSTERS]
        return s


HISTORY_ROW = VEHICLE.dim + COMMAND_DIM  #: 19 state + 13 command


@dataclass(frozen=True)
class DecisionInput:
    """What a decision reads: ``state`` now, and ``history`` (HISTORY, 32) float32 rows at 10 Hz,
    oldest first: (``VehicleState.vehicle_vector()``, the command sent), the last row being now
    with the command being applied; before 16 ticks have passed the first row is repeated."""

    state: VehicleState
    history: np.ndarray
    context: Any = None  #: what the source's observe_tick returned in TickNote.context at this tick
    #: time.perf_counter when the bridge asked: its wait for the plan (decision_wait_s) counts from here
    requested_s: float = field(default_factory=time.perf_counter)


@dataclass(frozen=True)
class TickNote:
    """A source's ``observe_tick`` answer: ``replan`` asks for a decision at this tick; ``context``
    is handed back in the DecisionInput of a decision asked at this tick."""

    replan: bool = False
    context: Any = None


@dataclass(frozen=True)
class Plan:
    """One decision: ``commands`` (n ≤ K, 13), one per tick from the tick it is taken in.
    ``fresh`` False: a continuation of an older plan (the runtime's missed-deadline rule), which
    does not reset the failsafe's 1 s clock; ``degraded``: the source's DEGRADED state.
    ``then`` (m, 13), optional: the steps after ``commands`` that the plan was made with (the
    runtime's imagined horizon), sent only if no plan comes in time to replace this one, with the
    gripper target of its last command and without refreshing the failsafe's clock."""

    commands: np.ndarray
    fresh: bool = True
    degraded: bool = False
    events: tuple[str, ...] = ()
    then: np.ndarray | None = None


class DecisionSource(Protocol):
    def __call__(self, inp: DecisionInput) -> Plan | None: ...


def _takes_an_argument(fn) -> bool:
    try:
        return bool(inspect.signature(fn).parameters)
    except (TypeError, ValueError):  # no signature to read (a builtin): call it as documented
        return True


class DecisionWorker:
    """Runs the decision source on its own thread, one request at a time. A source with an
    ``idle(pending)`` method has it called after each plan is handed over (work for the next
    decision that needs no input); ``pending()`` says whether a request has come meanwhile, so the
    source can stop and leave the rest to the decision. The request is taken when idle returns.
    A source with a ``dropped()`` method has it called, before ``idle``, for a plan that came after
    the bridge stopped waiting for it: the bridge never reads it, so the vehicle does not fly it.
    A source with an ``ahead(context, command)`` method has it called for each :meth:`ahead` offer
    (the tick before a decision), on this thread, when no request waits; a newer offer replaces
    one not yet taken, and a request is always taken first."""

    def __init__(self, source: DecisionSource) -> None:
        self._source = source
        self._cv = threading.Condition()
        self._pending: DecisionInput | None = None
        self._busy = False
        self._seq = 0
        self._result: tuple[int, Plan | None] | None = None
        self._ahead: tuple[Any, np.ndarray] | None = None  # the offer ahead() left, not yet taken
        self._abandoned = 0  # the last request whose wait ended unanswered
        self._stop = False
        self.errors = 0  # decisions that raised
        self.idle_errors = 0  # idle(), dropped() and ahead() calls that raised
        self.aheads = 0  # ahead() calls made
        self.dropped = 0  # plans that came after their wait ended
        self.last_error = ""
        # An idle() without a parameter (this worker's earlier protocol) is called without pending.
        idle = getattr(source, "idle", None)
        self._idle_args = (self.pending,) if idle is not None and _takes_an_argument(idle) else ()
        self._thread = threading.Thread(target=self._loop, name="decision-source", daemon=True)
        self._thread.start()

    def request(self, inp: DecisionInput) -> int | None:
        """Ask for a plan; None when the source is still busy with an earlier request."""
        with self._cv:
            if self._busy or self._pending is not None:
                return None
            self._seq += 1
            self._pending = inp
            self._cv.notify_all()
            return self._seq

    @property
    def source(self) -> DecisionSource:
        return self._source

    def ahead(self, context: Any, command: np.ndarray) -> bool:
        """Offer the source's ``ahead(context, command)`` work (the tick before a decision); False,
        and nothing offered, when the source has no such method."""
        if getattr(self._source, "ahead", None) is None:
            return False
        with self._cv:
            self._ahead = (context, command)
            self._cv.notify_all()
        return True

    def pending(self) -> bool:
        """A request waits to be taken, or the worker is closing: what the source's idle asks."""
        return self._pending is not None or self._stop

    def wait(self, seq: int, timeout_s: float) -> tuple[bool, Plan | None]:
        """(answered in time, plan) for request ``seq``."""
        with self._cv:
            ok = self._cv.wait_for(lambda: self._result is not None and self._result[0] == seq, timeout_s)
            if not ok:  # under the lock: the worker posts this seq's plan after this, so sees it dropped
                self._abandoned = seq
                return False, None
            plan = self._result[1]  # type: ignore[index]
            self._result = None
            return True, plan

    def _loop(self) -> None:
        while True:
            with self._cv:
                self._cv.wait_for(lambda: self._pending is not None or self._ahead is not None or self._stop)
                if self._stop:
                    return
                if self._pending is None:  # only an offer: the request, when it comes, waits for it alone
                    offer, self._ahead = self._ahead, None
                    inp = None
                else:
                    inp, self._pending, seq, self._busy = self._pending, None, self._seq, True
            if inp is None:
                self.aheads += 1
                self._after("ahead", offer)
                continue
            try:
                plan = self._source(inp)
            except Exception as exc:  # noqa: BLE001 — a failing source means "no plan", never a dead loop
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
                plan = None
            with self._cv:
                self._busy = False
                self._result = (seq, plan)
                late = seq == self._abandoned
                self._cv.notify_all()
            if late:
                self.dropped += 1
                self._after("dropped", ())
            self._after("idle", self._idle_args)

    def _after(self, name: str, args: tuple) -> None:
        """The source's ``dropped`` or ``idle``, where it has one; a failure is counted, the loop goes on."""
        hook = getattr(self._source, name, None)
        if hook is not None:
            try:
                hook(*args)
            except Exception as exc:  # noqa: BLE001 — as a failing decision: counted, the loop goes on
                self.idle_errors += 1
                self.last_error = f"{name}: {type(exc).__name__}: {exc}"

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()


@dataclass(frozen=True)
class BridgeConfig:
    """``telemetry_rates_hz``: (MAVLink message id, Hz) requested at :meth:`Bridge.prepare`, and
    ``imu_message`` (RAW_IMU: the first IMU, on every ArduPilot board; SCALED_IMU2: a second one) at
    ``imu_rate_hz`` unless that list names it; the IMU readings come from that message alone;
    ``restore_timeout_s``: the most :meth:`Bridge.close` waits to give borrowed parameters back."""

    period_s: float = 0.1
    steps_per_plan: int = K
    decision_wait_s: float = 0.05
    max_age_s: float = 0.5
    #: an A50 reports at 2–15 Hz, slower the higher it is: at 2 Hz a reading is up to 0.5 s old
    #: before the next, so the DVL's own window is 1.5 of its slowest periods, not max_age_s
    dvl_max_age_s: float = 0.75
    joint_resend_s: float = 1.0
    command: CommandConfig = CommandConfig()
    failsafe: FailsafeConfig = FailsafeConfig()
    telemetry_rates_hz: tuple[tuple[int, float], ...] = (
        (mavlink2.MAVLINK_MSG_ID_ATTITUDE, 10.0),
        (mavlink2.MAVLINK_MSG_ID_SCALED_PRESSURE2, 10.0), (mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 10.0),
        (mavlink2.MAVLINK_MSG_ID_DISTANCE_SENSOR, 5.0),
    )
    imu_message: str = "RAW_IMU"
    imu_rate_hz: float = 10.0
    depth: T.DepthCalibration = T.DepthCalibration()  #: surface pressure and water density (SCALED_PRESSURE2)
    log_len: int = 20_000
    restore_timeout_s: float = 3.0

    def __post_init__(self) -> None:
        if self.imu_message not in T.IMU_MESSAGES:
            raise ValueError(f"imu_message must be one of {T.IMU_MESSAGES}, found {self.imu_message!r}")
        if not self.imu_rate_hz > 0:
            raise ValueError(f"imu_rate_hz must be > 0, found {self.imu_rate_hz}")
        if not 0 < self.decision_wait_s < self.period_s:
            raise ValueError(f"decision_wait_s must be in (0, period_s = {self.period_s}), "
                             f"found {self.decision_wait_s}")
        if not self.dvl_max_age_s > 0:
            raise ValueError(f"dvl_max_age_s must be > 0, found {self.dvl_max_age_s}")
        if self.steps_per_plan < 1 or self.max_age_s <= 0:
            raise ValueError(f"steps_per_plan ≥ 1 and max_age_s > 0, found {self.steps_per_plan}, {self.max_age_s}")
        if not self.restore_timeout_s > 0:
            raise ValueError(f"restore_timeout_s must be > 0, found {self.restore_timeout_s}")


@dataclass(frozen=True)
class SentRecord:
    """One tick: bridge-clock time, time.monotonic just before the command was encoded and sent
    (the decision out, for command-to-thruster latency), what was sent."""

    t_s: float
    out_mono_s: float
    action: Action
    state: FailsafeState
    command: np.ndarray | None  # (13,) as applied (NEUTRAL: thrusters 0, joints held); None: NOTHING


class Bridge:
    """Owns the link loop. ``tick()`` is one 10 Hz cycle; ``run()`` paces it in real time."""

    def __init__(self, link: Link, source: DecisionSource, config: BridgeConfig = BridgeConfig(),
                 dvl: T.DvlClient | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.link, self.config, self.dvl, self._clock = link, config, dvl, clock
        self.store = T.TelemetryStore(clock, link.config.target_system, config.imu_message, config.depth)
        link.listeners.append(self.store.ingest)
        self.encoder = CommandEncoder(config.command)
        self.failsafe = CompanionFailsafe(config.failsafe, clock)
        self.worker = DecisionWorker(source)
        self._observe_tick: Callable[[VehicleState], TickNote | None] | None = getattr(source, "observe_tick", None)
        self._until_decision = 0  # ticks until the next scheduled decision
        self._neutral = neutral_command()
        self._last_cmd = self._neutral.copy()
        self._plan: Plan | None = None
        self._plan_commands = np.zeros((0, COMMAND_DIM), np.float32)
        self._then = np.zeros((0, COMMAND_DIM), np.float32)  # the plan's continuation (Plan.then)
        self._plan_step = 0
        self._plan_id = 0
        self._exhausted = True
        self._ticks = 0
        self._hb_t = -math.inf
        self._joints_sent: np.ndarray | None = None
        self._joints_t = -math.inf
        self._events_seen = 0
        self._dvl_events_seen = 0
        self._degraded = False
        self.late_plans = 0  #: answers that missed decision_wait_s (dropped, never published)
        self.continued = 0  #: ticks that offered a plan's continuation (Plan.then): its successor was not there
        self.busy_skips = 0  #: decision ticks where the source was still busy
        self.bad_plans = 0  #: plans refused: not a Plan, wrong shape, non-finite or out-of-range commands
        self.replans = 0  #: decisions asked out of schedule by the source's observe_tick
        self.observe_errors = 0  #: observe_tick calls that raised (the tick went on without them)
        self.received = 0  #: MAVLink messages in (good) + rejected frames, for lock-step sync
        self.dvl_readings = 0
        self.log: deque[SentRecord] = deque(maxlen=config.log_len)
        self._history: deque[np.ndarray] = deque(maxlen=HISTORY)
        self.tick_starts: deque[float] = deque(maxlen=config.log_len)
        self._borrowed = BorrowedParams(link, self.encoder)
        self._routed = False  # prepare() began routing the thrusters: close() owes neutral and the params
        self._closed = False

    # --- set-up (only what is asked) ------------------------------------------------------------
    def prepare(self, arm: bool = False, mode: str | None = None) -> Any:
        """Wait for ArduSub, request the telemetry rates, route thrusters (``thrusters`` mode:
        each SERVOn_FUNCTION read, then set to RCINn; :meth:`close` gives the read values back),
        then set ``mode`` and arm only if asked. Returns the vehicle's HEARTBEAT."""
        hb = self.link.wait_heartbeat()
        rates = dict(self.config.telemetry_rates_hz)
        rates.setdefault(getattr(mavlink2, f"MAVLINK_MSG_ID_{self.config.imu_message}"), self.config.imu_rate_hz)
        for msg_id, rate in rates.items():
            self.link.request_message_interval(msg_id, rate)
        if self.config.command.mode is CommandMode.THRUSTERS:
            self._read_motor_directions()  # before routing: a direction that cannot be read stops here
            self._routed = True
            stock = dict(motor_params())
            unread = len(self._borrowed.unread)
            for name, value in thruster_passthrough_params():
                self._borrowed.borrow(name, value, stock[name])
            for name in self._borrowed.unread[unread:]:
                self._text(f"{name} unread, restores stock", mavlink2.MAV_SEVERITY_WARNING)
        if mode is not None:
            self.link.set_mode(mode)
        if arm:
            self.link.arm()
            # the ACK is ArduSub's word that it armed: no need to wait up to 1 s for its HEARTBEAT
            latest = self.store.latest(T.VehicleStatusReading)
            self.failsafe.vehicle(True, mode or (latest.mode if latest else ""))
            if latest is not None:  # heartbeats from before the ACK would say "disarmed" for up to 1 s
                self._hb_t = latest.t_s
        return hb

    def _read_motor_directions(self) -> None:
        """MOT_1..8_DIRECTION from the vehicle into the encoder: ArduSub's mixer multiplies each motor
        by it, RCINn passthrough does not, so the ``thrusters`` mode applies it itself. A direction
        that cannot be read, or is neither +1 nor -1, stops prepare() (a guess could drive a reversed
        thruster backwards)."""
        dirs = []
        for n in range(1, N_THRUSTERS + 1):
            name = f"MOT_{n}_DIRECTION"
            try:
                value = read_param(self.link, self.encoder, name)
            except LinkTimeoutError as exc:
                raise LinkTimeoutError(f"{name} (the thrusters mode applies each motor's direction itself)",
                                       "Bridge.prepare", "no thruster was routed; check the link, or use the pilot mode"
                                       ) from exc
            if value not in (1.0, -1.0):
                raise ProtocolError(f"{name} = {value:g}, expected +1 or -1", "Bridge.prepare",
                                    "no thruster was routed")
            dirs.append(int(value))
        if tuple(dirs) != self.encoder.config.motor_directions:
            self.encoder = CommandEncoder(replace(self.encoder.config, motor_directions=tuple(dirs)))
            self._borrowed.encoder = self.encoder
            reversed_ = [n for n, d in enumerate(dirs, 1) if d < 0]
            log.info("motors %s reversed (MOT_n_DIRECTION = -1): applied to the passthrough outputs", reversed_)

    def set_param(self, name: str, value: float) -> Any:
        """PARAM_SET and wait for the PARAM_VALUE that echoes it (not given back at close)."""
        return set_param(self.link, self.encoder, name, value)

    @property
    def params_unread(self) -> tuple[str, ...]:
        """Borrowed parameters whose present value could not be read: close() gives the stock value."""
        return tuple(self._borrowed.unread)

    @property
    def params_not_restored(self) -> tuple[str, ...]:
        """Borrowed parameters close() could not give back (no echo with the saved value in time)."""
        return self._borrowed.not_restored

    # --- the state -------------------------------------------------------------------------------
    def receive(self) -> None:
        """Read whatever arrived on the link and the DVL socket (never blocks)."""
        rejected0 = self.link.stats.rejected
        self.received += len(self.link.poll(0.0)) + self.link.stats.rejected - rejected0
        if self.dvl is not None and not self.dvl.closed:
            for r in self.dvl.poll():  # also drives its reconnection; never blocks
                self.store.put(r)
                self.dvl_readings += 1

    def state(self) -> VehicleState:
        s, age = self.store, self.config.max_age_s
        att = s.fresh(T.AttitudeReading, age)
        imu = s.fresh(T.ImuReading, age)
        depth = s.fresh(T.DepthReading, age)
        pos = s.fresh(T.LocalPositionReading, age)
        dvl = s.fresh(T.DvlVelocityReading, self.config.dvl_max_age_s)
        if self.dvl is not None and (dvl is None or dvl.t_s < self.dvl.connected_since_s):
            dvl = None  # not connected, or a reading from before the DVL came back: invalid
        joints = s.fresh(arm_wire.JointStateReading, age)
        obj = s.fresh(arm_wire.ObjectPoseReading, age)
        seen = obj is not None and obj.visible
        box = s.fresh(arm_wire.BoxPositionReading, age)
        hb = s.latest(T.VehicleStatusReading)
        altitude, velocity, valid = math.nan, _NAN3, False
        if dvl is not None:
            valid = dvl.valid
            if valid:
                altitude, velocity = dvl.altitude_m, dvl.velocity_body_m_s
        elif self.dvl is None and pos is not None and att is not None:  # no DVL client: from the EKF
            velocity = tuple(_ned_to_body(att, pos.velocity_ned_m_s))
        if dvl is None or not valid:
            rng = s.fresh(T.AltitudeReading, age)
            altitude = rng.altitude_m if rng is not None and rng.valid else altitude
        return VehicleState(
            t_s=self._clock(),
            armed=bool(hb and hb.armed), mode=hb.mode if hb else "", vehicle_age_s=s.age_s(T.VehicleStatusReading),
            attitude_rad=(att.roll_rad, att.pitch_rad, att.yaw_rad) if att else _NAN3,
            angular_rate_rad_s=att.angular_rate_rad_s if att else (imu.angular_rate_rad_s if imu else _NAN3),
            accel_body_m_s2=imu.accel_body_m_s2 if imu else _NAN3,
            depth_m=depth.depth_m if depth else math.nan, altitude_m=altitude,
            velocity_body_m_s=velocity, dvl_valid=valid,
            position_ned_m=pos.position_ned_m if pos else _NAN3,
            velocity_ned_m_s=pos.velocity_ned_m_s if pos else _NAN3,
            last_command=self._last_cmd.copy(),
            joint_position=joints.position if joints else _NAN5, joint_velocity=joints.velocity if joints else _NAN5,
            object_position_gripper_m=obj.position_gripper_m if seen else _NAN3,
            object_rotvec_gripper_rad=obj.rotvec_gripper_rad if seen else _NAN3,
            box_position_gripper_m=box.position_gripper_m if box is not None and box.visible else _NAN3,
        )

    # --- one tick ---------------------------------------------------------------------------------
    def tick(self) -> SentRecord:
        now = self._clock()
        self.tick_starts.append(time.monotonic())
        self.receive()
        hb = self.store.latest(T.VehicleStatusReading)
        if hb is not None and hb.t_s > self._hb_t:
            self._hb_t = hb.t_s
            self.failsafe.vehicle(hb.armed, hb.mode)
        state = self.state()
        self._history.append(np.concatenate([state.vehicle_vector(), self._last_cmd]).astype(np.float32))
        note = self._observe(state)
        replan = note is not None and note.replan and self._until_decision > 0
        if self._until_decision <= 0 or replan:
            self.replans += int(replan)
            self._decide(state, None if note is None else note.context)
            self._until_decision = self.config.steps_per_plan
        self._until_decision -= 1
        self._ticks += 1
        self._offer_step()
        d = self.failsafe.decide()
        out = time.monotonic()
        if d.action is Action.SEND:
            for m in self.encoder.encode(d.command):
                self.link.send(m)
            self._send_joints(d.command, now)
            self._last_cmd = d.command.copy()
        elif d.action is Action.NEUTRAL:
            self._send_neutral()
        if self._until_decision == 0 and note is not None and note.context is not None:
            # the next tick decides: its history's last row is this tick's state with the command
            # the next state reports as sent (VehicleState.last_command), known now
            self.worker.ahead(note.context, self._last_cmd.copy())
        self._report()
        if self.failsafe.heartbeat_due():
            self.link.send_heartbeat()
            self.failsafe.heartbeat_sent()
        rec = SentRecord(now, out, d.action, d.state, None if d.action is Action.NOTHING else self._last_cmd.copy())
        self.log.append(rec)
        return rec

    def history(self) -> np.ndarray:
        """The (HISTORY, 32) rows of :class:`DecisionInput` (first row repeated until full)."""
        rows = list(self._history) or [np.concatenate([self.state().vehicle_vector(), self._last_cmd])]
        rows = [rows[0]] * (HISTORY - len(rows)) + rows
        return np.stack(rows).astype(np.float32)

    def _observe(self, state: VehicleState) -> TickNote | None:
        if self._observe_tick is None:
            return None
        try:
            return self._observe_tick(state)
        except Exception:  # noqa: BLE001 — a failing hook never stops the command stream
            self.observe_errors += 1
            return None

    def _decide(self, state: VehicleState, context: Any = None) -> None:
        seq = self.worker.request(DecisionInput(state, self.history(), context))
        if seq is None:
            self.busy_skips += 1
            return
        answered, plan = self.worker.wait(seq, self.config.decision_wait_s)
        if not answered:
            self.late_plans += 1
            # A late plan is dropped unread, so the source's own health is the only news of why:
            # a runtime whose every plan is late must still say DEGRADED (§11 item 4).
            health = getattr(self.worker.source, "degraded", None)
            if isinstance(health, bool):
                self._set_degraded(health)
            return
        if plan is None:  # no plan could be made (no attitude, a failing source): nothing to continue
            self._then = self._then[:0]
            return
        try:
            c = np.asarray(plan.commands, dtype=np.float32)
            fresh, degraded, events = bool(plan.fresh), bool(plan.degraded), tuple(str(e) for e in plan.events)
            then = np.zeros((0, COMMAND_DIM), np.float32) if plan.then is None else np.asarray(plan.then, np.float32)
        except (AttributeError, TypeError, ValueError, OverflowError):  # not a Plan, ragged, non-numeric
            # or too large for a float
            c = then = None
        n_max = self.config.steps_per_plan
        shaped = c is not None and c.ndim == 2 and c.shape[1] == COMMAND_DIM and 1 <= c.shape[0] <= n_max
        shaped = shaped and then.ndim == 2 and then.shape[1] == COMMAND_DIM
        if not (shaped and commands_ok(c) and commands_ok(then)):  # §11 item 8: a bad step rejects the plan whole
            self._reject_plan()
            return
        if fresh or self._plan_id == 0:
            self._plan_id += 1
        self._plan, self._plan_step, self._exhausted = plan, 0, False
        self._plan_commands = c
        self._then = then.copy()
        self._then[:, JOINT_TARGETS.start] = c[-1, JOINT_TARGETS.start]  # a continuation never moves the gripper
        self._set_degraded(degraded)
        for e in events:
            self._text(e, mavlink2.MAV_SEVERITY_NOTICE)

    def _set_degraded(self, degraded: bool) -> None:
        """The source's DEGRADED state; each change is sent once as STATUSTEXT."""
        if degraded != self._degraded:
            self._degraded = degraded
            self._text("DEGRADED: missed decision deadlines" if degraded else "recovered from DEGRADED",
                       mavlink2.MAV_SEVERITY_WARNING if degraded else mavlink2.MAV_SEVERITY_INFO)

    def _reject_plan(self) -> None:
        """A malformed plan: counted, and the plan in force stops with it (neutral thrusters until
        a newer plan; the failsafe's clock is not refreshed)."""
        self.bad_plans += 1
        if self._plan is not None:
            self.failsafe.reject(self._plan_id)
        self._plan = None
        self._then = self._then[:0]

    def _offer_step(self) -> None:
        if self._plan is None or self._exhausted:
            return
        n = len(self._plan_commands)
        if self._plan_step < n:
            self.failsafe.plan(self._plan_commands[self._plan_step], self._plan_id)
            self._plan_step += 1
        elif self._plan_step < n + len(self._then):  # its successor is not there: the continuation
            self.failsafe.plan(self._then[self._plan_step - n], self._plan_id)
            self._plan_step += 1
            self.continued += 1
        else:  # the plan ran out before the next one: neutral, never the last command again
            cmd = self._neutral.copy()
            last = self._then[-1] if len(self._then) and self._plan_step > n else self._plan_commands[-1]
            cmd[JOINT_TARGETS] = last[JOINT_TARGETS]
            self.failsafe.plan(cmd, self._plan_id)
            self._exhausted = True

    def _send_neutral(self) -> None:
        """Thrusters neutral; the joints hold their last targets."""
        for m in self.encoder.neutral():
            self.link.send(m)
        self._last_cmd = np.concatenate([self._neutral[THRUSTERS], self._last_cmd[JOINT_TARGETS]])

    def _send_joints(self, command: np.ndarray, now: float) -> None:
        j = command[JOINT_TARGETS]
        if self._joints_sent is None or np.any(np.abs(j - self._joints_sent) > 1e-4) \
                or now - self._joints_t >= self.config.joint_resend_s:
            for m in self.encoder.joint_commands(j):
                self.link.send(m)
            self._joints_sent, self._joints_t = j.copy(), now

    def _report(self) -> None:
        events = self.failsafe.events
        for t, old, new in events[self._events_seen:]:
            sev = mavlink2.MAV_SEVERITY_INFO if new in (FailsafeState.ACTIVE, FailsafeState.WAITING) \
                else mavlink2.MAV_SEVERITY_WARNING
            self._text(f"failsafe {old.value}->{new.value}", sev)
        self._events_seen = len(events)
        if self.dvl is not None and self.dvl.events_total > self._dvl_events_seen:
            new = min(self.dvl.events_total - self._dvl_events_seen, len(self.dvl.events))
            for e in list(self.dvl.events)[-new:]:
                self._text(e.text, mavlink2.MAV_SEVERITY_INFO if e.up else mavlink2.MAV_SEVERITY_WARNING)
            self._dvl_events_seen = self.dvl.events_total

    def _text(self, text: str, severity: int) -> None:
        self.link.send_statustext(f"AQW {text}", severity)

    # --- real time --------------------------------------------------------------------------------
    def run(self, duration_s: float = math.inf, should_stop: Callable[[], bool] = lambda: False) -> None:
        """Tick every ``period_s`` on time.monotonic until ``duration_s``, ``should_stop()``, or the
        link is lost for good (``Link.lost``: a stream's peer closed it; nothing can be sent any
        more, and the autopilot's own failsafe acts). A tick that starts more than a period late is
        not made up (the schedule restarts)."""
        start = next_t = time.monotonic()
        while not should_stop() and time.monotonic() - start < duration_s:
            if getattr(self.link, "lost", None) is not None:
                log.warning("the MAVLink link is lost (%s): the bridge stops", self.link.lost)
                return
            self.tick()
            next_t += self.config.period_s
            now = time.monotonic()
            if now > next_t + self.config.period_s:
                next_t = now
            elif next_t > now:
                time.sleep(next_t - now)

    def close(self) -> None:
        """Stop deciding; leave the thrusters neutral in every mode (in pilot mode the last override
        or MANUAL_CONTROL would otherwise stand until ArduSub's own timeout); if prepare() routed the
        thrusters, give the borrowed SERVOn_FUNCTIONs back (each confirmed by its echo, at most
        ``restore_timeout_s``; the rest in :attr:`params_not_restored`, never an exception); close
        the DVL and the link. A second call does nothing."""
        if self._closed:
            return
        self._closed = True
        self.worker.close()
        try:
            try:  # neutral first: once the mixer has the thrusters back, channels 1..8 are pilot input
                if self._routed or self.config.command.mode is CommandMode.PILOT:
                    self._send_neutral()
                else:  # thrusters mode never routed: the mixer has 1..8, so a pilot neutral (7, 8 untouched)
                    for m in CommandEncoder(replace(self.encoder.config, mode=CommandMode.PILOT)).neutral():
                        self.link.send(m)
            except Exception as exc:  # noqa: BLE001 — a dead link must not stop the give-back or the close
                log.warning("neutral at close failed: %s: %s", type(exc).__name__, exc)
            if self._routed:
                if self._borrowed.give_back(self.config.restore_timeout_s):
                    try:
                        self._text(f"not restored: {len(self.params_not_restored)} params", mavlink2.MAV_SEVERITY_WARNING)
                    except Exception:  # noqa: BLE001 — best effort on a link that already failed
                        pass
        finally:
            if self.dvl is not None:
                self.dvl.close()
            self.link.close()

    def __enter__(self) -> "Bridge":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _ned_to_body(att: T.AttitudeReading, v_ned: tuple[float, float, float]) -> np.ndarray:
    cr, sr = math.cos(att.roll_rad), math.sin(att.roll_rad)
    cp, sp = math.cos(att.pitch_rad), math.sin(att.pitch_rad)
    cy, sy = math.cos(att.yaw_rad), math.sin(att.yaw_rad)
    r = np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                  [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
                  [-sp, sr * cp, cr * cp]])
    return r.T @ np.asarray(v_ned, dtype=np.float64)
