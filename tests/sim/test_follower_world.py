"""Box bookkeeping of the simulator: grasp under the fingertip, carry, release, DONE / PENDING."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dual_arm_sim.scenario import BoxPose, Scenario, Task
from dual_arm_sim.world import ACTIVE, DONE, PENDING, GripperRefused, World, WorldConfig

SIZE = (0.05, 0.05, 0.05)
DOWN = np.array([1.0, 0.0, 0.0, 0.0])      # xyzw: fingertip z axis pointing down, heading 0


def _down(yaw_rad: float) -> np.ndarray:
    return np.array([math.cos(yaw_rad / 2), math.sin(yaw_rad / 2), 0.0, 0.0])


def _world(**kwargs) -> World:
    tasks = (Task(7, BoxPose(0.1, 0.2, 0.025, 0.3), BoxPose(-0.1, -0.2, 0.025, -0.4), SIZE),
             Task(9, BoxPose(0.1, -0.1, 0.025, 0.0), BoxPose(0.2, 0.3, 0.025, 0.0), SIZE))
    config = WorldConfig(table_top_z_m=0.0, table_centre_xy=(0.0, 0.0), table_size_xy=(1.4, 1.0),
                         **kwargs)
    return World(Scenario(tasks, seed=None, cell_hash='test'), config)


def _above(pose: BoxPose, height_m: float = 0.05) -> np.ndarray:
    return pose.xyz() + np.array([0.0, 0.0, 0.025 + height_m])


def test_carry_to_the_place_pose_marks_done():
    world = _world()
    pick, place = world.scenario.tasks[0].pick, world.scenario.tasks[0].place
    assert world.grasp(0, _above(pick), _down(pick.yaw_rad)) == 0
    assert world.status == [ACTIVE, PENDING] and world.holding(0) == 0
    centre, _ = world.held_box_pose(0, _above(pick), _down(pick.yaw_rad))
    np.testing.assert_allclose(centre, _above(pick) - [0, 0, 0.025], atol=1e-12)  # top at fingertip
    assert world.release(0, _above(place), _down(place.yaw_rad)) == 0
    assert world.status == [DONE, PENDING] and world.holding(0) is None
    assert world.placement_error_m(0) < 1e-9
    assert world.poses[0].yaw_rad == pytest.approx(place.yaw_rad)
    assert world.location == [7, -1]


def test_box_moves_rigidly_with_the_gripper_keeping_its_offset():
    world = _world()
    pick = world.scenario.tasks[1].pick
    tip = _above(pick) + [0.01, -0.005, 0.0]                # grasped 1 cm off centre
    world.grasp(1, tip, _down(0.0))
    moved_tip = np.array([0.3, 0.1, 0.2])
    centre, quat = world.held_box_pose(1, moved_tip, _down(math.pi / 2))
    # the box sat at (-0.01, +0.005) from the fingertip; a quarter turn of the gripper turns it
    np.testing.assert_allclose(centre, moved_tip + [-0.005, -0.01, -0.025], atol=1e-12)
    assert world.box_pose(1, ((None, None), (moved_tip, _down(math.pi / 2))))[0] == pytest.approx(centre)
    world.release(1, moved_tip, _down(math.pi / 2))
    assert world.status[1] == PENDING                        # released elsewhere
    assert world.picks[1].x == pytest.approx(0.295) and world.picks[1].z == pytest.approx(0.025)
    assert world.picks[1].yaw_rad == pytest.approx(math.pi / 2)
    assert world.location == [-1, -1]
    assert world.grasp(0, _above(world.picks[1]), DOWN) == 1  # graspable again where it lies


def test_grasp_refusals_say_why():
    world = _world(grasp_reach_m=0.07)
    pick = world.scenario.tasks[0].pick
    with pytest.raises(GripperRefused, match='no PENDING box under the fingertip within 0.07 m; '
                                             'nearest is task id 7'):
        world.grasp(0, _above(pick, 0.10), DOWN)             # too high
    with pytest.raises(GripperRefused, match='nearest is task id 7'):
        world.grasp(0, _above(pick) + [0.04, 0.0, 0.0], DOWN)  # beside the top face
    world.grasp(0, _above(pick), DOWN)
    with pytest.raises(GripperRefused, match='already holding task id 7'):
        world.grasp(0, _above(pick), DOWN)
    with pytest.raises(GripperRefused, match='nearest is task id 9'):
        world.grasp(1, _above(pick), DOWN)                   # held boxes are not graspable
    assert world.status == [ACTIVE, PENDING]


def test_nearest_box_wins_and_done_boxes_are_not_grasped():
    world = _world()
    t0 = world.scenario.tasks[0]
    world.grasp(0, _above(t0.pick), DOWN)
    world.release(0, _above(t0.place), DOWN)
    with pytest.raises(GripperRefused, match='nearest is task id 9'):
        world.grasp(0, _above(t0.place), DOWN)


def test_release_refusals_change_nothing():
    world = _world()
    assert world.release(0, [0, 0, 0.1], DOWN) is None     # opening an empty gripper is fine
    world.grasp(0, _above(world.scenario.tasks[0].pick), DOWN)
    with pytest.raises(GripperRefused, match='no table below'):
        world.release(0, [2.0, 0.0, 0.1], DOWN)
    with pytest.raises(GripperRefused, match='would land on the box of task id 9'):
        world.release(0, _above(world.scenario.tasks[1].pick) + [0.02, 0, 0], DOWN)
    assert world.holding(0) == 0 and world.status[0] == ACTIVE


def test_reset_restores_the_scenario():
    world = _world()
    world.grasp(0, _above(world.scenario.tasks[0].pick), DOWN)
    world.release(0, _above(world.scenario.tasks[0].place), DOWN)
    world.reset()
    assert world.status == [PENDING, PENDING] and world.location == [-1, -1]
    assert world.poses[0] == world.scenario.tasks[0].pick


def test_bad_tolerances_are_rejected():
    with pytest.raises(ValueError, match='must be > 0'):
        _world(place_tolerance_m=0.0)
