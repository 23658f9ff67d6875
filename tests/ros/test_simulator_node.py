"""The simulator node over real DDS, as a separate process: following, carrying, rejecting, services."""
from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from harness import answer_resending, wait_for

pytestmark = pytest.mark.ros

N_TASKS, SEED = 3, 5
START_TIMEOUT_S = 40.0


class SimClient:
    """The test's side of the wire: what an executor (or a cell controller) sees of the simulator."""

    def __init__(self, node):
        from diagnostic_msgs.msg import DiagnosticStatus
        from rclpy.qos import (DurabilityPolicy, QoSProfile, ReliabilityPolicy,
                               qos_profile_sensor_data)
        from sensor_msgs.msg import JointState
        from std_srvs.srv import SetBool, Trigger
        from trajectory_msgs.msg import JointTrajectory
        from visualization_msgs.msg import MarkerArray

        from dual_arm_msgs.msg import WorkspaceState
        from dual_arm_msgs.srv import LoadScenario

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node = node
        self.joint_states: list = []
        self.states: list = []
        self.markers: list = []
        self.statuses: list[DiagnosticStatus] = []
        node.create_subscription(JointState, 'joint_states', self.joint_states.append,
                                 qos_profile_sensor_data)   # best effort, as high-rate consumers do
        node.create_subscription(WorkspaceState, 'workspace/state', self.states.append, latched)
        node.create_subscription(MarkerArray, 'workspace/markers', self.markers.append, latched)
        node.create_subscription(DiagnosticStatus, 'arm_controller/status', self.statuses.append, 10)
        self.trajectory_pub = node.create_publisher(JointTrajectory, 'arm_controller/joint_trajectory', 10)
        self.grippers = [node.create_client(SetBool, f'gripper/{arm}/command') for arm in ('left', 'right')]
        self.load = node.create_client(LoadScenario, 'simulator/load_scenario')
        self.reset = node.create_client(Trigger, 'simulator/reset')

    def wait_ready(self) -> None:
        assert wait_for(lambda: self.joint_states and self.states and self.markers, START_TIMEOUT_S), \
            'the simulator never published joint_states, workspace/state and workspace/markers'
        assert wait_for(lambda: self.trajectory_pub.get_subscription_count() > 0, 10.0)
        assert wait_for(lambda: self.node.count_publishers('arm_controller/status') > 0, 10.0)
        for client in (*self.grippers, self.load, self.reset):
            assert client.wait_for_service(timeout_sec=10.0)

    def q(self) -> np.ndarray:
        return np.asarray(self.joint_states[-1].position)

    def call(self, client, request, timeout_s: float = 20.0):
        future = client.call_async(request)
        assert wait_for(future.done, timeout_s), 'no service answer within the timeout'
        return future.result()

    def send(self, msg, timeout_s: float = 10.0):
        """Publish a trajectory and return the simulator's status report about it."""
        before = len(self.statuses)
        self.trajectory_pub.publish(msg)
        assert wait_for(lambda: len(self.statuses) > before, timeout_s), 'no arm_controller/status'
        return self.statuses[before]

    def gripper(self, arm: int, close: bool):
        from std_srvs.srv import SetBool
        return self.call(self.grippers[arm], SetBool.Request(data=close))


def _duration(seconds: float):
    from builtin_interfaces.msg import Duration
    sec = int(math.floor(seconds))
    return Duration(sec=sec, nanosec=int(round((seconds - sec) * 1e9)))


def _trajectory_msg(names, times_s, positions, velocities=None):
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    msg = JointTrajectory(joint_names=list(names))
    for k, t in enumerate(times_s):
        point = JointTrajectoryPoint(positions=np.asarray(positions[k], dtype=float),
                                     time_from_start=_duration(t))
        if velocities is not None:
            point.velocities = np.asarray(velocities[k], dtype=float)
        msg.points.append(point)
    return msg


def _from_oracle(traj):
    return _trajectory_msg(traj.joint_names, traj.times_s, traj.positions, traj.velocities)


