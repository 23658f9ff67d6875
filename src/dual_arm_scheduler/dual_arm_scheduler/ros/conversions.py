"""Messages <-> core types, shared by the suite's nodes (executor, scheduler, cost_predictor).

Only translation lives here: no algorithm, no node. Conventions (docs/ros_api.md, docs/core_api.md):
- a WorkspaceState lists every task (DONE ones too); a task's *index* is its position in
  `WorkspaceState.tasks` (= `Scenario.tasks`, = the cost matrix's row/column), its *id* is what
  JointAction, Schedule and Rearrange carry; -1 (JointAction.IDLE) = idle / none / home;
- boxes sit flat: a pose's orientation is a yaw about z;
- numpy arrays are assigned to primitive-array fields (rclpy is far slower on Python lists).
"""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Pose, Quaternion
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from dual_arm_msgs.msg import ArmState, JointAction, ObjectTask, WorkspaceState
from dual_arm_scheduler.core.execution import ARM_NAMES, WorkspaceSnapshot, positions_in_order
from dual_arm_scheduler.core.validation import WorkspaceRules, check_task_count, validate_workspace_state
from dual_arm_sim.motion import IDLE, Trajectory
from dual_arm_sim.scenario import BoxPose, Scenario, Task


# ------------------------------------------------------------------ poses
def yaw_from_quaternion(q: Quaternion) -> float:
    """Rotation about z (rad) of a quaternion; the roll/pitch of a flat box are ~0 and ignored."""
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


def quaternion_from_yaw(yaw_rad: float) -> Quaternion:
    """The quaternion of a rotation by yaw_rad about z."""
    return Quaternion(x=0.0, y=0.0, z=math.sin(0.5 * yaw_rad), w=math.cos(0.5 * yaw_rad))


def box_pose_from_pose(pose: Pose) -> BoxPose:
    """geometry_msgs/Pose of a box centre -> core BoxPose (x, y, z, yaw)."""
    p = pose.position
    return BoxPose(float(p.x), float(p.y), float(p.z), yaw_from_quaternion(pose.orientation))


def pose_from_box_pose(box: BoxPose) -> Pose:
    """Core BoxPose -> geometry_msgs/Pose (flat: orientation = yaw about z)."""
    pose = Pose()
    pose.position.x, pose.position.y, pose.position.z = float(box.x), float(box.y), float(box.z)
    pose.orientation = quaternion_from_yaw(box.yaw_rad)
    return pose


# ------------------------------------------------------------------ tasks and workspace
def task_from_msg(msg: ObjectTask) -> Task:
    """ObjectTask -> core Task (the status is kept separately, see snapshot_from_workspace_state)."""
    return Task(id=int(msg.id), pick=box_pose_from_pose(msg.pick_pose),
                place=box_pose_from_pose(msg.place_pose),
                size_m=(float(msg.size.x), float(msg.size.y), float(msg.size.z)))


def task_to_msg(task: Task, status: int = ObjectTask.PENDING) -> ObjectTask:
    """Core Task + status -> ObjectTask."""
    msg = ObjectTask(id=int(task.id), status=int(status))
    msg.pick_pose = pose_from_box_pose(task.pick)
    msg.place_pose = pose_from_box_pose(task.place)
    msg.size.x, msg.size.y, msg.size.z = (float(s) for s in task.size_m)
    return msg


def snapshot_from_workspace_state(msg: WorkspaceState) -> WorkspaceSnapshot:
    """WorkspaceState -> WorkspaceSnapshot; ValueError naming what is malformed."""
    if len(msg.arms) != 2:
        raise ValueError(f'workspace state: expected 2 arms (left, right), got {len(msg.arms)}')
    names, positions = [], []
    for arm, expected in zip(msg.arms, ARM_NAMES):
        if arm.name != expected:
            raise ValueError(f'workspace state: arm {expected!r} expected, got {arm.name!r}')
        if len(arm.joint_names) != len(arm.positions):
            raise ValueError(f'workspace state: {arm.name} arm has {len(arm.joint_names)} joint names '
                             f'but {len(arm.positions)} positions')
        names += list(arm.joint_names)
        positions.append(np.asarray(arm.positions, dtype=float))
    stamp_s = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
    return WorkspaceSnapshot(
        tasks=tuple(task_from_msg(t) for t in msg.tasks), status=tuple(int(t.status) for t in msg.tasks),
        joint_names=tuple(names), positions=np.concatenate(positions),
        holding=(int(msg.arms[0].holding), int(msg.arms[1].holding)),
        location=(int(msg.arms[0].location), int(msg.arms[1].location)), stamp_s=stamp_s)


def validated_snapshot(msg: WorkspaceState, rules: WorkspaceRules) -> WorkspaceSnapshot:
    """The snapshot of an incoming request's state, validated (core.validation); ValueError with
    one line naming what is wrong. Every node that plans from a request's state calls this."""
    check_task_count(len(msg.tasks), rules)   # before the snapshot, whose checks cost O(n^2)
    if any(arm.holding < -1 or arm.location < -1 for arm in msg.arms):
        raise ValueError('workspace state: an arm\'s holding / location must be a task id or -1')
    snapshot = snapshot_from_workspace_state(msg)
    validate_workspace_state(snapshot, rules)
    return snapshot


