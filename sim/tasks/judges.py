"""The official judges (App. C) and the stricter ones of Table 4 (App. F) over recorded trajectories.

Every judge is a pure function (TrialSpec, Trajectory) → Verdict and first cuts the trajectory at
the episode's end (180 s timeout). The numbers each judge uses are the constants below.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .geometry import world_to_heading
from .objects import BOX
from .schema import HOLD_CHECK_S, standoff_point, wrap_yaw
from .trajectory import Trajectory
from .worlds import TrialSpec

#: Scan and inspection coverage: a node is covered by a sample within this distance and |yaw
#: error|. They lie outside the program's advance thresholds (3.5 m/0.8 rad, 1.5 m/0.4 rad), as
#: App. C requires.
SCAN_JUDGE_M, SCAN_JUDGE_RAD = 4.0, 1.0
INSPECT_JUDGE_M, INSPECT_JUDGE_RAD = 2.0, 0.5
#: Grasp window at the closing sample, object centre minus gripper point in the heading frame:
#: lateral ±0.7 cm (the tightest axis, §3.3), longitudinal and vertical ±3 cm.
GRASP_LATERAL_M = 0.007
GRASP_LONGITUDINAL_M = 0.03
GRASP_VERTICAL_M = 0.03
#: Held: over the 2 s after closing, the object stays within 2 cm of where it sat in the gripper,
#: the gripper stays closed and moves at least 5 cm (so a resting object cannot pass as held), and
#: the object rises at least 2 cm above where it was at the closing (the program lifts after a
#: closing): one dragged along the floor is not held (it passed until 2026-12-24).
HOLD_SLIP_M = 0.02
HOLD_MIN_TRAVEL_M = 0.05
HOLD_MIN_LIFT_M = 0.02
#: Tracking: after 20 s of acquisition, ≥ 90 % of samples within 1.5 m of the standoff point.
TRACK_TOLERANCE_M = 1.5
TRACK_ACQUIRE_S = 20.0
TRACK_HELD_FRACTION = 0.9
#: Stricter judges of Table 4.
STRICT_RADII_M = (1.0, 0.5, 0.25)
INSPECT_STRICT_M, INSPECT_STRICT_FRACTION = 1.0, 0.9


@dataclass(frozen=True)
class Verdict:
    """A judge's result. ``duration_s``: time to success (None on failure); ``stages_*`` feed SSR."""

    judge: str
    success: bool
    stages_done: int
    stages_total: int
    duration_s: float | None
    details: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not 0 <= self.stages_done <= self.stages_total:
            raise ValueError(f"stages_done {self.stages_done} outside 0..{self.stages_total}")
        if self.success and self.duration_s is None:
            raise ValueError("a success needs its duration")


class JudgeNotApplicable(ValueError):
    """The judge does not score this task (e.g. a strict goto judge on a pick)."""


def _rel_t(traj: Trajectory) -> np.ndarray:
    return np.asarray(traj.t_s) - traj.t_s[0]


def _positions(spec: TrialSpec, kind: str) -> list[np.ndarray]:
    return [np.array(g.position_ned_m) for g in spec.subgoals if g.kind == kind]


def _sequential_passes(traj: Trajectory, points: list[np.ndarray], radius_m: float) -> int:
    """How many ``points`` are passed within ``radius_m`` in order (each after the previous)."""
    i0, done = 0, 0
    for p in points:
        d = np.linalg.norm(traj.position_ned_m[i0:] - p, axis=1)
        hit = np.flatnonzero(d <= radius_m)
        if hit.size == 0:
            break
        i0 += int(hit[0])
        done += 1
    return done


def judge_goto(spec: TrialSpec, traj: Trajectory, name: str = "official", radius_m: float | None = None) -> Verdict:
    """Goto: the trajectory ends within the goal ball (1.0 m; 0.5 m under ``tight_endpoint``).

    With ``radius_m`` (strict judges) every intermediate waypoint must also be passed within that
    radius, in order (App. F: "for a goto, every intermediate waypoint must be passed within the
    stated radius"); the endpoint is judged as the official judge does, by the goal ball.
    """
    traj = traj.until(spec.episode_s)
    wps = _positions(spec, "waypoint")
    end_err = float(np.linalg.norm(traj.position_ned_m[-1] - wps[-1]))
    ok = end_err <= spec.goal_tolerance_m
    if radius_m is None:
        passed = _sequential_passes(traj, wps[:-1], spec.goal_tolerance_m)
        done = passed + int(ok)
    else:
        passed = _sequential_passes(traj, wps[:-1], radius_m)
        ok = ok and passed == len(wps) - 1
        done = passed + int(ok)
    return Verdict(name, bool(ok), min(done, len(wps)), len(wps), traj.duration_s if ok else None,
                   {"end_error_m": end_err, "waypoints_passed": passed})