@pytest.fixture
def simulator(ros_process, ros_context, spin_node):
    """Start the simulator as a child process; return (process, SimClient) once it is ready."""
    from rclpy.node import Node

    def start(*params: str):
        args = [sys.executable, '-m', 'dual_arm_sim.ros.simulator', '--ros-args',
                '-p', f'n_tasks:={N_TASKS}', '-p', f'seed:={SEED}']
        for p in params:
            args += ['-p', p]
        child = ros_process(args, name='simulator')
        client = SimClient(spin_node(Node('sim_test_client', context=ros_context)))
        client.wait_ready()
        return child, client

    return start


def _stamp_s(msg) -> float:
    """A message's header stamp in seconds: on the cell's clock for everything the simulator sends."""
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _wait_at(client: SimClient, q_goal: np.ndarray, timeout_s: float, tol: float = 1e-3) -> bool:
    return wait_for(lambda: np.max(np.abs(client.q() - q_goal)) < tol
                    and not np.any(client.joint_states[-1].velocity), timeout_s)


def test_follows_a_trajectory_until_joint_states_reach_its_end(simulator):
    child, client = simulator('time_scale:=2.0')
    msg = client.joint_states[-1]
    assert len(msg.name) == 12 and msg.name[0] == 'left_joint1' and msg.name[6] == 'right_joint1'
    q0 = client.q()
    count = len(client.joint_states)
    # the publishing rate from the simulator's own stamps (best-effort delivery may drop a few under
    # load, and a starved test client may take them late): the median spacing of consecutive stamps
    # of the next 20 messages must be at most 20 ms of wall time (stamps are on the cell's clock,
    # which runs at time_scale 2 here)
    assert wait_for(lambda: len(client.joint_states) - count > 20, 10.0), 'joint_states stopped'
    stamps = np.array([_stamp_s(m) for m in client.joint_states[count:]])
    spacing = np.diff(stamps)
    assert stamps.size > 10 and float(np.median(spacing[spacing > 0])) / 2.0 <= 0.02, 'joint_states below 50 Hz'

    q1 = q0.copy()
    q1[[0, 1, 7]] += [0.4, 0.2, -0.3]
    times = [0.0, 0.8, 2.0]
    mid = 0.5 * (q0 + q1)
    velocities = [np.zeros(12), (q1 - q0) / 1.5, np.zeros(12)]
    started = time.monotonic()   # before sending: the status reply can arrive late under load
    status = client.send(_trajectory_msg(msg.name, times, [q0, mid, q1], velocities))
    assert status.level == status.OK and status.message == 'accepted' and status.name == 'arm_controller'
    # moved: by position, not velocity (a late status reply may come after the motion is over)
    assert wait_for(lambda: np.max(np.abs(client.q() - q0)) > 0.05, 5.0), 'never moved'
    assert _wait_at(client, q1, 10.0), f'joint_states never reached the end: {client.q() - q1}'
    elapsed_s = time.monotonic() - started
    assert 0.5 < elapsed_s < 2.5, f'2 s at time_scale 2 took {elapsed_s:.2f} s of real time'
    # the arm came to rest: the latched state carries the new configuration and fingertip pose
    assert wait_for(lambda: np.allclose(client.states[-1].arms[0].positions, q1[:6], atol=1e-6), 5.0)

    # a trajectory into the other arm is followed as commanded (a driver does not plan), with a warning
    from pathlib import Path
    q_hit = _arm_arm_collision()
    assert client.send(_trajectory_msg(msg.name, [0.0, 1.0], [q1, q_hit], [np.zeros(12)] * 2)).message == 'accepted'
    assert _wait_at(client, q_hit, 10.0)
    assert wait_for(lambda: 'the followed trajectory collides' in Path(child.log_path).read_text(), 5.0)
    assert child.poll() is None


