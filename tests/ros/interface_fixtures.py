"""Messages and test servers used by the interface round-trip tests (test doubles, not the suite's
real servers): deterministic functions of their input, so a test can predict every field."""
from __future__ import annotations

import math
import time

import numpy as np


def make_workspace_state(n_tasks: int = 40):
    from dual_arm_msgs.msg import ArmState, ObjectTask, WorkspaceState

    state = WorkspaceState()
    state.header.frame_id = 'world'
    state.header.stamp.sec = 12
    state.header.stamp.nanosec = 345
    for i in range(n_tasks):
        task = ObjectTask()
        task.id = 100 + i
        task.pick_pose.position.x = 0.3 + 0.001 * i
        task.pick_pose.position.y = -0.2 + 0.01 * i
        task.pick_pose.position.z = 0.025
        task.pick_pose.orientation.z = math.sin(0.05 * i)
        task.pick_pose.orientation.w = math.cos(0.05 * i)
        task.place_pose.position.x = -0.3 + 0.002 * i
        task.place_pose.position.y = 0.2 - 0.01 * i
        task.place_pose.position.z = 0.025
        task.place_pose.orientation.w = 1.0
        task.size.x = task.size.y = task.size.z = 0.05
        task.status = (ObjectTask.PENDING, ObjectTask.ACTIVE, ObjectTask.DONE)[i % 3]
        state.tasks.append(task)
    for arm_index, name in enumerate(('left', 'right')):
        arm = ArmState()
        arm.name = name
        arm.joint_names = [f'{name}_joint{k}' for k in range(1, 7)]
        arm.positions = np.linspace(-1.0, 1.0, 6) * (arm_index + 1)
        arm.ee_pose.position.x = 0.1 * (arm_index + 1)
        arm.ee_pose.orientation.w = 1.0
        arm.holding = -1 if arm_index == 0 else 103
        arm.location = -1
        state.arms.append(arm)
    return state


def make_cost_matrix(n_tasks: int = 40, stamp_sec: int = 7):
    """A CostMatrix of (n+1)^2 cells whose values encode their own (row, column)."""
    from dual_arm_msgs.msg import CostMatrix

    size = n_tasks + 1
    rows, cols = np.meshgrid(np.arange(size), np.arange(size), indexing='ij')
    matrix = CostMatrix()
    matrix.header.stamp.sec = stamp_sec
    matrix.size = size
    matrix.task_ids = np.array(list(range(100, 100 + n_tasks)) + [-1], dtype=np.int32)
    matrix.transit = (rows * 1.0 + cols * 0.001).astype(np.float32).ravel()
    matrix.transfer = (rows * 0.5 + cols * 0.25).astype(np.float32).ravel()
    matrix.feasible = ((rows != cols) | (rows == n_tasks)).ravel().tolist()
    return matrix


def predict_costs_echo(request, response):
    """PredictCosts double: a matrix sized by the request, task ids echoed, cost = row + column."""
    n = len(request.state.tasks)
    if len(request.state.arms) != 2:
        response.success = False
        response.message = f'expected 2 arms, got {len(request.state.arms)}'
        return response
    response.matrix = make_cost_matrix(n, stamp_sec=request.state.header.stamp.sec)
    response.matrix.task_ids = np.array([t.id for t in request.state.tasks] + [-1], dtype=np.int32)
    response.success = True
    response.message = ''
    return response


def execute_joint_action_double(goal_handle, step_s: float = 0.02, steps: int = 10):
    """ExecuteJointAction double: publishes `steps` feedbacks, honours cancel, reports a duration."""
    from dual_arm_msgs.action import ExecuteJointAction

    start = time.monotonic()
    action = goal_handle.request.action
    hold_forever = action.left_task == 999  # the cancel test's goal: runs until canceled
    k = 0
    while hold_forever or k < steps:
        if goal_handle.is_cancel_requested:
            goal_handle.canceled()
            return ExecuteJointAction.Result(
                success=False, error_code=ExecuteJointAction.Result.CANCELED,
                message='canceled', duration=time.monotonic() - start)
        feedback = ExecuteJointAction.Feedback()
        feedback.phase = 'transit' if k < steps // 2 else 'transfer'
        feedback.progress = min(1.0, (k + 1) / steps)
        goal_handle.publish_feedback(feedback)
        time.sleep(step_s)
        k += 1
    goal_handle.succeed()
    return ExecuteJointAction.Result(
        success=True, error_code=ExecuteJointAction.Result.SUCCESSFUL,
        message=f'left {action.left_task} right {action.right_task}',
        duration=time.monotonic() - start)