def _coverage(spec: TrialSpec, traj: Trajectory, kind: str, radius_m: float, tol_rad: float) -> np.ndarray:
    """(nodes,) first covering time relative to t₀, or NaN when never covered."""
    t = _rel_t(traj)
    out = []
    for g in (g for g in spec.subgoals if g.kind == kind):
        d = np.linalg.norm(traj.position_ned_m - np.array(g.position_ned_m), axis=1)
        e = np.abs(wrap_yaw(g.heading_rad - np.asarray(traj.yaw_rad)))
        hit = np.flatnonzero((d <= radius_m) & (e <= tol_rad))
        out.append(t[hit[0]] if hit.size else np.nan)
    return np.array(out)


def judge_nodes(spec: TrialSpec, traj: Trajectory, name: str = "official", radius_m: float | None = None,
                fraction: float = 1.0) -> Verdict:
    """Scan / inspection: at least ``fraction`` of the nodes covered (any order) within the
    tolerances (official: all nodes; scan 4.0 m & 1.0 rad, inspect 2.0 m & 0.5 rad)."""
    traj = traj.until(spec.episode_s)
    kind = spec.subgoals[0].kind
    r, tol = (SCAN_JUDGE_M, SCAN_JUDGE_RAD) if kind == "scan_node" else (INSPECT_JUDGE_M, INSPECT_JUDGE_RAD)
    first = _coverage(spec, traj, kind, r if radius_m is None else radius_m, tol)
    covered = int(np.isfinite(first).sum())
    need = int(np.ceil(fraction * len(first) - 1e-9))
    ok = covered >= need
    when = float(np.sort(first[np.isfinite(first)])[need - 1]) if ok and need else (0.0 if ok else None)
    return Verdict(name, ok, covered, len(first), when, {"covered": covered, "needed": need})


def judge_inspect_strict(spec: TrialSpec, traj: Trajectory) -> Verdict:
    """Table 4's inspection judge: the official judge passes and ≥ 90 % of the nodes are covered
    within a 1 m ball (same heading tolerance), so it never passes what the official one fails."""
    official = judge_nodes(spec, traj)
    strict = judge_nodes(spec, traj, "inspect-1m-90", radius_m=INSPECT_STRICT_M, fraction=INSPECT_STRICT_FRACTION)
    ok = official.success and strict.success
    return Verdict("inspect-1m-90", ok, strict.stages_done, strict.stages_total,
                   max(official.duration_s, strict.duration_s) if ok else None, strict.details)


def grasp_attempts(traj: Trajectory) -> list[dict]:
    """Every closing of the gripper with its window offsets and hold check (App. C, §3.3)."""
    if traj.gripper_position_ned_m is None or traj.object_position_ned_m is None:
        return []
    closed = traj.gripper_closed
    t = _rel_t(traj)
    closings = np.flatnonzero(closed & ~np.concatenate([[False], closed[:-1]]))
    rel = np.asarray(traj.object_position_ned_m) - np.asarray(traj.gripper_position_ned_m)
    out = []
    for i in closings:
        dx, dy, dz = world_to_heading(rel[i], traj.yaw_rad[i])
        in_window = abs(dy) <= GRASP_LATERAL_M and abs(dx) <= GRASP_LONGITUDINAL_M and abs(dz) <= GRASP_VERTICAL_M
        w = (t >= t[i]) & (t <= t[i] + HOLD_CHECK_S + 1e-9)
        covered = t[-1] >= t[i] + HOLD_CHECK_S - 1e-9
        slip = float(np.max(np.linalg.norm(rel[w] - rel[i], axis=1)))
        grip, obj = np.asarray(traj.gripper_position_ned_m), np.asarray(traj.object_position_ned_m)
        travel = float(np.max(np.linalg.norm(grip[w] - grip[i], axis=1)))
        lift = float(np.max(obj[i, 2] - obj[w, 2]))  # NED: up is −z
        held = bool(covered and closed[w].all() and slip <= HOLD_SLIP_M and travel >= HOLD_MIN_TRAVEL_M
                    and lift >= HOLD_MIN_LIFT_M)
        out.append({"t_s": float(t[i]), "dx_m": float(dx), "dy_m": float(dy), "dz_m": float(dz),
                    "in_window": bool(in_window), "held": held, "slip_m": slip, "travel_m": travel,
                    "lift_m": lift, "success": bool(in_window and held)})
    return out


