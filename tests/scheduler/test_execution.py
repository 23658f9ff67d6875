"""The executor's ROS-free core: goal rules, trajectory checks, monitoring, holds, fault injection."""
from __future__ import annotations

import math

import numpy as np
import pytest

from dual_arm_scheduler.core.execution import (
    ACTIVE, DONE, PENDING, ExecutionConfig, FaultInjector, InvalidGoal, MotionStatus,
    TrajectoryMonitor, WorkspaceSnapshot, check_safety_rule, clip_measured,
    execution_phases, interpolate_positions, measurement_fresh,
    parse_fail_actions, phase_progress, resolve_joint_action, resolve_place_held, start_deviation_rad)
from dual_arm_sim.trajectory import JointLimits, validate_planned
from dual_arm_sim.motion import IDLE, Trajectory
from dual_arm_sim.scenario import BoxPose, Task

NAMES = tuple(f'{arm}_joint{k}' for arm in ('left', 'right') for k in range(1, 7))
LIMITS = JointLimits(NAMES, np.full(12, -3.0), np.full(12, 3.0), np.full(12, 2.0), np.full(12, 4.0))
SIZE = (0.05, 0.05, 0.05)


def _task(task_id: int, x: float, y: float) -> Task:
    return Task(task_id, BoxPose(x, y, 0.025, 0.0), BoxPose(-x, -y, 0.025, 0.0), SIZE)


def _snapshot(status=(PENDING, PENDING, PENDING), holding=(IDLE, IDLE), location=(IDLE, IDLE)):
    tasks = (_task(10, 0.1, 0.2), _task(11, 0.1, -0.2), _task(12, 0.15, 0.2))
    return WorkspaceSnapshot(tasks, tuple(status), NAMES, np.linspace(-1, 1, 12), holding, location)


def _ramp(duration_s: float = 1.0, points: int = 11) -> Trajectory:
    """A joint-space ramp of joint 0 from 0 to 1 rad, rest to rest (smoothstep)."""
    t = np.linspace(0.0, duration_s, points)
    s = t / duration_s
    pos = np.zeros((points, 12))
    vel = np.zeros((points, 12))
    pos[:, 0] = 3 * s ** 2 - 2 * s ** 3
    vel[:, 0] = (6 * s - 6 * s ** 2) / duration_s
    return Trajectory(list(NAMES), t, pos, vel)


# ------------------------------------------------------------------ workspace snapshot
def test_snapshot_indices_done_mask_and_locations():
    snap = _snapshot(status=(DONE, PENDING, PENDING), location=(10, IDLE))
    assert snap.task_ids == [10, 11, 12] and snap.index_of(12) == 2 and snap.index_of(IDLE) == IDLE
    np.testing.assert_array_equal(snap.done_mask(), [True, False, False])
    assert snap.location_indices() == (0, IDLE)
    assert snap.scenario('abc').tasks == snap.tasks and snap.scenario('abc').cell_hash == 'abc'
    reordered = tuple(reversed(NAMES))
    np.testing.assert_allclose(snap.configuration(reordered), snap.positions[::-1])
    with pytest.raises(KeyError, match='task id 99'):
        snap.index_of(99)


@pytest.mark.parametrize('kwargs, message', [
    (dict(status=(PENDING, 7, PENDING)), 'unknown task status 7'),
    (dict(holding=(55, IDLE)), 'left arm holding unknown task id 55'),
    (dict(location=(IDLE, 42)), 'right arm location unknown task id 42'),
])
def test_snapshot_rejects_inconsistent_states(kwargs, message):
    with pytest.raises(ValueError, match=message):
        _snapshot(**kwargs)


def test_snapshot_rejects_missing_joint_in_configuration():
    with pytest.raises(ValueError, match='joint left_joint9 missing'):
        _snapshot().configuration(['left_joint9'])