def _arm_arm_collision() -> np.ndarray:
    """A configuration where the two arms touch, found in the cell itself (deterministic search)."""
    from dual_arm_sim.cell import Cell
    cell = Cell()
    rng = np.random.default_rng(0)
    home = cell.home_q()
    for _ in range(5000):
        q = home.copy()
        q[[1, 2, 7, 8]] += rng.uniform(-1.0, 1.0, 4)
        q = np.clip(q, cell.lower_limits, cell.upper_limits)
        if any(a[:4] != b[:4] and 'box' not in a + b and 'table' not in a + b
               for a, b in cell.colliding_pairs(q)):
            return q
    pytest.fail('no arm-arm collision found near home')


def _carry_plan():
    """A joint action the oracle finds feasible for one arm, in the scenario the node samples."""
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.motion import IDLE, MotionOracle
    from dual_arm_sim.scenario import sample_scenario

    cell = Cell()
    scenario = sample_scenario(cell, N_TASKS, SEED)
    oracle = MotionOracle(cell, scenario)
    for task in range(N_TASKS):
        for arm in (0, 1):
            plan = oracle.plan_joint_action(cell.home_q(), *((task, IDLE) if arm == 0 else (IDLE, task)))
            if plan.feasible:
                return scenario, task, arm, plan
    pytest.fail('no feasible single-arm joint action in the test scenario')


def test_carries_a_box_from_pick_to_place_and_marks_it_done(simulator):
    from dual_arm_msgs.msg import ObjectTask

    scenario, task, arm, plan = _carry_plan()
    child, client = simulator('time_scale:=4.0')
    state = client.states[-1]
    assert [t.id for t in state.tasks] == [t.id for t in scenario.tasks]
    assert state.tasks[task].pick_pose.position.x == pytest.approx(scenario.tasks[task].pick.x)
    box_id = scenario.tasks[task].id

    refused = client.gripper(arm, True)
    assert not refused.success and 'no PENDING box under the fingertip' in refused.message

    assert client.send(_from_oracle(plan.transit.trajectory)).message == 'accepted'
    assert _wait_at(client, plan.transit.trajectory.positions[-1], 20.0), 'transit never ended'
    closed = client.gripper(arm, True)
    assert closed.success, closed.message
    assert wait_for(lambda: client.states[-1].arms[arm].holding == box_id, 5.0)
    assert client.states[-1].tasks[task].status == ObjectTask.ACTIVE

    def box_marker():
        return next(m for m in client.markers[-1].markers if m.ns == 'boxes' and m.id == box_id)

    assert client.send(_from_oracle(plan.transfer.trajectory)).message == 'accepted'
    assert _wait_at(client, plan.transfer.trajectory.positions[-1], 20.0), 'transfer never ended'
    carried = box_marker().pose.position
    assert carried.z > scenario.tasks[task].place.z + 0.04, 'the box did not travel with the gripper'
    opened = client.gripper(arm, False)
    assert opened.success and 'DONE' in opened.message, opened.message

    assert wait_for(lambda: client.states[-1].tasks[task].status == ObjectTask.DONE, 5.0)
    arm_state = client.states[-1].arms[arm]
    assert arm_state.holding == -1 and arm_state.location == box_id
    place = scenario.tasks[task].place

    def error_m() -> float:   # markers and state are two topics: the release's markers may come later
        placed = box_marker().pose.position
        return math.dist((placed.x, placed.y, placed.z), (place.x, place.y, place.z))
    assert wait_for(lambda: error_m() < 0.01, 5.0), f'box placed {error_m() * 1000:.1f} mm from its place pose'
    assert child.poll() is None


