"""The recorder over real DDS: a short run's bag, read back by rosbags and by mcap, counts exact."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from harness import wait_for

pytestmark = pytest.mark.ros
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from interface_fixtures import execute_joint_action_double, make_workspace_state  # noqa: E402

RECORDER = [sys.executable, '-m', 'dual_arm_scheduler.ros.recorder', '--ros-args']
FEEDBACK = '/executor/execute_joint_action/_action/feedback'
STATUS = '/executor/execute_joint_action/_action/status'


def _latched():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _recorded_by_recorder(node, topic: str) -> bool:
    return any(info.node_name == 'recorder' for info in node.get_subscriptions_info_by_topic(topic))


def _stop(child: subprocess.Popen) -> str:
    """SIGINT, as Ctrl-C would; the recorder must exit 0 and print its summary."""
    os.killpg(child.pid, signal.SIGINT)
    child.wait(timeout=20)
    log = Path(child.log_path).read_text()
    assert child.returncode == 0, log[-2000:]
    return log


def _read_rosbags(path: Path) -> dict[str, list]:
    from rosbags.highlevel import AnyReader
    out: dict[str, list] = {}
    with AnyReader([path]) as reader:      # the bag's own embedded definitions
        for connection in reader.connections:
            out.setdefault(connection.topic, [])
        for connection, _, raw in reader.messages():
            out[connection.topic].append(reader.deserialize(raw, connection.msgtype))
    return out


def _read_mcap(path: Path) -> dict[str, list]:
    """Decoded by mcap + mcap-ros2-support from the bag's own schemas (renamed where that library's
    parser rejects underscores in type names, see bag.mcap_ros2_schema)."""
    from mcap.reader import make_reader
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    from dual_arm_scheduler.tools.bag import mcap_ros2_schema
    factory, decoders, out = DecoderFactory(), {}, {}
    (mcap_file,) = path.glob('*.mcap')
    with open(mcap_file, 'rb') as f:
        for schema, channel, message in make_reader(f).iter_messages():
            if schema.id not in decoders:
                name, text = mcap_ros2_schema(schema.name, schema.data.decode())
                renamed = Schema(id=schema.id, name=name, encoding=schema.encoding, data=text.encode())
                decoders[schema.id] = factory.decoder_for(channel.message_encoding, renamed)
            out.setdefault(channel.topic, []).append(decoders[schema.id](message.data))
    return out


def test_bag_of_a_short_run_has_every_message(ros_context, spin_node, ros_process, tmp_path):
    from action_msgs.msg import GoalStatusArray
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.action import ActionServer, CancelResponse, GoalResponse
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
    from visualization_msgs.msg import Marker, MarkerArray

    from dual_arm_msgs.action import ExecuteJointAction
    from dual_arm_msgs.msg import JointAction, Schedule, WorkspaceState
    from dual_arm_scheduler.ros.action_client import RaceFreeActionClient

    node = spin_node(Node('run_talker', context=ros_context))
    pubs = {
        '/joint_states': node.create_publisher(JointState, 'joint_states', 10),
        '/workspace/state': node.create_publisher(WorkspaceState, 'workspace/state', _latched()),
        '/workspace/markers': node.create_publisher(MarkerArray, 'workspace/markers', _latched()),
        '/arm_controller/joint_trajectory': node.create_publisher(
            JointTrajectory, 'arm_controller/joint_trajectory', 10),
        '/arm_controller/status': node.create_publisher(DiagnosticStatus, 'arm_controller/status', 10),
        '/scheduler/status': node.create_publisher(DiagnosticStatus, 'scheduler/status', 10),
        '/scheduler/schedule': node.create_publisher(Schedule, 'scheduler/schedule', _latched()),
    }
    ActionServer(node, ExecuteJointAction, 'executor/execute_joint_action',
                 execute_callback=execute_joint_action_double,
                 goal_callback=lambda goal: GoalResponse.ACCEPT,
                 cancel_callback=lambda goal_handle: CancelResponse.ACCEPT,
                 callback_group=ReentrantCallbackGroup())
    # latched before the recorder exists: it must still be captured (transient local)
    pubs['/workspace/state'].publish(make_workspace_state(4))
    pubs['/workspace/markers'].publish(MarkerArray(markers=[Marker(ns='boxes', id=3)]))

    bag_path = tmp_path / 'bag'
    child = ros_process(RECORDER + ['-p', f'output_dir:={bag_path}'], name='recorder')
    wanted = list(pubs) + [FEEDBACK, STATUS]
    assert wait_for(lambda: all(_recorded_by_recorder(node, t) for t in wanted), 40.0), \
        f'recorder never subscribed to {[t for t in wanted if not _recorded_by_recorder(node, t)]}'
    time.sleep(0.5)   # the latched samples travel to the new subscription

    # our own witness of what the action server publishes on its status topic
    status_seen = []
    node.create_subscription(GoalStatusArray, STATUS, status_seen.append, 10)
    client = RaceFreeActionClient(node, ExecuteJointAction, 'executor/execute_joint_action')
    assert client.wait_for_server(timeout_sec=10.0)
    time.sleep(0.3)

    names = [f'{arm}_joint{k}' for arm in ('left', 'right') for k in range(1, 7)]
    for k in range(150):
        pubs['/joint_states'].publish(JointState(name=names, position=np.full(12, float(k)),
                                                 velocity=np.zeros(12)))
        time.sleep(0.002)
    pubs['/workspace/state'].publish(make_workspace_state(5))
    pubs['/workspace/state'].publish(make_workspace_state(6))
    for k in range(3):
        point = JointTrajectoryPoint(positions=np.full(12, 0.1 * k), velocities=np.zeros(12))
        pubs['/arm_controller/joint_trajectory'].publish(JointTrajectory(joint_names=names, points=[point]))
    for k in range(4):
        pubs['/arm_controller/status'].publish(DiagnosticStatus(name='arm_controller', message=f'm{k}'))
    for state in ('running', 'done'):
        pubs['/scheduler/status'].publish(DiagnosticStatus(name='scheduler', message=state))
    pubs['/scheduler/schedule'].publish(Schedule(steps=[JointAction(left_task=1, right_task=-1)],
                                                 method='greedy'))
    feedback = []
    goal_future = client.send_goal_async(
        ExecuteJointAction.Goal(action=JointAction(left_task=2, right_task=-1)),
        feedback_callback=feedback.append)
    assert wait_for(goal_future.done, 10.0)
    result_future = goal_future.result().get_result_async()
    assert wait_for(result_future.done, 10.0) and result_future.result().result.success
    assert wait_for(lambda: len(feedback) == 10, 5.0)
    # accepted, executing, succeeded: three status messages; under load the last one can take a
    # while to reach the witness, so wait for all three and then for stragglers
    assert wait_for(lambda: len(status_seen) >= 3, 10.0)
    time.sleep(1.0)
    # the last burst goes out right before Ctrl-C: the recorder drains it before closing
    for k in range(150, 200):
        pubs['/joint_states'].publish(JointState(name=names, position=np.full(12, float(k)),
                                                 velocity=np.zeros(12)))
    log = _stop(child)
    assert 'recorder: wrote' in log

    # Status arrays are counted for this test's goal only: a goal canceled by an earlier test of
    # the session (same ROS domain) can still announce its end on the same topic.
    goal_id = bytes(goal_future.result().goal_id.uuid)

    def ours(messages):
        return [m for m in messages if any(bytes(s.goal_info.goal_id.uuid) == goal_id
                                           for s in m.status_list)]

    expected = {'/joint_states': 200, '/workspace/state': 3, '/workspace/markers': 1,
                '/arm_controller/joint_trajectory': 3, '/arm_controller/status': 4,
                '/scheduler/schedule': 1, '/scheduler/status': 2, FEEDBACK: 10, STATUS: len(ours(status_seen))}
    for reader in (_read_rosbags, _read_mcap):
        got = reader(bag_path)
        got[STATUS] = ours(got.get(STATUS, []))
        counts = {topic: len(got.get(topic, [])) for topic in expected}
        assert counts == expected, f'{reader.__name__}: {counts}'
        assert [m.position[0] for m in got['/joint_states']] == [float(k) for k in range(200)]
        assert [len(m.tasks) for m in got['/workspace/state']] == [4, 5, 6]
        assert got['/workspace/state'][0].arms[1].holding == 103
        assert [m.feedback.progress for m in got[FEEDBACK]] == pytest.approx([f.feedback.progress
                                                                              for f in feedback])
        assert got['/scheduler/schedule'][0].method == 'greedy'

    info = yaml.safe_load((bag_path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    topics = {t['topic_metadata']['name']: t['topic_metadata'] for t in info['topics_with_message_count']}
    assert topics[FEEDBACK]['type'] == 'dual_arm_msgs/action/ExecuteJointAction_FeedbackMessage'
    latched = topics['/workspace/state']['offered_qos_profiles'][0]
    assert (latched['reliability'], latched['durability']) == ('reliable', 'transient_local')
    assert topics['/joint_states']['offered_qos_profiles'][0]['durability'] == 'volatile'


def test_bag_of_a_simulator_run_misses_nothing(ros_context, spin_node, ros_process, tmp_path):
    """The real simulator moving the arms: the bag holds every joint_states a subscriber saw over
    the same window, every workspace state (the first one latched) and every status; under
    use_sim_time (as the suite runs it) the bag is stamped on the cell's clock."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from dual_arm_msgs.msg import WorkspaceState

    sim = ros_process([sys.executable, '-m', 'dual_arm_sim.ros.simulator', '--ros-args', '-p', 'n_tasks:=2',
                       '-p', 'time_scale:=4.0'], name='simulator')
    node = spin_node(Node('witness', context=ros_context))
    seen = {'/joint_states': [], '/workspace/state': [], '/arm_controller/status': []}
    node.create_subscription(JointState, 'joint_states', seen['/joint_states'].append, 1000)
    node.create_subscription(WorkspaceState, 'workspace/state', seen['/workspace/state'].append, _latched())
    node.create_subscription(DiagnosticStatus, 'arm_controller/status', seen['/arm_controller/status'].append, 10)
    trajectories = node.create_publisher(JointTrajectory, 'arm_controller/joint_trajectory', 10)
    assert wait_for(lambda: seen['/joint_states'] and seen['/workspace/state'], 40.0), 'no simulator'
    bag_path = tmp_path / 'bag'
    recorder = ros_process(RECORDER + ['-p', f'output_dir:={bag_path}', '-p', 'use_sim_time:=true'],
                           name='recorder')
    sim_topics = list(seen) + ['/workspace/markers', '/arm_controller/joint_trajectory']
    assert wait_for(lambda: all(_recorded_by_recorder(node, t) for t in sim_topics), 40.0)

    # the simulator and the recorder both subscribed to the test's trajectories: a message published
    # before a subscriber has matched is lost to it (volatile)
    assert wait_for(lambda: trajectories.get_subscription_count() >= 2, 40.0), 'trajectories unmatched'
    msg = seen['/joint_states'][-1]
    q0 = np.asarray(msg.position)
    q1 = q0.copy()
    q1[0] += 0.5
    for k in range(3):                  # out and back and out: three accepted trajectories
        start, goal = (q0, q1) if k % 2 == 0 else (q1, q0)
        trajectory = JointTrajectory(joint_names=list(msg.name), points=[
            JointTrajectoryPoint(positions=start, velocities=np.zeros(12)),
            JointTrajectoryPoint(positions=goal, velocities=np.zeros(12))])
        trajectory.points[1].time_from_start.sec = 1
        trajectories.publish(trajectory)
        assert wait_for(lambda: np.allclose(seen['/joint_states'][-1].position, goal, atol=1e-6), 10.0)
        time.sleep(0.1)
    # each trajectory: 'accepted', then 'arrived' when the follower reaches its end
    assert wait_for(lambda: len(seen['/arm_controller/status']) == 6, 10.0), seen['/arm_controller/status']
    # The window compared ends here. Samples a starved recorder has not yet acknowledged die with the
    # publisher when it exits (its history goes with it), so the simulator runs on for 100 more
    # samples (the 1 s its reliable writers keep) before it is stopped: every sample of the window
    # has then been either delivered to the recorder or lost to it for good.
    window_end = len(seen['/joint_states'])
    assert wait_for(lambda: len(seen['/joint_states']) >= window_end + 100, 20.0), 'joint_states stopped'
    os.killpg(sim.pid, signal.SIGINT)     # the simulator stops first: the bag then holds its end
    sim.wait(timeout=20)
    time.sleep(0.5)
    _stop(recorder)

    def stamp(m):
        return (m.header.stamp.sec, m.header.stamp.nanosec)

    for reader in (_read_rosbags, _read_mcap):
        got = reader(bag_path)
        recorded = [stamp(m) for m in got['/joint_states']]
        assert recorded == sorted(recorded) and len(recorded) > 50
        witnessed = [s for s in map(stamp, seen['/joint_states'][:window_end]) if s >= recorded[0]]
        assert recorded[-1] >= witnessed[-1], 'the bag ends before the window'
        # the witness is a subscriber like the recorder and could itself miss a message starved
        # for over a second (the publisher keeps 1 s): the bag holds every message it got, in order
        missed = sorted(set(witnessed) - set(recorded))
        assert not missed, f'{reader.__name__}: {len(missed)} of {len(witnessed)} seen not recorded: {missed[:3]}'
        assert [stamp(m) for m in got['/workspace/state']] == [stamp(m) for m in seen['/workspace/state']]
        assert [m.message for m in got['/arm_controller/status']] == ['accepted', 'arrived'] * 3
        assert len(got['/arm_controller/joint_trajectory']) == 3
        assert len(got['/workspace/markers']) >= 1
    # stamped on arrival on the cell's clock (it starts at 0 with the simulator; the system clock
    # would be 1.7e9 s): each joint_states a little after its own stamp, by the delivery's latency
    # x time_scale 4, never far before it (the recorder's clock is the last /clock it received,
    # which a starved recorder may take after the joint_states stamped later)
    lags_s = np.array([bag_s - header_s for bag_s, header_s in _bag_and_header_stamps(bag_path, '/joint_states')])
    assert lags_s.size > 50 and np.all(lags_s > -2.0) and np.median(lags_s) < 2.0, \
        (lags_s.min(), np.median(lags_s), lags_s.max())