# ------------------------------------------------------------------ goal validation
def test_resolve_joint_action_maps_ids_to_indices():
    snap = _snapshot()
    assert resolve_joint_action(snap, 12, 10) == (2, 0)
    assert resolve_joint_action(snap, IDLE, 11) == (IDLE, 1)


@pytest.mark.parametrize('ids, snapshot_kwargs, message', [
    ((IDLE, IDLE), {}, 'both arms idle'),
    ((10, 10), {}, 'task id 10 given to both arms'),
    ((99, 10), {}, r'left task id 99 is unknown \(known ids: \[10, 11, 12\]\)'),
    ((10, 11), dict(status=(PENDING, DONE, PENDING)), 'right task id 11 is DONE, not PENDING'),
    ((10, 11), dict(status=(ACTIVE, PENDING, PENDING), holding=(10, IDLE)), 'left task id 10 is ACTIVE'),
    ((11, IDLE), dict(status=(ACTIVE, PENDING, PENDING), holding=(IDLE, 10)),
     'the right arm already holds task id 10'),
])
def test_resolve_joint_action_rejects_bad_goals(ids, snapshot_kwargs, message):
    with pytest.raises(InvalidGoal, match=message):
        resolve_joint_action(_snapshot(**snapshot_kwargs), *ids)


def test_a_held_box_must_be_placed_before_anything_else():
    held = _snapshot(status=(ACTIVE, PENDING, PENDING), holding=(10, IDLE))
    assert resolve_place_held(held, 10, IDLE) == (0, IDLE)
    assert resolve_place_held(_snapshot(), 10, 11) is None       # empty grippers: a normal goal
    with pytest.raises(InvalidGoal, match=r'the left arm holds task id 10: the next joint action must '
                                          r'place it, goal \(10, -1\); got \(10, 11\)'):
        resolve_place_held(held, 10, 11)
    with pytest.raises(InvalidGoal, match='place it first'):
        resolve_joint_action(held, 11, IDLE)


def test_safety_rule_message_gives_distances():
    snap = _snapshot()
    check_safety_rule(snap, 0, 1, lambda i, j: True, 0.1)
    with pytest.raises(InvalidGoal, match=r'tasks 10 and 12 break the safety rule: picks 0.050 m and '
                                          r'places 0.050 m apart, 0.100 m needed'):
        check_safety_rule(snap, 0, 2, lambda i, j: False, 0.1)


def test_clip_measured_clips_a_hair_and_rejects_far_outside():
    q = np.zeros(12)
    q[3] = 3.0005
    assert clip_measured(q, LIMITS)[3] == 3.0
    q[3] = 3.1
    with pytest.raises(ValueError, match='left_joint4 = 3.1000 rad is outside its limits'):
        clip_measured(q, LIMITS)


# ------------------------------------------------------------------ phases and progress
def test_phases_of_a_real_oracle_plan(cell_oracle):
    cell, oracle, left, right = cell_oracle
    plan = oracle.plan_joint_action(cell.home_q(), left, right)
    phases = execution_phases(plan)
    assert [p.name for p in phases] == ['transit', 'transfer']
    assert [p.gripper_phase for p in phases] == ['grasp', 'release']
    assert [p.close for p in phases] == [True, False]
    assert phases[0].gripper_arms == (True, True)
    limits = JointLimits.from_cell(cell)
    validate_planned(phases[0].trajectory, limits, cell.home_q())   # what the oracle makes, a controller accepts
    validate_planned(phases[1].trajectory, limits, phases[0].trajectory.positions[-1])
    assert phases[0].duration_s + phases[1].duration_s == pytest.approx(plan.cost_s)
    np.testing.assert_allclose(phases[1].trajectory.positions[0], phases[0].trajectory.positions[-1])
    idle = oracle.plan_joint_action(cell.home_q(), IDLE, right)
    assert execution_phases(idle)[0].gripper_arms == (False, True)


