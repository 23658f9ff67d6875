"""The one trajectory validator (dual_arm_sim.trajectory) as a specification: every rule of the
joint_trajectory_controller plus the start-state and velocity rules, each accepted at its edge and
rejected just beyond it."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dual_arm_sim.trajectory import (
    JointLimits, Tolerances, TrajectoryPoint, TrajectoryRejected, validate_planned, validate_trajectory)
from dual_arm_sim.motion import Trajectory

NAMES = ('a', 'b', 'c')
VMAX = np.array([3.14, 3.14, 2.0])
LIMITS = JointLimits(NAMES, np.array([-1.0, -2.0, -3.0]), np.array([1.0, 2.0, 3.0]), VMAX)
Q0 = np.array([0.1, 0.2, 0.3])


def _points(times, positions, velocities=None):
    velocities = velocities if velocities is not None else [()] * len(times)
    return [TrajectoryPoint(p, v, (), (), t) for t, p, v in zip(times, positions, velocities)]


def _good(names=NAMES):
    q1 = [0.5, 1.0, -1.0]
    return _points([0.0, 2.0], [list(Q0[:len(names)]), q1[:len(names)]],
                   [[0.0] * len(names), [0.0] * len(names)])


def test_accepts_and_maps_joint_order():
    points = _points([0.0, 2.0], [[0.3, 0.1], [0.5, -0.5]], [[0, 0], [0, 0]])
    traj = validate_trajectory(['c', 'a'], points, LIMITS, Q0)
    assert traj.joint_indices.tolist() == [2, 0]
    assert traj.duration_s == 2.0 and traj.velocities.shape == (2, 2)


@pytest.mark.parametrize('names, points, match', [
    ([], _good(), 'empty joint_names'),
    (list(NAMES), [], 'empty points'),
    (['a', 'b', 'x'], _good(), "unknown joint 'x'"),
    (['a', 'b', 'a'], _good(), "joint 'a' appears twice"),
    (list(NAMES), _points([0.0, 1.0], [Q0, [0.5, 1.0]], [[0] * 3, [0] * 3]), 'point 1 has 2 positions'),
    (list(NAMES), _points([0.0, 1.0], [Q0, Q0], [[0] * 3, [0] * 2]), 'point 1 has 2 velocities'),
    (list(NAMES), [TrajectoryPoint(Q0, (0, 0, 0), (0,), (), 0.0)], 'point 0 has 1 accelerations'),
    (list(NAMES), _points([0.0, 1.0], [Q0, Q0], [[0] * 3, ()]), 'every point or at none'),
    (list(NAMES), _points([0.0, 1.0, 1.0], [Q0, Q0, Q0]), 'not strictly increasing at point 2'),
    (list(NAMES), _points([0.0, 2.0, 1.0], [Q0, Q0, Q0]), 'not strictly increasing at point 2'),
    (list(NAMES), _points([-1.0, 1.0], [Q0, Q0]), 'negative'),
    (list(NAMES), _points([0.0, 1.0], [Q0, [0.1, math.nan, 0.3]]), 'point 1 positions contain NaN'),
    (list(NAMES), _points([0.0, 1.0], [Q0, Q0], [[0] * 3, [0, math.inf, 0]]), 'velocities contain NaN'),
    (list(NAMES), _points([0.0, math.inf], [Q0, Q0]), 'time_from_start is not finite'),
    (list(NAMES), _points([0.0, 2.0], [Q0, [0.1, 0.2, 3.2]]), "joint 'c' position 3.2000 rad is beyond"),
    (list(NAMES), _points([0.0, 1.0], [Q0, Q0], [[0] * 3, [0, 0.01, 0]]), "velocity of joint 'b'"),
    (list(NAMES), _points([0.0, 1.0, 2.0], [Q0, Q0, Q0], [[0] * 3, [0, 0, 2.5], [0] * 3]),
     "point 1 joint 'c' velocity 2.5000 rad/s is beyond"),
    (list(NAMES), _points([0.0, 1.0], [[0.1, 0.2, 0.4], Q0]), "joint 'c' is 0.1000 rad from the current"),
])
def test_rejects(names, points, match):
    with pytest.raises(TrajectoryRejected, match=match):
        validate_trajectory(names, points, LIMITS, Q0)


def test_rejects_a_trajectory_that_ended_in_the_past():
    with pytest.raises(TrajectoryRejected, match='ends in the past'):
        validate_trajectory(NAMES, _good(), LIMITS, Q0, start_delay_s=-2.5)
    assert validate_trajectory(NAMES, _good(), LIMITS, Q0, start_delay_s=-0.5).start_delay_s == -0.5


# ------------------------------------------------------------------ where a trajectory starts
def test_a_first_point_2_rad_away_at_50_ms_is_rejected():
    """The commanded jump of issue 17: 2 rad in 0.05 s (40 rad/s) must not be followed."""
    q0 = np.zeros(3)
    points = _points([0.05, 1.0], [[0.0, 2.0, 0.0], [0.0, 2.0, 0.0]], [[0] * 3, [0] * 3])
    with pytest.raises(TrajectoryRejected, match="first point of joint 'b' is 2.0000 rad from the current"):
        validate_trajectory(NAMES, points, LIMITS, q0)


def test_start_tolerance_applies_wherever_the_first_point_lies_in_time():
    tolerances = Tolerances(start_tolerance_rad=0.05)
    for t_first in (0.0, 0.5, 3.0):
        near = _points([t_first, t_first + 1.0], [Q0 + [0.0, 0.049, 0.0], Q0], [[0] * 3, [0] * 3])
        validate_trajectory(NAMES, near, LIMITS, Q0, tolerances)
        far = _points([t_first, t_first + 1.0], [Q0 + [0.0, 0.051, 0.0], Q0], [[0] * 3, [0] * 3])
        with pytest.raises(TrajectoryRejected, match="joint 'b' is 0.0510 rad"):
            validate_trajectory(NAMES, far, LIMITS, Q0, tolerances)


def test_per_joint_start_tolerances_follow_joint_tolerance():
    """0 = the default, -1 = no limit, > 0 = that joint's own tolerance."""
    points = _points([1.0], [Q0 + [0.0, 0.3, 0.0]], [[0] * 3])
    with pytest.raises(TrajectoryRejected, match="joint 'b'"):
        validate_trajectory(NAMES, points, LIMITS, Q0, Tolerances(0.05, {'b': 0.0}))
    validate_trajectory(NAMES, points, LIMITS, Q0, Tolerances(0.05, {'b': -1.0}))
    validate_trajectory(NAMES, points, LIMITS, Q0, Tolerances(0.05, {'b': 0.31}))
    with pytest.raises(TrajectoryRejected, match='start tolerance 0.2900'):
        validate_trajectory(NAMES, points, LIMITS, Q0, Tolerances(0.05, {'b': 0.29}))
    with pytest.raises(ValueError, match='must be -1'):
        Tolerances(0.05, {'b': -0.5})