def _bad_trajectories(names, q0, lower, upper):
    """(description, message, expected substring of the reason) for each check of the controller."""
    from builtin_interfaces.msg import Time

    zero = np.zeros(12)
    q1 = q0.copy()
    q1[2] += 0.3

    def good():
        return _trajectory_msg(names, [0.0, 1.0], [q0, q1], [zero, zero])

    cases = []
    m = good(); m.joint_names = []
    cases.append(('empty names', m, 'empty joint_names'))
    m = good(); m.joint_names[3] = 'elbow'
    cases.append(('unknown joint', m, "unknown joint 'elbow'"))
    m = good(); m.joint_names[3] = m.joint_names[2]
    cases.append(('duplicate joint', m, 'appears twice'))
    m = good(); m.points[1].positions = q1[:11]
    cases.append(('positions length', m, 'point 1 has 11 positions for 12 joints'))
    m = good(); m.points[0].velocities = zero[:5]
    cases.append(('velocities length', m, 'point 0 has 5 velocities'))
    m = good(); m.points[1].time_from_start = _duration(0.0)
    cases.append(('non-increasing time', m, 'not strictly increasing at point 1'))
    m = _trajectory_msg(names, [0.0, 1.0, 0.5], [q0, q1, q1], [zero, zero, zero])
    cases.append(('decreasing time', m, 'not strictly increasing at point 2'))
    bad = q1.copy(); bad[4] = math.nan
    m = good(); m.points[1].positions = bad
    cases.append(('NaN', m, 'point 1 positions contain NaN'))
    bad = zero.copy(); bad[0] = math.inf
    m = good(); m.points[0].velocities = bad
    cases.append(('inf', m, 'point 0 velocities contain NaN or inf'))
    beyond = q0.copy(); beyond[1] = upper[1] + 0.1
    m = _trajectory_msg(names, [0.0, 1.0], [q0, beyond], [zero, zero])
    cases.append(('beyond limits', m, f"joint '{names[1]}' position"))
    moving = zero.copy(); moving[2] = 0.2
    m = good(); m.points[1].velocities = moving
    cases.append(('final velocity', m, 'not zero'))
    far = q0.copy(); far[8] += 0.2
    m = _trajectory_msg(names, [0.0, 1.0], [far, q1], [zero, zero])
    cases.append(('start too far', m, f"first point of joint '{names[8]}' is 0.2000 rad"))
    jump = q0.copy(); jump[1] += 2.0
    m = _trajectory_msg(names, [0.05, 1.0], [jump, jump], [zero, zero])
    cases.append(('2 rad jump at 0.05 s', m, f"first point of joint '{names[1]}' is 2.0000 rad"))
    fast = q0.copy(); fast[1] += 0.5
    m = _trajectory_msg(names, [0.0, 0.1, 1.0], [q0, fast, fast], [zero, zero, zero])
    cases.append(('5 rad/s segment', m, f"segment point 0 -> point 1 of joint '{names[1]}' needs 5.000 rad/s"))
    m = good(); m.header.stamp = Time(sec=0, nanosec=1)   # on the cell's clock: ended at 1 s
    cases.append(('old header stamp', m, 'ends in the past'))
    return cases


def test_a_trajectory_of_no_points_brakes_the_arms_from_where_they_are(simulator):
    """"Stop and hold": sent while the arms move, an empty trajectory makes the simulator brake
    every joint from the state it has reached, at the acceleration limits, and report the braking
    span; checked on the cell's stamps (joint_states), not on the wall clock."""
    from dual_arm_sim.cell import Cell
    child, client = simulator('time_scale:=1.0')
    cell = Cell()
    names = client.joint_states[-1].name
    q0 = client.q()
    q1 = q0.copy()
    q1[[0, 7]] += [1.0, -0.8]
    assert client.send(_trajectory_msg(names, [0.0, 4.0], [q0, q1], [np.zeros(12)] * 2)).message == 'accepted'
    assert wait_for(lambda: np.max(np.abs(client.joint_states[-1].velocity)) > 0.2, 10.0), 'never moved'
    from trajectory_msgs.msg import JointTrajectory
    count = len(client.joint_states)
    status = client.send(JointTrajectory(joint_names=list(names)))
    assert status.level == status.OK and status.message == 'accepted', status.message
    fields = {kv.key: kv.value for kv in status.values}
    start_s, end_s = float(fields['start_s']), float(fields['end_s'])
    # uniform braking from at most the URDF's velocity limit lasts at most v / a
    assert 0.0 < end_s - start_s <= float(np.max(cell.velocity_limits / cell.acceleration_limits)) + 1e-6
    assert wait_for(lambda: _stamp_s(client.joint_states[-1]) > end_s + 0.1, 10.0), 'joint_states stopped'
    samples = [m for m in client.joint_states[count - 1:]]
    after = [m for m in samples if _stamp_s(m) >= end_s]
    assert after and all(not np.any(m.velocity) for m in after), 'still moving after the braking span'
    q_rest = np.asarray(after[-1].position)
    assert 0.05 < abs(q_rest[0] - q0[0]) < abs(q1[0] - q0[0]) - 0.05, 'did not stop short of the goal'
    # no jump: between consecutive samples no joint moved faster than its velocity limit
    for a, b in zip(samples, samples[1:]):
        dt = _stamp_s(b) - _stamp_s(a)
        if dt > 0:
            speed = np.abs(np.asarray(b.position) - np.asarray(a.position)) / dt
            assert np.all(speed <= cell.velocity_limits * 1.05), f'a {np.max(speed):.2f} rad/s step'


