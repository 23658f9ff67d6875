"""The executor node: plans and executes one joint action with both arms (ExecuteJointAction).

Action server `executor/execute_joint_action`. The sequencing (validate the goal against the latest
`workspace/state`, plan with its own MotionOracle from the measured `joint_states`, validate every
trajectory, stream each phase on `arm_controller/joint_trajectory`, watch `joint_states`, command
`gripper/{left,right}/command`, confirm the placed tasks) is `core.sequencer.Sequencer`; this node
implements its CellPort over those topics and services, declares the parameters and maps the
Sequencer's report onto the result (`cell_moved`, `left_holding`, `right_holding` say what the cell
was left in). A second goal while one runs is rejected; cancel is accepted (the arms hold).

Result `duration` = measured motion time in cell seconds (wall x time_scale), the quantity the
oracle's cost predicts; gripper and planning times are left out (and reported in the message).
"""
from __future__ import annotations

import math
import sys
import threading
import time
from typing import Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from dual_arm_sim.ros.guards import guards_of
from dual_arm_sim.ros.main import run_node
from dual_arm_msgs.action import ExecuteJointAction
from dual_arm_msgs.msg import WorkspaceState
from dual_arm_scheduler.core.execution import (ARM_NAMES, ExecutionConfig, FaultInjector, WorkspaceSnapshot,
                                               parse_fail_actions)
from dual_arm_scheduler.core.sequencer import ErrorCode, Measured, Report, Sequencer, SequencerConfig
from dual_arm_scheduler.ros.conversions import (
    joint_state_arrays, snapshot_from_workspace_state, trajectory_to_msg)
from dual_arm_sim.cell import Cell, load_cell_config
from dual_arm_sim.motion import MotionOracle, OracleConfig, Trajectory
from dual_arm_sim.trajectory import JointLimits

Result = ExecuteJointAction.Result
GRIPPER_TIMEOUT_S = 5.0       # wall seconds for a gripper service to answer
_CODES_MATCH = all(getattr(Result, code.name) == code.value for code in ErrorCode)
assert _CODES_MATCH, 'core.sequencer.ErrorCode differs from ExecuteJointAction.action'


def latched_qos() -> QoSProfile:
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class _GoalPort:
    """The Sequencer's view of one goal handle."""

    def __init__(self, goal_handle) -> None:
        self._handle = goal_handle

    def cancel_requested(self) -> bool:
        return self._handle.is_cancel_requested

    def feedback(self, phase: str, progress: float) -> None:
        self._handle.publish_feedback(ExecuteJointAction.Feedback(phase=phase, progress=float(progress)))


