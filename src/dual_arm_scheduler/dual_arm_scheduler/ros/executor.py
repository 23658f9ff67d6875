"""The executor node: plans and executes one joint action with both arms (ExecuteJointAction).

Action server `executor/execute_joint_action`. The sequencing (validate the goal against the latest
`workspace/state`, plan with its own MotionOracle from the measured `joint_states`, validate every
trajectory, stream each phase on `arm_controller/joint_trajectory`, watch `joint_states`, command
`gripper/{left,right}/command`, confirm the placed tasks) is `core.sequencer.Sequencer`; this node
implements its CellPort over those topics and services, declares the parameters and maps the
Sequencer's report onto the result (`cell_moved`, `left_holding`, `right_holding` say what the cell
was left in). A second goal while one runs is rejected; cancel is accepted (the arms hold).

Result `duration` = measured motion time in cell seconds, the quantity the oracle's cost predicts:
each motion's span as the controller reports it on the cell's clock (`arm_controller/status`
'arrived', start_s / end_s), else the Sequencer's wall x time_scale; gripper and planning times are
left out. The executor has no time_scale of its own: it measures the rate the cell's clock runs at
from the stamps of joint_states (`core.clocks.CellRate`), so only the simulator sets it. Under use_sim_time the motion time limits run on the cell's clock (`motion_now_s`:
a paused cell fires no timeout; a silent one falls back to wall rate). Every goal that ends is published on `executor/executed_joint_actions` (ExecutedJointAction:
each phase's start and end stamps, the measured durations), so a run's cost is rebuilt from its bag.
"""
from __future__ import annotations

import collections
import math
import sys
import threading
import time
from typing import Sequence

import numpy as np
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import QoSProfile, qos_profile_sensor_data
from rclpy.time import Time as RosTime
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from dual_arm_sim.ros.guards import guards_of
from dual_arm_sim.ros.health import Health
from dual_arm_sim.ros.listener import TopicListener
from dual_arm_sim.ros.main import run_node
from dual_arm_sim.ros.params import ParamSpec, declare, purpose_of, values
from dual_arm_sim.ros.qos import latched_qos
from dual_arm_msgs.action import ExecuteJointAction
from dual_arm_msgs.msg import ExecutedJointAction, JointAction, WorkspaceState
from dual_arm_scheduler.core.clocks import CellRate, MotionClock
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
SPAN_MATCH_S = 1e-6          # cell s: an 'arrived' span is the accepted one, printed to 1 ns
FOREIGN_STAMP_S = 86400.0     # a joint_states stamp this far from the node's clock is on another clock
ARRIVAL_WAIT_S = 1.0          # wall seconds for the controller's 'arrived' report after a goal's motions
TIME_SCALE_WAIT_S = 5.0       # wall seconds a goal waits for the cell's rate to be measured
EXECUTED_HISTORY = 1000       # executed_joint_actions records kept for late subscribers
MOTION_PHASES = ('transit', 'transfer')   # the return home is one 'transit'
GRIPPER_PHASES = ('grasp', 'release')
_DEFAULTS, _SEQUENCER = ExecutionConfig(), SequencerConfig()
SPECS = (
    ParamSpec('cell_config', '', "cell YAML; '' = dual_arm_sim's config/cell.yaml", read_only=True),
    ParamSpec('goal_tolerance_rad', _DEFAULTS.goal_tolerance_rad, 'goal tolerance per joint [rad]',
              minimum=0.0, above_minimum=True),
    ParamSpec('start_tolerance_rad', _SEQUENCER.start_tolerance_rad, "largest distance of a trajectory's "
              'first point from the measured state [rad]', minimum=0.0, above_minimum=True),
    ParamSpec('path_tolerance_rad', _DEFAULTS.path_tolerance_rad, 'largest deviation from the '
              'trajectory while moving [rad]; <= 0 = unchecked'),
    ParamSpec('time_limit_scaling', _DEFAULTS.time_limit_scaling, "time limit = duration / the cell's "
              'time_scale x this + margin', minimum=0.0, above_minimum=True),
    ParamSpec('time_limit_margin_s', _DEFAULTS.time_limit_margin_s, 'time limit margin [wall s]',
              minimum=0.0),
    ParamSpec('path_lag_s', _DEFAULTS.path_lag_s, 'measurement lag forgiven by the path tolerance '
              '[wall s]', minimum=0.0),
    ParamSpec('planning_time_s', OracleConfig().planning_time_s, 'OMPL time budget per motion [s]',
              minimum=0.0, above_minimum=True),
    ParamSpec('state_wait_s', _SEQUENCER.state_wait_s, 'how long a goal waits for a first '
              'workspace/state and fresh joint_states of arms at rest [wall s]; DDS discovery of a '
              'just-started node can take seconds', minimum=0.0, above_minimum=True),
    ParamSpec('max_state_age_s', _SEQUENCER.max_state_age_s, 'oldest joint_states sample a plan may '
              'start from, or a stop be sent on [wall s]; with none fresher a stop ends HOLD_UNSAFE and '
              'sends nothing', minimum=0.0, above_minimum=True),
    ParamSpec('fail_actions', [], '"left_id,right_id" joint actions whose first execution fails with '
              'PLANNING_FAILED (fault injection for step-back tests)'),
)
_CODES_MATCH = all(getattr(Result, code.name) == code.value for code in ErrorCode)
assert _CODES_MATCH, 'core.sequencer.ErrorCode differs from ExecuteJointAction.action'


