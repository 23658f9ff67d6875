"""Following validated trajectories (cubic / linear interpolation, replacement, hold), without ROS.
The validator itself is specified in test_trajectory.py."""
from __future__ import annotations

import numpy as np
import pytest

from dual_arm_sim.trajectory import JointLimits, Tolerances, TrajectoryPoint, validate_trajectory
from dual_arm_sim.trajectory_follower import TrajectoryFollower, braking_trajectory, hold_target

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


# ------------------------------------------------------------------ the controller's braking stop
BRAKING = JointLimits(tuple(f'j{k}' for k in range(12)), np.full(12, -3.0), np.full(12, 3.0),
                      np.full(12, 2.0), np.full(12, 4.0))


def test_braking_stops_every_joint_over_the_same_time():
    q = np.zeros(12)
    v = np.zeros(12)
    v[0], v[7] = 2.0, -1.0
    q_stop, t_stop = hold_target(q, v, BRAKING)
    assert t_stop == pytest.approx(2.0 / 4.0)
    assert q_stop[0] == pytest.approx(0.5) and q_stop[7] == pytest.approx(-0.25) and q_stop[3] == 0.0
    stop = braking_trajectory(q, v, BRAKING)
    assert stop.times_s.tolist() == [0.0, pytest.approx(0.5)] and not np.any(stop.velocities[-1])
    np.testing.assert_allclose(stop.velocities[0], v)
    at_rest = braking_trajectory(np.ones(12), np.zeros(12), BRAKING)
    np.testing.assert_allclose(at_rest.positions, 1.0)
    assert at_rest.duration_s > 0.0             # strictly after "now", as a controller expects


def test_braking_stays_inside_the_limits():
    q_stop, _ = hold_target(np.full(12, 2.9), np.full(12, 2.0), BRAKING)
    assert np.all(q_stop <= 3.0)


def test_brake_decelerates_from_the_state_reached_without_a_jump():
    """Braked mid-motion, the follower goes on from where it is at its velocity, decelerates at
    no more than the limit and rests at the braking point: the stop needs no measured state."""
    names = BRAKING.joint_names
    q1 = np.linspace(-1.0, 1.0, 12)
    follower = TrajectoryFollower(np.zeros(12))
    follower.start(validate_trajectory(names, _points([0.0, 2.0], [np.zeros(12), q1], [np.zeros(12)] * 2),
                                       BRAKING, np.zeros(12)), t_s=0.0)
    q_then, v_then = follower.sample(1.0)
    assert np.max(np.abs(v_then)) > 0.5
    stop = follower.brake(1.0, BRAKING)
    q, v = follower.sample(1.0)
    np.testing.assert_allclose(q, q_then, atol=1e-12)
    np.testing.assert_allclose(v, v_then, atol=1e-12)
    times = 1.0 + np.linspace(0.0, stop.duration_s, 200)
    speeds = np.array([np.abs(follower.sample(t)[1]) for t in times])
    assert np.all(np.diff(speeds, axis=0) <= 1e-9)                        # only ever slower
    # the Hermite between (q, v) and (q + v t / 2, 0) is the uniform deceleration: exactly the limit
    assert np.max(np.abs(np.diff(speeds, axis=0)) / np.diff(times)[:, None]) <= 4.0 + 1e-6
    q_rest, v_rest = follower.sample(1.0 + stop.duration_s + 0.1)
    assert not np.any(v_rest) and not follower.moving(1.0 + stop.duration_s + 0.1)
    np.testing.assert_allclose(q_rest, stop.positions[-1], atol=1e-12)
