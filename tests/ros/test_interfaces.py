"""Every dual_arm_msgs interface round-trips over real DDS with all fields intact."""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np
import pytest

from harness import wait_for

pytestmark = pytest.mark.ros
HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from interface_fixtures import (  # noqa: E402
    execute_joint_action_double, make_cost_matrix, make_workspace_state, predict_costs_echo)


def _latched_qos():
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _wait_future(future, timeout_s: float = 10.0):
    assert wait_for(future.done, timeout_s), 'no answer over DDS within the timeout'
    return future.result()


def test_workspace_state_latched_roundtrip(ros_context, spin_node):
    """A late subscriber with TRANSIENT_LOCAL gets the last WorkspaceState, field for field."""
    from rclpy.node import Node
    from dual_arm_msgs.msg import WorkspaceState

    sent = make_workspace_state(40)
    talker = spin_node(Node('ws_talker', context=ros_context))
    publisher = talker.create_publisher(WorkspaceState, 'workspace/state', _latched_qos())
    publisher.publish(sent)
    time.sleep(0.2)  # the subscriber joins after the sample was published

    received = []
    listener = spin_node(Node('ws_listener', context=ros_context))
    listener.create_subscription(WorkspaceState, 'workspace/state', received.append, _latched_qos())
    assert wait_for(lambda: received, 10.0), 'latched WorkspaceState never arrived'
    got = received[0]
    assert got == sent
    assert len(got.tasks) == 40 and [t.id for t in got.tasks] == list(range(100, 140))
    assert got.tasks[5].pick_pose.orientation.z == pytest.approx(np.sin(0.25))
    assert [a.name for a in got.arms] == ['left', 'right']
    np.testing.assert_allclose(got.arms[1].positions, np.linspace(-2.0, 2.0, 6))
    assert got.arms[1].holding == 103 and got.header.stamp.nanosec == 345


def test_cost_matrix_41x41_roundtrip(ros_context, spin_node):
    from rclpy.node import Node
    from rclpy.qos import QoSProfile
    from dual_arm_msgs.msg import CostMatrix

    sent = make_cost_matrix(40)
    received = []
    node = spin_node(Node('cm_node', context=ros_context))
    node.create_subscription(CostMatrix, 'cost_matrix', received.append, QoSProfile(depth=10))
    publisher = node.create_publisher(CostMatrix, 'cost_matrix', QoSProfile(depth=10))
    assert wait_for(lambda: publisher.get_subscription_count() > 0, 10.0)
    publisher.publish(sent)
    assert wait_for(lambda: received, 10.0), 'CostMatrix never arrived'
    got = received[0]
    assert got == sent
    assert got.size == 41 and len(got.transit) == 41 * 41 and len(got.feasible) == 41 * 41
    transit = np.asarray(got.transit).reshape(41, 41)
    assert transit[7, 3] == pytest.approx(7.003, abs=1e-5)  # row = left choice, column = right
    assert got.task_ids[-1] == -1
    assert not got.feasible[3 * 41 + 3] and got.feasible[3 * 41 + 4]


def test_predict_costs_service_in_process(ros_context, spin_node):
    from rclpy.node import Node
    from dual_arm_msgs.srv import PredictCosts

    server = spin_node(Node('pc_server', context=ros_context))
    server.create_service(PredictCosts, 'cost_predictor/predict_costs', predict_costs_echo)
    client_node = spin_node(Node('pc_client', context=ros_context))
    client = client_node.create_client(PredictCosts, 'cost_predictor/predict_costs')
    assert client.wait_for_service(timeout_sec=10.0)

    response = _wait_future(client.call_async(PredictCosts.Request(state=make_workspace_state(12))))
    assert response.success and response.message == ''
    assert response.matrix.size == 13
    assert list(response.matrix.task_ids) == list(range(100, 112)) + [-1]
    assert response.matrix.header.stamp.sec == 12

    bad = make_workspace_state(3)
    bad.arms.pop()
    response = _wait_future(client.call_async(PredictCosts.Request(state=bad)))
    assert not response.success and response.message == 'expected 2 arms, got 1'


def test_predict_costs_service_across_processes(ros_context, spin_node, ros_process):
    """The same round trip with the server in a child process (DDS across processes)."""
    from rclpy.node import Node
    from dual_arm_msgs.srv import PredictCosts

    child = ros_process([sys.executable, str(HERE / 'interface_echo_server.py')], name='echo',
                        env={'PYTHONPATH': f"{HERE}:{__import__('os').environ.get('PYTHONPATH', '')}"})
    node = spin_node(Node('pc_remote_client', context=ros_context))
    client = node.create_client(PredictCosts, 'cost_predictor/predict_costs')
    assert client.wait_for_service(timeout_sec=20.0), 'child server never appeared'
    response = _wait_future(client.call_async(PredictCosts.Request(state=make_workspace_state(40))), 30.0)
    assert response.success and response.matrix.size == 41
    assert np.asarray(response.matrix.transfer).reshape(41, 41)[2, 4] == pytest.approx(2.0)
    assert child.poll() is None, 'the child server died'