class _GoalPort:
    """The Sequencer's view of one goal handle."""

    def __init__(self, goal_handle, phases: '_PhaseLog') -> None:
        self._handle = goal_handle
        self._phases = phases

    def cancel_requested(self) -> bool:
        return self._handle.is_cancel_requested

    def feedback(self, phase: str, progress: float) -> None:
        self._phases.phase = phase
        self._phases.name_motion(phase)
        self._handle.publish_feedback(ExecuteJointAction.Feedback(phase=phase, progress=float(progress)))


class _PhaseLog:
    """What one goal did, phase by phase, on the cell's clock: each trajectory sent (named by the
    phase the Sequencer reports next) with the controller's span for it, each gripper command with
    this node's clock around it."""

    def __init__(self) -> None:
        self.phase = 'planning'
        self.motions: list[dict] = []      # {'name', 'sent_wall_s', 'span': (start, end) | None}
        self.grippers: list[tuple[str, float, float]] = []

    def sent(self, wall_s: float) -> None:
        """A trajectory went out; the Sequencer's next motion feedback names it (a hold stays unnamed)."""
        self.motions.append({'name': '', 'sent_wall_s': wall_s, 'span': None})

    def name_motion(self, phase: str) -> None:
        if self.motions and not self.motions[-1]['name'] and phase in MOTION_PHASES:
            self.motions[-1]['name'] = phase

    def phases(self) -> list[tuple[str, float, float]]:
        """(name, start, end) of the measured motions and gripper commands, in time order."""
        spans = [(m['name'] or 'hold', *m['span']) for m in self.motions if m['span'] is not None]
        return sorted(spans + self.grippers, key=lambda p: p[1])

    def motion_s(self) -> float | None:
        """Sum of the named motions' spans; None when one has no span (no controller report)."""
        named = [m for m in self.motions if m['name']]
        if not named or any(m['span'] is None for m in named):
            return None
        return float(sum(m['span'][1] - m['span'][0] for m in named))


