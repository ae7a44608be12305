"""The task schema and program (App. C): advance rules, goal velocity and caps, standoff, reach."""

import numpy as np
import pytest

from sim.tasks.geometry import quat_from_yaw
from sim.tasks.program import DROP_ABOVE_BOX_M, TaskProgram, grasp_approach
from sim.tasks.schema import (
    ADVANCE_RULES, GRASP_TARGET_ABOVE_M, HOVER_ABOVE_M, HOVER_ALIGN_M, BoatPath, SubGoal, goal_velocity, standoff_point,
)

LEVEL = quat_from_yaw(0.0)


def _prog(*goals, **kw):
    return TaskProgram(tuple(goals), **kw)


def test_paper_thresholds_and_caps():
    r = ADVANCE_RULES
    assert (r["waypoint"].reach_m, r["waypoint"].v_max_m_s) == (0.9, 0.25)
    assert (r["scan_node"].reach_m, r["scan_node"].heading_tol_rad, r["scan_node"].v_max_m_s) == (3.5, 0.8, 0.22)
    assert (r["inspect_node"].reach_m, r["inspect_node"].heading_tol_rad, r["inspect_node"].v_max_m_s) == (1.5, 0.4, 0.20)
    assert r["follow"].v_max_m_s == 0.25 and r["follow"].soft_cap
    assert r["grasp"].reach_m == 0.10


@pytest.mark.parametrize("d,advances", [(0.89, True), (0.91, False)])
def test_goto_advances_within_0_9_m(d, advances):
    p = _prog(SubGoal("waypoint", (10.0, 0.0, 2.0)), SubGoal("waypoint", (20.0, 0.0, 2.0)))
    step = p.update((10.0 - d, 0.0, 2.0), LEVEL, 0.0)
    assert (p.index == 1) == advances and step.advanced == advances


@pytest.mark.parametrize("kind,d,err,advances", [
    ("scan_node", 3.49, 0.79, True), ("scan_node", 3.51, 0.0, False), ("scan_node", 1.0, 0.81, False),
    ("inspect_node", 1.49, 0.39, True), ("inspect_node", 1.51, 0.0, False), ("inspect_node", 0.5, 0.41, False),
])
def test_node_advance_needs_distance_and_heading(kind, d, err, advances):
    heading = 0.3
    p = _prog(SubGoal(kind, (0.0, 0.0, 3.0), heading_rad=heading))
    p.update((0.0, -d, 3.0), quat_from_yaw(heading - err), 0.0)
    assert p.done == advances


@pytest.mark.parametrize("kind,cap", [("waypoint", 0.25), ("scan_node", 0.22), ("inspect_node", 0.20)])
def test_goal_velocity_points_at_goal_and_is_capped(kind, cap):
    p = _prog(SubGoal(kind, (30.0, 40.0, 0.0), heading_rad=None if kind == "waypoint" else 0.0))
    step = p.update((0.0, 0.0, 0.0), LEVEL, 0.0)
    v = step.goal_velocity_world_m_s
    assert np.linalg.norm(v) == pytest.approx(cap)
    assert v / np.linalg.norm(v) == pytest.approx(np.array([0.6, 0.8, 0.0]))
    assert step.v_max_m_s == cap and not step.soft_cap


def test_goal_velocity_slows_near_the_goal():
    assert np.linalg.norm(goal_velocity(np.array([0.2, 0.0, 0.0]), 0.25)) == pytest.approx(0.1)
    assert np.all(goal_velocity(np.zeros(3), 0.25) == 0)


def test_body_frame_goal_velocity():
    p = _prog(SubGoal("waypoint", (10.0, 0.0, 0.0)))
    step = p.update((0.0, 0.0, 0.0), quat_from_yaw(np.pi / 2), 0.0)  # facing east, goal north
    assert step.goal_velocity_body_m_s == pytest.approx(np.array([0.0, -0.25, 0.0]), abs=1e-12)


def test_boat_path_and_standoff():
    boat = BoatPath((0.0, 0.0, 0.3), 0.0, 0.44, ((10.0, 0.0), (np.pi / 2 / 0.05, 0.05)))
    p10, h10 = boat.pose_at(10.0)
    assert p10 == pytest.approx([4.4, 0.0, 0.3]) and h10 == 0.0
    p_end, h_end = boat.pose_at(10.0 + np.pi / 2 / 0.05)
    radius = 0.44 / 0.05
    assert h_end == pytest.approx(np.pi / 2)
    assert p_end == pytest.approx([4.4 + radius, radius, 0.3])
    assert standoff_point(np.array([0.0, 0.0, 0.3]), 0.0) == pytest.approx([-3.0, 0.0, 0.8])