def judge_grasp(spec: TrialSpec, traj: Trajectory, name: str = "official") -> Verdict:
    """Pick: some closing inside the window, then held through 2 s of motion, before the timeout.
    Duration: the time of that closing."""
    traj = traj.until(spec.episode_s)
    attempts = grasp_attempts(traj)
    good = [a for a in attempts if a["success"]]
    ok = bool(good)
    return Verdict(name, ok, int(ok), 1, good[0]["t_s"] if ok else None,
                   {"attempts": len(attempts), "first": attempts[0] if attempts else None})


def object_in_box(spec: TrialSpec, object_position_ned_m: np.ndarray) -> np.ndarray:
    """(N,) bool: the object's centre lies inside the box's inner volume (footprint, floor to rim)."""
    rel = np.atleast_2d(object_position_ned_m) - np.array(spec.box_position_ned_m)
    local = world_to_heading(rel, spec.box_yaw_rad)
    hx, hy = BOX.inner_half_size_m
    return (np.abs(local[:, 0]) <= hx) & (np.abs(local[:, 1]) <= hy) & (np.abs(local[:, 2]) <= BOX.height_m / 2)


def judge_transfer(spec: TrialSpec, traj: Trajectory, name: str = "official") -> Verdict:
    """Transport: stage 1 the grasp judge; stage 2 after it, the object ends inside the box with
    the gripper open. Duration: from t₀ to the first sample after which the object stays in."""
    traj = traj.until(spec.episode_s)
    g = judge_grasp(spec, traj, name)
    if not g.success:
        return Verdict(name, False, 0, 2, None, {"grasp": g.details})
    t = _rel_t(traj)
    inside = object_in_box(spec, traj.object_position_ned_m) & ~traj.gripper_closed & (t > g.duration_s)
    ok = bool(inside[-1])
    when = None
    if ok:
        outside = np.flatnonzero(~inside)
        when = float(t[outside[-1] + 1]) if outside.size else float(t[0])
    return Verdict(name, ok, 1 + int(ok), 2, when, {"grasp": g.details})


def judge_follow(spec: TrialSpec, traj: Trajectory, name: str = "official") -> Verdict:
    """Tracking: the episode runs to its end and, after 20 s, ≥ 90 % of samples lie within 1.5 m
    of the standoff point (3 m behind the boat along its heading, 0.5 m deeper)."""
    traj = traj.until(spec.episode_s)
    t = _rel_t(traj)
    target = np.array([standoff_point(*spec.boat.pose_at(ti)) for ti in t])
    err = np.linalg.norm(traj.position_ned_m - target, axis=1)
    after = t >= TRACK_ACQUIRE_S
    frac = float(np.mean(err[after] <= TRACK_TOLERANCE_M)) if after.any() else 0.0
    complete = t[-1] >= spec.episode_s - 0.05  # half a control step
    ok = bool(complete and frac >= TRACK_HELD_FRACTION)
    return Verdict(name, ok, int(ok), 1, float(t[-1]) if ok else None,
                   {"held_fraction": frac, "max_error_m": float(err[after].max()) if after.any() else None})


def _official(spec: TrialSpec, traj: Trajectory) -> Verdict:
    return {"goto": judge_goto, "scan": judge_nodes, "inspect": judge_nodes, "pick": judge_grasp,
            "transfer": judge_transfer, "follow": judge_follow}[spec.subfamily](spec, traj)


@dataclass(frozen=True)
class Judge:
    """A named judge and the sub-families it scores."""

    name: str
    applies_to: tuple[str, ...]
    score: Callable[[TrialSpec, Trajectory], Verdict]

    def __call__(self, spec: TrialSpec, traj: Trajectory) -> Verdict:
        if spec.subfamily not in self.applies_to:
            raise JudgeNotApplicable(f"judge {self.name!r} scores {self.applies_to}, not {spec.task!r}")
        return self.score(spec, traj)


def _strict(r: float) -> Judge:
    return Judge(f"strict-{r}", ("goto",), lambda s, tr: judge_goto(s, tr, f"strict-{r}", radius_m=r))


JUDGES: dict[str, Judge] = {
    j.name: j
    for j in (
        Judge("official", ("goto", "scan", "inspect", "pick", "transfer", "follow"), _official),
        *(_strict(r) for r in STRICT_RADII_M),
        Judge("inspect-1m-90", ("inspect",), judge_inspect_strict),
    )
}


def get_judge(name: str) -> Judge:
    """The judge registered as ``name`` (``official``, ``strict-1.0``, ``strict-0.5``,
    ``strict-0.25``, ``inspect-1m-90``)."""
    try:
        return JUDGES[name]
    except KeyError:
        raise KeyError(f"no judge {name!r}; known: {sorted(JUDGES)}") from None