def test_phases_refuse_an_infeasible_plan(cell_oracle):
    cell, oracle, left, _ = cell_oracle
    plan = oracle.plan_joint_action(cell.home_q(), left, left)
    assert not plan.feasible
    with pytest.raises(ValueError, match='infeasible joint action plan'):
        execution_phases(plan)


def test_progress_is_monotone_and_weighted_by_duration(cell_oracle):
    cell, oracle, left, right = cell_oracle
    phases = execution_phases(oracle.plan_joint_action(cell.home_q(), left, right))
    sequence = [(0, f, False) for f in np.linspace(0, 1, 5)] + [(0, 0.5, True), (1, 0.0, False),
                                                                 (1, 1.0, False), (1, 1.0, True)]
    values = [phase_progress(phases, k, f, g) for k, f, g in sequence]
    assert values == sorted(values) and values[0] == 0.0 and values[-1] == pytest.approx(1.0)
    total = sum(p.duration_s for p in phases) + 1.0   # two gripper phases of 0.5 s each
    assert values[4] == pytest.approx(phases[0].duration_s / total)


# ------------------------------------------------------------------ monitoring
def test_time_limit_follows_moveit():
    config = ExecutionConfig(time_scale=4.0, time_limit_scaling=1.1, time_limit_margin_s=0.5)
    assert config.time_limit_wall_s(2.0) == pytest.approx(2.0 / 4.0 * 1.1 + 0.5)


@pytest.mark.parametrize('kwargs, message', [
    (dict(time_scale=0.0), 'time_scale must be a finite number > 0'),
    (dict(goal_tolerance_rad=-0.01), 'goal_tolerance_rad'),
    (dict(time_limit_margin_s=-1.0), 'time_limit_margin_s must be >= 0'),
    (dict(path_tolerance_rad=math.nan), 'path_tolerance_rad must be a finite number'),
])
def test_execution_config_rejects_bad_values(kwargs, message):
    with pytest.raises(ValueError, match=message):
        ExecutionConfig(**kwargs)


def test_interpolation_is_linear_between_samples_and_clamped():
    traj = _ramp(1.0, 3)
    np.testing.assert_allclose(interpolate_positions(traj, [-1.0, 0.25, 0.5, 2.0])[:, 0], [0, 0.25, 0.5, 1])


def _follow(traj: Trajectory, config: ExecutionConfig, lag_s: float = 0.0, scale_time: float = 1.0,
            until_s: float = 3.0, offset_rad: float = 0.0):
    """Feed the monitor a follower that plays `traj` slower by scale_time and lags by lag_s."""
    monitor = TrajectoryMonitor(traj, config, start_wall_s=100.0)
    for now in np.arange(100.0, 100.0 + until_s, 0.01):
        t_cell = (now - 100.0 - lag_s) * config.time_scale / scale_time
        q = interpolate_positions(traj, [t_cell])[0] + offset_rad
        moving = 0.0 < t_cell < traj.duration_s
        v = np.full(12, 0.5) if moving else np.zeros(12)
        status = monitor.update(now, q, v)
        if status is not MotionStatus.RUNNING:
            return status, now - 100.0, monitor
    return MotionStatus.RUNNING, until_s, monitor


def test_monitor_succeeds_once_the_arms_rest_at_the_goal_despite_measurement_lag():
    config = ExecutionConfig(time_scale=2.0)
    status, elapsed_s, monitor = _follow(_ramp(1.0), config, lag_s=0.05)
    assert status is MotionStatus.SUCCEEDED
    assert 0.5 <= elapsed_s <= 0.6          # 1 s of cell time at 2x, plus the lag
    assert monitor.max_path_deviation_rad < 1e-9   # on the path, late: the lag is forgiven


