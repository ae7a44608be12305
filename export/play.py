"""The recordings of Appendix D as episode generators: OU play, scene passes, deployment logs,
scripted grasps at random offsets, and expert demonstrations (issue 4, item 1); and the runtime's
own blind flights, on which the velocity estimator is trained as well (§3.5, issue 4 item 3).

Every generator is a pure function of (settings, kind, index): it draws its own world, current
and thruster efficiencies from ``np.random.default_rng(seed)`` and returns a dict of arrays in the
episode schema of ``export.dataset`` (states are padded to the 35-dim layout with NaN where the
scene has no object, so one dataset serves both scales).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from aquawam_edge import layout as L
from aquawam_edge.mixer import mix
from export.dataset import BLIND_KIND
from sim.env import AquaEnv
from sim.policies import ExpertPolicy, LawPolicy
from sim.rollout import run_trial
from sim.scenes import env_config_for, episode_for
from sim.tasks.geometry import quat_to_matrix, world_to_heading, yaw_from_quat
from sim.tasks.judges import grasp_attempts
from sim.tasks.registry import TASKS
from sim.tasks.worlds import trial_spec

#: Thruster commands below this magnitude barely move the hull (§3.1).
DEAD_BAND = 0.12
PICK_TASKS = tuple(n for n, t in TASKS.items() if t.subfamily in ("pick", "transfer"))
ALL_TASKS = tuple(TASKS)


@dataclass(frozen=True)
class Disturbance:
    """How play draws its world: current speed (m/s, horizontal, uniform heading), thruster
    efficiencies: index 2 (thruster 3) from ``thruster3`` — it includes the 0.5 that USIM-Hard
    calls "seen in play"; index 0 (thruster 1) and the rest from ``others`` (never below 0.7);
    ``p_nominal``: share of episodes with every thruster at 1; ``top_share``: the OU play's share of
    regimes at full thrust along an axis (BodyOU; 0 by default, see there)."""

    current_max_m_s: float = 0.15
    thruster3: tuple[float, float] = (0.4, 1.0)
    others: tuple[float, float] = (0.7, 1.0)
    p_nominal: float = 0.25
    top_share: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 <= self.current_max_m_s <= 0.15:
            raise ValueError(f"current_max_m_s must be in [0, 0.15] (TrialSpec's range), got {self.current_max_m_s}")
        if not (0.0 <= self.thruster3[0] <= 0.5 <= self.thruster3[1] <= 1.0):
            raise ValueError(f"thruster3 range {self.thruster3} must include 0.5")
        if not (0.7 <= self.others[0] <= self.others[1] <= 1.0):
            raise ValueError(f"others range {self.others} must stay in [0.7, 1] (thruster 1 never below 0.7)")
        if not 0.0 <= self.top_share < 1.0:
            raise ValueError(f"top_share must be in [0, 1), got {self.top_share}")

    def draw(self, rng: np.random.Generator) -> tuple[tuple[float, float, float], tuple[float, ...]]:
        """(current NED m/s, thruster efficiencies M1..M8)."""
        speed, heading = rng.uniform(0.0, self.current_max_m_s), rng.uniform(-np.pi, np.pi)
        current = (float(speed * np.cos(heading)), float(speed * np.sin(heading)), 0.0)
        if rng.random() < self.p_nominal:
            return current, (1.0,) * L.N_THRUSTERS
        eff = rng.uniform(*self.others, L.N_THRUSTERS)
        eff[2] = rng.uniform(*self.thruster3)
        return current, tuple(float(e) for e in eff)


class BodyOU:
    """Ornstein–Uhlenbeck exploration in the 6-dof body-command space, by regimes that each last
    a few seconds: ``deadband`` (|c| < 0.12 on every axis), ``pulse`` (0.12–0.6 for 0.1–0.8 s,
    then a coast), ``cruise`` (mid thrust), ``full`` (the OU on every axis up to saturation),
    ``top`` (one translational axis held at 0.8–1 of full thrust) and ``coast`` (zero).

    ``top`` (``top_share`` of the regimes, the others in their proportions; 0 by default, so not
    drawn) is there because the OU alone seldom commands full thrust along any axis: ArduSub's
    mixer scales each thruster group down by its largest output, so six axes at once each get a
    fraction of it (0.65 % of ``full``'s steps reached 0.95 of full along an axis, and play's hull
    never passed 0.41 m/s, where the demonstrations reach 0.55). Held, the hull goes faster (0.74
    m/s in play with 0.08 of the regimes), and the regime
    after glides from there. It is off by default because the bundle trained with it (0.08) failed
    the demo's grasp over the wire every time, although it scored as well in process
    (models/README, "Full thrust along an axis in play")."""

    REGIMES = ("deadband", "pulse", "cruise", "full", "coast")
    WEIGHTS = (0.25, 0.3, 0.2, 0.15, 0.1)
    #: per-axis scale of (surge, sway, heave, roll, pitch, yaw): attitude moves gently
    AXIS = np.array([1.0, 1.0, 1.0, 0.25, 0.25, 0.6])

    def __init__(self, rng: np.random.Generator, dt_s: float = L.DT_S, theta_per_s: float = 1.5,
                 top_share: float = 0.0) -> None:
        self.rng, self.dt, self.theta = rng, dt_s, theta_per_s
        if top_share:  # the other regimes keep their proportions; without it, the draws of before
            w = [x * (1.0 - top_share) for x in self.WEIGHTS]
            self.regimes, self.weights = (*self.REGIMES[:4], "top", self.REGIMES[4]), (*w[:4], top_share, w[4])
        else:
            self.regimes, self.weights = self.REGIMES, self.WEIGHTS
        self.x = np.zeros(6)
        self.left = 0
        self._new_regime()

    def _new_regime(self) -> None:
        r = self.rng
        self.regime = str(r.choice(self.regimes, p=self.weights))
        self.left = int(r.uniform(1.5, 5.0) / self.dt)
        self.amp = {"deadband": r.uniform(0.03, DEAD_BAND), "cruise": r.uniform(0.2, 0.5),
                    "full": r.uniform(0.6, 1.2)}.get(self.regime, 0.0)
        if self.regime == "pulse":
            d = np.zeros(6)
            if r.random() < 0.6:  # a pure axis, as the pulse candidates of Eq. 4
                d[r.integers(3)] = r.choice([-1.0, 1.0])
            else:
                d[:3] = r.normal(size=3)
                d /= np.linalg.norm(d)
            self.pulse = d * r.uniform(DEAD_BAND, 0.6)
            self.pulse_steps = int(r.integers(1, 9))
        self.hold = None
        if self.regime == "top":
            self.hold = np.zeros(6)
            self.hold[r.integers(3)] = r.choice([-1.0, 1.0]) * r.uniform(0.8, 1.0)
        if self.regime in ("pulse", "coast"):
            self.x[:] = 0.0

    def __call__(self) -> np.ndarray:
        """The next body command (6,)."""
        if self.left <= 0:
            self._new_regime()
        self.left -= 1
        if self.regime == "coast":
            return np.zeros(6)
        if self.regime == "pulse":
            self.pulse_steps -= 1
            return self.pulse.copy() if self.pulse_steps >= 0 else np.zeros(6)
        if self.hold is not None:
            return self.hold.copy()
        noise = self.rng.normal(size=6) * np.sqrt(2 * self.theta * self.dt)
        self.x += -self.theta * self.dt * self.x + noise
        c = self.amp * self.AXIS * self.x
        if self.regime == "deadband":
            return np.clip(c, -0.95 * DEAD_BAND, 0.95 * DEAD_BAND)
        return np.clip(c, -1.0, 1.0)


class ArmPlay:
    """Joint targets that wander within their travel around the ready pose, with occasional jumps
    and gripper toggles, so the 35-dim predictor sees the arm move."""

    def __init__(self, rng: np.random.Generator, p_jump: float = 0.02, p_toggle: float = 0.01) -> None:
        self.rng, self.p_jump, self.p_toggle = rng, p_jump, p_toggle
        self.target = np.array(L.READY_POSE, float)

    def __call__(self) -> np.ndarray:
        r, lo, hi = self.rng, L.JOINT_TARGET_LOW.astype(float), L.JOINT_TARGET_HIGH.astype(float)
        if r.random() < self.p_jump:
            self.target[1:] = r.uniform(lo[1:], hi[1:])
        else:
            self.target[1:] += r.normal(0.0, 0.02, 4)
        if r.random() < self.p_toggle:
            self.target[0] = hi[0] if self.target[0] < 0.5 * hi[0] else lo[0]
        self.target = np.clip(self.target, lo, hi)
        return self.target.copy()


def command_from_body(body: np.ndarray, joints: np.ndarray | None = None) -> np.ndarray:
    c = L.neutral_command().astype(np.float64)
    c[L.THRUSTERS] = mix(body)
    if joints is not None:
        c[L.JOINT_TARGETS] = joints
    return c


def pad_full(states: np.ndarray) -> np.ndarray:
    """[T, 19] → [T, 35] with NaN in the arm and object channels (a scene without an object)."""
    if states.shape[1] == L.FULL.dim:
        return states.astype(np.float32)
    out = np.full((len(states), L.FULL.dim), np.nan, np.float32)
    out[:, : states.shape[1]] = states
    return out


def _world(task: str, trial: int, rng: np.random.Generator, dist: Disturbance, episode_s: float | None = None):
    """A benchmark trial's world with play's own current and thruster efficiencies."""
    current, eff = dist.draw(rng)
    spec = replace(trial_spec(task, trial), current_ned_m_s=current, thruster_efficiency=eff)
    if episode_s is not None:
        spec = replace(spec, episode_s=min(spec.episode_s, episode_s))
    return spec


def _meta(spec, kind: str) -> dict:
    return {"kind": kind, "task": spec.task, "trial": spec.trial,
            "current_ned_m_s": np.asarray(spec.current_ned_m_s, np.float32),
            "thruster_efficiency": np.asarray(spec.thruster_efficiency, np.float32)}


def current_body(quats_wxyz, currents_world_m_s) -> np.ndarray:
    """The water's velocity in the body frame, R(q)ᵀ c per step [T, 3] float32: the truth the
    disturbance token should know (export.dataset.Episode.disturbance, which ``aquawam train
    --teach-token`` and the loss study's E12–E14 read). Recorded beside the episode's arrays, outside
    its digest."""
    return np.asarray([quat_to_matrix(q).T @ np.asarray(c, float) for q, c in zip(quats_wxyz, currents_world_m_s)],
                      np.float32).reshape(-1, 3)


def _from_rollout(ep, kind: str) -> dict:
    """A sim.rollout Episode as episode arrays, with each gripper closing and whether it held."""
    att = grasp_attempts(ep.trajectory)
    t = ep.trajectory.t_s - ep.trajectory.t_s[0]
    steps = [int(np.argmin(np.abs(t - a["t_s"]))) for a in att]
    return {**_meta(ep.spec, kind), "states": pad_full(ep.states), "commands": ep.commands.astype(np.float32),
            "truth_velocity_body_m_s": ep.truth_velocity_body_m_s.astype(np.float32),
            "truth_current_body_m_s": current_body(ep.truth_quat_wxyz, ep.current_world_m_s),
            "closure_steps": np.asarray(steps, np.int64), "closure_held": np.asarray([a["held"] for a in att], bool),
            "closure_in_window": np.asarray([a["in_window"] for a in att], bool)}


# --- (i) OU exploration --------------------------------------------------------------------------

def play_ou(rng: np.random.Generator, dist: Disturbance, trial: int, seconds: float) -> dict:
    """OU body commands and a wandering arm, in a pick scene, starting within a metre of the object."""
    spec = _world(PICK_TASKS[trial % len(PICK_TASKS)], trial, rng, dist)
    obj = np.asarray(spec.object_position_ned_m)
    bearing = rng.uniform(-np.pi, np.pi)
    start = obj + np.array([np.cos(bearing), np.sin(bearing), 0.0]) * rng.uniform(0.3, 1.2)
    start[2] = obj[2] - rng.uniform(0.4, 1.5)
    spec = replace(spec, start_position_ned_m=tuple(float(x) for x in start),
                   start_yaw_rad=float(np.angle(np.exp(1j * (bearing + np.pi + rng.uniform(-0.5, 0.5))))))
    n = int(round(seconds / L.DT_S))
    spec = replace(spec, episode_s=min(spec.episode_s, seconds + 1.0))
    env = AquaEnv(env_config_for(spec))
    try:
        obs, info = env.reset(seed=int(rng.integers(2**31)), options={"episode": replace(episode_for(spec), dvl_dropouts=())})
        body, arm = BodyOU(rng, top_share=dist.top_share), ArmPlay(rng)
        states, commands, vel, quat, cur = [], [], [], [], []
        for _ in range(n):
            cmd = command_from_body(body(), arm())
            states.append(obs["state"])
            commands.append(cmd)
            vel.append(info["truth"].velocity_body_m_s)
            quat.append(info["truth"].quat_wxyz)
            cur.append(info["truth"].current_world_m_s)
            obs, _, _, _, info = env.step(cmd)
    finally:
        env.close()
    return {**_meta(spec, "play_ou"), "states": pad_full(np.asarray(states)), "commands": np.asarray(commands, np.float32),
            "truth_velocity_body_m_s": np.asarray(vel, np.float32),
            "truth_current_body_m_s": current_body(quat, cur),
            "closure_steps": np.zeros(0, np.int64), "closure_held": np.zeros(0, bool)}


# --- (ii) a pass through the scenes: the expert's routes with injected OU, pulses and coasts ------

class Perturbed:
    """Wraps a policy: in some segments its thruster command is replaced by a coast, a pulse or
    OU play, or has body-space OU noise added (``p_clean``: share of untouched segments)."""

    def __init__(self, base, rng: np.random.Generator, p_clean: float = 0.4, noise: float = 0.15,
                 top_share: float = 0.0) -> None:
        self.base, self.rng, self.p_clean, self.noise, self.top_share = base, rng, p_clean, noise, top_share
        self.name = f"perturbed_{base.name}"

    def reset(self, spec, env) -> None:
        self.base.reset(spec, env)
        self.ou, self.left, self.mode = BodyOU(self.rng, top_share=self.top_share), 0, "clean"
        self.x = np.zeros(6)

    def act(self, obs, info, step) -> np.ndarray:
        cmd = np.asarray(self.base.act(obs, info, step), np.float64)
        r = self.rng
        if self.left <= 0:
            self.mode = "clean" if r.random() < self.p_clean else str(r.choice(["noise", "play", "coast"]))
            self.left = int(r.uniform(1.0, 4.0) / L.DT_S)
        self.left -= 1
        if self.mode == "noise":
            self.x += -0.3 * self.x + r.normal(0.0, self.noise, 6) * BodyOU.AXIS
            cmd[L.THRUSTERS] = np.clip(cmd[L.THRUSTERS] + mix(self.x), -1.0, 1.0)
        elif self.mode == "play":
            cmd[L.THRUSTERS] = mix(self.ou())
        elif self.mode == "coast":
            cmd[L.THRUSTERS] = 0.0
        return cmd


def play_scenes(rng: np.random.Generator, dist: Disturbance, trial: int, seconds: float) -> dict:
    task = ALL_TASKS[int(rng.integers(len(ALL_TASKS)))]
    spec = _world(task, trial, rng, dist, seconds)
    return _from_rollout(run_trial(Perturbed(ExpertPolicy(), rng, top_share=dist.top_share), spec), "play_scenes")


# --- (iii) deployment log: the law and a noisy expert run as controllers ---------------------------

class Noisy:
    """A controller as deployed: small body-space noise every step and, now and then, a late
    decision (the previous command repeated)."""

    def __init__(self, base, rng: np.random.Generator, sigma: float = 0.04, p_late: float = 0.1) -> None:
        self.base, self.rng, self.sigma, self.p_late = base, rng, sigma, p_late
        self.name = f"noisy_{base.name}"

    def reset(self, spec, env) -> None:
        self.base.reset(spec, env)
        self.last = None

    def act(self, obs, info, step) -> np.ndarray:
        cmd = np.asarray(self.base.act(obs, info, step), np.float64)
        if self.last is not None and self.rng.random() < self.p_late:
            cmd[L.THRUSTERS] = self.last[L.THRUSTERS]
        else:
            cmd[L.THRUSTERS] = np.clip(cmd[L.THRUSTERS] + mix(self.rng.normal(0.0, self.sigma, 6)), -1.0, 1.0)
        self.last = cmd.copy()
        return cmd


def play_deploy(rng: np.random.Generator, dist: Disturbance, trial: int, seconds: float) -> dict:
    use_law = rng.random() < 0.5
    tasks = PICK_TASKS if use_law else ALL_TASKS
    spec = _world(tasks[int(rng.integers(len(tasks)))], trial, rng, dist, seconds)
    base = LawPolicy() if use_law else ExpertPolicy()
    return _from_rollout(run_trial(Noisy(base, rng), spec), "play_deploy")


# --- scripted grasps: closures at random offsets near the object, for the outcome head ------------

class OffsetGrasp(ExpertPolicy):
    """The expert's approach to a target point moved by ``offset_heading_m`` (heading frame), closing
    once there at rest, or after ``patience_s`` in reach wherever it is: successes and failures."""

    name = "offset_grasp"

    def __init__(self, offset_heading_m: np.ndarray, patience_s: float) -> None:
        self.offset, self.patience = np.asarray(offset_heading_m, float), int(patience_s / L.DT_S)

    def reset(self, spec, env) -> None:
        super().reset(spec, env)
        self.in_reach = 0

    def fine_velocity(self, step, truth):
        yaw = yaw_from_quat(truth.quat_wxyz)
        c, s = np.cos(yaw), np.sin(yaw)
        o = self.offset
        e = step.displacement_ned_m + np.array([c * o[0] - s * o[1], s * o[0] + c * o[1], o[2]])
        v = e * 0.5
        n = np.linalg.norm(v)
        if n > 0.03:
            v *= 0.03 / n
        self.in_reach += 1
        there = bool(np.all(np.abs(world_to_heading(e, yaw)) < (0.006, 0.003, 0.006))
                     and np.linalg.norm(truth.velocity_body_m_s) < 0.015)
        return v, there or self.in_reach >= self.patience


def play_grasp(rng: np.random.Generator, dist: Disturbance, trial: int, seconds: float) -> dict:
    """One closure per episode, a third of them aimed at the true grasp point."""
    spec = _world(PICK_TASKS[int(rng.integers(len(PICK_TASKS)))], trial, rng, dist, seconds)
    obj, start = np.asarray(spec.object_position_ned_m), np.asarray(spec.start_position_ned_m)
    flat = (start - obj) * np.array([1.0, 1.0, 0.0])
    start = obj + flat / np.linalg.norm(flat) * rng.uniform(0.8, 1.5)
    start[2] = spec.start_position_ned_m[2]
    spec = replace(spec, start_position_ned_m=tuple(float(x) for x in start))
    offset = np.zeros(3) if rng.random() < 0.33 else rng.uniform((-0.05, -0.025, -0.03), (0.05, 0.025, 0.03))
    policy = OffsetGrasp(offset, patience_s=rng.uniform(4.0, 15.0))
    out = _from_rollout(run_trial(policy, spec), "play_scenes")
    out["grasp_offset_heading_m"] = offset.astype(np.float32)
    return out


# --- demonstrations ------------------------------------------------------------------------------

def demo(rng: np.random.Generator, dist: Disturbance, trial: int, seconds: float) -> dict:
    """The expert on ``ALL_TASKS[trial % 20]`` at trial ``trial`` of the benchmark protocol itself
    (its own current and efficiencies, no perturbation), cut at ``seconds``; ``dist`` is unused."""
    del rng, dist
    spec = trial_spec(ALL_TASKS[trial % len(ALL_TASKS)], trial)
    spec = replace(spec, episode_s=min(spec.episode_s, seconds))
    return _from_rollout(run_trial(ExpertPolicy(), spec), "demo")


# --- the runtime's own blind flights -------------------------------------------------------------

class WithheldDvl:
    """``base`` flying blind from ``t_loss_s`` on: from then its observations carry what the sensors
    report without bottom lock (velocity and altitude NaN, ``dvl_valid`` 0), while the DVL goes on
    measuring and the recording keeps its readings. So the runtime's blind flights come labelled,
    as on a vehicle whose DVL works but is withheld from the companion computer."""

    def __init__(self, base, t_loss_s: float) -> None:
        self.base, self.t_loss_s = base, float(t_loss_s)

    def reset(self, spec, env) -> None:
        self.base.reset(spec, env)

    def act(self, obs, info, step) -> np.ndarray:
        if info["truth"].time_s >= self.t_loss_s:
            s = np.array(obs["state"], copy=True)
            s[L.StateLayout.velocity] = np.nan
            s[L.StateLayout.altitude] = np.nan
            obs = {**obs, "state": s, "dvl_valid": np.zeros(1, np.int8)}
        return self.base.act(obs, info, step)


#: When the DVL is withheld in a blind flight (s after the start), drawn uniformly.
BLIND_LOSS_S = (5.0, 30.0)


def blind(rng: np.random.Generator, dist: Disturbance, trial: int, seconds: float, bundle: str) -> dict:
    """The runtime (``bundle``, export.runtime_policy) on ``ALL_TASKS[trial % 20]`` in play's
    world, its DVL withheld from a time drawn from BLIND_LOSS_S; ``withheld_from_step`` records when."""
    from export.runtime_policy import RuntimePolicy  # noqa: PLC0415 - the runtime only for this kind

    spec = _world(ALL_TASKS[trial % len(ALL_TASKS)], trial, rng, dist, seconds)
    t_loss = float(rng.uniform(*BLIND_LOSS_S))
    out = _from_rollout(run_trial(WithheldDvl(RuntimePolicy(bundle), t_loss), spec), BLIND_KIND)
    out["withheld_from_step"] = np.int64(np.ceil(t_loss / L.DT_S - 1e-9))  # the first step with time ≥ t_loss
    return out


GENERATORS = {"play_ou": play_ou, "play_scenes": play_scenes, "play_deploy": play_deploy,
              "play_grasp": play_grasp, "demo": demo, "blind": blind}
