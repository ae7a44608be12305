"""Each judge on hand-made trajectories just inside and just outside every tolerance (App. C, F)."""

import dataclasses

import numpy as np
import pytest

from sim.tasks import judges as J
from sim.tasks.geometry import heading_to_world
from sim.tasks.objects import BOX
from sim.tasks.schema import HOLD_CHECK_S, standoff_point
from sim.tasks.trajectory import Trajectory
from sim.tasks.worlds import trial_spec

DT = 0.1
EPS = 1e-3


def _polyline(points, speed=0.25, t0=0.0, yaws=None, yaw_else=0.0):
    """Samples along straight segments through ``points`` (every vertex sampled), 0.25 m/s.
    ``yaws``: yaw at each vertex; between vertices ``yaw_else``."""
    pts = [np.asarray(p, float) for p in points]
    pos, yaw, t = [pts[0]], [yaws[0] if yaws else yaw_else], [t0]
    for i in range(1, len(pts)):
        seg = pts[i] - pts[i - 1]
        n = max(1, int(np.ceil(np.linalg.norm(seg) / (speed * DT))))
        for k in range(1, n + 1):
            pos.append(pts[i - 1] + seg * k / n)
            yaw.append(yaws[i] if (yaws and k == n) else yaw_else)
            t.append(t[-1] + DT)
    return np.array(t), np.array(pos), np.array(yaw)


def _traj(points, **kw):
    t, p, y = _polyline(points, **kw)
    return Trajectory(t, p, y)


def _perp(a, b):
    d = np.subtract(b, a)[:2]
    d = d / np.linalg.norm(d)
    return np.array([-d[1], d[0], 0.0])


# ----- goto ---------------------------------------------------------------------------------------

GOTO = trial_spec("goto charge station", 0)
WPS = [np.array(g.position_ned_m) for g in GOTO.subgoals]


def _goto_traj(end_offset_m, via_offset_m=0.0, spec=GOTO):
    """Start → each intermediate waypoint passed sideways at ``via_offset_m`` (closest approach
    exactly there: the path runs parallel to the approach through it) → ``end_offset_m`` above the
    goal."""
    wps = [np.array(g.position_ned_m) for g in spec.subgoals]
    start = np.array(spec.start_position_ned_m)
    pts = [start]
    for w, prev in zip(wps[:-1], [start, *wps[:-2]]):
        along = (w - prev) / np.linalg.norm(w - prev)
        side = w + _perp(prev, w) * via_offset_m
        pts += [side - along, side, side + along]
    pts.append(wps[-1] + np.array([0.0, 0.0, -end_offset_m]))
    return _traj(pts)


@pytest.mark.parametrize("end,ok", [(1.0 - EPS, True), (1.0 + EPS, False)])
def test_goto_official_ball(end, ok):
    v = J.get_judge("official")(GOTO, _goto_traj(end))
    assert v.success == ok and v.judge == "official"
    assert (v.duration_s is not None) == ok


@pytest.mark.parametrize("end,ok", [(0.5 - EPS, True), (0.5 + EPS, False)])
def test_goto_tight_endpoint(end, ok):
    spec = trial_spec("goto charge station", 0, "tight_endpoint")
    assert J.get_judge("official")(spec, _goto_traj(end, spec=spec)).success == ok


def test_goto_timeout_at_180_s():
    t, p, y = _polyline([GOTO.start_position_ned_m, WPS[0], WPS[1]])
    assert J.get_judge("official")(GOTO, Trajectory(t, p, y)).success
    late = Trajectory(t * (250.0 / t[-1]), p, y)  # the same path, arriving at 250 s
    v = J.get_judge("official")(GOTO, late)
    assert not v.success and v.details["end_error_m"] > 1.0


@pytest.mark.parametrize("r", [1.0, 0.5, 0.25])
@pytest.mark.parametrize("delta,ok", [(-EPS, True), (EPS, False)])
def test_strict_goto_every_waypoint_within_radius(r, delta, ok):
    traj = _goto_traj(min(r, 1.0) - EPS if ok else 0.0, via_offset_m=r + delta)
    v = J.get_judge(f"strict-{r}")(GOTO, traj)
    assert v.success == ok
    if ok:
        assert v.stages_done == len(WPS)
    # The official judge does not care about the intermediate waypoint.
    assert J.get_judge("official")(GOTO, _goto_traj(0.0, via_offset_m=r + 0.3)).success