def test_rejects_each_kind_of_bad_trajectory_without_moving(simulator):
    from dual_arm_sim.cell import Cell

    child, client = simulator()
    cell = Cell()
    names = list(client.joint_states[-1].name)
    q0 = client.q()
    # header stamps are read on the cell's clock (joint_states' stamps): let it pass 3 s, so that a
    # 1 s trajectory stamped at its start has ended
    assert wait_for(lambda: client.joint_states[-1].header.stamp.sec >= 3, 20.0), 'the cell clock stands'
    for what, msg, expected in _bad_trajectories(names, q0, cell.lower_limits, cell.upper_limits):
        status = client.send(msg)
        assert status.level == status.ERROR, f'{what}: accepted'
        assert expected in status.message, f'{what}: reason {status.message!r}'
    time.sleep(0.3)
    recent = client.joint_states[-20:]
    assert all(np.array_equal(np.asarray(s.position), q0) for s in recent), 'a rejected trajectory moved'
    assert not any(np.any(s.velocity) for s in recent)
    # the same node still accepts a good one afterwards
    q1 = q0.copy(); q1[2] += 0.3
    status = client.send(_trajectory_msg(names, [0.0, 0.5], [q0, q1], [np.zeros(12)] * 2))
    assert status.level == status.OK
    assert _wait_at(client, q1, 10.0)
    assert child.poll() is None


def test_load_scenario_and_reset_services(simulator):
    from dual_arm_msgs.msg import ObjectTask
    from dual_arm_msgs.srv import LoadScenario
    from std_srvs.srv import Trigger

    child, client = simulator('time_scale:=4.0')
    q_home = client.q()
    answer = client.call(client.load, LoadScenario.Request(n_tasks=2, seed=11))
    assert answer.success and answer.n_tasks == 2, answer.message
    assert wait_for(lambda: len(client.states[-1].tasks) == 2, 5.0)
    assert wait_for(lambda: len(client.markers[-1].markers) == 1 + 2 * 2, 5.0)  # DELETEALL + 2 x 2

    for request, expected in ((LoadScenario.Request(scenario_file='/no/such.json'), 'does not exist'),
                              (LoadScenario.Request(n_tasks=0), 'n >= 1')):
        answer = client.call(client.load, request)
        assert not answer.success and expected in answer.message, answer.message
    assert len(client.states[-1].tasks) == 2, 'a refused load changed the scenario'

    q1 = q_home.copy(); q1[0] += 0.3
    names = list(client.joint_states[-1].name)
    client.send(_trajectory_msg(names, [0.0, 0.4], [q_home, q1], [np.zeros(12)] * 2))
    assert _wait_at(client, q1, 10.0)
    answer = client.call(client.reset, Trigger.Request())
    assert answer.success
    assert _wait_at(client, q_home, 5.0, tol=1e-9), 'reset did not bring the arms home'
    assert all(t.status == ObjectTask.PENDING for t in client.states[-1].tasks)
    assert child.poll() is None