def scenario_from_workspace_state(msg: WorkspaceState, cell_hash: str) -> Scenario:
    """The core Scenario of a WorkspaceState: every task, in message order (index = position)."""
    return snapshot_from_workspace_state(msg).scenario(cell_hash)


def workspace_state_from_snapshot(snapshot: WorkspaceSnapshot, ee_poses: Sequence[Pose] | None = None,
                                  frame_id: str = 'world') -> WorkspaceState:
    """WorkspaceSnapshot -> WorkspaceState; joints split by their 'left_' / 'right_' prefix."""
    msg = WorkspaceState()
    msg.header.frame_id = frame_id
    msg.header.stamp.sec = int(snapshot.stamp_s)
    msg.header.stamp.nanosec = int(round((snapshot.stamp_s % 1.0) * 1e9)) % 1_000_000_000
    msg.tasks = [task_to_msg(t, s) for t, s in zip(snapshot.tasks, snapshot.status)]
    for arm, name in enumerate(ARM_NAMES):
        keep = [k for k, joint in enumerate(snapshot.joint_names) if joint.startswith(name + '_')]
        state = ArmState(name=name, joint_names=[snapshot.joint_names[k] for k in keep],
                         holding=int(snapshot.holding[arm]), location=int(snapshot.location[arm]))
        state.positions = snapshot.positions[keep].astype(np.float64)
        if ee_poses is not None:
            state.ee_pose = ee_poses[arm]
        msg.arms.append(state)
    return msg


# ------------------------------------------------------------------ joint states
def joint_state_arrays(msg: JointState, joint_names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """(positions, velocities) in the order of joint_names; velocities are zero when absent.

    ValueError naming a missing joint or a length mismatch.
    """
    if len(msg.position) != len(msg.name):
        raise ValueError(f'joint_states: {len(msg.name)} names but {len(msg.position)} positions')
    q = positions_in_order(msg.name, msg.position, joint_names, 'joint_states')
    if len(msg.velocity) == 0:
        return q, np.zeros_like(q)
    if len(msg.velocity) != len(msg.name):
        raise ValueError(f'joint_states: {len(msg.name)} names but {len(msg.velocity)} velocities')
    return q, positions_in_order(msg.name, msg.velocity, joint_names, 'joint_states')


# ------------------------------------------------------------------ joint actions
def task_indices_from_joint_action(action: JointAction, snapshot: WorkspaceSnapshot) -> tuple[int, int]:
    """JointAction (task ids) -> (left, right) task indices; KeyError naming an unknown id.

    No validity check beyond the ids: execution.resolve_joint_action does the goal rules.
    """
    return snapshot.index_of(int(action.left_task)), snapshot.index_of(int(action.right_task))


def joint_action_from_task_indices(left: int, right: int, task_ids: Sequence[int],
                                   predicted_transit_s: float = 0.0,
                                   predicted_transfer_s: float = 0.0) -> JointAction:
    """(left, right) task indices (IDLE = -1) -> JointAction carrying task ids."""
    def to_id(index: int) -> int:
        return IDLE if index == IDLE else int(task_ids[index])
    return JointAction(left_task=to_id(left), right_task=to_id(right),
                       predicted_transit=float(predicted_transit_s),
                       predicted_transfer=float(predicted_transfer_s))


# ------------------------------------------------------------------ trajectories
def duration_msg(seconds: float) -> Duration:
    """Seconds (>= 0) -> builtin_interfaces/Duration."""
    nanoseconds = int(round(float(seconds) * 1e9))
    return Duration(sec=nanoseconds // 1_000_000_000, nanosec=nanoseconds % 1_000_000_000)


def trajectory_to_msg(traj: Trajectory) -> JointTrajectory:
    """Core Trajectory -> JointTrajectory: positions and velocities at every point.

    header.stamp stays 0 ("start now"); time_from_start is in cell seconds.
    """
    msg = JointTrajectory()
    msg.joint_names = list(traj.joint_names)
    positions = np.asarray(traj.positions, dtype=np.float64)
    velocities = np.asarray(traj.velocities, dtype=np.float64)
    points = []
    for k, t in enumerate(np.asarray(traj.times_s, dtype=float)):
        point = JointTrajectoryPoint()
        point.positions = positions[k]
        point.velocities = velocities[k]
        point.time_from_start = duration_msg(t)
        points.append(point)
    msg.points = points
    return msg


def trajectory_from_msg(msg: JointTrajectory) -> Trajectory:
    """JointTrajectory -> core Trajectory (missing velocities read as zeros: linear interpolation)."""
    n = len(msg.joint_names)
    times = np.array([p.time_from_start.sec + 1e-9 * p.time_from_start.nanosec for p in msg.points])
    positions = np.array([np.asarray(p.positions, dtype=float) for p in msg.points]).reshape(-1, n)
    velocities = np.array([np.asarray(p.velocities, dtype=float) if len(p.velocities) else np.zeros(n)
                           for p in msg.points]).reshape(-1, n)
    return Trajectory(list(msg.joint_names), times, positions, velocities)