def test_monitor_reports_path_deviation_and_time_out():
    config = ExecutionConfig(time_scale=1.0, path_tolerance_rad=0.1, path_lag_s=0.05)
    status, _, monitor = _follow(_ramp(1.0), config, offset_rad=0.2)
    assert status is MotionStatus.PATH_TOLERANCE_VIOLATED and monitor.max_path_deviation_rad > 0.1
    unchecked = ExecutionConfig(time_scale=1.0, path_tolerance_rad=0.0, time_limit_margin_s=0.2)
    status, elapsed_s, _ = _follow(_ramp(1.0), unchecked, scale_time=3.0)   # arms 3x too slow
    assert status is MotionStatus.TIMED_OUT and elapsed_s == pytest.approx(1.0 * 1.1 + 0.2, abs=0.02)


def test_a_late_start_is_not_a_path_deviation_until_the_controller_confirms_it():
    """The controller starts the trajectory 0.3 s after it was sent (a loaded machine; path_lag_s
    0.1): with the start unconfirmed, arms still at the first point are on the path; once the
    controller's start is confirmed the trajectory's clock runs from it, and arms that then fall
    behind are off their path."""
    config = ExecutionConfig(time_scale=1.0, path_tolerance_rad=0.1, path_lag_s=0.1)
    traj = _ramp(1.0)
    q0 = traj.positions[0]
    confirmed = TrajectoryMonitor(traj, config, start_wall_s=0.0)
    assert confirmed.update(0.3, q0, np.zeros(12)) is MotionStatus.PATH_TOLERANCE_VIOLATED
    monitor = TrajectoryMonitor(traj, config, start_wall_s=0.0, start_confirmed=False)
    assert monitor.update(0.3, q0, np.zeros(12)) is MotionStatus.RUNNING
    monitor.confirm_start(0.3)
    assert monitor.progress(0.8) == pytest.approx(0.5)
    q_half = interpolate_positions(traj, np.array([0.5]))[0]
    assert monitor.update(0.8, q_half, np.full(12, 0.5)) is MotionStatus.RUNNING
    assert monitor.update(1.1, q_half, np.zeros(12)) is MotionStatus.PATH_TOLERANCE_VIOLATED


def test_monitor_waits_for_the_arms_to_stop():
    config = ExecutionConfig()
    traj = _ramp(0.5)
    monitor = TrajectoryMonitor(traj, config, start_wall_s=0.0)
    q_goal = traj.positions[-1]
    assert monitor.update(1.0, q_goal, np.full(12, 0.2)) is MotionStatus.RUNNING     # still moving
    assert monitor.update(1.0, q_goal + 0.02, np.zeros(12)) is MotionStatus.RUNNING  # outside tolerance
    assert monitor.update(1.0, q_goal + 0.005, np.zeros(12)) is MotionStatus.SUCCEEDED
    assert start_deviation_rad(traj, traj.positions[0] + 0.003) == pytest.approx(0.003)


# ------------------------------------------------------------------ hold
def test_only_a_fresh_measurement_may_anchor_a_hold():
    assert measurement_fresh(0.05, 0.2) and measurement_fresh(0.2, 0.2)
    assert not measurement_fresh(5.0, 0.2)                 # the 5 s SIGSTOP of issue 17
    assert not measurement_fresh(math.inf, 0.2) and not measurement_fresh(math.nan, 0.2)


# ------------------------------------------------------------------ fault injection
def test_fault_injector_fails_each_listed_action_once():
    injector = FaultInjector(parse_fail_actions(['3,-1', ' 4 , 5 ']))
    assert injector.should_fail(3, -1) and not injector.should_fail(3, -1)
    assert not injector.should_fail(5, 4) and injector.should_fail(4, 5)
    assert injector.injected == [(3, -1), (4, 5)]


@pytest.mark.parametrize('entry', ['3', '3,4,5', 'a,b', '3;4'])
def test_parse_fail_actions_names_the_bad_entry(entry):
    with pytest.raises(ValueError, match=f'fail_actions entry {entry!r}'):
        parse_fail_actions(['1,2', entry])