class ExecutorNode(Node):
    """See the module docstring. Also the Sequencer's CellPort (now_s ... command_grippers)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('executor', **kwargs)
        self._group = ReentrantCallbackGroup()
        self._declare_parameters()
        config, fail = self._settings_from(self._parameter_values())
        self.add_on_set_parameters_callback(self._on_set_parameters)
        path = self.get_parameter('cell_config').value
        self._cell = Cell(load_cell_config(path or None))
        self._limits = JointLimits.from_cell(self._cell)
        self._lock = threading.Lock()
        self._joint_states: tuple[np.ndarray, np.ndarray, float, float] | None = None  # q, v, wall s, stamp s
        self._workspace: WorkspaceSnapshot | None = None
        self._controller_error: tuple[float, str] = (-math.inf, '')   # latest ERROR: (wall s, why)
        self._oracle: MotionOracle | None = None
        self._busy = False
        self._sequencer = Sequencer(self._limits, self._oracle_for, config, FaultInjector(fail),
                                    log=self.get_logger().error)
        self._make_interfaces()
        self.get_logger().info(f'executor ready: {len(self._limits.joint_names)} joints, time_scale '
                               f'{config.execution.time_scale}, faults {sorted(fail) or "none"}')

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        """Every parameter with its default, type, unit and valid range (validated on set)."""
        defaults = ExecutionConfig()
        sequencer = SequencerConfig()
        table = (
            ('cell_config', '', "cell YAML; '' = dual_arm_sim's config/cell.yaml (read at start-up)"),
            ('time_scale', defaults.time_scale, 'cell seconds per wall second (> 0); must equal the '
                                                "simulator's"),
            ('goal_tolerance_rad', defaults.goal_tolerance_rad, 'goal tolerance per joint [rad] (> 0)'),
            ('start_tolerance_rad', sequencer.start_tolerance_rad,
             "largest distance of a trajectory's first point from the measured state [rad] (> 0)"),
            ('path_tolerance_rad', defaults.path_tolerance_rad, 'largest deviation from the trajectory while '
                                                                'moving [rad]; <= 0 = unchecked'),
            ('time_limit_scaling', defaults.time_limit_scaling, 'time limit = duration / time_scale x this '
                                                                '+ margin (> 0)'),
            ('time_limit_margin_s', defaults.time_limit_margin_s, 'time limit margin [wall s] (>= 0)'),
            ('path_lag_s', defaults.path_lag_s, 'measurement lag forgiven by the path tolerance [wall s] '
                                                '(>= 0)'),
            ('planning_time_s', OracleConfig().planning_time_s, 'OMPL time budget per motion [s] (> 0)'),
            ('state_wait_s', sequencer.state_wait_s,
             'how long a goal waits for a first workspace/state and fresh joint_states of arms at rest '
             '[wall s] (> 0); DDS discovery of a just-started node can take seconds'),
            ('max_state_age_s', sequencer.max_state_age_s,
             'oldest joint_states sample a plan or a braking hold may start from [wall s] (> 0); with '
             'none fresher a stop ends HOLD_UNSAFE and sends nothing'),
        )
        for name, default, description in table:
            self.declare_parameter(name, default, ParameterDescriptor(
                description=description, dynamic_typing=isinstance(default, float)))
        self.declare_parameter('fail_actions', Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description='"left_id,right_id" joint actions whose first execution fails with '
                        'PLANNING_FAILED (fault injection for step-back tests)'))

    _NAMES = ('cell_config', 'time_scale', 'goal_tolerance_rad', 'start_tolerance_rad', 'path_tolerance_rad',
              'path_lag_s', 'time_limit_scaling', 'time_limit_margin_s', 'planning_time_s', 'state_wait_s',
              'max_state_age_s', 'fail_actions')

    def _parameter_values(self) -> dict:
        values = {}
        for name in self._NAMES:
            try:
                values[name] = self.get_parameter(name).value
            except ParameterUninitializedException:   # fail_actions declared without a value
                values[name] = []
        return values

    @staticmethod
    def _settings_from(values: dict) -> tuple[SequencerConfig, frozenset]:
        """(sequencer config, fault pairs) from parameter values; ValueError if bad."""
        execution = ExecutionConfig(
            time_scale=float(values['time_scale']), goal_tolerance_rad=float(values['goal_tolerance_rad']),
            path_tolerance_rad=float(values['path_tolerance_rad']),
            path_lag_s=float(values['path_lag_s']),
            time_limit_scaling=float(values['time_limit_scaling']),
            time_limit_margin_s=float(values['time_limit_margin_s']))
        config = SequencerConfig(execution=execution, planning_time_s=float(values['planning_time_s']),
                                 state_wait_s=float(values['state_wait_s']),
                                 max_state_age_s=float(values['max_state_age_s']),
                                 start_tolerance_rad=float(values['start_tolerance_rad']),
                                 gripper_timeout_s=GRIPPER_TIMEOUT_S)
        fail = parse_fail_actions([e for e in values['fail_actions'] or [] if e])
        return config, fail

    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate a change; apply it to the next goal. cell_config is read at start-up only."""
        values = self._parameter_values()
        for p in params:
            if p.name == 'cell_config' and p.value != values['cell_config']:
                return SetParametersResult(successful=False,
                                           reason='cell_config is read at start-up: restart the node')
            values[p.name] = p.value
        try:
            config, fail = self._settings_from(values)
        except (TypeError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        if hasattr(self, '_sequencer'):
            self._sequencer.config = config
            if any(p.name == 'fail_actions' for p in params):
                self._sequencer.faults = FaultInjector(fail)
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ interfaces
    def _make_interfaces(self) -> None:
        group = self._group
        self.create_subscription(JointState, 'joint_states', self._on_joint_states,
                                 qos_profile_sensor_data, callback_group=group)
        self.create_subscription(WorkspaceState, 'workspace/state', self._on_workspace_state,
                                 latched_qos(), callback_group=group)
        self.create_subscription(DiagnosticStatus, 'arm_controller/status', self._on_controller_status,
                                 QoSProfile(depth=10), callback_group=group)
        self._trajectory_pub = self.create_publisher(JointTrajectory, 'arm_controller/joint_trajectory',
                                                     QoSProfile(depth=10))
        self._grippers = [self.create_client(SetBool, f'gripper/{name}/command', callback_group=group)
                          for name in ARM_NAMES]
        self._action_server = ActionServer(
            self, ExecuteJointAction, 'executor/execute_joint_action',
            execute_callback=guards_of(self).execute(self._execute, ExecuteJointAction.Result,
                                                     'executor/execute_joint_action'),
            goal_callback=self._on_goal,
            cancel_callback=self._on_cancel, callback_group=group)

    def _on_joint_states(self, msg: JointState) -> None:
        try:
            q, v = joint_state_arrays(msg, self._limits.joint_names)
        except ValueError as error:
            self.get_logger().warning(f'ignoring joint_states: {error}', throttle_duration_sec=5.0)
            return
        stamp_s = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self._joint_states = (q, v, time.monotonic(), stamp_s)

    def _on_workspace_state(self, msg: WorkspaceState) -> None:
        try:
            snapshot = snapshot_from_workspace_state(msg)
        except ValueError as error:
            self.get_logger().warning(f'ignoring workspace/state: {error}')
            return
        with self._lock:
            self._workspace = snapshot

    def _on_controller_status(self, msg: DiagnosticStatus) -> None:
        if msg.level == DiagnosticStatus.ERROR:
            self._controller_error = (time.monotonic(), msg.message)

    def _on_goal(self, goal_request) -> GoalResponse:
        with self._lock:
            if self._busy:
                self.get_logger().warning('rejecting a joint action: another one is executing')
                return GoalResponse.REJECT
            self._busy = True
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle) -> CancelResponse:
        return CancelResponse.ACCEPT

    # ------------------------------------------------------------------ the Sequencer's CellPort
    def now_s(self) -> float:
        return time.monotonic()

    def sleep(self, duration_s: float) -> None:
        time.sleep(duration_s)

    def measured(self) -> Measured | None:
        """The latest joint_states; its age is the larger of the time since it arrived and the time
        since its stamp (on this node's clock, the simulator's under use_sim_time)."""
        latest = self._joint_states
        if latest is None:
            return None
        q, v, received_s, stamp_s = latest
        age_s = time.monotonic() - received_s
        now_s = self.get_clock().now().nanoseconds * 1e-9
        if stamp_s > 0 and now_s > 0:
            age_s = max(age_s, now_s - stamp_s)
        return Measured(q, v, age_s)

    def workspace(self) -> WorkspaceSnapshot | None:
        return self._workspace

    def send(self, trajectory: Trajectory) -> None:
        self._trajectory_pub.publish(trajectory_to_msg(trajectory))

    def controller_error_since(self, wall_s: float) -> str:
        received_s, reason = self._controller_error
        return reason if received_s >= wall_s else ''

    def command_grippers(self, arms: Sequence[int], close: bool) -> list[tuple[bool, str]]:
        """Both commands in flight at once; (accepted, reason) per arm."""
        futures = []
        for arm in arms:
            client = self._grippers[arm]
            if not client.wait_for_service(timeout_sec=GRIPPER_TIMEOUT_S):
                futures.append(None)
                continue
            futures.append(client.call_async(SetBool.Request(data=close)))
        outcomes = []
        for arm, future in zip(arms, futures):
            if future is None:
                outcomes.append((False, f'gripper/{ARM_NAMES[arm]}/command not available'))
                continue
            done = threading.Event()
            future.add_done_callback(lambda _f, e=done: e.set())
            if not done.wait(GRIPPER_TIMEOUT_S):
                self._grippers[arm].remove_pending_request(future)
                outcomes.append((False, f'no answer within {GRIPPER_TIMEOUT_S} s'))
                continue
            response = future.result()
            outcomes.append((bool(response.success), response.message))
        return outcomes

    def _oracle_for(self, snapshot: WorkspaceSnapshot, planning_time_s: float) -> MotionOracle:
        """The oracle of the snapshot's tasks (rebuilt when a task moved or the planning time changed)."""
        oracle = self._oracle
        if (oracle is None or oracle.scenario.tasks != snapshot.tasks
                or oracle.config.planning_time_s != planning_time_s):
            scenario = snapshot.scenario(self._cell.config.config_hash())
            oracle = MotionOracle(self._cell, scenario, OracleConfig(planning_time_s=planning_time_s))
            self._oracle = oracle
        return oracle

    # ------------------------------------------------------------------ execution
    def _execute(self, goal_handle) -> ExecuteJointAction.Result:
        action = goal_handle.request.action
        try:
            report = self._sequencer.execute(int(action.left_task), int(action.right_task), self,
                                             _GoalPort(goal_handle))
        finally:
            with self._lock:
                self._busy = False
        if report.code is ErrorCode.SUCCESSFUL:
            goal_handle.succeed()
        elif report.code is ErrorCode.CANCELED:
            goal_handle.canceled()
        else:
            goal_handle.abort()
            self.get_logger().warning(f'joint action ({action.left_task}, {action.right_task}) failed '
                                      f'({report.code.name}): {report.message}')
        return result_msg(report)


def result_msg(report: Report) -> ExecuteJointAction.Result:
    """The Sequencer's report as the action's result."""
    return Result(success=report.success, error_code=int(report.code), message=report.message,
                  duration=float(report.duration_s), cell_moved=report.cell_moved,
                  left_holding=int(report.holding[0]), right_holding=int(report.holding[1]))


def main(args=None) -> int:
    return run_node(ExecutorNode, 'executor', args, threads=4)


if __name__ == '__main__':
    sys.exit(main())
