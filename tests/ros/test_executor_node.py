"""The executor node over real DDS: simulator and executor as separate processes, the test as client.

Also the message conversions (nodes/conversions.py) that every node shares, without DDS.
"""
from __future__ import annotations

import math
import sys
import time
import uuid

import numpy as np
import pytest

from harness import answer_resending, answers_parameter_requests, wait_for

pytestmark = pytest.mark.ros

N_TASKS, SEED = 6, 2
START_TIMEOUT_S = 40.0
FAST, SLOW = 2.0, 0.25         # time_scale of the quick tests, and of the cancel test (slower)
STOP_MARGIN_S = 0.5            # wall seconds allowed beyond the braking time after a cancel
TIME_LIMIT_MARGIN_S = 2.0      # the executor's time_limit_margin_s here (suite.yaml's)


# ------------------------------------------------------------------ the scenario, seen by the core
@pytest.fixture(scope='module')
def actions():
    """From the scenario the simulator samples (same cell, n, seed): a feasible two-arm joint
    action, a pair the safety rule forbids, and the plan of the feasible one."""
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.motion import MotionOracle
    from dual_arm_sim.scenario import sample_scenario

    cell = Cell()
    scenario = sample_scenario(cell, N_TASKS, SEED)
    oracle = MotionOracle(cell, scenario)
    pairs = [(i, j) for i in range(N_TASKS) for j in range(N_TASKS) if i != j]
    home = cell.home_q()
    feasible = next(((i, j) for i, j in pairs if oracle.plan_joint_action(home, i, j).feasible), None)
    unsafe = next(((i, j) for i, j in pairs if not oracle.safety_ok(i, j)), None)
    assert feasible and unsafe, f'scenario (n={N_TASKS}, seed={SEED}) lacks a feasible or an unsafe pair'
    plan = oracle.plan_joint_action(cell.home_q(), *feasible)
    ids = [t.id for t in scenario.tasks]
    # the longest braking from full speed at the acceleration limits, in cell seconds
    braking_s = float(np.max(cell.velocity_limits / cell.acceleration_limits))
    yield dict(ids=ids, scenario=scenario, plan=plan, home=cell.home_q(), braking_s=braking_s,
               feasible=(ids[feasible[0]], ids[feasible[1]]), unsafe=(ids[unsafe[0]], ids[unsafe[1]]))
    cell.close()