def test_parameters_are_validated_at_run_time(simulator):
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    child, client = simulator()
    params = AsyncParameterClient(client.node, 'simulator')
    assert params.wait_for_services(timeout_sec=10.0)

    def set_one(name, value):
        answer = answer_resending(lambda: params.set_parameters([Parameter(name, value=value)]), 10.0)
        assert answer is not None, f'no answer setting {name}'
        return answer.results[0]

    # a value outside the descriptor's range is refused by rclpy in its words, one inside it but
    # not allowed (an open bound, a rule of the cell) by the table's validator
    for name, value, reason in (('time_scale', 0.0, 'time_scale must be in (0, 100]'),
                                ('time_scale', 101.0, 'Parameter time_scale out of range'),
                                ('grasp_reach_m', -0.1, 'Parameter grasp_reach_m out of range'),
                                ('grasp_reach_m', 0.04, 'grasp_reach_m must exceed the approach height'),
                                ('n_tasks', 4, 'read-only parameter: n_tasks'),
                                ('cell_config', '/x.yaml', 'read-only parameter: cell_config')):
        result = set_one(name, value)
        assert not result.successful and reason in result.reason, (name, result.reason)
    assert set_one('time_scale', 3.0).successful
    q0 = client.q()
    q1 = q0.copy(); q1[5] += 0.5
    names = list(client.joint_states[-1].name)
    started = time.monotonic()   # before sending: the status reply can arrive late under load
    status = client.send(_trajectory_msg(names, [0.0, 3.0], [q0, q1], [np.zeros(12)] * 2))
    assert status.message == 'accepted', status.message
    assert _wait_at(client, q1, 10.0)
    elapsed_s = time.monotonic() - started
    # at time_scale 1 the same trajectory takes 3 s of real time: the window excludes that, and a
    # starved test client can only stretch the wall time it sees, never shorten it
    assert 0.9 < elapsed_s < 2.8, f'3 cell seconds at time_scale 3 took {elapsed_s:.2f} s of real time'
    # on the cell's own clock the motion lasts its 3 s: the span reported on acceptance, and no
    # joint_states stamped inside it has the arm at rest at the goal, while one after it has
    # (best-effort delivery under load may drop any of them, so no later bound: only the order)
    span = {kv.key: float(kv.value) for kv in status.values if kv.key in ('start_s', 'end_s')}
    assert span['end_s'] - span['start_s'] == pytest.approx(3.0, abs=1e-6)

    def at_rest_at_goal(m) -> bool:
        return np.max(np.abs(np.asarray(m.position) - q1)) < 1e-3 and not np.any(m.velocity)
    moving = [m for m in client.joint_states if span['start_s'] <= _stamp_s(m) < span['end_s'] - 1e-6]
    assert moving and not any(at_rest_at_goal(m) for m in moving), 'at rest at the goal before its end'
    assert any(at_rest_at_goal(m) and _stamp_s(m) >= span['end_s'] - 1e-6 for m in client.joint_states)
    assert child.poll() is None


def test_bad_parameters_exit_with_one_line():
    for param, expected in (('time_scale:=-2.0', 'time_scale must be in (0, 100]'),
                            ('scenario_file:=/no/such.json', "scenario_file '/no/such.json' does not exist"),
                            ('n_tasks:=0', 'n_tasks must be in [1, inf)')):
        run = subprocess.run([sys.executable, '-m', 'dual_arm_sim.ros.simulator', '--ros-args',
                              '-p', param], capture_output=True, text=True, timeout=60)
        assert run.returncode == 2, run.stderr
        lines = [line for line in run.stderr.splitlines() if line.startswith('simulator:')]
        assert len(lines) == 1 and expected in lines[0], run.stderr
        assert 'Traceback' not in run.stderr


def _robot_marker_points(markers) -> dict[str, np.ndarray]:
    """Per arm: the sphere centres in chain order."""
    from visualization_msgs.msg import Marker
    points: dict[str, dict[int, np.ndarray]] = {}
    for m in markers:
        if m.type == Marker.SPHERE:
            points.setdefault(m.ns.split('_')[0], {})[m.id] = np.array(
                [m.pose.position.x, m.pose.position.y, m.pose.position.z])
    return {arm: np.array([p[k] for k in sorted(p)]) for arm, p in points.items()}