@pytest.mark.parametrize("r", [0.5, 0.25])
def test_strict_goto_judges_the_endpoint_by_the_goal_ball_as_the_official_judge_does(r):
    """App. F: every *intermediate* waypoint within the radius; the program ends a goto 0.9 m from
    its goal, so a radius on the last one too would fail every trial of every policy."""
    assert J.get_judge(f"strict-{r}")(GOTO, _goto_traj(0.9, via_offset_m=0.0)).success
    assert not J.get_judge(f"strict-{r}")(GOTO, _goto_traj(1.0 + EPS, via_offset_m=0.0)).success


def test_strict_judges_refuse_other_tasks():
    with pytest.raises(J.JudgeNotApplicable):
        J.get_judge("strict-0.5")(trial_spec("pick red shallow", 0), _goto_traj(0.0))
    with pytest.raises(J.JudgeNotApplicable):
        J.get_judge("inspect-1m-90")(trial_spec("scan ship modern", 0), _goto_traj(0.0))
    with pytest.raises(KeyError):
        J.get_judge("strict-2.0")


# ----- scan and inspection ------------------------------------------------------------------------

def _node_traj(spec, dist, yaw_err, bad=(), bad_dist=5.0):
    """Visit every node at ``dist`` from it (sideways) holding heading + ``yaw_err`` there, the
    nodes in ``bad`` at ``bad_dist``; between nodes the vehicle faces away (covers nothing). With
    nodes s apart, a vertex lies sqrt(s² + dist²) > dist from the neighbouring nodes."""
    nodes = list(spec.subgoals)
    side = _perp(nodes[0].position_ned_m, nodes[1].position_ned_m)
    away = nodes[0].heading_rad + np.pi
    pts, yaws = [np.array(spec.start_position_ned_m)], [away]
    for i, g in enumerate(nodes):
        pts.append(np.array(g.position_ned_m) + side * (bad_dist if i in bad else dist))
        yaws.append(g.heading_rad + yaw_err)
    return _traj(pts, yaws=yaws, yaw_else=away)


@pytest.mark.parametrize("task,r,tol", [("scan ship modern", 4.0, 1.0), ("scan ship ancient", 4.0, 1.0),
                                        ("inspect pipeline pool", 2.0, 0.5), ("inspect pipeline sea", 2.0, 0.5)])
def test_node_coverage_tolerances(task, r, tol):
    spec = trial_spec(task, 1)
    judge = J.get_judge("official")
    assert judge(spec, _node_traj(spec, r - EPS, tol - EPS)).success
    assert not judge(spec, _node_traj(spec, r + EPS, 0.0)).success
    assert not judge(spec, _node_traj(spec, 0.0, tol + EPS)).success
    v = judge(spec, _node_traj(spec, r - EPS, 0.0, bad=(2,), bad_dist=r + EPS))
    assert not v.success and v.stages_done == len(spec.subgoals) - 1


def test_inspect_1m_90_percent():
    spec = trial_spec("inspect pipeline pool", 2)
    strict = J.get_judge("inspect-1m-90")
    assert len(spec.subgoals) == 10
    assert strict(spec, _node_traj(spec, 1.0 - EPS, 0.0, bad=(4,), bad_dist=1.5)).success  # 9 of 10 in 1 m
    assert not strict(spec, _node_traj(spec, 1.0 - EPS, 0.0, bad=(4, 7), bad_dist=1.5)).success  # 8 of 10
    assert not strict(spec, _node_traj(spec, 1.0 + EPS, 0.0)).success
    assert J.get_judge("official")(spec, _node_traj(spec, 1.5, 0.0)).success


def test_inspect_strict_never_passes_what_official_fails():
    spec = trial_spec("inspect pipeline sea", 0)
    rng = np.random.default_rng(0)
    official, strict = J.get_judge("official"), J.get_judge("inspect-1m-90")
    seen_gap = False
    for _ in range(40):
        n = len(spec.subgoals)
        dists, errs = rng.uniform(0.0, 2.6, n), rng.uniform(0.0, 0.6, n)
        nodes = list(spec.subgoals)
        side = _perp(nodes[0].position_ned_m, nodes[1].position_ned_m)
        pts = [np.array(spec.start_position_ned_m)] + [np.array(g.position_ned_m) + side * d for g, d in zip(nodes, dists)]
        yaws = [0.0] + [g.heading_rad + e for g, e in zip(nodes, errs)]
        traj = _traj(pts, yaws=yaws, yaw_else=nodes[0].heading_rad + np.pi)
        o, s_ = official(spec, traj).success, strict(spec, traj).success
        assert o or not s_
        seen_gap |= o and not s_
    assert seen_gap


# ----- grasp --------------------------------------------------------------------------------------

PICK = trial_spec("pick red shallow", 3)
OBJ = np.array(PICK.object_position_ned_m)
YAW = 0.7


