"""Following validated trajectories (cubic / linear interpolation, replacement, hold), without ROS.
The validator itself is specified in test_trajectory.py."""
from __future__ import annotations

import numpy as np
import pytest

from dual_arm_sim.trajectory import JointLimits, Tolerances, TrajectoryPoint, validate_trajectory
from dual_arm_sim.trajectory_follower import TrajectoryFollower

NAMES = ('a', 'b', 'c')
LIMITS = JointLimits(NAMES, np.array([-1.0, -2.0, -3.0]), np.array([1.0, 2.0, 3.0]))
FAR = Tolerances(joint_start_tolerances_rad={name: -1.0 for name in NAMES})   # start anywhere
Q0 = np.array([0.1, 0.2, 0.3])


def _points(times, positions, velocities=None):
    velocities = velocities if velocities is not None else [()] * len(times)
    return [TrajectoryPoint(p, v, (), (), t) for t, p, v in zip(times, positions, velocities)]


def _good(names=NAMES):
    q1 = [0.5, 1.0, -1.0]
    return _points([0.0, 1.0], [list(Q0[:len(names)]), q1[:len(names)]],
                   [[0.0] * len(names), [0.0] * len(names)])


def test_cubic_hermite_follows_positions_and_velocities():
    """Through every point with its velocity; C1 in between; holds at the end."""
    times = [0.0, 1.0, 2.5]
    pos = [list(Q0), [0.4, 0.0, 1.0], [0.9, -0.5, 2.0]]
    vel = [[0, 0, 0], [0.5, -0.4, 0.8], [0, 0, 0]]
    follower = TrajectoryFollower(Q0)
    follower.start(validate_trajectory(NAMES, _points(times, pos, vel), LIMITS, Q0), t_s=10.0)
    for t, p, v in zip(times, pos, vel):
        q, qd = follower.sample(10.0 + t)
        np.testing.assert_allclose(q, p, atol=1e-12)
        if t < times[-1]:
            np.testing.assert_allclose(qd, v, atol=1e-12)
    # velocity is the derivative of position (numerically) mid-segment
    h = 1e-6
    q_a, _ = follower.sample(11.7 - h)
    q_b, _ = follower.sample(11.7 + h)
    _, qd = follower.sample(11.7)
    np.testing.assert_allclose((q_b - q_a) / (2 * h), qd, atol=1e-5)
    assert follower.moving(12.4) and not follower.moving(12.5)
    q_end, qd_end = follower.sample(20.0)
    np.testing.assert_allclose(q_end, pos[-1])
    assert not qd_end.any()


def test_positions_only_interpolate_linearly():
    follower = TrajectoryFollower(Q0)
    traj = validate_trajectory(NAMES, _points([0.0, 2.0], [Q0, [0.5, 0.6, 0.7]]), LIMITS, Q0)
    follower.start(traj, t_s=0.0)
    q, qd = follower.sample(0.5)
    np.testing.assert_allclose(q, Q0 + 0.25 * (np.array([0.5, 0.6, 0.7]) - Q0))
    np.testing.assert_allclose(qd, (np.array([0.5, 0.6, 0.7]) - Q0) / 2.0)


def test_first_point_after_zero_is_reached_from_the_current_state():
    follower = TrajectoryFollower(Q0)
    traj = validate_trajectory(['b'], _points([2.0], [[1.0]], [[0.0]]), LIMITS, Q0, FAR)
    follower.start(traj, t_s=0.0)
    q, _ = follower.sample(0.0)
    np.testing.assert_allclose(q, Q0)
    q, qd = follower.sample(1.0)
    assert q[1] == pytest.approx(0.6) and qd[1] > 0        # smooth from rest to rest
    assert q[0] == Q0[0] and q[2] == Q0[2]                  # undriven joints hold
    np.testing.assert_allclose(follower.sample(3.0)[0], [0.1, 1.0, 0.3])


def test_new_trajectory_replaces_the_running_one_from_its_current_state():
    follower = TrajectoryFollower(Q0)
    follower.start(validate_trajectory(NAMES, _points([0.0, 2.0], [Q0, [0.9, 0.2, 0.3]],
                                                      [[0] * 3, [0] * 3]), LIMITS, Q0), t_s=0.0)
    q_mid, v_mid = follower.sample(1.0)
    assert v_mid[0] > 0
    second = validate_trajectory(['a'], _points([1.0], [[-0.5]], [[0.0]]), LIMITS, q_mid, FAR)
    follower.start(second, t_s=1.0)
    q, v = follower.sample(1.0)
    np.testing.assert_allclose(q, q_mid)                   # no jump
    np.testing.assert_allclose(v, v_mid, atol=1e-12)       # nor a velocity jump
    np.testing.assert_allclose(follower.sample(5.0)[0], [-0.5, 0.2, 0.3])


def test_delayed_start_holds_until_the_header_stamp():
    follower = TrajectoryFollower(Q0)
    traj = validate_trajectory(NAMES, _good(), LIMITS, Q0, start_delay_s=1.0)
    follower.start(traj, t_s=0.0)
    np.testing.assert_allclose(follower.sample(0.9)[0], Q0)
    assert follower.end_time_s() == pytest.approx(2.0)
    np.testing.assert_allclose(follower.sample(2.0)[0], [0.5, 1.0, -1.0])


def test_hold_stops_where_it_is():
    follower = TrajectoryFollower(Q0)
    follower.start(validate_trajectory(NAMES, _good(), LIMITS, Q0), t_s=0.0)
    q_half, _ = follower.sample(0.5)
    follower.hold(0.5)
    q, v = follower.sample(3.0)
    np.testing.assert_allclose(q, q_half)
    assert not v.any() and not follower.moving(3.0)