def test_following_matches_the_boat_with_a_soft_cap():
    boat = BoatPath((0.0, 0.0, 0.3), 0.0)
    p = _prog(SubGoal("follow", boat=boat))
    step = p.update((-3.0, 0.0, 0.8), LEVEL, 0.0)
    assert step.goal_velocity_world_m_s == pytest.approx([0.44, 0.0, 0.0])
    assert step.soft_cap and step.v_max_m_s == 0.25 and not p.done


@pytest.mark.parametrize("d,reach", [(0.099, True), (0.101, False)])
def test_within_reach_is_10_cm_of_the_object_target(d, reach):
    obj = (5.0, 0.0, 8.0)
    p = _prog(SubGoal("grasp", obj, heading_rad=0.0, symmetry=4))
    grip = np.array(obj) + np.array([0.0, 0.0, -GRASP_TARGET_ABOVE_M]) - np.array([d, 0.0, 0.0])
    step = p.update((0.0, 0.0, 7.0), LEVEL, 0.0, gripper_position_ned_m=grip)
    assert step.within_reach == reach


def test_grasp_lifts_then_advances_after_two_seconds_closed_and_deliver_releases():
    obj, box = (5.0, 0.0, 8.0), (8.0, 0.0, 7.85)
    p = _prog(SubGoal("grasp", obj, heading_rad=0.0), SubGoal("deliver", box))
    grip = np.array(obj)
    for i in range(20):
        step = p.update((0, 0, 7), LEVEL, i * 0.1, gripper_position_ned_m=grip, gripper_closed=True)
        assert step.kind == "grasp" and step.lift and step.goal_velocity_world_m_s[2] < 0
    step = p.update((0, 0, 7), LEVEL, 2.0, gripper_position_ned_m=grip, gripper_closed=True)
    assert step.kind == "deliver" and step.advanced
    drop = np.array(box) + np.array([0.0, 0.0, -DROP_ABOVE_BOX_M])
    step = p.update((0, 0, 7), LEVEL, 30.0, gripper_position_ned_m=drop, gripper_closed=True)
    assert step.release and not p.done
    p.update((0, 0, 7), LEVEL, 30.1, gripper_position_ned_m=drop, gripper_closed=False)
    assert p.done


def test_grasp_yaw_error_folds_by_symmetry():
    g = SubGoal("grasp", (0.0, 0.0, 0.0), heading_rad=0.0, symmetry=2)
    assert g.yaw_error_rad(np.pi - 0.1) == pytest.approx(0.1)


def test_subgoal_validation():
    with pytest.raises(ValueError):
        SubGoal("scan_node", (0.0, 0.0, 0.0))  # needs a heading
    with pytest.raises(ValueError):
        SubGoal("follow")  # needs a boat
    with pytest.raises(ValueError):
        TaskProgram(())


def test_grasp_approach_comes_from_above_until_aligned():
    obj = np.array([5.0, 0.0, 8.0])
    p = _prog(SubGoal("grasp", tuple(obj), heading_rad=0.0))
    target = obj + np.array([0.0, 0.0, -GRASP_TARGET_ABOVE_M])
    off = np.array([-0.5, 0.2, -0.3])  # gripper behind, beside and above the target
    step = p.update((0, 0, 7), LEVEL, 0.0, gripper_position_ned_m=target + off)
    hover = -off + np.array([0.0, 0.0, -HOVER_ABOVE_M])
    assert step.goal_velocity_world_m_s == pytest.approx(goal_velocity(hover, 0.25))
    assert step.displacement_ned_m == pytest.approx(-off), "the displacement itself stays the true one"
    aligned = np.array([0.02, 0.01, -0.3])  # horizontally within 3 cm: straight down onto the target
    step = p.update((0, 0, 7), LEVEL, 0.1, gripper_position_ned_m=target + aligned)
    assert np.hypot(*aligned[:2]) < HOVER_ALIGN_M
    assert step.goal_velocity_world_m_s == pytest.approx(goal_velocity(-aligned, 0.25))
    assert grasp_approach(-aligned) == pytest.approx(-aligned)



def test_default_gripper_offset_is_the_runtimes_lever_arm():
    # the runtime's lever arm is checked against the MJCF's TCP (tests/test_runtime_reach.py)
    from aquawam_edge.planner import PlannerConfig
    from sim.tasks.program import GRIPPER_OFFSET_BODY_M

    np.testing.assert_allclose(GRIPPER_OFFSET_BODY_M, PlannerConfig().gripper_in_body_m, atol=1e-12)