def _grasp_traj(offset_heading_m=(0.0, 0.0, 0.0), close_at_s=10.0, lift_s=2.5, slip=False, reopen_at=None,
                still=False, spec=PICK, obj0=OBJ, drag=False):
    """Gripper glides to (object − offset), closes at ``close_at_s``, then lifts at 0.1 m/s (drag:
    moves sideways at 0.1 m/s instead, the object along the floor with it)."""
    off_w = heading_to_world(np.asarray(offset_heading_m, float), YAW)
    grip_close = obj0 - off_w
    t = np.arange(0.0, close_at_s + lift_s + 1e-9, DT)
    n = len(t)
    grip = np.zeros((n, 3))
    obj = np.tile(obj0, (n, 1))
    closed = np.zeros(n)
    start = grip_close + np.array([-1.0, 0.0, -0.5])
    for i, ti in enumerate(t):
        if ti < close_at_s - 1e-9:
            a = ti / close_at_s
            grip[i] = start + (grip_close - start) * a
        else:
            lift = 0.0 if still else 0.1 * (ti - close_at_s)
            move = np.array([0.0, lift, 0.0]) if drag else np.array([0.0, 0.0, -lift])
            grip[i] = grip_close + move
            if not slip:
                obj[i] = obj0 + move
            closed[i] = 0.0 if (reopen_at is not None and ti >= reopen_at) else 0.015
    hull = grip - heading_to_world(np.array([0.35, 0.0, 0.3]), YAW)
    return Trajectory(t, hull, np.full(n, YAW), closed, grip, obj)


@pytest.mark.parametrize("axis,limit", [(1, 0.007), (0, 0.03), (2, 0.03)])
def test_grasp_window_on_each_axis(axis, limit):
    judge = J.get_judge("official")
    for sign in (-1, 1):
        inside = np.zeros(3)
        inside[axis] = sign * (limit - 1e-4)
        outside = np.zeros(3)
        outside[axis] = sign * (limit + 1e-4)
        assert judge(PICK, _grasp_traj(inside)).success
        assert not judge(PICK, _grasp_traj(outside)).success


def test_grasp_window_is_in_the_heading_frame():
    # 1 cm forward is fine, 1 cm sideways is not, whatever the yaw.
    assert J.get_judge("official")(PICK, _grasp_traj((0.01, 0.0, 0.0))).success
    assert not J.get_judge("official")(PICK, _grasp_traj((0.0, 0.01, 0.0))).success


def test_grasp_needs_a_hold_through_2_s_of_motion():
    judge = J.get_judge("official")
    assert judge(PICK, _grasp_traj()).duration_s == pytest.approx(10.0)
    assert not judge(PICK, _grasp_traj(slip=True)).success          # object stays on the floor
    assert not judge(PICK, _grasp_traj(reopen_at=11.5)).success     # dropped within 2 s
    assert not judge(PICK, _grasp_traj(still=True)).success         # no motion: nothing shown
    assert not judge(PICK, _grasp_traj(lift_s=HOLD_CHECK_S - 0.3)).success  # episode ends first
    assert judge(PICK, _grasp_traj(lift_s=HOLD_CHECK_S)).success


def test_an_object_dragged_along_the_floor_is_not_held():
    """Closed in the window, then gripper and object slide 20 cm sideways together: the gripper
    travelled, but the object never left the floor (the judge measured any travel until 2026-12-24)."""
    judge = J.get_judge("official")
    v = judge(PICK, _grasp_traj(drag=True))
    first = v.details["first"]
    assert first["in_window"] and first["travel_m"] >= 0.05 and first["lift_m"] < 0.01
    assert not first["held"] and not v.success
    assert judge(PICK, _grasp_traj()).success  # the same closing, lifted


def test_grasp_timeout_and_retries():
    judge = J.get_judge("official")
    assert not judge(PICK, _grasp_traj(close_at_s=178.5)).success  # hold would end after 180 s
    assert judge(PICK, _grasp_traj(close_at_s=177.9)).success
    # A failed closing, a reopening, then a good one: the grasp counts.
    a = _grasp_traj((0.0, 0.02, 0.0), close_at_s=5.0, lift_s=1.0, still=True)
    b = _grasp_traj(close_at_s=10.0)
    keep = b.t_s > a.t_s[-1] + 1e-9
    gripper = np.concatenate([a.gripper_m[:-1], [0.0], b.gripper_m[keep]])
    traj = Trajectory(np.concatenate([a.t_s, b.t_s[keep]]), np.concatenate([a.position_ned_m, b.position_ned_m[keep]]),
                      np.concatenate([a.yaw_rad, b.yaw_rad[keep]]), gripper,
                      np.concatenate([a.gripper_position_ned_m, b.gripper_position_ned_m[keep]]),
                      np.concatenate([a.object_position_ned_m, b.object_position_ned_m[keep]]))
    v = judge(PICK, traj)
    assert v.success and v.details["attempts"] == 2


