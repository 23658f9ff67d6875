"""The executor node: plans and executes one joint action with both arms (ExecuteJointAction).

Action server `executor/execute_joint_action`. For each goal: validate it against the latest
`workspace/state` (INVALID_GOAL), plan transit and transfer with its own MotionOracle from the
arms' measured configuration (`joint_states`; PLANNING_FAILED, nothing moves), validate both
trajectories, then per phase: stream one JointTrajectory for both arms on
`arm_controller/joint_trajectory`, watch `joint_states` until the goal is reached (goal tolerance,
arms stopped) or the path tolerance / time limit is broken, and command the grippers (close after
transit, open after transfer, for the arms that have a task). Cancel (accepted) and every abort
mid-motion send a hold. A second goal while one runs is rejected. The algorithms live in
`dual_arm_scheduler.core.execution`; this file translates and wires.

Result `duration` = measured motion time of both phases in cell seconds (wall x time_scale), the
quantity the oracle's cost predicts; gripper and planning times are left out (and reported in the
message).
"""
from __future__ import annotations

import math
import sys
import threading
import time
import traceback
from dataclasses import dataclass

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
from dual_arm_scheduler.core.execution import (
    ACTIVE, ARM_NAMES, DONE, ExecutionConfig, FaultInjector, InvalidGoal, JointLimits, MotionStatus,
    Phase, TrajectoryError, TrajectoryMonitor, WorkspaceSnapshot, check_safety_rule, clip_measured,
    execution_phases, hold_trajectory, parse_fail_actions, phase_progress, resolve_joint_action,
    return_home_phases,
    start_deviation_rad, validate_trajectory)
from dual_arm_scheduler.ros.conversions import (
    joint_state_arrays, snapshot_from_workspace_state, trajectory_to_msg)
from dual_arm_sim.cell import Cell, load_cell_config
from dual_arm_sim.motion import IDLE, MotionOracle, OracleConfig

Result = ExecuteJointAction.Result
LOOP_PERIOD_S = 0.01          # wall period of the monitoring loop
FEEDBACK_PERIOD_S = 0.1       # wall period of feedback while moving
STALE_JOINT_STATES_S = 1.0    # joint_states older than this = no measurement
GRIPPER_TIMEOUT_S = 5.0       # wall seconds for a gripper service to answer
RELEASE_CONFIRM_S = 2.0       # wall seconds for workspace/state to show a released task
STOP_MARGIN_S = 1.0           # wall seconds beyond the braking time to wait for the arms to stop


@dataclass(frozen=True)
class Measured:
    """The latest joint_states, in the cell's joint order, with its wall-clock receipt time."""

    q: np.ndarray
    v: np.ndarray
    wall_s: float


class GoalFailed(Exception):
    """Ends a goal with an error code and message (raised inside the execute callback)."""

    def __init__(self, code: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.message = message


class Canceled(Exception):
    """The client canceled the goal; the arms have been told to hold."""


def latched_qos() -> QoSProfile:
    return QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)


