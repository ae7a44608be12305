"""Per-trial records (JSON lines) with their trajectories (.npz), written atomically, resumable.

Layout of a run folder: ``records.jsonl`` (one TrialRecord per line) and ``trajectories/`` (one
``.npz`` per trial). A trajectory is written first, then the whole ``records.jsonl`` is rewritten
to a temporary file and moved into place with ``os.replace``, so an interruption at any moment
leaves either the old or the new file, never half a line, and a record never names a missing
trajectory. One process writes a store (the evaluator's parent; workers return results to it).
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Callable, Iterable

from aquawam_edge.atomic import atomic_write_text as _atomic_write_text

from .judges import JudgeNotApplicable, Verdict, get_judge
from .trajectory import Trajectory, load_trajectory, save_trajectory
from .worlds import TrialSpec, trial_spec

RECORDS_FILE = "records.jsonl"
TRAJECTORY_DIR = "trajectories"


@dataclass(frozen=True)
class TrialRecord:
    """One trial's outcome (the ``trials`` list of ``aquawam eval --json``).

    ``duration_s``: time to success, or the episode's length on failure (ASD reads successes only);
    ``path_length_m``: hull path; ``shortest_path_m``: SPL's ℓ; ``trajectory``: file name of the
    ``.npz`` under ``trajectories/``.
    """

    task: str
    family: str
    trial: int
    success: bool
    duration_s: float
    path_length_m: float
    stages_done: int
    stages_total: int
    judge: str
    perturbation: str
    dvl_dropout: bool
    shortest_path_m: float
    policy: str
    trajectory: str

    def __post_init__(self) -> None:
        if self.trial < 0 or not 0 <= self.stages_done <= self.stages_total or self.stages_total < 1:
            raise ValueError(f"bad record {self.task!r} #{self.trial}: stages {self.stages_done}/{self.stages_total}")
        if self.duration_s < 0 or self.path_length_m < 0:
            raise ValueError(f"bad record {self.task!r} #{self.trial}: negative duration or path")

    @property
    def key(self) -> tuple[str, int]:
        return (self.task, self.trial)


class DuplicateTrialError(ValueError):
    """A (task, trial) that the store already holds; resume skips done trials instead."""


def trajectory_name(task: str, trial: int) -> str:
    return f"{re.sub(r'[^a-z0-9]+', '_', task.lower()).strip('_')}__{trial:04d}.npz"


def make_record(spec: TrialSpec, traj: Trajectory, verdict: Verdict, policy: str) -> TrialRecord:
    """The record of one judged trial."""
    return TrialRecord(
        task=spec.task, family=spec.family, trial=spec.trial, success=verdict.success,
        duration_s=float(verdict.duration_s if verdict.success else traj.until(spec.episode_s).duration_s),
        path_length_m=traj.until(spec.episode_s).path_length_m, stages_done=verdict.stages_done,
        stages_total=verdict.stages_total, judge=verdict.judge, perturbation=spec.perturbation,
        dvl_dropout=spec.dvl_dropout_s is not None, shortest_path_m=spec.shortest_path_m, policy=policy,
        trajectory=trajectory_name(spec.task, spec.trial),
    )


class RecordStore:
    """The records of one run (one policy, perturbation, DVL setting and judge) in ``folder``."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        (self.folder / TRAJECTORY_DIR).mkdir(parents=True, exist_ok=True)
        self.path = self.folder / RECORDS_FILE
        #: ((task, trial), message) of trials an evaluation could not run to the end (not recorded)
        self.errors: list[tuple[tuple[str, int], str]] = []

    def load(self) -> list[TrialRecord]:
        """All records in file order. A malformed line raises: atomic writes never leave one."""
        if not self.path.exists():
            return []
        out = []
        for n, line in enumerate(self.path.read_text(encoding="utf-8").splitlines(), 1):
            if line.strip():
                try:
                    out.append(TrialRecord(**json.loads(line)))
                except (json.JSONDecodeError, TypeError) as e:
                    raise ValueError(f"{self.path}:{n}: not a TrialRecord ({e}); was it edited by hand?") from e
        return out

    def done(self) -> set[tuple[str, int]]:
        """The (task, trial) pairs already recorded (with their trajectories)."""
        return {r.key for r in self.load() if (self.folder / TRAJECTORY_DIR / r.trajectory).exists()}

    def remaining(self, plan: Iterable[tuple[str, int]]) -> list[tuple[str, int]]:
        """``plan`` without the trials already done, in plan order, each once."""
        done, seen, out = self.done(), set(), []
        for key in plan:
            if key not in done and key not in seen:
                seen.add(key)
                out.append(key)
        return out

    def append(self, record: TrialRecord, traj: Trajectory) -> None:
        """Add one trial: its trajectory first, then the records file, each atomically."""
        existing = self.load()
        if any(r.key == record.key for r in existing):
            raise DuplicateTrialError(f"{record.key} is already in {self.path}; use remaining() to resume")
        save_trajectory(self.folder / TRAJECTORY_DIR / record.trajectory, traj)
        lines = [json.dumps(asdict(r), sort_keys=True) for r in (*existing, record)]
        _atomic_write_text(self.path, "\n".join(lines) + "\n")

    def trajectory(self, record: TrialRecord) -> Trajectory:
        return load_trajectory(self.folder / TRAJECTORY_DIR / record.trajectory)

    def rescore(self, judge: str, spec_for: Callable[[TrialRecord], TrialSpec] | None = None) -> list[TrialRecord]:
        """Records re-judged by ``judge`` from the saved trajectories (App. F: stricter judges
        re-score, nothing re-runs); trials the judge does not score are left out."""
        spec_for = spec_for or (lambda r: trial_spec(r.task, r.trial, r.perturbation, r.dvl_dropout))
        j = get_judge(judge)
        out = []
        for r in self.load():
            spec = spec_for(r)
            traj = self.trajectory(r)
            try:
                v = j(spec, traj)
            except JudgeNotApplicable:
                continue
            out.append(make_record(spec, traj, v, r.policy))
        return out