def _bag_and_header_stamps(path: Path, topic: str) -> list[tuple[float, float]]:
    """(bag stamp, header stamp) in seconds of each message of `topic`."""
    from rosbags.highlevel import AnyReader
    stamps = []
    with AnyReader([path]) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        for connection, t_ns, raw in reader.messages(connections=connections):
            header = reader.deserialize(raw, connection.msgtype).header
            stamps.append((t_ns * 1e-9, header.stamp.sec + 1e-9 * header.stamp.nanosec))
    return stamps


def test_topics_parameter_and_namespace(ros_context, spin_node, ros_process, tmp_path):
    """Relative names resolve in the recorder's namespace; only the listed topics are recorded."""
    from rclpy.node import Node
    from std_msgs.msg import String

    node = spin_node(Node('ns_talker', namespace='/cell1', context=ros_context))
    wanted = node.create_publisher(String, 'chatter', 10)
    other = node.create_publisher(String, '/chatter', 10)
    bag_path = tmp_path / 'bag'
    child = ros_process(RECORDER + ['-r', '__ns:=/cell1', '-p', 'topics:=[chatter]',
                                    '-p', f'output_dir:={bag_path}'], name='recorder')
    assert wait_for(lambda: wanted.get_subscription_count() > 0, 40.0)
    for k in range(7):
        wanted.publish(String(data=f'in {k}'))
        other.publish(String(data=f'out {k}'))
    time.sleep(0.3)
    _stop(child)
    got = _read_mcap(bag_path)
    assert list(got) == ['/cell1/chatter'] and [m.data for m in got['/cell1/chatter']] == [
        f'in {k}' for k in range(7)]
    assert other.get_subscription_count() == 0


