"""One decision of AquaWAM (paper Algorithm 1, §3.2–§3.5): cruise in two rounds, pulses within reach,
blind flight on the estimator with trust, dead reckoning, braking and an attitude guard.

Written against small protocols so the onnxruntime networks (imagination.py) and test fakes both fit.
Bad input or output never reaches the thrusters: the plan is rejected, neutral emitted, the event
counted (DESIGN.md §11.8).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from .budgets import DecisionTimings
from .candidates import (CruiseCandidates, CruiseConfig, PulseCandidates, PulseConfig, heading_command,
                         levelling_command)
from .deadreckon import DeadReckoner, rotation_world_from_body
from .kinematics import track_static_object
from .layout import (COMMAND_DIM, COMMAND_HIGH, COMMAND_LOW, DT_S, FULL, GRIPPER_CLOSED_M, HISTORY, JOINT_TARGETS,
                     THRUSTERS, VEHICLE, H, K, neutral_command)
from .mixer import mix
from .scores import J, J_pulse, PulseScoreConfig, ScoreConfig, pulse_target_body
from .trust import Trust, TrustConfig
from .validation import InputBounds, InputCheck, OutputCheck, load_observation

S_FULL, S_VEH = FULL.dim, VEHICLE.dim


def _vehicle_rows(full_rows: np.ndarray, out: np.ndarray) -> np.ndarray:
    """The vehicle predictor's rows (n, 19 + 13) of full rows (n, 35 + 13), written into ``out``."""
    out[:, :S_VEH] = full_rows[:, :S_VEH]
    out[:, S_VEH:] = full_rows[:, S_FULL:]
    return out


class Predictor(Protocol):
    """imagine (Eq. 2 chained four times): state (S,), history (16, S+13), actions (B, H, 13) → (B, H, S)."""

    state_dim: int

    def imagine(self, state: np.ndarray, history: np.ndarray, actions: np.ndarray) -> np.ndarray: ...