class ExecutorNode(Node):
    """See the module docstring."""

    def __init__(self, **kwargs) -> None:
        super().__init__('executor', **kwargs)
        self._group = ReentrantCallbackGroup()
        self._declare_parameters()
        self._config, self._planning_time_s, self._state_wait_s, fail = \
            self._settings_from(self._parameter_values())
        self._faults = FaultInjector(fail)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        path = self.get_parameter('cell_config').value
        self._cell = Cell(load_cell_config(path or None))
        self._limits = JointLimits.from_cell(self._cell)
        self._lock = threading.Lock()
        self._measured: Measured | None = None
        self._workspace: WorkspaceSnapshot | None = None
        self._workspace_count = 0
        self._controller_error: tuple[float, str] = (-math.inf, '')   # latest ERROR: (wall s, why)
        self._oracle: MotionOracle | None = None
        self._busy = False
        self._make_interfaces()
        self.get_logger().info(f'executor ready: {len(self._limits.names)} joints, time_scale '
                               f'{self._config.time_scale}, faults {sorted(fail) or "none"}')

    # ------------------------------------------------------------------ parameters
    def _declare_parameters(self) -> None:
        """Every parameter with its default, type, unit and valid range (validated on set)."""
        defaults = ExecutionConfig()
        table = (
            ('cell_config', '', "cell YAML; '' = dual_arm_sim's config/cell.yaml (read at start-up)"),
            ('time_scale', defaults.time_scale, 'cell seconds per wall second (> 0); must equal the '
                                                "simulator's"),
            ('goal_tolerance_rad', defaults.goal_tolerance_rad,
             'goal and start tolerance per joint [rad] (> 0)'),
            ('path_tolerance_rad', defaults.path_tolerance_rad, 'largest deviation from the trajectory while '
                                                                'moving [rad]; <= 0 = unchecked'),
            ('time_limit_scaling', defaults.time_limit_scaling, 'time limit = duration / time_scale x this '
                                                                '+ margin (> 0)'),
            ('time_limit_margin_s', defaults.time_limit_margin_s, 'time limit margin [wall s] (>= 0)'),
            ('path_lag_s', defaults.path_lag_s, 'measurement lag forgiven by the path tolerance [wall s] '
                                                '(>= 0)'),
            ('planning_time_s', OracleConfig().planning_time_s, 'OMPL time budget per motion [s] (> 0)'),
            ('state_wait_s', 10.0, 'how long a goal waits for a first workspace/state and fresh joint_states '
                                   'of arms at rest [wall s] (> 0); DDS discovery of a just-started node can '
                                   'take seconds'),
        )
        for name, default, description in table:
            self.declare_parameter(name, default, ParameterDescriptor(
                description=description, dynamic_typing=isinstance(default, float)))
        self.declare_parameter('fail_actions', Parameter.Type.STRING_ARRAY, ParameterDescriptor(
            description='"left_id,right_id" joint actions whose first execution fails with '
                        'PLANNING_FAILED (fault injection for step-back tests)'))

    def _parameter_values(self) -> dict:
        names = ('cell_config', 'time_scale', 'goal_tolerance_rad', 'path_tolerance_rad', 'path_lag_s',
                 'time_limit_scaling', 'time_limit_margin_s', 'planning_time_s', 'state_wait_s', 'fail_actions')
        values = {}
        for name in names:
            try:
                values[name] = self.get_parameter(name).value
            except ParameterUninitializedException:   # fail_actions declared without a value
                values[name] = []
        return values

    @staticmethod
    def _settings_from(values: dict) -> tuple[ExecutionConfig, float, float, frozenset]:
        """(execution config, planning time, state wait, fault pairs) from parameter values;
        ValueError if bad."""
        config = ExecutionConfig(
            time_scale=float(values['time_scale']), goal_tolerance_rad=float(values['goal_tolerance_rad']),
            path_tolerance_rad=float(values['path_tolerance_rad']),
            path_lag_s=float(values['path_lag_s']),
            time_limit_scaling=float(values['time_limit_scaling']),
            time_limit_margin_s=float(values['time_limit_margin_s']))
        planning_time_s = float(values['planning_time_s'])
        state_wait_s = float(values['state_wait_s'])
        for name, value in (('planning_time_s', planning_time_s), ('state_wait_s', state_wait_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f'{name} must be > 0, got {value}')
        fail = parse_fail_actions([e for e in values['fail_actions'] or [] if e])
        return config, planning_time_s, state_wait_s, fail

    def _on_set_parameters(self, params) -> SetParametersResult:
        """Validate a change; apply it to the next goal. cell_config is read at start-up only."""
        values = self._parameter_values()
        for p in params:
            if p.name == 'cell_config' and p.value != values['cell_config']:
                return SetParametersResult(successful=False,
                                           reason='cell_config is read at start-up: restart the node')
            values[p.name] = p.value
        try:
            config, planning_time_s, state_wait_s, fail = self._settings_from(values)
        except (TypeError, ValueError) as error:
            return SetParametersResult(successful=False, reason=str(error))
        self._config, self._planning_time_s, self._state_wait_s = config, planning_time_s, state_wait_s
        if any(p.name == 'fail_actions' for p in params):
            self._faults = FaultInjector(fail)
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
            q, v = joint_state_arrays(msg, self._limits.names)
        except ValueError as error:
            self.get_logger().warning(f'ignoring joint_states: {error}', throttle_duration_sec=5.0)
            return
        self._measured = Measured(q, v, time.monotonic())

    def _on_workspace_state(self, msg: WorkspaceState) -> None:
        try:
            snapshot = snapshot_from_workspace_state(msg)
        except ValueError as error:
            self.get_logger().warning(f'ignoring workspace/state: {error}')
            return
        with self._lock:
            self._workspace = snapshot
            self._workspace_count += 1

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

    # ------------------------------------------------------------------ execution
    def _execute(self, goal_handle) -> ExecuteJointAction.Result:
        action = goal_handle.request.action
        config = self._config
        run = _Run(task_ids=(int(action.left_task), int(action.right_task)))
        try:
            phases = self._prepare(goal_handle, int(action.left_task), int(action.right_task), run)
            for k, phase in enumerate(phases):
                self._run_motion(goal_handle, phases, k, run, config)
                self._run_gripper(goal_handle, phases, k, run)
            self._confirm_released(run)
        except Canceled:
            goal_handle.canceled()
            return self._result(Result.CANCELED, f'canceled during {run.phase}; {run.stop_note}', run,
                                config)
        except GoalFailed as failure:
            goal_handle.abort()
            self.get_logger().warning(f'joint action ({action.left_task}, {action.right_task}) '
                                      f'failed: {failure.message}')
            return self._result(failure.code, failure.message, run, config)
        except Exception as error:   # a defect, not a verdict: stop, say so, let the scheduler step back
            self.get_logger().error(f'executor error during {run.phase}: {error!r}\n'
                                    f'{traceback.format_exc()}')
            if run.phase in ('transit', 'transfer') and self._measured is not None:
                self._hold(run, config, 'executor error')
            goal_handle.abort()
            return self._result(Result.PLANNING_FAILED, f'executor error during {run.phase}: {error!r}',
                                run, config)
        finally:
            with self._lock:
                self._busy = False
        goal_handle.succeed()
        message = (f'left {action.left_task} right {action.right_task} done: motion '
                   f'{run.motion_wall_s * config.time_scale:.3f} s (planned {run.planned_s:.3f} s), '
                   f'planning {run.planning_s:.3f} s wall, grippers {run.gripper_wall_s:.3f} s wall')
        return self._result(Result.SUCCESSFUL, message, run, config)

    @staticmethod
    def _result(code: int, message: str, run: '_Run', config: ExecutionConfig) -> ExecuteJointAction.Result:
        return Result(success=code == Result.SUCCESSFUL, error_code=code, message=message,
                      duration=run.motion_wall_s * config.time_scale)

    def _prepare(self, goal_handle, left_id: int, right_id: int, run: '_Run') -> list[Phase]:
        """Validate the goal and plan both phases; nothing moves before both trajectories pass."""
        run.phase = 'planning'
        self._feedback(goal_handle, 'planning', 0.0)
        snapshot, measured = self._wait_for_state()
        oracle = self._oracle_for(snapshot)
        if (left_id, right_id) == (IDLE, IDLE):
            return self._prepare_return_home(snapshot, measured, oracle, run)
        try:
            left, right = resolve_joint_action(snapshot, left_id, right_id)
            check_safety_rule(snapshot, left, right, oracle.safety_ok, oracle.safety_distance_m)
        except InvalidGoal as error:
            raise GoalFailed(Result.INVALID_GOAL, str(error)) from None
        if self._faults.should_fail(left_id, right_id):
            raise GoalFailed(Result.PLANNING_FAILED, f'injected failure of ({left_id}, {right_id}) '
                                                     '(fail_actions parameter)')
        try:
            q = clip_measured(measured.q, self._limits)
        except ValueError as error:
            raise GoalFailed(Result.INVALID_JOINTS, str(error)) from None
        t0 = time.monotonic()
        plan = oracle.plan_joint_action(q, left, right)
        run.planning_s = time.monotonic() - t0
        if not plan.feasible:
            stage = 'transit' if plan.transfer is None else 'transfer'
            raise GoalFailed(Result.PLANNING_FAILED, f'no feasible {stage} for ({left_id}, {right_id}): '
                                                     f'{plan.reason}')
        phases = execution_phases(plan)
        for phase in phases:
            try:
                validate_trajectory(phase.trajectory, self._limits)
            except TrajectoryError as error:
                raise GoalFailed(Result.PLANNING_FAILED,
                                 f'the planned {phase.name} trajectory failed validation: {error}') from None
        run.planned_s = plan.cost_s
        if goal_handle.is_cancel_requested:
            run.stop_note = 'nothing moved'
            raise Canceled()
        return phases

    def _prepare_return_home(self, snapshot, measured, oracle, run: '_Run') -> list[Phase]:
        """Both tasks IDLE: plan the motion of both arms back to their home configurations."""
        for arm, held in enumerate(snapshot.holding):
            if held != IDLE:
                raise GoalFailed(Result.INVALID_GOAL, f'return home refused: the {ARM_NAMES[arm]} arm '
                                                      f'holds task id {held}')
        try:
            q = clip_measured(measured.q, self._limits)
        except ValueError as error:
            raise GoalFailed(Result.INVALID_JOINTS, str(error)) from None
        t0 = time.monotonic()
        motion = oracle.plan_return_home(q)
        run.planning_s = time.monotonic() - t0
        if not motion.feasible:
            raise GoalFailed(Result.PLANNING_FAILED, f'no feasible return home: {motion.reason}')
        phases = return_home_phases(motion)
        try:
            validate_trajectory(phases[0].trajectory, self._limits)
        except TrajectoryError as error:
            raise GoalFailed(Result.PLANNING_FAILED,
                             f'the planned return-home trajectory failed validation: {error}') from None
        run.planned_s = motion.duration_s
        return phases

    def _wait_for_state(self) -> tuple[WorkspaceSnapshot, Measured]:
        """The latest workspace state and a fresh measurement of arms at rest (bounded wait)."""
        deadline = time.monotonic() + self._state_wait_s
        while time.monotonic() < deadline and not (self._workspace is not None and self._fresh_measurement()
                                                   and self._at_rest()):
            time.sleep(LOOP_PERIOD_S)
        if self._workspace is None:
            raise GoalFailed(Result.INVALID_GOAL, f'no workspace/state received within {self._state_wait_s:.1f} s')
        if not self._fresh_measurement():
            raise GoalFailed(Result.INVALID_JOINTS, f'no joint_states for {list(self._limits.names)} '
                                                    f'within the last {STALE_JOINT_STATES_S} s')
        if not self._at_rest():
            raise GoalFailed(Result.INVALID_JOINTS, f'the arms are still moving after {self._state_wait_s:.1f} s '
                                                    f'(max {np.max(np.abs(self._measured.v)):.3f} rad/s)')
        return self._workspace, self._measured

    def _at_rest(self) -> bool:
        return float(np.max(np.abs(self._measured.v))) <= self._config.goal_velocity_tolerance_rad_s

    def _fresh_measurement(self) -> bool:
        m = self._measured
        return m is not None and time.monotonic() - m.wall_s <= STALE_JOINT_STATES_S

    def _oracle_for(self, snapshot: WorkspaceSnapshot) -> MotionOracle:
        """The oracle of the snapshot's tasks (rebuilt when a task moved or the planning time changed)."""
        oracle = self._oracle
        if (oracle is None or oracle.scenario.tasks != snapshot.tasks
                or oracle.config.planning_time_s != self._planning_time_s):
            scenario = snapshot.scenario(self._cell.config.config_hash())
            oracle = MotionOracle(self._cell, scenario, OracleConfig(planning_time_s=self._planning_time_s))
            self._oracle = oracle
        return oracle

    def _run_motion(self, goal_handle, phases: list[Phase], k: int, run: '_Run',
                    config: ExecutionConfig) -> None:
        """Send phase k's trajectory and watch it to the goal; GoalFailed / Canceled otherwise."""
        phase = phases[k]
        run.phase = phase.name
        measured = self._measured
        deviation = start_deviation_rad(phase.trajectory, measured.q)
        if deviation > config.goal_tolerance_rad:
            raise GoalFailed(Result.PATH_TOLERANCE_VIOLATED,
                             f'{phase.name} start: arms {deviation:.4f} rad from the trajectory\'s first '
                             f'point (tolerance {config.goal_tolerance_rad} rad)')
        sent_s = time.monotonic()
        self._trajectory_pub.publish(trajectory_to_msg(phase.trajectory))
        monitor = TrajectoryMonitor(phase.trajectory, config, sent_s)
        next_feedback_s = sent_s
        while True:
            now = time.monotonic()
            if goal_handle.is_cancel_requested:
                run.motion_wall_s += now - sent_s
                self._hold(run, config, 'canceled')
                raise Canceled()
            self._check_controller(sent_s, phase, run, config)
            measured = self._measured
            status = monitor.update(now, measured.q, measured.v)
            if status is MotionStatus.SUCCEEDED:
                run.motion_wall_s += now - sent_s
                return
            if status is not MotionStatus.RUNNING:
                self._fail_motion(status, monitor, phase, run, config, now - sent_s)
            if now >= next_feedback_s:
                progress = phase_progress(phases, k, monitor.progress(now), False)
                self._feedback(goal_handle, phase.name, progress)
                next_feedback_s = now + FEEDBACK_PERIOD_S
            time.sleep(LOOP_PERIOD_S)

    def _check_controller(self, sent_s: float, phase: Phase, run: '_Run', config: ExecutionConfig) -> None:
        received_s, reason = self._controller_error
        if received_s >= sent_s:
            self._hold(run, config, 'controller rejected the trajectory')
            raise GoalFailed(Result.INVALID_GOAL, f'the controller rejected the {phase.name} trajectory: '
                                                  f'{reason}')

    def _fail_motion(self, status: MotionStatus, monitor: TrajectoryMonitor, phase: Phase, run: '_Run',
                     config: ExecutionConfig, elapsed_wall_s: float) -> None:
        run.motion_wall_s += elapsed_wall_s
        self._hold(run, config, status.value)
        if status is MotionStatus.PATH_TOLERANCE_VIOLATED:
            raise GoalFailed(Result.PATH_TOLERANCE_VIOLATED,
                             f'{phase.name}: {monitor.max_path_deviation_rad:.4f} rad from the trajectory '
                             f'(tolerance {config.path_tolerance_rad} rad); {run.stop_note}')
        raise GoalFailed(Result.TIMED_OUT,
                         f'{phase.name}: goal not reached within {monitor.time_limit_wall_s:.3f} s wall '
                         f'(trajectory {phase.duration_s:.3f} s cell at time_scale {config.time_scale}; '
                         f'goal error {monitor.goal_error_rad:.4f} rad); {run.stop_note}')

    def _hold(self, run: '_Run', config: ExecutionConfig, why: str) -> None:
        """Stop the arms where they are (braking at the acceleration limits) and wait until still."""
        measured = self._measured
        hold = hold_trajectory(measured.q, measured.v, self._limits)
        validate_trajectory(hold, self._limits)
        sent_s = time.monotonic()
        self._trajectory_pub.publish(trajectory_to_msg(hold))
        deadline = sent_s + hold.duration_s / config.time_scale + STOP_MARGIN_S
        while time.monotonic() < deadline:
            m = self._measured
            if m.wall_s > sent_s and np.max(np.abs(m.v)) <= config.goal_velocity_tolerance_rad_s:
                run.stop_note = f'arms held ({why}), stopped {m.wall_s - sent_s:.3f} s wall after the hold'
                return
            time.sleep(LOOP_PERIOD_S)
        run.stop_note = f'hold sent ({why}) but the arms still moved after {deadline - sent_s:.3f} s wall'

    def _run_gripper(self, goal_handle, phases: list[Phase], k: int, run: '_Run') -> None:
        """Close (after transit) or open (after transfer) the grippers of the arms with a task."""
        phase = phases[k]
        run.phase = phase.gripper_phase
        self._feedback(goal_handle, phase.gripper_phase, phase_progress(phases, k, 0.0, True))
        t0 = time.monotonic()
        arms = [a for a in (0, 1) if phase.gripper_arms[a]]
        outcomes = self._call_grippers(arms, phase.close)
        run.gripper_wall_s += time.monotonic() - t0
        failed = [(a, why) for a, (ok, why) in zip(arms, outcomes) if not ok]
        if failed:
            if phase.close:   # put back what was grasped, so the workspace stays consistent
                self._call_grippers([a for a, (ok, _) in zip(arms, outcomes) if ok], False)
            detail = '; '.join(f'{ARM_NAMES[a]}: {why}' for a, why in failed)
            raise GoalFailed(Result.GRIPPER_FAILED, f'{phase.gripper_phase} refused ({detail})')
        self._feedback(goal_handle, phase.gripper_phase, phase_progress(phases, k, 1.0, True))
        if goal_handle.is_cancel_requested:
            run.stop_note = f'arms at rest after the {phase.gripper_phase}'
            raise Canceled()

    def _call_grippers(self, arms: list[int], close: bool) -> list[tuple[bool, str]]:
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

    def _confirm_released(self, run: '_Run') -> None:
        """After the release, workspace/state must show the tasks DONE (placed within tolerance)."""
        targets = [t for t in run.task_ids if t != IDLE]
        deadline = time.monotonic() + RELEASE_CONFIRM_S
        snapshot = self._workspace
        while time.monotonic() < deadline:
            snapshot = self._workspace
            if all(snapshot.status[snapshot.index_of(t)] != ACTIVE for t in targets):
                break
            time.sleep(LOOP_PERIOD_S)
        missed = [t for t in targets if snapshot.status[snapshot.index_of(t)] != DONE]
        if missed:
            raise GoalFailed(Result.GOAL_TOLERANCE_VIOLATED,
                             f'task(s) {missed} released but not DONE in workspace/state within '
                             f'{RELEASE_CONFIRM_S} s (off the place pose?)')

    def _feedback(self, goal_handle, phase: str, progress: float) -> None:
        goal_handle.publish_feedback(ExecuteJointAction.Feedback(phase=phase, progress=float(progress)))


@dataclass
class _Run:
    """Bookkeeping of one goal: where it is and the measured times."""

    task_ids: tuple[int, int]
    phase: str = 'planning'
    planning_s: float = 0.0
    planned_s: float = math.nan
    motion_wall_s: float = 0.0
    gripper_wall_s: float = 0.0
    stop_note: str = ''


def main(args=None) -> int:
    return run_node(ExecutorNode, 'executor', args, threads=4)


if __name__ == '__main__':
    sys.exit(main())