class ExecutorNode(Node):
    """See the module docstring. Also the Sequencer's CellPort (now_s ... command_grippers)."""

    def __init__(self, **kwargs) -> None:
        super().__init__('executor', **kwargs)
        self._group = ReentrantCallbackGroup()
        config, fail = self._settings_from(declare(self, SPECS))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        path = self.get_parameter('cell_config').value
        self._cell = Cell(load_cell_config(path or None))
        self._limits = JointLimits.from_cell(self._cell)
        self._lock = threading.Lock()
        self._joint_states: tuple[np.ndarray, np.ndarray, float, float] | None = None  # q, v, wall s, stamp s
        self._workspace: WorkspaceSnapshot | None = None
        self._controller_error: tuple[float, str] = (-math.inf, '')   # latest ERROR: (wall s, why)
        self._motion_clock = MotionClock()
        self._cell_rate = CellRate()
        self._oracle: MotionOracle | None = None
        self._busy = False
        self._log = _PhaseLog()
        # the controller's reports: (wall s received, (start, end) cell s) of each trajectory it
        # accepted, and the (start, end) of each it followed to its last point
        self._acceptances: collections.deque = collections.deque(maxlen=8)
        self._arrivals: collections.deque = collections.deque(maxlen=8)
        self.health = Health(self)
        self.health.gauge('cell_time_scale', lambda: f'{self._cell_rate.rate():.3f}')
        self._sequencer = Sequencer(self._limits, self._oracle_for, config, FaultInjector(fail),
                                    log=self.get_logger().error)
        self._make_interfaces()
        self.health.ready()
        self.get_logger().info(f'executor ready: {len(self._limits.joint_names)} joints, faults '
                               f'{sorted(fail) or "none"}')

    def destroy_node(self) -> None:
        self._listener.close()
        super().destroy_node()

    # ------------------------------------------------------------------ parameters
    def _parameter_values(self) -> dict:
        return values(self, SPECS)

    @staticmethod
    def _settings_from(values: dict) -> tuple[SequencerConfig, frozenset]:
        """(sequencer config, fault pairs) from parameter values; ValueError if bad."""
        execution = ExecutionConfig(
            goal_tolerance_rad=float(values['goal_tolerance_rad']),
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
        """Validate a change (ranges and read-only are the table's); apply it to the next goal."""
        current = self._parameter_values()
        current.update({p.name: p.value for p in params})
        try:
            config, fail = self._settings_from(current)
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
        # 100 Hz, and /clock under use_sim_time: on a thread of their own (ros/listener.py), not
        # through this node's thread pool
        self._listener = TopicListener(self, [(JointState, 'joint_states', self._on_joint_states,
                                               qos_profile_sensor_data)], sim_clock=True)
        self.create_subscription(WorkspaceState, 'workspace/state', self._on_workspace_state,
                                 latched_qos(), callback_group=group)
        self.create_subscription(DiagnosticStatus, 'arm_controller/status', self._on_controller_status,
                                 QoSProfile(depth=10), callback_group=group)
        self._trajectory_pub = self.create_publisher(JointTrajectory, 'arm_controller/joint_trajectory',
                                                     QoSProfile(depth=10))
        # every record of a run stays available to a late subscriber (the recorder, a report)
        self._executed_pub = self.create_publisher(ExecutedJointAction, 'executor/executed_joint_actions',
                                                   latched_qos(EXECUTED_HISTORY))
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
        received_s = time.monotonic()
        self._joint_states = (q, v, received_s, stamp_s)
        self._cell_rate.observe(received_s, stamp_s)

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
        elif msg.message in ('accepted', 'arrived'):
            span = controller_span(msg)
            if span is not None:
                reports = self._acceptances if msg.message == 'accepted' else self._arrivals
                reports.append((time.monotonic(), span))

    def _on_goal(self, goal_request) -> GoalResponse:
        with self._lock:
            if self._busy:
                self.get_logger().warning('rejecting a joint action: another one is executing')
                return GoalResponse.REJECT
            self._busy = True
        self.health.set_busy(True)
        self.health.count('goals')
        return GoalResponse.ACCEPT

    def _on_cancel(self, goal_handle) -> CancelResponse:
        return CancelResponse.ACCEPT

    # ------------------------------------------------------------------ the Sequencer's CellPort
    def now_s(self) -> float:
        return time.monotonic()

    def motion_clock_is_cell(self) -> bool:
        """Under use_sim_time motion time limits run on the cell's clock (/clock)."""
        return self.get_clock().ros_time_is_active

    def motion_now_s(self) -> float:
        """The cell's clock under use_sim_time (see core.clocks.MotionClock), else wall seconds."""
        if not self.motion_clock_is_cell():
            return time.monotonic()
        latest = self._joint_states
        alive = latest is not None and time.monotonic() - latest[2] <= self._motion_clock.silent_s
        return self._motion_clock.now_s(self.get_clock().now().nanoseconds * 1e-9, alive)

    def time_scale(self) -> float:
        """Cell seconds per wall second, as the joint_states stamps advance (core.clocks.CellRate).
        A goal that starts before the rate is measured (joint_states for min_span_s after the
        executor or the cell started) waits for it, up to TIME_SCALE_WAIT_S: the default of 1 would
        give a cell running slower than real time too short a time limit. A cell whose clock does
        not advance (paused at start) is never measured: after the wait the default holds. Under
        use_sim_time it waits for the first /clock too, so that the motion starts on the cell's
        clock (before it the motion clock runs at wall rate, see core.clocks.MotionClock)."""
        deadline_s = time.monotonic() + TIME_SCALE_WAIT_S
        while not self._cell_clock_known() and time.monotonic() < deadline_s:
            time.sleep(0.02)
        if not self._cell_rate.measured():
            self.get_logger().warning(
                f'the cell clock\'s rate is not measured (joint_states stamps did not advance over '
                f'{self._cell_rate.min_span_s} s within {TIME_SCALE_WAIT_S} s): time limits assume '
                f'time_scale {self._cell_rate.rate()}')
        elif not self._cell_clock_known():
            self.get_logger().warning(
                f'use_sim_time is set and no /clock came within {TIME_SCALE_WAIT_S} s: motion time '
                f'limits run at wall rate until it comes')
        return self._cell_rate.rate()

    def _cell_clock_known(self) -> bool:
        """The cell's rate measured and, under use_sim_time, /clock received (the clock reads 0 before)."""
        return self._cell_rate.measured() and (not self.motion_clock_is_cell()
                                               or self.get_clock().now().nanoseconds > 0)

    def sleep(self, duration_s: float) -> None:
        time.sleep(duration_s)

    def measured(self) -> Measured | None:
        """The latest joint_states; its age (wall s) is the larger of the time since it arrived and
        the time since its stamp. Under use_sim_time the stamp is on the cell's clock, as the
        simulator's are, and its age is converted at the cell's measured time_scale; without it, a stamp on another
        clock than this node's (a simulator's cell clock, over a day away) is not compared."""
        latest = self._joint_states
        if latest is None:
            return None
        q, v, received_s, stamp_s = latest
        age_s = time.monotonic() - received_s
        now_s = self.get_clock().now().nanoseconds * 1e-9
        if stamp_s > 0 and now_s > 0:
            if self.motion_clock_is_cell():
                age_s = max(age_s, (now_s - stamp_s) / self._cell_rate.rate())
            elif abs(now_s - stamp_s) < FOREIGN_STAMP_S:
                age_s = max(age_s, now_s - stamp_s)
        return Measured(q, v, age_s)

    def workspace(self) -> WorkspaceSnapshot | None:
        return self._workspace

    def send(self, trajectory: Trajectory) -> None:
        self._log.sent(time.monotonic())
        self._trajectory_pub.publish(trajectory_to_msg(trajectory))

    def motion_started_s(self, sent_wall_s: float) -> float | None:
        """When the controller started the trajectory sent at `sent_wall_s`, on the motion clock:
        its 'accepted' span start (cell s, taken onto the motion clock) under use_sim_time, else when
        that report arrived (wall s, an upper bound within the report's latency). None until it is
        reported, and while the motion clock does not follow the cell's (no /clock yet)."""
        accepted = next(((wall_s, span) for wall_s, span in list(self._acceptances) if wall_s >= sent_wall_s),
                        None)
        if accepted is None:
            return None
        return self._motion_clock.of_cell_s(accepted[1][0]) if self.motion_clock_is_cell() else accepted[0]

    def stop(self) -> None:
        """The controller's "stop and hold": a trajectory with no points (it brakes from its own state)."""
        self._log.sent(time.monotonic())
        self._trajectory_pub.publish(JointTrajectory(joint_names=list(self._limits.joint_names)))

    def controller_error_since(self, wall_s: float) -> str:
        received_s, reason = self._controller_error
        return reason if received_s >= wall_s else ''

    def command_grippers(self, arms: Sequence[int], close: bool) -> list[tuple[bool, str]]:
        """Both commands in flight at once; (accepted, reason) per arm. Stamped on the node's clock."""
        start_s = self._now_s()
        try:
            return self._command_grippers(arms, close)
        finally:
            if arms and self._log.phase in GRIPPER_PHASES:
                self._log.grippers.append((self._log.phase, start_s, self._now_s()))

    def _command_grippers(self, arms: Sequence[int], close: bool) -> list[tuple[bool, str]]:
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
        self._log = _PhaseLog()
        try:
            report = self._sequencer.execute(int(action.left_task), int(action.right_task), self,
                                             _GoalPort(goal_handle, self._log))
            self._match_arrivals()
        finally:
            with self._lock:
                self._busy = False
            self.health.set_busy(False)
        if report.code is ErrorCode.SUCCESSFUL:
            goal_handle.succeed()
        elif report.code is ErrorCode.CANCELED:
            goal_handle.canceled()
        else:
            goal_handle.abort()
            self.get_logger().warning(f'joint action ({action.left_task}, {action.right_task}) failed '
                                      f'({report.code.name}): {report.message}')
            self.health.error(f'{report.code.name}: {report.message}')
        measured_s = self._log.motion_s()
        result = result_msg(report, measured_s if report.success and measured_s is not None else None)
        self._executed_pub.publish(executed_record(action, result, report, self._log,
                                                   self.get_clock().now().to_msg()))
        return result

    # ------------------------------------------------------------------ the cell's clock
    def _now_s(self) -> float:
        """Now on the node's clock: the cell's (/clock) under use_sim_time, else system time."""
        return self.get_clock().now().nanoseconds * 1e-9

    def _match_arrivals(self) -> None:
        """Give each trajectory sent the span the controller reported for it: the span it accepted
        the trajectory with (the first acceptance after the send, reported as the motion starts),
        once an 'arrived' with that span confirms the motion reached its last point. An 'arrived'
        may come after the next trajectory went out (it travels apart from joint_states), so it
        is matched by its span, not by when it came; a preempted motion never arrives. Waits a
        little for the last one, reported on the tick its motion ended."""
        motions = self._log.motions
        deadline = time.monotonic() + ARRIVAL_WAIT_S
        while True:
            acceptances, arrived = list(self._acceptances), [span for _, span in self._arrivals]
            for k, motion in enumerate(motions):
                until = motions[k + 1]['sent_wall_s'] if k + 1 < len(motions) else math.inf
                accepted = [span for wall_s, span in acceptances if motion['sent_wall_s'] <= wall_s < until]
                motion['span'] = next((span for span in arrived if accepted
                                       and abs(span[0] - accepted[0][0]) < SPAN_MATCH_S), None)
            waiting = [m for m in motions if m['name'] and m['span'] is None]
            if not waiting or time.monotonic() > deadline:
                return
            time.sleep(0.01)


def result_msg(report: Report, measured_s: float | None = None) -> ExecuteJointAction.Result:
    """The Sequencer's report as the action's result; `measured_s`, when given, is the motion time
    the controller reported on the cell's clock (it replaces the wall-clock estimate)."""
    duration_s = report.duration_s if measured_s is None else measured_s
    return Result(success=report.success, error_code=int(report.code), message=report.message,
                  duration=float(duration_s), cell_moved=report.cell_moved,
                  left_holding=int(report.holding[0]), right_holding=int(report.holding[1]))


def controller_span(msg: DiagnosticStatus) -> tuple[float, float] | None:
    """(start_s, end_s) on the cell's clock from a controller status, None when it has none."""
    fields = {kv.key: kv.value for kv in msg.values}
    try:
        return float(fields['start_s']), float(fields['end_s'])
    except (KeyError, ValueError):
        return None


def _stamp(t_s: float):
    return RosTime(nanoseconds=int(round(max(0.0, t_s) * 1e9))).to_msg()


def executed_record(action, result, report: Report, log: _PhaseLog, stamp) -> ExecutedJointAction:
    """The published account of one goal: its phases on the cell's clock and the result's numbers."""
    phases = log.phases()
    gripper_s = sum(end - start for name, start, end in phases if name in GRIPPER_PHASES)
    planned_s = report.planned_s if math.isfinite(report.planned_s) else 0.0
    msg = ExecutedJointAction(success=bool(result.success), error_code=int(result.error_code),
                              duration=float(result.duration), gripper_duration=float(gripper_s),
                              planned_duration=float(planned_s) if result.success else 0.0)
    msg.header.stamp = stamp
    msg.action = JointAction(left_task=int(action.left_task), right_task=int(action.right_task))
    msg.phase_names = [name for name, _, _ in phases]
    msg.phase_starts = [_stamp(start) for _, start, _ in phases]
    msg.phase_ends = [_stamp(end) for _, _, end in phases]
    return msg


def main(args=None) -> int:
    return run_node(ExecutorNode, 'executor', args, threads=4, specs=SPECS, purpose=purpose_of(__doc__))


if __name__ == '__main__':
    sys.exit(main())