def test_robot_markers_follow_forward_kinematics(simulator):
    """robot/markers: per arm a sphere per chain point (base, link frames, fingertip) and a cylinder
    per segment; the fingertip sphere is the cell's FK fingertip, before and after a motion."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from scipy.spatial.transform import Rotation
    from visualization_msgs.msg import Marker, MarkerArray

    from dual_arm_sim.cell import Cell

    child, client = simulator()
    cell = Cell()
    n = cell.n_joints
    received = []
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    client.node.create_subscription(MarkerArray, 'robot/markers', received.append, latched)

    def check(q: np.ndarray) -> bool:
        if not received:
            return False
        markers = received[-1].markers
        points = _robot_marker_points(markers)
        for arm, name in enumerate(('left', 'right')):
            chain = cell.link_chain(arm, q[arm * n:(arm + 1) * n])
            tip, _ = cell.fk(arm, q[arm * n:(arm + 1) * n])
            if name not in points or points[name].shape != chain.shape:
                return False
            if not (np.allclose(points[name], chain, atol=1e-6) and np.allclose(points[name][-1], tip, atol=1e-6)):
                return False
        return True

    q0 = client.q()
    assert wait_for(lambda: check(q0), 10.0), 'robot markers do not match FK at the start'
    markers = received[-1].markers
    chains = [cell.link_chain(arm, q0[arm * n:(arm + 1) * n]) for arm in (0, 1)]
    segments = sum(int(np.linalg.norm(b - a) >= 1e-3) for c in chains for a, b in zip(c[:-1], c[1:]))
    assert segments >= 2 * 5 and len(markers) == sum(len(c) for c in chains) + segments
    assert {m.header.frame_id for m in markers} == {'world'}
    points = _robot_marker_points(markers)
    for m in (m for m in markers if m.type == Marker.CYLINDER):   # each link spans its two points
        chain = points[m.ns.split('_')[0]]
        centre = np.array([m.pose.position.x, m.pose.position.y, m.pose.position.z])
        axis = Rotation.from_quat([m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
                                   m.pose.orientation.w]).apply([0.0, 0.0, 0.5 * m.scale.z])
        a, b = chain[m.id], chain[m.id + 1]
        error_m = min(max(np.linalg.norm(centre - axis - a), np.linalg.norm(centre + axis - b)),
                      max(np.linalg.norm(centre - axis - b), np.linalg.norm(centre + axis - a)))
        assert error_m < 1e-5, (m.ns, m.id, error_m)

    q1 = q0.copy(); q1[[0, 1, 7]] += [0.4, 0.2, -0.3]
    client.send(_trajectory_msg(list(client.joint_states[-1].name), [0.0, 1.0], [q0, q1], [np.zeros(12)] * 2))
    assert _wait_at(client, q1, 10.0)
    assert wait_for(lambda: check(q1), 10.0), 'robot markers do not follow the arms'


def test_shipped_rviz_config_shows_both_marker_topics_in_the_markers_frame():
    """config/cell.rviz (installed with the package) displays robot/markers and workspace/markers,
    latched as the simulator offers them, with the markers' frame as RViz's fixed frame: no TF needed."""
    import yaml
    from ament_index_python.packages import get_package_share_directory

    config = yaml.safe_load((Path(get_package_share_directory('dual_arm_sim')) / 'config' / 'cell.rviz').read_text())
    manager = config['Visualization Manager']
    topics = {d['Topic']['Value']: d['Topic'] for d in manager['Displays'] if 'Topic' in d}
    assert set(topics) == {'/robot/markers', '/workspace/markers'}
    assert all(t['Durability Policy'] == 'Transient Local' and t['Reliability Policy'] == 'Reliable'
               for t in topics.values())
    assert manager['Global Options']['Fixed Frame'] == 'world'