# ------------------------------------------------------------------ velocity limits of segments
def test_no_segment_may_need_more_than_the_velocity_limit():
    """1 rad of joint 'c' (limit 2 rad/s x 1.05 slack) over 0.5 s passes, over 0.45 s does not."""
    start = list(Q0)
    end = [Q0[0], Q0[1], Q0[2] + 1.0]
    validate_trajectory(NAMES, _points([0.0, 0.5], [start, end], [[0] * 3, [0] * 3]), LIMITS, Q0)
    with pytest.raises(TrajectoryRejected, match=r"segment point 0 -> point 1 of joint 'c' needs 2.222 rad/s"):
        validate_trajectory(NAMES, _points([0.0, 0.45], [start, end], [[0] * 3, [0] * 3]), LIMITS, Q0)


def test_the_segment_from_the_current_state_counts_too():
    """A first point within the start tolerance but reached too fast from the current state."""
    points = _points([0.001, 1.0], [Q0 + [0.04, 0, 0], Q0 + [0.04, 0, 0]], [[0] * 3, [0] * 3])
    with pytest.raises(TrajectoryRejected, match=r"segment the current state -> point 0 of joint 'a' needs 40.000"):
        validate_trajectory(NAMES, points, LIMITS, Q0)
    slow = _points([0.1, 1.0], [Q0 + [0.04, 0, 0], Q0 + [0.04, 0, 0]], [[0] * 3, [0] * 3])
    validate_trajectory(NAMES, slow, LIMITS, Q0)


def test_without_velocity_limits_only_the_controller_rules_apply():
    limits = JointLimits(NAMES, LIMITS.lower, LIMITS.upper)
    fast = _points([0.0, 0.01], [list(Q0), [0.9, 0.2, 0.3]], [[0] * 3, [0] * 3])
    validate_trajectory(NAMES, fast, limits, Q0)
    with pytest.raises(TrajectoryRejected, match='velocity limit'):
        validate_trajectory(NAMES, fast, LIMITS, Q0)


# ------------------------------------------------------------------ planned trajectories
def test_validate_planned_needs_every_joint_in_order_and_checks_the_same_rules():
    t = np.array([0.0, 1.0])
    pos = np.vstack([Q0, Q0 + [0.5, 0.0, 0.0]])
    validate_planned(Trajectory(list(NAMES), t, pos, np.zeros((2, 3))), LIMITS, Q0)
    with pytest.raises(TrajectoryRejected, match='differ from the controller'):
        validate_planned(Trajectory(list(NAMES[::-1]), t, pos, np.zeros((2, 3))), LIMITS, Q0)
    with pytest.raises(TrajectoryRejected, match='from the current state'):
        validate_planned(Trajectory(list(NAMES), t, pos, np.zeros((2, 3))), LIMITS, Q0 + 0.2)


def test_what_the_oracle_plans_passes_the_validator():
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.motion import MotionOracle
    from dual_arm_sim.scenario import sample_scenario

    cell = Cell()
    try:
        oracle = MotionOracle(cell, sample_scenario(cell, 4, seed=1))
        limits = JointLimits.from_cell(cell)
        plans = [oracle.plan_joint_action(cell.home_q(), i, -1) for i in range(4)]
        feasible = [p for p in plans if p.feasible]
        assert feasible, 'no feasible joint action in the test scenario'
        for plan in feasible:
            validate_planned(plan.transit.trajectory, limits, cell.home_q())
            validate_planned(plan.transfer.trajectory, limits, plan.transit.trajectory.positions[-1])
    finally:
        cell.close()