# ------------------------------------------------------------------ fixtures
@pytest.fixture(scope='module')
def cell_oracle():
    """A real cell and oracle, and a joint action in which both arms have a task (home start)."""
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.motion import MotionOracle
    from dual_arm_sim.scenario import sample_scenario

    cell = Cell()
    oracle = MotionOracle(cell, sample_scenario(cell, 6, seed=3))
    q = cell.home_q()
    pair = next(((i, j) for i in range(6) for j in range(6)
                 if i != j and oracle.plan_joint_action(q, i, j).feasible), None)
    assert pair is not None, 'no feasible two-arm joint action in the test scenario'
    yield cell, oracle, pair[0], pair[1]
    cell.close()


def test_motion_clock_follows_the_cell_pauses_with_it_runs_on_when_silent_and_never_jumps():
    from dual_arm_scheduler.core.clocks import MotionClock

    wall = [100.0]
    clock = MotionClock(silent_s=0.5, wall_s=lambda: wall[0])
    assert clock.now_s(0.0, alive=True) == 0.0          # a ROS clock before its first /clock: no reading
    assert clock.of_cell_s(12.0) is None                # so no cell stamp can be placed on this clock
    wall[0] += 0.5
    assert clock.now_s(0.0, alive=True) == pytest.approx(0.5)   # wall rate meanwhile (a motion may be timed)
    wall[0] += 0.1
    assert clock.now_s(300.0, alive=True) == pytest.approx(0.6)   # the first reading, 300 s on: no jump ahead
    assert clock.of_cell_s(299.9) == pytest.approx(0.5)   # a cell stamp, on this clock
    wall[0] += 1.0
    assert clock.now_s(301.0, alive=True) == pytest.approx(1.6)   # with the cell's clock
    wall[0] += 1.0
    assert clock.now_s(301.0, alive=True) == pytest.approx(1.6)   # paused: the cell's clock stands, so does this
    wall[0] += 3.0
    assert clock.now_s(301.0, alive=False) == pytest.approx(4.6)  # silent: wall rate from where it stood
    wall[0] += 1.0
    assert clock.now_s(320.0, alive=True) == pytest.approx(5.6)   # back, far ahead: on from here
    assert clock.now_s(320.5, alive=True) == pytest.approx(6.1)   # and then with the cell again
    assert clock.now_s(0.1, alive=True) == pytest.approx(6.1)     # a restarted cell clock: followed from here
    assert clock.now_s(1.1, alive=True) == pytest.approx(7.1)
    assert clock.of_cell_s(1.1) == pytest.approx(7.1)


def test_cell_rate_measures_the_cell_clock_keeps_it_while_paused_and_restarts_with_the_clock():
    from dual_arm_scheduler.core.clocks import CellRate

    rate = CellRate(window_s=2.0, min_span_s=0.3, default=1.0)
    rate.observe(10.0, 0.0)
    assert rate.rate() == 1.0 and not rate.measured()  # not measured yet: the default
    for k in range(1, 101):                            # 100 Hz, the cell at 3x real time
        rate.observe(10.0 + 0.01 * k, 0.03 * k)
    assert rate.rate() == pytest.approx(3.0) and rate.measured()
    for k in range(1, 301):                            # paused for 3 s: stamps stand still
        rate.observe(11.0 + 0.01 * k, 3.0)
    assert rate.rate() == pytest.approx(3.0)           # the rate the cell runs at, not 0
    for k in range(1, 301):                            # resumed at 0.5x
        rate.observe(14.0 + 0.01 * k, 3.0 + 0.005 * k)
    assert rate.rate() == pytest.approx(0.5)
    rate.observe(17.1, 0.0)                            # a restarted cell: its clock from 0 again
    for k in range(1, 51):
        rate.observe(17.1 + 0.01 * k, 0.02 * k)
    assert rate.rate() == pytest.approx(2.0)
