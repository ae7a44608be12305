"""The on-vehicle runtime as a simulator policy: the planner flying a trial in one process.

The SITL's sensor state and the shared task program's step go into
:class:`aquawam_edge.planner.Planner` through :class:`aquawam_edge.feed.ProgramFeed` (the feeding
the MAVLink companion shares); a decision every K = 5 steps (0.5 s) or at once on a new goal, its
commands executed at 10 Hz. The object pose channel comes from the simulator's truth (the
perception heads do not exist yet), as far as the wrist camera would see it. It flies the
evaluation (`aquawam eval --policy aquawam`, registered by benchmarks/runtime_policy.py) and the
blind flights of data collection (export.play.blind); here, in export, because export may import
both ``sim`` and ``aquawam_edge`` and collection needs it (DESIGN.md §2).
"""

from __future__ import annotations

import os
from dataclasses import replace
from functools import lru_cache
from pathlib import Path

import numpy as np

from aquawam_edge import layout
from aquawam_edge.bundle import load_bundle
from aquawam_edge.deadreckon import BlindPosition
from aquawam_edge.feed import ProgramFeed
from aquawam_edge.imagination import networks_from_bundle
from aquawam_edge.planner import PlannerConfig
from aquawam_edge.run_cli import pad_to_full
from sim.tasks.geometry import rpy_from_quat
from sim.tasks.program import ProgramStep
from sim.tasks.worlds import TrialSpec

ROOT = Path(__file__).resolve().parents[1]
#: The bundle the `aquawam` policy flies; AQUAWAM_BUNDLE overrides it.
DEFAULT_BUNDLE = ROOT / "models" / "aquawam-v1"


def default_bundle() -> str:
    """The bundle the `aquawam` policy flies when given none: AQUAWAM_BUNDLE, else DEFAULT_BUNDLE."""
    return str(os.environ.get("AQUAWAM_BUNDLE", DEFAULT_BUNDLE))


@lru_cache(maxsize=4)
def _networks(path: str):
    """Sessions are built once per process and bundle (warm-up included). One shard: the evaluation
    runs in simulated time, usually one process per core (``--workers``), and sharding changes no
    number (imagination.OnnxPredictor), only which core computes it."""
    return networks_from_bundle(load_bundle(path), shards=1)


class RuntimePolicy:
    """The planner in the loop; one instance per trial (it keeps the history and the plan)."""

    name = "aquawam"

    def __init__(self, bundle: str | os.PathLike | None = None, config: PlannerConfig | None = None,
                 amortized: bool = False) -> None:
        """amortized: fly the bundle's amortized action heads instead of imagining (the "w/o
        imagination" ablation, aquawam_edge.amortized; the bundle must have them)."""
        self.bundle = str(bundle or default_bundle())
        self.base_config = config or PlannerConfig()
        self.amortized = amortized

    def reset(self, spec: TrialSpec, env) -> None:
        nets = _networks(self.bundle)
        first = spec.subgoals[0]
        # Networks.planner / amortized_planner: with the bundle's own trust statistic
        config = replace(self.base_config, score=replace(self.base_config.score, v_max_m_s=first.rule.v_max_m_s))
        self.planner = nets.amortized_planner(config) if self.amortized else nets.planner(config)
        self.feed = ProgramFeed(self.planner, has_object=env.layout.has_arm)
        self._blind = BlindPosition()  # believed_position's dead reckoning once the DVL is lost

    @property
    def decisions(self) -> list:
        return self.feed.decisions

    def _full_state(self, obs: dict) -> np.ndarray:
        s = obs["state"]
        if s.shape[0] == layout.FULL.dim:
            out = s.astype(np.float32)
            # the truth-fed object pose only as far as a wrist camera would see the object
            if not np.linalg.norm(out[layout.FULL.object_pos]) <= layout.OBJECT_VISIBLE_M:
                out[layout.FULL.object_pos.start: layout.FULL.object_rot.stop] = np.nan
            return out
        return pad_to_full(s[None])[0]

    def act(self, obs: dict, info: dict, step: ProgramStep) -> np.ndarray:
        return self.feed.act(self._full_state(obs), step, rpy_from_quat(info["sensors"].imu.attitude_wxyz),
                             bool(obs["dvl_valid"][0]))

    def believed_position(self, obs: dict, info: dict) -> np.ndarray | None:
        """Where the vehicle believes it is, for the task program (sim.rollout), at each 10-Hz step:
        None while the DVL is valid (its position then stands for a DVL-aided navigation's, as the
        object's pose stands for the cameras'), and once it is lost the pose dead-reckoned from the
        last one known: the velocity each decision planned with (blind, the estimate v̂) turned by
        the IMU's attitude, the depth from the pressure sensor (paper §3.5, Algorithm 1)."""
        roll, pitch, yaw = rpy_from_quat(info["sensors"].imu.attitude_wxyz)
        return self._blind.step(bool(obs["dvl_valid"][0]), info["truth"].position_ned_m,
                                self.planner.velocity_body_m_s, roll, pitch, yaw,
                                float(obs["state"][layout.FULL.depth]), layout.DT_S)