def test_resubscribes_when_a_publisher_offers_other_qos(ros_context, spin_node, ros_process, tmp_path):
    """A latched topic that later gains a volatile publisher: both publishers are recorded."""
    from rclpy.node import Node
    from std_msgs.msg import String

    node = spin_node(Node('qos_talker', context=ros_context))
    latched = node.create_publisher(String, 'chatter', _latched())
    latched.publish(String(data='a'))
    bag_path = tmp_path / 'bag'
    child = ros_process(RECORDER + ['-p', 'topics:=[chatter]', '-p', f'output_dir:={bag_path}'],
                        name='recorder')
    assert wait_for(lambda: latched.get_subscription_count() > 0, 40.0)
    time.sleep(0.3)
    volatile = node.create_publisher(String, 'chatter', 10)
    assert wait_for(lambda: volatile.get_subscription_count() > 0, 10.0), 'never re-subscribed'
    time.sleep(0.3)
    volatile.publish(String(data='b'))
    volatile.publish(String(data='c'))
    latched.publish(String(data='d'))
    time.sleep(0.3)
    log = _stop(child)
    assert 're-subscribing' in log
    assert [m.data for m in _read_mcap(bag_path)['/chatter']] == ['a', 'b', 'c', 'd']


def test_existing_output_dir_exits_with_one_line(tmp_path):
    (tmp_path / 'bag').mkdir()
    run = subprocess.run(RECORDER + ['-p', f'output_dir:={tmp_path / "bag"}'], capture_output=True,
                         text=True, timeout=60)
    assert run.returncode == 2, run.stderr
    lines = [line for line in run.stderr.splitlines() if line.startswith('recorder:')]
    assert len(lines) == 1 and 'exists already' in lines[0], run.stderr


def test_message_classes_and_qos_offers_are_translated():
    from rclpy.qos import qos_profile_sensor_data
    from std_msgs.msg import String

    from dual_arm_msgs.action import Rearrange
    from dual_arm_msgs.srv import LoadScenario
    from dual_arm_scheduler.ros.recorder import message_class, qos_offer, suite_topics

    assert message_class('std_msgs/msg/String') is String
    assert message_class('dual_arm_msgs/action/Rearrange_FeedbackMessage') is Rearrange.Impl.FeedbackMessage
    assert message_class('dual_arm_msgs/srv/LoadScenario_Event') is LoadScenario.Event
    offer = qos_offer(_latched())
    assert (offer.reliability, offer.durability, offer.depth) == ('reliable', 'transient_local', 1)
    assert qos_offer(qos_profile_sensor_data).reliability == 'best_effort'
    assert 'dual_arm/rearrange/_action/feedback' in suite_topics() and 'joint_states' in suite_topics()