# ------------------------------------------------------------------ the test's side of the wire
class Client:
    """Action client plus what a cell controller can watch: states, markers, trajectories, and the
    goals' feedback. Feedback is read from the action's feedback topic, not through the client's
    feedback callback: rclpy removes that callback when the result arrives, and feedback and
    result travel separately, so under load the last feedback messages came after the result and
    were dropped."""

    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticStatus
        from dual_arm_scheduler.ros.action_client import RaceFreeActionClient
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory
        from visualization_msgs.msg import MarkerArray

        from dual_arm_msgs.action import ExecuteJointAction
        from dual_arm_msgs.msg import WorkspaceState

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node = node
        self.joint_states: list = []
        self.states: list = []
        self.markers: list = []
        self.trajectories: list = []
        self.on_cell_clock: list = []         # (stamp on the cell's clock [s], q, v) of each joint_states
        self.controller_reports: list = []    # the simulator's arm_controller/status
        node.create_subscription(JointState, 'joint_states', self._on_joint_state, qos_profile_sensor_data)
        node.create_subscription(DiagnosticStatus, 'arm_controller/status', self.controller_reports.append,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(WorkspaceState, 'workspace/state', self.states.append, latched)
        node.create_subscription(MarkerArray, 'workspace/markers', self.markers.append, latched)
        node.create_subscription(JointTrajectory, 'arm_controller/joint_trajectory', self.trajectories.append,
                                 QoSProfile(depth=10))
        self.action = RaceFreeActionClient(node, ExecuteJointAction, 'executor/execute_joint_action')
        self._feedback_by_goal: dict[bytes, list] = {}
        node.create_subscription(ExecuteJointAction.Impl.FeedbackMessage,
                                 'executor/execute_joint_action/_action/feedback', self._on_feedback,
                                 QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def _on_feedback(self, msg) -> None:
        received = self._feedback_by_goal.get(bytes(msg.goal_id.uuid))
        if received is not None:
            received.append(msg)

    def _on_joint_state(self, msg) -> None:
        q, v = np.asarray(msg.position), np.asarray(msg.velocity)
        self.joint_states.append((time.monotonic(), q, v))
        self.on_cell_clock.append((msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec, q, v))

    def brakes(self) -> list[tuple[float, float]]:
        """(start, end) on the cell's clock of each braking hold the simulator accepted (the stop:
        a trajectory of no points)."""
        spans = []
        for report in self.controller_reports:
            values = {kv.key: kv.value for kv in report.values}
            if report.message == 'accepted' and values.get('points') == '0':
                spans.append((float(values['start_s']), float(values['end_s'])))
        return spans

    def wait_ready(self) -> None:
        assert wait_for(lambda: self.joint_states and self.states and self.markers, START_TIMEOUT_S), \
            'the simulator never published joint_states, workspace/state and workspace/markers'
        assert self.action.wait_for_server(timeout_sec=START_TIMEOUT_S), 'no executor action server'
        # wait_for_server sees the executor's request readers, not whether the executor has matched
        # this client's response readers yet: a goal sent in between ran, but its acceptance was
        # dropped ("failed to send response (timeout)") in a fresh clone. A service round trip
        # with the executor node, whose client is created after the action client, shows that
        # discovery has come back this way.
        from rclpy.parameter_client import AsyncParameterClient

        params = AsyncParameterClient(self.node, 'executor')
        assert params.wait_for_services(timeout_sec=START_TIMEOUT_S)
        assert answers_parameter_requests(params, START_TIMEOUT_S), 'the executor never answered a service call'

    def q(self) -> np.ndarray:
        return self.joint_states[-1][1]

    def send(self, left: int, right: int, feedback: list | None = None):
        from dual_arm_msgs.action import ExecuteJointAction
        from dual_arm_msgs.msg import JointAction

        from unique_identifier_msgs.msg import UUID

        goal = ExecuteJointAction.Goal(action=JointAction(left_task=left, right_task=right))
        goal_id = UUID(uuid=list(uuid.uuid4().bytes))
        if feedback is not None:
            self._feedback_by_goal[bytes(goal_id.uuid)] = feedback
        future = self.action.send_goal_async(goal, goal_uuid=goal_id)
        assert wait_for(future.done, 10.0), 'the goal was neither accepted nor rejected'
        return future.result()

    def execute(self, left: int, right: int, feedback: list | None = None, timeout_s: float = 60.0):
        """Send a goal, wait for the result: (status, result)."""
        handle = self.send(left, right, feedback)
        assert handle.accepted, 'the executor rejected the goal'
        future = handle.get_result_async()
        assert wait_for(future.done, timeout_s), 'no result within the timeout'
        return future.result().status, future.result().result

    def task(self, task_id: int):
        return next(t for t in self.states[-1].tasks if t.id == task_id)

    def box_xyz(self, task_id: int) -> np.ndarray:
        marker = next(m for m in self.markers[-1].markers if m.ns == 'boxes' and m.id == task_id)
        p = marker.pose.position
        return np.array([p.x, p.y, p.z])


def _start(ros_process, time_scale: float, fail_actions: list[str] | None = None,
           executor_params: tuple[str, ...] = (), executor_remaps: tuple[str, ...] = ()):
    """Simulator (at `time_scale`, which the executor measures) and executor as child processes;
    returns the simulator's process."""
    python = sys.executable
    simulator = ros_process([python, '-m', 'dual_arm_sim.ros.simulator', '--ros-args', '-p', f'n_tasks:={N_TASKS}',
                 '-p', f'seed:={SEED}', '-p', f'time_scale:={time_scale}'], name='simulator')
    args = [python, '-m', 'dual_arm_scheduler.ros.executor', '--ros-args']
    if not any(p.startswith('path_tolerance_rad:=') for p in executor_params):
        # unchecked unless a test is about it: the simulator's lag under the tests' own load would
        # trip a tight tolerance at faster than real time (joint_trajectory_controller's default)
        executor_params = (*executor_params, 'path_tolerance_rad:=0.0')
    if not any(p.startswith('time_limit_margin_s:=') for p in executor_params):
        # suite.yaml's margin: a simulator lagging under the tests' load must not time a goal out
        executor_params = (*executor_params, f'time_limit_margin_s:={TIME_LIMIT_MARGIN_S}')
    for param in executor_params:
        args += ['-p', param]
    for remap in executor_remaps:
        args += ['-r', remap]
    if fail_actions:
        args += ['-p', 'fail_actions:=[' + ','.join(f"'{a}'" for a in fail_actions) + ']']
    ros_process(args, name='executor')
    return simulator


@pytest.fixture
def client(ros_context, spin_node):
    from rclpy.node import Node
    return Client(spin_node(Node('executor_test_client', context=ros_context)))


# ------------------------------------------------------------------ tests over DDS
def test_joint_action_carries_both_boxes_to_their_place_poses(ros_process, client, actions):
    from action_msgs.msg import GoalStatus
    from dual_arm_msgs.action import ExecuteJointAction
    from dual_arm_msgs.msg import ObjectTask

    _start(ros_process, FAST)
    client.wait_ready()
    left, right = actions['feasible']
    feedback = []
    status, result = client.execute(left, right, feedback)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.success and result.error_code == ExecuteJointAction.Result.SUCCESSFUL
    assert wait_for(lambda: all(client.task(t).status == ObjectTask.DONE for t in (left, right)), 5.0), \
        f'tasks not DONE: {[client.task(t).status for t in (left, right)]}'
    for task_id in (left, right):
        place = client.task(task_id).place_pose.position

        def error_m() -> float:   # markers and state are two topics: the release's markers may come later
            return float(np.linalg.norm(client.box_xyz(task_id) - [place.x, place.y, place.z]))
        assert wait_for(lambda: error_m() < 0.01, 5.0), f'box {task_id} is {error_m() * 1000:.1f} mm from its place pose'
    arms = client.states[-1].arms
    assert (arms[0].location, arms[1].location) == (left, right)
    assert (arms[0].holding, arms[1].holding) == (-1, -1)
    # measured duration (cell seconds) ~ the oracle's cost of the same plan
    planned_s = actions['plan'].cost_s
    # cell seconds measured from the arms, so a simulator lagging under load makes it longer: bounded
    # by the executor's time limits of the two motions (x1.1 + 2 s margin each, in cell seconds)
    assert planned_s * 0.95 < result.duration < planned_s * 1.1 + 2 * TIME_LIMIT_MARGIN_S * FAST, \
        (result.duration, planned_s)
    # one validated trajectory per phase, positions and velocities at every point
    assert len(client.trajectories) == 2
    for msg in client.trajectories:
        times = [p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points]
        assert np.all(np.diff(times) > 0) and len(msg.joint_names) == 12
        assert all(len(p.positions) == len(p.velocities) == 12 for p in msg.points)
        assert not np.any(np.asarray(msg.points[-1].velocities))
    # feedback and result travel separately: the last feedback (the release done, progress 1) may
    # land after the result, and after the release's first one
    wait_for(lambda: feedback and feedback[-1].feedback.progress >= 1.0 - 1e-6, 10.0)
    phases = [f.feedback.phase for f in feedback]
    assert [p for k, p in enumerate(phases) if k == 0 or phases[k - 1] != p] == \
        ['planning', 'transit', 'grasp', 'transfer', 'release']
    progress = [f.feedback.progress for f in feedback]
    assert progress == sorted(progress) and progress[-1] == pytest.approx(1.0)
    # the same tasks again: both DONE now
    status, result = client.execute(left, right)
    assert result.error_code == ExecuteJointAction.Result.INVALID_GOAL and 'DONE' in result.message
    # both tasks IDLE = return home: the arms end at their home configurations
    status, result = client.execute(-1, -1)
    assert result.error_code == ExecuteJointAction.Result.SUCCESSFUL, result.message
    assert result.duration > 0.1
    from dual_arm_sim.cell import Cell
    cell = Cell()
    home = np.concatenate([cell.home(0), cell.home(1)])
    cell.close()
    np.testing.assert_allclose(client.q(), home, atol=0.02)


def test_bad_goals_get_invalid_goal_with_a_message_and_nothing_moves(ros_process, client, actions):
    from action_msgs.msg import GoalStatus
    from dual_arm_msgs.action import ExecuteJointAction

    _start(ros_process, FAST)
    client.wait_ready()
    a, b = actions['feasible']
    q0 = client.q().copy()
    cases = {(999, b): 'left task id 999 is unknown', (a, a): f'task id {a} given to both arms',
             actions['unsafe']: 'break the safety rule'}
    for (left, right), expected in cases.items():
        status, result = client.execute(left, right)
        assert status == GoalStatus.STATUS_ABORTED and not result.success
        assert result.error_code == ExecuteJointAction.Result.INVALID_GOAL
        assert expected in result.message, result.message
    time.sleep(0.2)
    assert client.trajectories == [], 'a trajectory was sent for an invalid goal'
    np.testing.assert_allclose(client.q(), q0, atol=1e-9)


def test_cancel_during_transit_holds_the_arms_and_reports_canceled(ros_process, client, actions):
    from action_msgs.msg import GoalStatus
    from dual_arm_msgs.action import ExecuteJointAction

    _start(ros_process, SLOW)
    client.wait_ready()
    left, right = actions['feasible']
    feedback = []
    handle = client.send(left, right, feedback)
    assert handle.accepted
    # the executor is busy from the moment it accepts; asked here, the second goal's round trip is
    # not spent between the transit getting under way and the cancel (under load it once took the
    # rest of the transit)
    assert not client.send(right, left).accepted, 'a second goal was accepted while one runs'
    def under_way() -> bool:
        return any(f.feedback.phase == 'transit' and f.feedback.progress > 0.1 for f in feedback)
    assert wait_for(under_way, 30.0), 'the transit never got under way'
    assert np.max(np.abs(client.joint_states[-1][2])) > 0.05, 'the arms are not moving before the cancel'
    cancel_s = time.monotonic()
    cancel = handle.cancel_goal_async()
    assert wait_for(cancel.done, 10.0) and len(cancel.result().goals_canceling) == 1
    outcome = handle.get_result_async()
    assert wait_for(outcome.done, 10.0), 'no result after the cancel'
    assert outcome.result().status == GoalStatus.STATUS_CANCELED
    result = outcome.result().result
    assert result.error_code == ExecuteJointAction.Result.CANCELED and not result.success
    assert 'transit' in result.message, result.message

    stop_within_s = actions['braking_s'] / SLOW + STOP_MARGIN_S
    assert wait_for(lambda: _still(client), stop_within_s - (time.monotonic() - cancel_s)), \
        f'joint velocities not ~0 within {stop_within_s:.2f} s of the cancel'
    q_stop = client.q().copy()
    time.sleep(0.3)
    np.testing.assert_allclose(client.q(), q_stop, atol=1e-6)
    # the arms stopped where the brake from the state they had reached puts them: every joint
    # decelerates uniformly, so from any state (q, v) during the brake they stop v (end - t) / 2
    # further on. Short of the transit goal, unless the stop landed in the transit's own final
    # deceleration (at the acceleration limit, as the brake's), which ends at the goal: under load
    # a cancel can land that late, and the arms then end exactly at the goal (seen once in CI)
    assert wait_for(lambda: client.brakes(), 5.0), 'the simulator never accepted a braking hold'
    (start_s, end_s), = client.brakes()
    during = [(t, q, v) for t, q, v in client.on_cell_clock if start_s < t < end_s]
    assert during, f'no joint_states during the brake ({start_s:.3f} .. {end_s:.3f} s on the cell clock)'
    t, q, v = during[0]
    goal = actions['plan'].transit.trajectory.positions[-1]
    np.testing.assert_allclose(q_stop, q + 0.5 * v * (end_s - t), atol=2e-3,
                               err_msg=f'not where the brake puts them; {np.max(np.abs(q - goal)):.3f} rad '
                                       f'from the transit goal at the brake, result: {result.message}')
    assert len(client.trajectories) == 2 and not client.trajectories[1].points   # transit, stop


def _pauser(client):
    """set_paused(bool): the simulator's `paused` parameter, set and confirmed."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    simulator = AsyncParameterClient(client.node, 'simulator')
    assert simulator.wait_for_services(timeout_sec=START_TIMEOUT_S)

    def set_paused(paused: bool) -> None:
        answer = answer_resending(lambda: simulator.set_parameters([Parameter('paused', value=paused)]), 10.0)
        assert answer is not None and answer.results[0].successful, f'paused:={paused} not set'
    return set_paused


def _wait_phase(feedback: list, phase: str, progress: float, timeout_s: float) -> bool:
    return wait_for(lambda: any(f.feedback.phase == phase and f.feedback.progress > progress
                                for f in feedback), timeout_s)


def test_cancel_mid_transfer_leaves_the_boxes_held_and_placing_them_succeeds(ros_process, client, actions):
    """A cancel during the transfer: the result says the cell moved and which boxes stay held; the
    next goal may only place them (transfer and release), and it does."""
    from action_msgs.msg import GoalStatus
    from dual_arm_msgs.action import ExecuteJointAction
    from dual_arm_msgs.msg import ObjectTask

    _start(ros_process, SLOW * 2)
    client.wait_ready()
    left, right = actions['feasible']
    feedback = []
    handle = client.send(left, right, feedback)
    assert handle.accepted
    assert _wait_phase(feedback, 'transfer', 0.7, 60.0), 'the transfer never got under way'
    cancel = handle.cancel_goal_async()
    assert wait_for(cancel.done, 10.0)
    outcome = handle.get_result_async()
    assert wait_for(outcome.done, 20.0), 'no result after the cancel'
    result = outcome.result().result
    assert outcome.result().status == GoalStatus.STATUS_CANCELED, result.message
    assert result.error_code == ExecuteJointAction.Result.CANCELED and result.cell_moved
    assert (result.left_holding, result.right_holding) == (left, right), result.message
    assert 'left arm holds task id' in result.message
    status, refused = client.execute(-1, -1)                  # not home with boxes in the grippers
    assert refused.error_code == ExecuteJointAction.Result.INVALID_GOAL and not refused.cell_moved
    assert f'goal ({left}, {right})' in refused.message, refused.message
    status, placed = client.execute(left, right)
    assert status == GoalStatus.STATUS_SUCCEEDED, placed.message
    assert placed.cell_moved and (placed.left_holding, placed.right_holding) == (-1, -1)
    assert wait_for(lambda: all(client.task(t).status == ObjectTask.DONE for t in (left, right)), 5.0)


def test_a_paused_cell_clock_fires_no_timeout_and_the_action_finishes_after_it(ros_process, client, actions):
    """Under use_sim_time the executor's motion time limits run on /clock: the simulator paused
    mid-transfer (its clock holds, joint_states keep coming, the arms frozen) for longer than the
    transfer's time limit times nothing out; resumed, the joint action succeeds, and its measured
    motion time leaves the pause out. (On wall time the limit runs out during the pause.)"""
    from action_msgs.msg import GoalStatus

    # slow, so that the pause lands mid-transfer however late this process sees the feedback
    _start(ros_process, SLOW, executor_params=('use_sim_time:=true',))
    client.wait_ready()
    set_paused = _pauser(client)

    feedback = []
    handle = client.send(*actions['feasible'], feedback)
    assert handle.accepted
    assert _wait_phase(feedback, 'transfer', 0.0, 60.0), 'the transfer never got under way'
    set_paused(True)
    paused_s = time.monotonic()
    transfer = client.trajectories[-1]
    duration_s = transfer.points[-1].time_from_start.sec + 1e-9 * transfer.points[-1].time_from_start.nanosec
    limit_s = duration_s / SLOW * 1.5 + TIME_LIMIT_MARGIN_S       # the executor's, on wall time
    outcome = handle.get_result_async()
    seen = len(client.joint_states)
    # the stimulus is the pause itself, held past the limit; the goal must still be running then
    assert not wait_for(outcome.done, limit_s + 1.0), 'the goal ended while the cell was paused'
    frozen = [q for t, q, _ in client.joint_states[seen:] if t > paused_s + 0.5]
    assert len(frozen) > 10, 'joint_states stopped coming during the pause'
    assert max(np.max(np.abs(q - frozen[0])) for q in frozen) < 1e-9, 'the arms moved while paused'
    goal_q = np.array(transfer.points[-1].positions)
    assert np.max(np.abs(frozen[0] - goal_q)) > 1e-3, 'the pause came after the transfer had ended'
    set_paused(False)
    assert wait_for(outcome.done, 60.0), 'no result after the pause'
    result = outcome.result().result
    assert outcome.result().status == GoalStatus.STATUS_SUCCEEDED, result.message
    planned_s = sum(t.points[-1].time_from_start.sec + 1e-9 * t.points[-1].time_from_start.nanosec
                    for t in client.trajectories[-2:])
    assert result.duration == pytest.approx(planned_s, abs=0.2), (result.duration, planned_s)


def test_a_first_clock_that_comes_mid_motion_does_not_end_its_time_limit(ros_process, client, actions):
    """Under use_sim_time the executor's clock reads 0 until its first /clock, while joint_states
    already come (an executor restarted beside a running cell). A goal then waits a while for the
    clock and, without it, times its motion at wall rate; when the cell's clock (far ahead of 0)
    arrives mid-motion, before the controller's report of when the motion started, the time limit
    goes on from where it stood and the goal succeeds. The test relays /clock and
    arm_controller/status to the executor (remapped): /clock from the first trajectory on, the
    controller's reports once the clock has come. (A motion clock that jumps to the cell's clock
    times the transit out at once.)"""
    import threading

    from action_msgs.msg import GoalStatus
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    _start(ros_process, FAST, executor_params=('use_sim_time:=true',),
           executor_remaps=('/clock:=/relayed_clock', 'arm_controller/status:=relayed_status'))
    client.wait_ready()
    lock, relaying = threading.Lock(), threading.Event()
    held_reports, clocks_relayed = [], [0]
    clock_relay = client.node.create_publisher(Clock, '/relayed_clock', QoSProfile(depth=1))
    status_relay = client.node.create_publisher(DiagnosticStatus, 'relayed_status', QoSProfile(depth=100))

    def on_clock(msg) -> None:
        if relaying.is_set():
            clock_relay.publish(msg)
            with lock:
                clocks_relayed[0] += 1
                if clocks_relayed[0] == 10:     # 0.2 s of the cell's clock: then the reports
                    for report in held_reports:
                        status_relay.publish(report)

    def on_status(msg) -> None:
        with lock:
            if clocks_relayed[0] < 10:
                held_reports.append(msg)
                return
        status_relay.publish(msg)

    client.node.create_subscription(Clock, '/clock', on_clock,
                                    QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
    client.node.create_subscription(DiagnosticStatus, 'arm_controller/status', on_status, QoSProfile(depth=100))
    assert wait_for(lambda: clock_relay.get_subscription_count() == 1 and status_relay.get_subscription_count() == 1,
                    START_TIMEOUT_S), 'the executor never subscribed to its remapped /clock and status'
    # a cell clock well past the transit's time limit (about 5 cell s here), so a jump would show
    assert wait_for(lambda: client.on_cell_clock[-1][0] > 15.0, START_TIMEOUT_S), 'the cell clock stands'
    before = len(client.trajectories)
    handle = client.send(*actions['feasible'])
    assert handle.accepted
    assert wait_for(lambda: len(client.trajectories) > before, 60.0), 'the transit was never sent'
    relaying.set()
    outcome = handle.get_result_async()
    assert wait_for(outcome.done, 60.0), 'no result'
    result = outcome.result().result
    assert outcome.result().status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert clocks_relayed[0] >= 10, 'the clock was not relayed during the goal'


def test_a_stalled_simulator_gets_no_hold_from_stale_joint_states(ros_process, client, actions):
    """The simulator stopped (SIGSTOP) mid-transfer: joint_states stop, the time limit runs out,
    and the executor refuses to build a hold from the old states (HOLD_UNSAFE), sending nothing
    that would snap the arms back when the simulator resumes."""
    import os
    import signal

    from dual_arm_msgs.action import ExecuteJointAction

    # a slow cell (the joint action ~6.5 s): the stop must land mid-transfer even when this
    # process sees the feedback late (beside two CPU hogs, at time_scale 1 the 0.65 s the transfer
    # had left after the feedback were not enough: the motion ended before the stop)
    simulator = _start(ros_process, SLOW)
    client.wait_ready()
    feedback = []
    handle = client.send(*actions['feasible'], feedback)
    assert handle.accepted
    assert _wait_phase(feedback, 'transfer', 0.6, 60.0), 'the transfer never got under way'
    os.kill(simulator.pid, signal.SIGSTOP)
    transfer_end = np.asarray(client.trajectories[1].points[-1].positions)
    assert np.max(np.abs(client.q() - transfer_end)) > 1e-3, 'the stop came after the transfer had ended'
    try:
        outcome = handle.get_result_async()
        assert wait_for(outcome.done, 30.0), 'no result while the simulator is stopped'
    finally:
        os.kill(simulator.pid, signal.SIGCONT)
    result = outcome.result().result
    assert result.error_code == ExecuteJointAction.Result.HOLD_UNSAFE, result.message
    assert result.cell_moved and 'cannot hold safely' in result.message
    assert len(client.trajectories) == 2, 'a hold was sent from stale joint_states'
    # resumed, the simulator finishes the transfer it follows: the arms rest at its end, not back
    # where they were when the simulator stopped
    assert wait_for(lambda: _still(client) and np.max(np.abs(client.q() - transfer_end)) < 1e-3, 10.0), \
        f'the arms rest {np.max(np.abs(client.q() - transfer_end)):.3f} rad from the end of the transfer'


def test_injected_failure_reports_planning_failed_and_nothing_moves(ros_process, client, actions):
    from action_msgs.msg import GoalStatus
    from dual_arm_msgs.action import ExecuteJointAction

    left, right = actions['feasible']
    _start(ros_process, FAST, fail_actions=[f'{left},{right}'])
    client.wait_ready()
    q0 = client.q().copy()
    status, result = client.execute(left, right)
    assert status == GoalStatus.STATUS_ABORTED
    assert result.error_code == ExecuteJointAction.Result.PLANNING_FAILED and 'injected' in result.message
    assert result.duration == 0.0 and not result.cell_moved
    time.sleep(0.3)
    assert client.trajectories == [] and np.max(np.abs(client.q() - q0)) < 1e-9
    status, result = client.execute(left, right)   # only the first execution fails (step-back retry)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message


@pytest.mark.parametrize('path_tolerance_rad, code', [(0.1, 'PATH_TOLERANCE_VIOLATED'), (0.0, 'TIMED_OUT')])
def test_arms_that_fall_behind_abort_and_hold(ros_process, client, actions, path_tolerance_rad, code):
    """Arms that do not follow their trajectory (the simulator paused under an executor on wall
    time: the controller accepts the transit, the arms stay frozen, the executor's clock runs on):
    the path tolerance (or, unchecked, the time limit) ends the goal, and a stop is sent. The cell
    is paused before the goal, so where the arms freeze does not depend on how fast a loaded
    machine delivers the pause (paused late in a short transit, the arms were already within the
    tolerance of its goal)."""
    from action_msgs.msg import GoalStatus
    from dual_arm_msgs.action import ExecuteJointAction

    _start(ros_process, 1.0, executor_params=(f'path_tolerance_rad:={path_tolerance_rad}',))
    client.wait_ready()
    set_paused = _pauser(client)

    feedback = []
    set_paused(True)
    try:
        handle = client.send(*actions['feasible'], feedback)
        assert handle.accepted
        outcome = handle.get_result_async()
        assert wait_for(outcome.done, 60.0), 'no result while the arms stood still'
        assert any(f.feedback.phase == 'transit' for f in feedback), 'the transit was never sent'
    finally:
        set_paused(False)
    status, result = outcome.result().status, outcome.result().result
    assert status == GoalStatus.STATUS_ABORTED and not result.success
    assert result.error_code == getattr(ExecuteJointAction.Result, code), result.message
    # the hold goes out while the cell is paused: it plays once the cell runs again, so the message
    # says either that the arms were held or that the hold was sent and they still moved
    assert result.message.startswith('transit:'), result.message
    assert 'arms held' in result.message or 'hold sent' in result.message, result.message
    assert wait_for(lambda: _still(client), actions['braking_s'] + STOP_MARGIN_S)
    assert len(client.trajectories) == 2 and not client.trajectories[1].points   # transit, stop


def test_a_grasp_the_gripper_refuses_reports_gripper_failed(ros_process, client, actions, tmp_path):
    """An executor whose cell config approaches 0.12 m above the boxes (the simulator grasps up to
    0.07 m): the transit ends out of reach, the close is refused, nothing stays grasped."""
    from action_msgs.msg import GoalStatus
    from dual_arm_msgs.action import ExecuteJointAction
    from dual_arm_msgs.msg import ObjectTask
    from dual_arm_sim.cell import DEFAULT_CONFIG_PATH

    text = open(DEFAULT_CONFIG_PATH, encoding='utf-8').read()
    assert 'approach_height_m: 0.05' in text
    config = tmp_path / 'cell_high_approach.yaml'
    config.write_text(text.replace('approach_height_m: 0.05', 'approach_height_m: 0.12'), encoding='utf-8')
    _start(ros_process, FAST, executor_params=(f'cell_config:={config}',))
    client.wait_ready()
    left, right = actions['feasible']
    status, result = client.execute(left, right)
    assert status == GoalStatus.STATUS_ABORTED
    assert result.error_code == ExecuteJointAction.Result.GRIPPER_FAILED, result.message
    assert result.message.startswith('grasp refused (left:') and 'right:' in result.message, result.message
    assert result.duration > 0.0                      # the transit was executed and measured
    assert all(client.task(t).status == ObjectTask.PENDING for t in (left, right))
    assert [a.holding for a in client.states[-1].arms] == [-1, -1]


def test_parameters_are_validated_at_run_time(ros_process, client):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    _start(ros_process, FAST)
    client.wait_ready()
    params = AsyncParameterClient(client.node, 'executor')
    assert params.wait_for_services(timeout_sec=10.0)
    cases = [(Parameter('time_limit_scaling', value=-2.0), 'Parameter time_limit_scaling out of range'),
             (Parameter('time_limit_scaling', value=0.0), 'time_limit_scaling must be'),
             (Parameter('time_scale', value=2.0), 'undeclared parameter'),   # the simulator's alone
             (Parameter('cell_config', value='other.yaml'), 'read-only parameter: cell_config'),
             (Parameter('fail_actions', value=['1-2']), "fail_actions entry '1-2'"),
             (Parameter('state_wait_s', value=0.0), 'state_wait_s must be'),
             (Parameter('max_state_age_s', value=-1.0), 'max_state_age_s out of range'),
             (Parameter('goal_tolerance_rad', value=0.02), None)]
    for param, reason in cases:
        answer = answer_resending(lambda: params.set_parameters([param]), 10.0)
        assert answer is not None, f'no answer setting {param.name}'
        outcome = answer.results[0]
        assert outcome.successful == (reason is None), (param.name, outcome.reason)
        assert reason is None or reason in outcome.reason


def _still(client) -> bool:
    """Every joint_states of the last 0.1 s shows all joints at rest."""
    recent = [v for t, _, v in client.joint_states if t > time.monotonic() - 0.1]
    return bool(recent) and max(np.max(np.abs(v)) for v in recent) < 1e-3


# ------------------------------------------------------------------ conversions, no DDS
def test_workspace_state_round_trip_and_core_views(actions):
    from dual_arm_msgs.msg import JointAction, ObjectTask
    from dual_arm_scheduler.core.execution import WorkspaceSnapshot
    from dual_arm_scheduler.ros import conversions as c

    scenario = actions['scenario']
    names = tuple(f'{arm}_joint{k}' for arm in ('left', 'right') for k in range(1, 7))
    status = (ObjectTask.DONE,) + (ObjectTask.PENDING,) * (len(scenario.tasks) - 1)
    first = scenario.tasks[0].id
    snapshot = WorkspaceSnapshot(scenario.tasks, status, names, actions['home'], location=(first, -1))
    msg = c.workspace_state_from_snapshot(snapshot)
    assert [a.name for a in msg.arms] == ['left', 'right'] and len(msg.arms[1].positions) == 6
    back = c.snapshot_from_workspace_state(msg)
    for a, b in zip(back.tasks, scenario.tasks):
        assert a.id == b.id and a.size_m == b.size_m
        assert (a.pick.x, a.pick.y, a.pick.z) == (b.pick.x, b.pick.y, b.pick.z)
        assert math.remainder(a.place.yaw_rad - b.place.yaw_rad, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(back.positions, actions['home'])
    assert back.location_indices() == (0, -1) and back.done_mask()[0] and not back.done_mask()[1:].any()
    assert c.scenario_from_workspace_state(msg, 'h').tasks[3].id == scenario.tasks[3].id
    action = c.joint_action_from_task_indices(2, -1, back.task_ids, 1.5, 2.5)
    assert (action.left_task, action.right_task) == (back.task_ids[2], JointAction.IDLE)
    assert action.predicted_transfer == pytest.approx(2.5)
    assert c.task_indices_from_joint_action(action, back) == (2, -1)
    msg.arms.pop()
    with pytest.raises(ValueError, match='expected 2 arms'):
        c.snapshot_from_workspace_state(msg)


def test_trajectory_and_joint_state_conversions(actions):
    from sensor_msgs.msg import JointState
    from dual_arm_scheduler.ros import conversions as c

    traj = actions['plan'].transit.trajectory
    msg = c.trajectory_to_msg(traj)
    assert msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 0      # "start now"
    back = c.trajectory_from_msg(msg)
    np.testing.assert_allclose(back.times_s, traj.times_s, atol=1e-9)
    np.testing.assert_allclose(back.positions, traj.positions)
    np.testing.assert_allclose(back.velocities, traj.velocities)
    names = list(traj.joint_names)
    state = JointState(name=names[::-1], position=np.arange(12.0)[::-1], velocity=np.arange(12.0)[::-1] * 2)
    q, v = c.joint_state_arrays(state, names)
    np.testing.assert_allclose(q, np.arange(12.0))
    np.testing.assert_allclose(v, 2 * np.arange(12.0))
    with pytest.raises(ValueError, match='joint right_joint6 missing'):
        c.joint_state_arrays(JointState(name=names[:11], position=np.zeros(11)), names)
    assert c.duration_msg(1.25).sec == 1 and c.duration_msg(1.25).nanosec == 250_000_000
    assert c.yaw_from_quaternion(c.quaternion_from_yaw(-2.5)) == pytest.approx(-2.5)