class Estimator(Protocol):
    """estimate (Eq. 5): history (16, 32), velocity channels masked inside → (v̂ (3,), σ (3,))."""

    def estimate(self, history_vehicle: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class OutcomeModel(Protocol):
    """p(hold | ŝ): states (B, 35) → (B,)."""

    def p_hold(self, states: np.ndarray) -> np.ndarray: ...


@dataclass(frozen=True)
class PlannerConfig:
    """reach_radius_m: pulses within this gripper–object distance (10 cm); grasp_p: close the gripper
    when p(hold) ≥ 0.7; alpha_floor: the least fraction β of its departure from the last DVL decision
    a blind decision keeps, β = floor + (1 − floor) α_t; blind_speed_max_m_s: cap on ‖v_g‖ while blind
    toward a fixed goal (brake into the estimator's accurate range; not for a moving goal,
    Observation.goal_moving, nor with the current carried and blind_keep_pace); attitude_limit_rad: beyond it
    the attitude guard issues only levelling thrust; predicted_speed_limit_m_s: a predicted ‖v‖ above
    it rejects the plan; current_tau_s: the time over which the carried current is averaged (below);
    blind_keep_pace, blind_face_water_m_s: see below."""

    reach_radius_m: float = 0.10
    grasp_p: float = 0.7
    #: The closure window shared with the hand-tuned law (App. B): |Δx| < 3 cm, |Δy| < 0.7 cm,
    #: distance < 3.5 cm, object offset from the gripper point in the gripper frame.
    close_window_m: tuple[float, float, float] = (0.03, 0.007, 0.035)
    #: ...and at rest: the predicted speed at the closing step below this (the law closes at rest),
    #: with the jaws aligned: |heading error| below close_yaw_rad (the law's 0.2 rad) when known.
    close_rest_m_s: float = 0.01
    close_yaw_rad: float = 0.2
    #: ...and with the hull level: max(|roll|, |pitch|) now below close_tilt_rad. Jaws pressed onto an
    #: object tilt the hull (PulseConfig.press_tilt_rad), and a closure at a tilt may not hold
    #: (models/README "Training in bfloat16": a 28° closure the outcome head gave p 1.00).
    close_tilt_rad: float = 0.15
    #: The predicted offset at the closing step must lie within this fraction of the window (room for
    #: the predictor's own millimetres), and the measured offset now within the whole window.
    close_margin: float = 0.75
    alpha_floor: float = 0.25
    blind_speed_max_m_s: float = 0.15
    attitude_limit_rad: float = 0.35
    predicted_speed_limit_m_s: float = 3.0
    #: The current carried (an estimator whose velocity is through the water, bundle.velocity_frame):
    #: while the DVL has bottom lock, each decision's R (v_DVL − v̂) is a sample of the water's
    #: velocity in the world frame; their mean (every sample alike at first, then forgetting over
    #: this many seconds, as the current wanders) is added back, rotated into the body, to every blind
    #: estimate. A steady current moves hull and water together, so no masked history can show it.
    current_tau_s: float = 30.0
    #: ...its samples begin this long after the planner's first decision: before, the history holds
    #: rows from before the start (a hull at rest, which in moving water it is not), and the estimate
    #: on them says nothing of the water (goto charge station #0: the first three samples 0–6 cm/s
    #: of a 12 cm/s current, the later ones 11–13).
    current_settle_s: float = 2.0
    #: With a current carried (a sample or more), blind toward a fixed goal: the carried current R (v_DVL − v̂) holds
    #: the estimator's bias in the regime it was measured in, and a hull that keeps that regime has
    #: the bias cancelled. So the hull keeps the task's pace instead of braking into
    #: blind_speed_max_m_s (at another speed the bias differs from the one carried; False brakes as
    #: an over-ground estimator's hull always does)...
    blind_keep_pace: bool = True
    #: ...and where the goal names no heading, the cruise turns the hull toward its velocity through
    #: the water, v_g − R^T ĉ (when that is faster than this, m/s; 0 turns the rule off), to fly on
    #: the surge axis as it did while the current was measured: sideways through the water the
    #: estimate is worst (it reads a lateral 0.1 m/s and more about a fifth short). Holding station
    #: (v_g → 0) it faces upstream, −ĉ, as a pilot holds an ROV in a current.
    blind_face_water_m_s: float = 0.03
    #: The gripper point (TCP) in the body frame with the arm in its ready pose, m: the lever arm
    #: of the hull's rotation in :func:`kinematics.track_static_object` (the simulator's vehicle:
    #: tests/test_runtime_reach.py checks it against the MJCF).
    gripper_in_body_m: tuple[float, float, float] = (0.364, 0.0, 0.362)
    #: Within reach, the object's imagined pose comes from the hull's imagined motion (a resting
    #: object does not move in the world), not from the network's object channels.
    object_from_kinematics: bool = True
    score: ScoreConfig = field(default_factory=ScoreConfig)
    pulse_score: PulseScoreConfig = field(default_factory=PulseScoreConfig)
    cruise: CruiseConfig = field(default_factory=CruiseConfig)
    pulse: PulseConfig = field(default_factory=PulseConfig)
    trust: TrustConfig = field(default_factory=TrustConfig)
    bounds: InputBounds = field(default_factory=InputBounds)

    def __post_init__(self) -> None:
        if not 0 < self.reach_radius_m or not 0 < self.grasp_p <= 1 or not 0 <= self.alpha_floor <= 1 \
                or self.blind_speed_max_m_s <= 0 or self.attitude_limit_rad <= 0 or not self.current_tau_s > 0 \
                or not self.current_settle_s >= 0 or not self.blind_face_water_m_s >= 0 \
                or not self.close_tilt_rad > 0:
            raise ValueError(f"invalid planner settings: {self}")


@dataclass(frozen=True)
class Observation:
    """What one decision reads. state (35,): the full state (object block NaN when not seen, velocity
    and altitude NaN allowed when the DVL is lost); history (16, 48): past (state, command) rows, the
    last command is the present one; attitude_rad (3,): roll, pitch, yaw from the IMU;
    goal_velocity_body_m_s (3,): v_g; waypoint_ned_m (3,) or None: when given, v_g points at it from the
    dead-reckoned pose; dt_s: time since the previous decision (dead reckoning, and how far the
    last DVL plan has run: a decision made early, on a goal change, is fewer than K steps on); goal_yaw_error_rad: see below."""

    state: np.ndarray
    history: np.ndarray
    attitude_rad: np.ndarray
    goal_velocity_body_m_s: np.ndarray
    dvl_valid: bool = True
    object_visible: bool = False
    goal_changed: bool = False
    waypoint_ned_m: np.ndarray | None = None
    dt_s: float = K * DT_S
    #: The heading error to the sub-goal's heading (rad, + turns to starboard), None when the
    #: sub-goal names none: the cruise then turns toward v_g and J's spin term is the paper's (blind,
    #: toward a fixed goal, toward the velocity through the water: PlannerConfig.blind_face_water_m_s).
    goal_yaw_error_rad: float | None = None
    #: The goal moves (a vessel to follow): blind, the hull keeps its pace instead of braking into
    #: the estimator's accurate speed range, which §3.5 prescribes toward a fixed goal (where no
    #: current is carried: PlannerConfig.blind_keep_pace); the trust bound still applies.
    goal_moving: bool = False


@dataclass
class Decision:
    """future (H, S): the chosen candidate's ŝ*; commands (K, 13): a*_{t:t+K}; plan (H, 13): the whole
    chosen sequence; mode "cruise", "pulse" or "rejected"; alpha: trust α_t (1 with the DVL);
    p_hold: the outcome head's highest p over the executed steps (NaN if not asked: the
    gripper rule asks it only when an executed step is in the closure window, at rest and aligned); reason: why a
    plan was rejected; started_s: time.monotonic at the start (for budgets.PlanPublisher);
    adjusted: "trust" or "attitude" when the trust bound or the attitude guard changed the chosen
    commands after imagination (the future is then the unadjusted candidate's)."""

    future: np.ndarray
    commands: np.ndarray
    plan: np.ndarray
    timings: DecisionTimings
    mode: str
    blind: bool = False
    alpha: float = 1.0
    p_hold: float = float("nan")
    close_gripper: bool = False
    reason: str = ""
    started_s: float = 0.0
    adjusted: str = ""


class Planner:
    """Algorithm 1 over two predictors (vehicle S = 19, full S = 35), an estimator and an outcome head."""

    def __init__(self, vehicle: Predictor, full: Predictor, library: np.ndarray,
                 estimator: Estimator | None = None, outcome: OutcomeModel | None = None,
                 config: PlannerConfig = PlannerConfig()) -> None:
        if vehicle.state_dim != S_VEH or full.state_dim != S_FULL:
            raise ValueError(f"predictors must have S = {S_VEH} and {S_FULL}, got {vehicle.state_dim}, {full.state_dim}")
        self.config = c = config
        self.vehicle, self.full, self.estimator, self.outcome = vehicle, full, estimator, outcome
        self.cruise = CruiseCandidates(library, c.cruise)
        self.pulses = PulseCandidates(c.pulse)
        self.trust = Trust(c.trust)
        self.dr = DeadReckoner()
        self.check = InputCheck(c.bounds)
        self._output_ok = OutputCheck(self.check, c.predicted_speed_limit_m_s)
        self.events = dict.fromkeys(("decisions", "rejected_input", "rejected_output", "rejected_estimate",
                                     "attitude_guard", "blind_decisions", "grasp_closures"), 0)
        self._state = np.zeros(S_FULL, np.float32)
        self._history = np.zeros((HISTORY, S_FULL + COMMAND_DIM), np.float32)
        self._hist_veh = np.zeros((HISTORY, S_VEH + COMMAND_DIM), np.float32)
        self._next_full = np.zeros_like(self._history)  # prepare_next's rows, as each predictor takes them
        self._next_veh = np.zeros_like(self._hist_veh)
        self._scores = np.zeros(2 * c.cruise.n_candidates, np.float32)
        self._pulse_scores = np.zeros(c.pulse.max_candidates, np.float32)
        self.trim_body = np.zeros(3)  # the station-keeping trim within reach (candidates.PulseConfig)
        self._trim_ready = False  # trim_body searched for the next pulse decision
        self._trim_next: tuple | None = None  # the last pulse decision's inputs to the next trim search
        self._rest = np.zeros(S_FULL, np.float32)
        self._future = np.zeros((H, S_FULL), np.float32)
        self._plan = np.zeros((H, COMMAND_DIM), np.float32)
        self._neutral = neutral_command()
        self._r_bg = c.pulse_score.r_bg
        self._lever = np.asarray(c.gripper_in_body_m, np.float64)
        self._dvl_plan = np.tile(self._neutral, (H, 1))  # the last plan made with the DVL
        self._dvl_age = H
        self._dvl_before: tuple[np.ndarray, int] | None = None  # the reference the last decision replaced
        self._dr_dt = 0.0  # seconds since the dead reckoning last stepped (decide())
        self._steps_h = np.arange(H)
        self._v_dvl = np.zeros(3)
        self._was_blind = False
        # The current carried (PlannerConfig.current_tau_s): its world-frame mean, how many samples
        # it holds, and the sample the last DVL decision left (its estimator input, v_DVL, R, dt;
        # pending while _current_next), taken by prepare() or else by the next decision.
        self._carry = bool(getattr(estimator, "through_water", False))
        self.current_world_m_s = np.zeros(3)
        self.current_samples = 0
        self._run_s = -1.0  # seconds since the first decision (-1: none yet)
        self._current_next = False
        self._current_h = np.zeros((HISTORY, S_VEH + COMMAND_DIM), np.float32)
        self._current_v = np.zeros(3)
        self._current_r = np.eye(3)
        self._r_wb = np.eye(3)  # R(roll, pitch, yaw) of the decision under way (decide())
        self._current_dt = 0.0
        self._object_ned: np.ndarray | None = None
        self._p_last, self._close_last = float("nan"), False
        self._bad_output = ""
        self._imagined: tuple | None = None  # (predictor, the history it imagined with): prepare()'s

    # -- the decision ------------------------------------------------------------------------
    def decide(self, obs: Observation) -> Decision:
        """One decision (Algorithm 1); never raises on bad numbers, always returns finite commands."""
        started = time.monotonic()
        t0 = time.perf_counter()
        self.events["decisions"] += 1
        self._imagined = None
        self._bad_output = ""  # a network output that rejects this decision, when not the predictor's
        if self._trim_next is not None:  # the last pulse decision's trim search, if prepare() did not run it
            self._search_next_trim()
        if self._current_next:  # the last DVL decision's current sample, likewise
            self._sample_current()
        c = self.config
        dt = float(obs.dt_s) if np.isfinite(obs.dt_s) else K * DT_S
        dt = min(max(dt, 0.0), H * DT_S)  # a huge finite dt_s would overflow round(); H steps is the plan's end
        self._dvl_age = min(self._dvl_age + round(dt / DT_S), H)  # steps into the last DVL plan
        self._dvl_before = None
        # Time the dead reckoning owes: a rejected decision's interval too, integrated by the next
        # decision that knows a velocity (DeadReckoner.step clips it to its max_step_s).
        self._dr_dt += dt
        self._run_s = 0.0 if self._run_s < 0 else self._run_s + dt
        if not self._load(obs):
            return self._reject("rejected_input", "state or history non-finite or out of range", t0, started, 0.0,
                                not obs.dvl_valid)
        state, roll, pitch, yaw = self._state, float(obs.attitude_rad[0]), float(obs.attitude_rad[1]), float(obs.attitude_rad[2])
        self._r_wb = r_wb = rotation_world_from_body(roll, pitch, yaw)  # the decision's attitude, once
        blind = not obs.dvl_valid
        alpha, t_est = 1.0, 0.0
        if blind:
            te = time.perf_counter()
            ok = self._blind_estimate(obs, roll, pitch, yaw)
            t_est = (time.perf_counter() - te) * 1e3
            if not ok:
                return self._reject("rejected_estimate", "no estimator, or a non-finite estimate", t0, started, t_est, True)
            alpha = self.trust.goal_changed() if obs.goal_changed else self.trust.alpha
            self.events["blind_decisions"] += 1
        else:
            self._v_dvl[:] = state[FULL.velocity]
            if self._carry and self._run_s >= c.current_settle_s:
                self._current_h[:] = self._estimator_history()
                self._current_v[:] = self._v_dvl
                self._current_r[:] = r_wb
                self._current_dt, self._current_next = dt, True
            self.dr.step(self._v_dvl, roll, pitch, yaw, float(state[FULL.depth]), self._dr_dt, r_wb)
            self._dr_dt = 0.0
            self.dr.observe_altitude(float(state[FULL.altitude]), float(state[FULL.depth]))
        self._was_blind = blind
        known = self._object(obs, roll, pitch, yaw)
        # §3.5: blind toward a fixed goal, brake into the estimator's accurate speed range; with the
        # current carried, that range is the regime it was measured in: keep the pace and, with no
        # heading to keep, face the water (PlannerConfig.blind_keep_pace, blind_face_water_m_s).
        carried = self._carry and self.current_samples > 0  # none before current_settle_s
        face = blind and not obs.goal_moving and carried and obs.goal_yaw_error_rad is None \
            and c.blind_face_water_m_s > 0
        slow = blind and not obs.goal_changed and not obs.goal_moving and not (carried and c.blind_keep_pace)
        vg = self._goal_velocity(obs, slow, roll, pitch, yaw)
        command = self._history[-1, S_FULL:]
        holding = command[JOINT_TARGETS.start] >= 0.5 * GRIPPER_CLOSED_M  # after a grasp: cruise (transport)
        in_reach = known and not holding and float(np.linalg.norm(state[FULL.object_pos])) < c.reach_radius_m
        gains = c.pulse if in_reach else c.cruise  # each candidate set's own levelling gains
        level = levelling_command(roll, pitch, float(state[3]), float(state[4]), gains.level_gain,
                                  gains.level_rate_gain)
        yaw_err = obs.goal_yaw_error_rad
        if yaw_err is not None and not np.isfinite(yaw_err):
            return self._reject("rejected_input", "non-finite goal heading error", t0, started, t_est, blind)
        if face and not in_reach:
            w = vg - r_wb.T @ self.current_world_m_s
            if float(np.hypot(w[0], w[1])) > c.blind_face_water_m_s:
                yaw_err = float(np.arctan2(w[1], w[0]))
        if in_reach:
            yaw_cmd = 0.0 if yaw_err is None else heading_command(yaw_err, float(state[5]), c.pulse.heading_gain,
                                                                  c.pulse.heading_rate_gain)
            timing = self._pulse_decision(command, level, yaw_cmd, yaw_err, max(abs(roll), abs(pitch)))
        else:
            self.trim_body[:] = 0.0
            self._trim_ready = False
            timing = self._cruise_decision(command, vg, level, holding and known, yaw_err)
        if timing is None:
            reason = self._bad_output or "the predictor returned non-finite or out-of-range states"
            return self._reject("rejected_output", reason, t0, started, t_est, blind)
        r1, r2, sc = timing
        plan = self._plan
        braking = slow and not in_reach and float(np.linalg.norm(state[FULL.velocity])) > c.blind_speed_max_m_s
        bounded = blind and not braking and not in_reach
        if bounded:
            # Trust bound (§3.5): depart from the last DVL plan, continued in time, by at most β.
            # Not within reach: a pulse scaled by β would fall into the dead band, and the pulse set
            # already bounds the motion (≤ 0.4 for ≤ 0.4 s, then a coast).
            # The whole plan: its steps after K are what a late next decision's continuation sends.
            ref = self._dvl_plan[np.minimum(self._dvl_age + self._steps_h, H - 1), THRUSTERS]
            beta = c.alpha_floor + (1.0 - c.alpha_floor) * alpha
            plan[:, THRUSTERS] = ref + beta * (plan[:, THRUSTERS] - ref)
        adjusted = "trust" if bounded else ""
        if max(abs(roll), abs(pitch)) > c.attitude_limit_rad:
            self.events["attitude_guard"] += 1
            plan[:, THRUSTERS] = mix(np.array([0.0, 0.0, 0.0, level[0], level[1], 0.0]))
            adjusted = "attitude"
        np.clip(plan, COMMAND_LOW, COMMAND_HIGH, out=plan)
        if not np.isfinite(plan).all():
            return self._reject("rejected_output", "non-finite command after selection", t0, started, t_est, blind)
        # A DVL decision, a brake into the accurate range, or the first blind decision on a new goal
        # (trusted whole: a known goal change makes trust immediate) is the new reference: bounding
        # later blind decisions by a plan made for the old goal would steer them back toward it.
        if not blind or braking or obs.goal_changed:
            self._dvl_before = (self._dvl_plan.copy(), self._dvl_age)
            self._dvl_plan[:] = plan
            self._dvl_age = 0
        s = S_FULL if in_reach or (holding and known) else S_VEH
        total = (time.perf_counter() - t0) * 1e3
        return Decision(self._future[:, :s].copy(), plan[:K].copy(), plan.copy(),
                        DecisionTimings(t_est, r1, r2, sc, total), "pulse" if in_reach else "cruise",
                        blind, alpha, self._p_last, self._close_last, "", started, adjusted)

    def prepare(self, stop: Callable[[], bool] | None = None) -> bool:
        """The next decision's work that needs no new observation, done now: call it after a
        decision is published, in the time before the next one.

        - The cruise set's random draws (CruiseCandidates.prepare).
        - With the DVL, the current carried: the estimator on this decision's history
          (``_sample_current``).
        - Within reach, the trim search for the next pulse decision (``_search_next_trim``, from
          the state this decision's chosen future reaches K steps on).
        - The token's GRU over the rows the next decision's history will begin with if it comes K
          steps on, as the plan's cadence has it: this one's last 16 − K (a predictor's
          prepare_history, where it has one). The whole token, once the next history is known
          (the tick before the next decision), is :meth:`prepare_next`'s.

        Optional: a decision does what was not prepared itself, with the same result; a history
        that begins otherwise (an early decision on a new goal, rows that blind flight fills anew)
        computes its token whole.

        stop: asked before each piece (the bridge's decision worker: has a request come?); once it
        says yes, the rest is left to the decision, so a request waits at most for the piece
        running (the longest, the 13 trim variants' imagine). Returns whether every piece ran."""
        pieces = [self.cruise.prepare]
        if self._current_next:
            pieces.append(self._sample_current)
        if self._trim_next is not None:
            pieces.append(self._search_next_trim)
        if self._imagined is not None:
            net, history = self._imagined
            ahead = getattr(net, "prepare_history", None)
            if ahead is not None:
                pieces.append(lambda: ahead(history[K:]))
        for piece in pieces:
            if stop is not None and stop():
                return False
            piece()
        return True

    def prepare_next(self, history: np.ndarray) -> bool:
        """history (16, 48): the next decision's history as its observation will bring it, known one
        tick before (its last row pairs the state now with the command being applied: the bridge's
        decision worker, DecisionWorker.ahead). The token of the predictor that imagined last, for
        the rows that decision will give it, computed now (a predictor's prepare_token), so the
        decision finds it done. Rows that decision would fill from its own state (a velocity the DVL
        did not give, an object unseen: non-finite) are not known yet: nothing is done then. A
        decision whose history is not exactly this one, or that imagines with the other predictor,
        computes its own token, as without. Returns whether a token was computed."""
        if self._imagined is None:
            return False
        net = self._imagined[0]
        ahead = getattr(net, "prepare_token", None)
        h = np.asarray(history)
        if ahead is None or h.shape != self._history.shape:
            return False
        if net.state_dim == S_VEH:
            rows = _vehicle_rows(h, self._next_veh)
        else:
            rows = self._next_full
            rows[:] = h
        if not np.isfinite(rows).all():
            return False
        return bool(ahead(rows))

    def withdraw(self) -> None:
        """The last decision's plan was not flown (the bridge dropped it as late): if it became
        the trust bound's reference, the reference it replaced is put back, as old as it is now
        (the next decision's dt ages it on). The rest stays: the dead reckoning and the trust
        statistic follow the observations, not the plan, and a pulse decision's trim search for
        the next one starts from this plan's predicted state, as after any decision that the next
        does not follow at the plan's cadence (``_search_next_trim``)."""
        if self._dvl_before is not None:
            plan, age = self._dvl_before
            self._dvl_plan[:] = plan
            self._dvl_age = age
            self._dvl_before = None

    @property
    def velocity_body_m_s(self) -> np.ndarray:
        """(3,) the body velocity the last decision planned with: the DVL's, or blind the estimate v̂."""
        return self._state[FULL.velocity].astype(np.float64)

    def forget_object(self) -> None:
        """Drop the anchored object (the task schema moved on); pulses resume when one is seen."""
        self._object_ned = None

    # -- stages -------------------------------------------------------------------------------
    def _load(self, obs: Observation) -> bool:
        return load_observation(obs, self.config.bounds, self.check, self._state, self._history)

    def _blind_estimate(self, obs: Observation, roll: float, pitch: float, yaw: float) -> bool:
        state = self._state
        if not self._was_blind:  # Eq. 6's v_0: the last velocity the DVL measured, not the last decision's
            seen = np.flatnonzero(np.isfinite(self._history[:, FULL.velocity]).all(axis=1))
            self.trust.reset(self._history[seen[-1], FULL.velocity] if seen.size else self._v_dvl)
        if self.estimator is None:
            return False
        if not np.isfinite(state[FULL.altitude]):  # altitude is a DVL channel too: from the depth change
            depth = float(state[FULL.depth])
            alt = self.dr.altitude_m(depth)
            rows = np.flatnonzero(np.isfinite(self._history[:, FULL.altitude]))
            if not np.isfinite(alt) and rows.size:  # no DVL decision yet: the last row that had one
                last = self._history[rows[-1]]
                alt = float(last[FULL.altitude]) - (depth - float(last[FULL.depth]))
            state[FULL.altitude] = max(alt, 0.0) if np.isfinite(alt) else 0.0
        alt_h = self._history[:, FULL.altitude]  # a view: filled in place
        alt_h[~np.isfinite(alt_h)] = state[FULL.altitude]
        v_hat, sigma = self.estimator.estimate(self._estimator_history())
        v_hat, sigma = np.asarray(v_hat, np.float64), np.asarray(sigma, np.float64)
        if not self._estimate_ok(v_hat, sigma):
            return False
        if self._carry:  # through the water: the current measured with the DVL, into the body frame
            v_hat = v_hat + self._r_wb.T @ self.current_world_m_s
        state[FULL.velocity] = v_hat
        vel = self._history[:, FULL.velocity]
        lost = ~np.isfinite(vel)
        vel[lost] = np.broadcast_to(v_hat, vel.shape)[lost]
        self.dr.step(v_hat, roll, pitch, yaw, float(state[FULL.depth]), self._dr_dt, self._r_wb)
        self._dr_dt = 0.0
        self.trust.update(v_hat, sigma)
        return True

    def _estimator_history(self) -> np.ndarray:
        """The estimator's input (16, 32) from the history, the masked velocity channels zero where
        not finite (they are masked inside the graph, but NaN would survive the mask)."""
        h = self._hist_veh_from_full()
        vel_h = h[:, FULL.velocity]
        vel_h[~np.isfinite(vel_h)] = 0.0
        return h

    def _estimate_ok(self, v_hat: np.ndarray, sigma: np.ndarray) -> bool:
        return bool(v_hat.shape == (3,) and sigma.shape == (3,) and np.isfinite(v_hat).all()
                    and np.isfinite(sigma).all() and np.abs(v_hat).max() <= self.config.bounds.velocity_m_s
                    and (sigma >= 0).all())

    def _sample_current(self) -> None:
        """One sample of the current carried (PlannerConfig.current_tau_s) from the last DVL
        decision: R (v_DVL − v̂), horizontal (the water's drift is). A history the estimator cannot
        read (rows not yet finite at the start) gives no sample."""
        self._current_next = False
        v_hat, sigma = self.estimator.estimate(self._current_h)
        v_hat, sigma = np.asarray(v_hat, np.float64), np.asarray(sigma, np.float64)
        if not self._estimate_ok(v_hat, sigma):
            return
        sample = self._current_r @ (self._current_v - v_hat)
        sample[2] = 0.0
        self.current_samples += 1
        w = max(1.0 / self.current_samples, min(1.0, self._current_dt / self.config.current_tau_s))
        self.current_world_m_s += w * (sample - self.current_world_m_s)

    def _object(self, obs: Observation, roll: float, pitch: float, yaw: float) -> bool:
        """Keep the object anchored in the dead-reckoned world frame; re-anchor it when unseen."""
        state = self._state
        if obs.object_visible:  # the object in the body frame: the gripper's lever plus its offset
            self._object_ned = self.dr.to_world(self._r_bg @ state[FULL.object_pos] + self._lever, roll, pitch, yaw,
                                                self._r_wb)
        elif self._object_ned is not None:
            state[FULL.object_pos] = self._r_bg.T @ (self.dr.reanchor(self._object_ned, roll, pitch, yaw, self._r_wb)
                                                     - self._lever)
            state[FULL.object_rot] = np.where(np.isfinite(state[FULL.object_rot]), state[FULL.object_rot], 0.0)
        else:
            state[FULL.object_pos] = 0.0
            state[FULL.object_rot] = 0.0
            return False
        rows = self._history[:, FULL.object_pos.start:FULL.object_rot.stop]
        rows[:] = np.where(np.isfinite(rows), rows, state[FULL.object_pos.start:FULL.object_rot.stop])
        return True

    def _goal_velocity(self, obs: Observation, slow: bool, roll: float, pitch: float, yaw: float) -> np.ndarray:
        """v_g toward the waypoint (dead-reckoned) or as given; ``slow``: capped at blind_speed_max_m_s."""
        c = self.config
        if obs.waypoint_ned_m is not None:
            r = self.dr.reanchor(obs.waypoint_ned_m, roll, pitch, yaw, self._r_wb)
            dist = float(np.linalg.norm(r))
            vg = r / dist * min(c.score.v_max_m_s, dist) if dist > 1e-6 else np.zeros(3)
        else:
            vg = np.asarray(obs.goal_velocity_body_m_s, np.float64).copy()
        speed = float(np.linalg.norm(vg))
        if slow and speed > c.blind_speed_max_m_s:
            vg *= c.blind_speed_max_m_s / speed
        return vg

    def _cruise_decision(self, command: np.ndarray, vg: np.ndarray, level: np.ndarray, holding: bool = False,
                         yaw_error_rad: float | None = None):
        """Two rounds of 128 (§3.2). While the gripper holds an object the full-state predictor
        imagines them: the object is within reach and its weight is part of the hull's dynamics,
        which the vehicle-only predictor cannot see."""
        c = self.config
        if holding:
            net, st, hist, s = self.full, self._state, self._history, S_FULL
        else:
            net, st, hist, s = self.vehicle, self._state[:S_VEH], self._hist_veh_from_full(), S_VEH
        self._imagined = (net, hist)
        n = c.cruise.n_candidates
        self._p_last, self._close_last = float("nan"), False
        t = time.perf_counter()
        r_g = 0.0 if yaw_error_rad is None else c.score.goal_yaw_rate(yaw_error_rad)
        a1 = self.cruise.build_round1(command, st[FULL.velocity], vg, level, yaw_error_rad)
        x1 = net.imagine(st, hist, a1)
        t1 = time.perf_counter()
        if not self._output_ok(x1):
            return None
        J(x1, a1, vg, c.score, out=self._scores[:n], goal_yaw_rate_rad_s=r_g)
        best1 = int(np.argmin(self._scores[:n]))
        self._future[:, :s] = x1[best1]
        self._plan[:] = a1[best1]
        elites = np.argpartition(self._scores[:n], c.cruise.n_elite)[: c.cruise.n_elite]
        t2 = time.perf_counter()
        a2 = self.cruise.build_round2(elites)
        x2 = net.imagine(st, hist, a2)
        t3 = time.perf_counter()
        if not self._output_ok(x2):
            return None
        J(x2, a2, vg, c.score, out=self._scores[n:], goal_yaw_rate_rad_s=r_g)
        best2 = int(np.argmin(self._scores[n:]))
        if self._scores[n + best2] < self._scores[best1]:
            self._future[:, :s] = x2[best2]
            self._plan[:] = a2[best2]
        t4 = time.perf_counter()
        return (t1 - t) * 1e3, (t3 - t2) * 1e3, ((t2 - t1) + (t4 - t3)) * 1e3

    def _pulse_decision(self, command: np.ndarray, level: np.ndarray, yaw_cmd: float = 0.0,
                        yaw_err: float | None = None, tilt_rad: float = 0.0):
        """tilt_rad: max |roll|, |pitch| now (PulseConfig.press_tilt_rad)."""
        c, st = self.config, self._state
        t = time.perf_counter()
        delta = pulse_target_body(st[FULL.object_pos], c.pulse_score)
        self._imagined = (self.full, self._history)
        # The trim the last pulse decision searched for this one (see _search_next_trim); the first
        # pulse decision in reach, or one after a failed search, searches from its own state first.
        if c.pulse.n_trims and not self._trim_ready and not self._trim_decision(command[JOINT_TARGETS], level, yaw_cmd,
                                                                                 tilt_rad):
            return None
        a = self.pulses.build(delta, st[FULL.velocity], level, command[JOINT_TARGETS], self.trim_body, yaw_cmd)
        x = self.full.imagine(st, self._history, a)
        kin = c.object_from_kinematics and bool(np.isfinite(x).all())
        fo = FULL
        if kin:  # every candidate's object position (J_pulse); the rotation only for the chosen one
            # Tracked in float32: a wildly out-of-range prediction can overflow into inf/NaN there,
            # which the output check right below rejects as it rejects the prediction itself.
            with np.errstate(over="ignore", invalid="ignore"):
                track_static_object(st[fo.object_pos], st[fo.object_rot], st[fo.velocity], st[fo.angular_rate],
                                    x[:, :, fo.velocity], x[:, :, fo.angular_rate], self._lever, self._r_bg,
                                    x[:, :, fo.object_pos])
        t1 = time.perf_counter()
        if not self._output_ok(x):
            return None
        scores = J_pulse(x, c.pulse_score, out=self._pulse_scores[: a.shape[0]])
        best = int(np.argmin(scores))
        self._future[:] = x[best]
        self._plan[:] = a[best]
        if kin:  # its positions came with x[best]
            f = self._future[None]
            track_static_object(st[fo.object_pos], st[fo.object_rot], st[fo.velocity], st[fo.angular_rate],
                                f[:, :, fo.velocity], f[:, :, fo.angular_rate], self._lever, self._r_bg,
                                None, f[:, :, fo.object_rot])
        if not self._gripper(command, level, yaw_cmd, yaw_err, tilt_rad):
            return None
        if c.pulse.n_trims:
            self._trim_ready = False
            self._trim_next = (command[JOINT_TARGETS].copy(), level.copy(), yaw_cmd, tilt_rad)
        t2 = time.perf_counter()
        return (t1 - t) * 1e3, 0.0, (t2 - t1) * 1e3

    def _search_next_trim(self) -> None:
        """The trim search for the next pulse decision, from the state the last one's chosen future
        reaches K steps on (where the next decision starts at the plan's cadence; an early decision
        on a goal change, or a plan the attitude guard or a closing changed, starts elsewhere), with
        the last decision's history, commands and tilt (still in the planner's buffers: it runs in
        prepare() or first thing in the next decide(), with the same result). The trim is the slow
        part of station keeping (against the current and the net buoyancy, candidates.PulseConfig),
        so it moves a decision ahead, off the decision's path; the pulses are still chosen on the
        present state. A failed search (a non-finite prediction), or a rejected decision (neutral
        executed instead), leaves the next pulse decision to search from its own state.

        Measured: `aquawam eval --policy aquawam --workers 2` scored 679 of 700 (grasps 463 of 480)
        against 682 (467) with the search inside each decision from its own state (lost 16, gained
        13, p = 0.71; searching from the last decision's measured state instead of its prediction
        grasped 459), and the pulse decision is about 1 ms shorter (README "Latency")."""
        joints, level, yaw_cmd, tilt = self._trim_next
        self._trim_next = None
        self._trim_ready = self._trim_decision(joints, level, yaw_cmd, tilt, self._future[K - 1])

    def _trim_decision(self, joint_targets: np.ndarray, level: np.ndarray, yaw_cmd: float = 0.0,
                       tilt_rad: float = 0.0, state: np.ndarray | None = None) -> bool:
        """Move the station-keeping trim (candidates.PulseConfig) to the variant under which the hull,
        started at rest in ``state`` (default the present one), is predicted to stay most at rest
        (mean ‖v̂‖² over the last n_end steps, plus PulseConfig.trim_weight ‖trim‖²). From rest, so
        the hull's present glide does not bias the trim toward braking it; the same history keeps
        the disturbance token. False on a non-finite prediction."""
        rest = self._rest
        rest[:] = self._state if state is None else state
        rest[FULL.velocity] = 0.0
        rest[FULL.angular_rate] = 0.0
        trims = self.pulses.build_trims(self.trim_body, level, joint_targets, yaw_cmd)
        x = self.full.imagine(rest, self._history, trims)
        if not self._output_ok(x):
            return False
        v = x[:, -self.config.pulse_score.n_end:, FULL.velocity]
        still = np.square(v).sum(axis=2).mean(axis=1)
        score = still + self.config.pulse.trim_weight * np.square(self.pulses.trims).sum(axis=1)
        if tilt_rad > self.config.pulse.press_tilt_rad:  # pressed jaws: only a lighter downward push
            lighter = self.pulses.trims[:, 2] < self.trim_body[2] - 1e-9
            if lighter.any():
                score[~lighter] = np.inf
        self.trim_body[:] = self.pulses.trims[int(np.argmin(score))]
        return True

    def _gripper(self, command: np.ndarray, level: np.ndarray, yaw_cmd: float = 0.0,
                 yaw_err: float | None = None, tilt_rad: float = 0.0) -> bool:
        """Close when p(hold | ŝ*_{t+k}) ≥ 0.7 for an executed step k; a closed gripper stays closed.

        The outcome head is asked only when some executed step passes the cheap geometric checks
        (window, rest, alignment) and the hull is level now (PlannerConfig.close_tilt_rad): most
        pulse decisions are still closing in and need no network call. It is then asked on all K
        steps, so its numbers do not depend on which passed.
        False when it answered with something other than K probabilities in [0, 1] (a bad network
        output: the decision is rejected, as for the predictor's)."""
        g = JOINT_TARGETS.start
        self._p_last, self._close_last = float("nan"), False
        if command[g] >= 0.5 * GRIPPER_CLOSED_M:
            self._plan[:, g] = GRIPPER_CLOSED_M
            return True
        if self.outcome is None:
            return True
        # App. B: AquaWAM and the hand-tuned law share one closure window; the outcome head decides
        # within it (object offset in the gripper frame, aligned with the heading frame at the ready pose).
        wx, wy, wd = self.config.close_window_m
        m = self.config.close_margin
        now = self._state[FULL.object_pos].astype(np.float64)
        if not (abs(now[0]) < wx and abs(now[1]) < wy and np.linalg.norm(now) < wd):
            return True
        if yaw_err is not None and not abs(yaw_err) < self.config.close_yaw_rad:
            return True
        if not tilt_rad < self.config.close_tilt_rad:
            return True
        off = self._future[:K, FULL.object_pos].astype(np.float64)
        inside = (np.abs(off[:, 0]) < m * wx) & (np.abs(off[:, 1]) < m * wy) & (np.linalg.norm(off, axis=1) < wd)
        rest = np.linalg.norm(self._future[:K, FULL.velocity], axis=1) < self.config.close_rest_m_s
        if not (inside & rest).any():
            return True
        p = np.asarray(self.outcome.p_hold(self._future[:K]), np.float64)
        if p.shape != (K,) or not (np.isfinite(p).all() and (p >= 0.0).all() and (p <= 1.0).all()):
            self._bad_output = "the outcome head returned non-finite or out-of-range p(hold)"
            return False
        self._p_last = float(p.max())
        hit = np.flatnonzero((p >= self.config.grasp_p) & inside & rest)
        if hit.size:
            k = hit[0]
            self._plan[k:, g] = GRIPPER_CLOSED_M
            # After the closing step the hull stops pressing down: the program lifts next.
            trim = self.trim_body
            after = mix(np.array([trim[0], trim[1], min(trim[2], 0.0), level[0], level[1], yaw_cmd]))
            self._plan[k + 1:, THRUSTERS] = after
            self._close_last = True
            self.events["grasp_closures"] += 1
        return True

    # -- helpers ------------------------------------------------------------------------------
    def _hist_veh_from_full(self) -> np.ndarray:
        return _vehicle_rows(self._history, self._hist_veh)

    def _reject(self, event: str, reason: str, t0: float, started: float, t_est: float, blind: bool) -> Decision:
        self.events[event] += 1
        # Neutral is executed, not the plan: the next pulse decision searches its trim from its own state.
        self._trim_ready, self._trim_next = False, None
        plan = np.tile(self._neutral, (H, 1))
        total = (time.perf_counter() - t0) * 1e3
        return Decision(np.full((H, S_FULL), np.nan, np.float32), plan[:K].copy(), plan,
                        DecisionTimings(t_est, 0.0, 0.0, 0.0, total), "rejected", blind, 0.0,
                        reason=reason, started_s=started)