# ----- transport ----------------------------------------------------------------------------------

TRANSFER = trial_spec("transfer red shallow", 4)


def _transfer_traj(end_local=(0.0, 0.0), keep_closed=False, grasp_offset=(0.0, 0.0, 0.0)):
    obj0 = np.array(TRANSFER.object_position_ned_m)
    g = _grasp_traj(grasp_offset, spec=TRANSFER, obj0=obj0)
    box = np.array(TRANSFER.box_position_ned_m)
    drop = box + heading_to_world(np.array([*end_local, 0.0]), TRANSFER.box_yaw_rad)
    t0 = g.t_s[-1]
    carry_t, carry_obj, _ = _polyline([g.object_position_ned_m[-1], drop + [0, 0, -0.4], drop], speed=0.2, t0=t0)
    carry_t, carry_obj = carry_t[1:], carry_obj[1:]
    off = g.gripper_position_ned_m[-1] - g.object_position_ned_m[-1]
    n = len(carry_t)
    grip = carry_obj + off
    closed = np.full(n, 0.015)
    if not keep_closed:
        closed[-5:] = 0.0
    return Trajectory(np.concatenate([g.t_s, carry_t]),
                      np.concatenate([g.position_ned_m, grip - [0.35, 0.0, 0.3]]),
                      np.concatenate([g.yaw_rad, np.full(n, YAW)]), np.concatenate([g.gripper_m, closed]),
                      np.concatenate([g.gripper_position_ned_m, grip]), np.concatenate([g.object_position_ned_m, carry_obj]))


def test_transfer_stages():
    judge = J.get_judge("official")
    hx, hy = BOX.inner_half_size_m
    ok = judge(TRANSFER, _transfer_traj((hx - EPS, -(hy - EPS))))
    assert ok.success and (ok.stages_done, ok.stages_total) == (2, 2)
    miss = judge(TRANSFER, _transfer_traj((hx + EPS, 0.0)))
    assert not miss.success and miss.stages_done == 1
    miss_y = judge(TRANSFER, _transfer_traj((0.0, hy + EPS)))
    assert not miss_y.success and miss_y.stages_done == 1
    held = judge(TRANSFER, _transfer_traj(keep_closed=True))
    assert not held.success and held.stages_done == 1
    no_grasp = judge(TRANSFER, _transfer_traj(grasp_offset=(0.0, 0.01, 0.0)))
    assert not no_grasp.success and no_grasp.stages_done == 0


def test_object_in_box_depth_limits():
    box = np.array(TRANSFER.box_position_ned_m)
    assert J.object_in_box(TRANSFER, box + [0, 0, BOX.height_m / 2 - EPS])[0]
    assert not J.object_in_box(TRANSFER, box + [0, 0, -(BOX.height_m / 2 + EPS)])[0]


# ----- tracking -----------------------------------------------------------------------------------

FOLLOW = trial_spec("follow boat", 2)


def _follow_traj(err_m, bad_fraction=0.0, end_s=None, early_err=0.0):
    t = np.arange(0.0, (end_s or FOLLOW.episode_s) + 1e-9, DT)
    target = np.array([standoff_point(*FOLLOW.boat.pose_at(ti)) for ti in t])
    err = np.full(len(t), err_m)
    after = np.flatnonzero(t >= J.TRACK_ACQUIRE_S)
    n_bad = int(round(bad_fraction * len(after)))
    err[after[:n_bad]] = 2.5
    err[t < J.TRACK_ACQUIRE_S] = early_err
    pos = target + np.array([0.0, 0.0, 1.0]) * err[:, None]
    return Trajectory(t, pos, np.zeros(len(t)))


def test_tracking_tolerance_and_held_fraction():
    judge = J.get_judge("official")
    assert judge(FOLLOW, _follow_traj(1.5 - EPS)).success
    assert not judge(FOLLOW, _follow_traj(1.5 + EPS)).success
    assert judge(FOLLOW, _follow_traj(0.0, bad_fraction=0.09)).success
    assert not judge(FOLLOW, _follow_traj(0.0, bad_fraction=0.11)).success
    assert judge(FOLLOW, _follow_traj(0.0, early_err=3.0)).success  # acquisition is free
    assert not judge(FOLLOW, _follow_traj(0.0, end_s=80.0)).success  # must last the episode


def test_verdict_validation():
    with pytest.raises(ValueError):
        J.Verdict("official", True, 1, 1, None)
    with pytest.raises(ValueError):
        J.Verdict("official", False, 2, 1, None)
    assert dataclasses.is_dataclass(J.Verdict)