def _action_pair(ros_context, spin_node):
    from rclpy.action import ActionServer, CancelResponse, GoalResponse
    from rclpy.callback_groups import ReentrantCallbackGroup
    from rclpy.node import Node

    from dual_arm_msgs.action import ExecuteJointAction
    from dual_arm_scheduler.ros.action_client import RaceFreeActionClient

    server_node = spin_node(Node('eja_server', context=ros_context))
    server = ActionServer(
        server_node, ExecuteJointAction, 'executor/execute_joint_action',
        execute_callback=execute_joint_action_double,
        goal_callback=lambda goal: GoalResponse.ACCEPT,
        cancel_callback=lambda goal_handle: CancelResponse.ACCEPT,
        callback_group=ReentrantCallbackGroup())
    client_node = spin_node(Node('eja_client', context=ros_context))
    client = RaceFreeActionClient(client_node, ExecuteJointAction, 'executor/execute_joint_action')
    assert client.wait_for_server(timeout_sec=10.0)
    return server, client, ExecuteJointAction


def test_execute_joint_action_feedback_and_result(ros_context, spin_node):
    from dual_arm_msgs.msg import JointAction

    _server, client, ExecuteJointAction = _action_pair(ros_context, spin_node)
    feedback = []
    goal = ExecuteJointAction.Goal(action=JointAction(left_task=3, right_task=JointAction.IDLE,
                                                      predicted_transit=1.5, predicted_transfer=2.0))
    goal_handle = _wait_future(client.send_goal_async(goal, feedback_callback=feedback.append))
    assert goal_handle.accepted
    result = _wait_future(goal_handle.get_result_async()).result
    assert result.success and result.error_code == ExecuteJointAction.Result.SUCCESSFUL
    assert result.message == 'left 3 right -1'
    assert result.duration > 0.15
    assert wait_for(lambda: len(feedback) == 10, 5.0), f'{len(feedback)} feedbacks of 10'
    progress = [f.feedback.progress for f in feedback]
    assert progress == sorted(progress) and progress[-1] == pytest.approx(1.0)
    assert {f.feedback.phase for f in feedback} == {'transit', 'transfer'}


class _SlowToRecord:
    """An action client handle that pauses after sending a goal request, before rclpy records its
    sequence number: the window of ros2/rclpy#1123, widened so that the response lands in it."""

    def __init__(self, handle) -> None:
        self._handle = handle

    def send_goal_request(self, request):
        sequence_number = self._handle.send_goal_request(request)
        time.sleep(0.5)
        return sequence_number

    def __getattr__(self, name):
        return getattr(self._handle, name)


def test_a_goal_response_taken_before_its_request_is_recorded_is_not_lost(ros_context, spin_node):
    """With rclpy's own ActionClient this goal's future never completes (the response is dropped
    as 'unexpected'); RaceFreeActionClient holds the response back until the request is recorded."""
    from dual_arm_msgs.msg import JointAction

    _server, client, ExecuteJointAction = _action_pair(ros_context, spin_node)
    client._client_handle = _SlowToRecord(client._client_handle)
    goal = ExecuteJointAction.Goal(action=JointAction(left_task=1, right_task=JointAction.IDLE))
    future = client.send_goal_async(goal)
    assert wait_for(future.done, 5.0), 'the goal response was lost'
    assert future.result().accepted


def test_execute_joint_action_cancel(ros_context, spin_node):
    from action_msgs.msg import GoalStatus
    from dual_arm_msgs.msg import JointAction

    _server, client, ExecuteJointAction = _action_pair(ros_context, spin_node)
    feedback = []
    goal = ExecuteJointAction.Goal(action=JointAction(left_task=999, right_task=1))
    goal_handle = _wait_future(client.send_goal_async(goal, feedback_callback=feedback.append))
    assert wait_for(lambda: len(feedback) >= 2, 5.0), 'no feedback before cancel'
    cancel = _wait_future(goal_handle.cancel_goal_async())
    assert len(cancel.goals_canceling) == 1
    outcome = _wait_future(goal_handle.get_result_async())
    assert outcome.status == GoalStatus.STATUS_CANCELED
    assert outcome.result.error_code == ExecuteJointAction.Result.CANCELED
    assert not outcome.result.success


def test_every_interface_is_generated():
    """Each interface of DESIGN.md §4 imports from the built workspace with its constants."""
    from dual_arm_msgs.action import ExecuteJointAction, Rearrange
    from dual_arm_msgs.msg import (ArmState, CostMatrix, JointAction, ObjectTask, Schedule,
                                   WorkspaceState)
    from dual_arm_msgs.srv import PlanSchedule, PredictCosts

    assert (ObjectTask.PENDING, ObjectTask.ACTIVE, ObjectTask.DONE) == (0, 1, 2)
    assert JointAction.IDLE == -1
    assert ExecuteJointAction.Result.PATH_TOLERANCE_VIOLATED == -4
    assert set(Rearrange.Feedback.get_fields_and_field_types()) == {
        'step', 'tasks_done', 'cost_so_far', 'step_backs'}
    assert PlanSchedule.Response.get_fields_and_field_types()['schedule'] == 'dual_arm_msgs/Schedule'
    assert PredictCosts.Request.get_fields_and_field_types()['state'] == 'dual_arm_msgs/WorkspaceState'
    assert CostMatrix.get_fields_and_field_types()['feasible'] == 'sequence<boolean>'
    assert Schedule.get_fields_and_field_types()['steps'] == 'sequence<dual_arm_msgs/JointAction>'
    assert ArmState().holding == 0 and WorkspaceState().arms == []
