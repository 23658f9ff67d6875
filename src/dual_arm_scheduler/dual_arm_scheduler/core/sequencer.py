"""The executor's sequencing of one joint action, without ROS: prepare -> transit -> grasp ->
transfer -> release -> confirm.

`Sequencer.execute` runs one goal against a `CellPort` (the measured joint states, the workspace
state, the trajectory command, the grippers, the controller's verdicts) and a `GoalPort` (cancel
requests, feedback); the executor node implements both over ROS topics and services, tests
implement them over a `TrajectoryFollower`. Its `Report` says truthfully what happened:

- `code`: SUCCESSFUL, or why not (`ErrorCode`, FollowJointTrajectory's codes where they fit);
- `cell_moved`: whether any trajectory or gripper command reached the cell. A failure with
  `cell_moved` False (INVALID_GOAL, PLANNING_FAILED before anything was sent) left the cell as it
  was; after motion started the cell is wherever it stopped, possibly holding boxes (`holding`,
  task ids per arm read back from the workspace state);
- the measured motion time in cell seconds, the cost the oracle predicts.

Goals: (left id, right id) of PENDING tasks (-1 = idle) plan transit and transfer from the measured
configuration; (-1, -1) returns home; while an arm holds a box the only goal is to place the held
boxes (`resolve_place_held`: transfer and release, no transit). Every trajectory is validated by
the one validator against the measured state before it is sent. A stop (cancel, tolerance
violation, time out) is the controller's braking hold (`CellPort.stop`), sent only once a fresh
measurement (`max_state_age_s`) shows the arms are being driven; otherwise the goal ends
HOLD_UNSAFE and nothing is sent.

The time_scale a goal converts wall seconds with is the one the cell runs at when the goal starts
(`CellPort.time_scale`, measured by the port). Motion time limits run on `CellPort.motion_now_s`:
the cell's own clock where the port has one (the executor under use_sim_time: /clock, in cell
seconds), so a paused cell fires no timeout;
everything else (waits for state, ages of measurements, holds) runs on wall time, `now_s`.
"""
from __future__ import annotations

import dataclasses
import enum
import math
import traceback
from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np

from dual_arm_scheduler.core.execution import (
    ACTIVE, ARM_NAMES, DONE, ExecutionConfig, FaultInjector, InvalidGoal, MotionStatus, Phase,
    TrajectoryMonitor, WorkspaceSnapshot, check_safety_rule, clip_measured, execution_phases,
    measurement_fresh, phase_progress, require_positive, resolve_joint_action,
    resolve_place_held, return_home_phases)
from dual_arm_sim.cell import LEFT, RIGHT
from dual_arm_sim.motion import IDLE, MotionOracle, MotionResult, Trajectory
from dual_arm_sim.trajectory import JointLimits, Tolerances, TrajectoryRejected, validate_planned
from dual_arm_sim.trajectory_follower import hold_target


class ErrorCode(enum.IntEnum):
    """ExecuteJointAction's result codes (the action file defines the same numbers)."""

    SUCCESSFUL = 0
    INVALID_GOAL = -1
    INVALID_JOINTS = -2
    PATH_TOLERANCE_VIOLATED = -4
    GOAL_TOLERANCE_VIOLATED = -5
    PLANNING_FAILED = -10
    GRIPPER_FAILED = -11
    TIMED_OUT = -12
    CANCELED = -13
    HOLD_UNSAFE = -14
    EXECUTOR_ERROR = -15


def on_cell_clock(config: ExecutionConfig) -> ExecutionConfig:
    """`config` for a TrajectoryMonitor whose clock is the cell's (cell seconds): its wall-second
    slack (time_limit_margin_s, path_lag_s: latency, a loaded machine) converted at the time_scale
    the cell runs at, so a running cell gets the same limits as on wall time and a paused one none."""
    return dataclasses.replace(config, time_scale=1.0,
                               time_limit_margin_s=config.time_limit_margin_s * config.time_scale,
                               path_lag_s=config.path_lag_s * config.time_scale)


@dataclass(frozen=True)
class Measured:
    """The latest joint_states in the cell's joint order; `age_s` = wall seconds since its stamp."""

    q: np.ndarray
    v: np.ndarray
    age_s: float


class CellPort(Protocol):
    """What the sequencer needs of the cell (the executor node's topics and services)."""

    def now_s(self) -> float: ...                                  # monotonic wall seconds
    def motion_now_s(self) -> float: ...                           # what motion time limits run on
    def motion_clock_is_cell(self) -> bool: ...                    # motion_now_s in cell seconds?
    def time_scale(self) -> float: ...                             # cell s per wall s, as measured
    def sleep(self, duration_s: float) -> None: ...
    def measured(self) -> Measured | None: ...
    def workspace(self) -> WorkspaceSnapshot | None: ...
    def send(self, trajectory: Trajectory) -> None: ...
    def stop(self) -> None: ...                                    # the controller brakes to rest
    def controller_error_since(self, wall_s: float) -> str: ...    # '' = none since wall_s
    def motion_started_s(self, sent_wall_s: float) -> float | None: ...   # motion clock; None = not yet
    def command_grippers(self, arms: Sequence[int], close: bool) -> list[tuple[bool, str]]: ...


class GoalPort(Protocol):
    """What the sequencer needs of the goal (the action server's goal handle)."""

    def cancel_requested(self) -> bool: ...
    def feedback(self, phase: str, progress: float) -> None: ...


@dataclass(frozen=True)
class SequencerConfig:
    """The executor's settings (its node parameters).

    planning_time_s: OMPL budget per motion. state_wait_s: how long a goal waits for a workspace
    state and fresh joint states of arms at rest. max_state_age_s: the oldest joint_states sample
    (wall s) a hold or a plan may start from. start_tolerance_rad: how far a trajectory's first
    point may lie from the measured state (the validator's start check).
    """

    execution: ExecutionConfig = ExecutionConfig()
    planning_time_s: float = 1.0
    state_wait_s: float = 10.0
    max_state_age_s: float = 0.2
    start_tolerance_rad: float = 0.01
    gripper_timeout_s: float = 5.0
    release_confirm_s: float = 2.0
    stop_margin_s: float = 1.0
    loop_period_s: float = 0.01
    feedback_period_s: float = 0.1

    def __post_init__(self) -> None:
        require_positive(self, ('planning_time_s', 'state_wait_s', 'max_state_age_s', 'start_tolerance_rad',
                                'gripper_timeout_s', 'release_confirm_s', 'loop_period_s', 'feedback_period_s'))


@dataclass
class Report:
    """The outcome of one goal (see the module docstring)."""

    code: ErrorCode
    message: str
    cell_moved: bool
    holding: tuple[int, int]
    duration_s: float
    planning_s: float = 0.0
    planned_s: float = math.nan

    @property
    def success(self) -> bool:
        return self.code is ErrorCode.SUCCESSFUL


class _Failed(Exception):
    def __init__(self, code: ErrorCode, message: str) -> None:
        super().__init__(message)
        self.code, self.message = code, message


class _Canceled(Exception):
    pass


@dataclass
class _Run:
    """Bookkeeping of one goal: where it is, what reached the cell, the measured times."""

    task_ids: tuple[int, int]
    phase: str = 'planning'
    cell_moved: bool = False
    planning_s: float = 0.0
    planned_s: float = math.nan
    motion_wall_s: float = 0.0
    gripper_wall_s: float = 0.0
    stop_note: str = ''
    progress: float = 0.0                             # the last progress reported
    execution: ExecutionConfig = ExecutionConfig()   # the config's, at the time_scale the cell runs at


class Sequencer:
    """Executes joint actions one at a time; see the module docstring."""

    def __init__(self, limits: JointLimits, oracle_for: Callable[[WorkspaceSnapshot, float], MotionOracle],
                 config: SequencerConfig = SequencerConfig(), faults: FaultInjector | None = None,
                 log: Callable[[str], None] = lambda _: None) -> None:
        self.limits = limits
        self.oracle_for = oracle_for      # (snapshot, planning_time_s) -> the oracle of its tasks
        self.config = config
        self.faults = faults or FaultInjector()
        self.log = log

    # ------------------------------------------------------------------ the goal
    def execute(self, left_id: int, right_id: int, cell: CellPort, goal: GoalPort) -> Report:
        config = self.config
        run = _Run(task_ids=(int(left_id), int(right_id)),
                   execution=dataclasses.replace(config.execution, time_scale=cell.time_scale()))
        try:
            phases = self._prepare(run, cell, goal)
            for k in range(len(phases)):
                self._run_motion(phases, k, run, cell, goal)
                self._run_gripper(phases, k, run, cell, goal)
            self._confirm_placed(run, cell, phases)
        except _Canceled:
            return self._report(ErrorCode.CANCELED, f'canceled during {run.phase}; {run.stop_note}', run, cell)
        except _Failed as failure:
            return self._report(failure.code, failure.message, run, cell)
        except Exception as error:   # a defect, not a verdict: stop the arms if they move, say so
            self.log(f'executor error during {run.phase}: {error!r}\n{traceback.format_exc()}')
            if run.cell_moved and run.phase in ('transit', 'transfer'):
                try:
                    self._hold(run, cell, 'executor error')
                except _Failed as failure:
                    run.stop_note = failure.message
            code = ErrorCode.EXECUTOR_ERROR if run.cell_moved else ErrorCode.PLANNING_FAILED
            return self._report(code, f'executor error during {run.phase}: {error!r}'
                                      + (f'; {run.stop_note}' if run.stop_note else ''), run, cell)
        scale = run.execution.time_scale
        message = (f'left {left_id} right {right_id} done: motion {run.motion_wall_s * scale:.3f} s '
                   f'(planned {run.planned_s:.3f} s), planning {run.planning_s:.3f} s wall, grippers '
                   f'{run.gripper_wall_s:.3f} s wall')
        return self._report(ErrorCode.SUCCESSFUL, message, run, cell)

    def _report(self, code: ErrorCode, message: str, run: _Run, cell: CellPort) -> Report:
        snapshot = cell.workspace()
        holding = (IDLE, IDLE) if snapshot is None else tuple(int(h) for h in snapshot.holding)
        if run.cell_moved and code is not ErrorCode.SUCCESSFUL and holding != (IDLE, IDLE):
            held = ', '.join(f'{ARM_NAMES[a]} arm holds task id {h}' for a, h in enumerate(holding) if h != IDLE)
            message = f'{message}; the cell moved: {held}'
        elif run.cell_moved and code is not ErrorCode.SUCCESSFUL:
            message = f'{message}; the cell moved'
        return Report(code, message, run.cell_moved, holding,
                      run.motion_wall_s * run.execution.time_scale, run.planning_s, run.planned_s)

    @staticmethod
    def _feedback(goal: GoalPort, run: _Run, phase: str, progress: float) -> None:
        """Report the goal's progress, never less than reported before: until the controller
        confirms a trajectory's start, the monitor counts its time from the send, and the later
        confirmed start would set the progress back."""
        run.progress = max(run.progress, progress)
        goal.feedback(phase, run.progress)

    # ------------------------------------------------------------------ prepare
    def _prepare(self, run: _Run, cell: CellPort, goal: GoalPort) -> list[Phase]:
        """Validate the goal and plan every motion; nothing moves before all trajectories pass."""
        self._feedback(goal, run, 'planning', 0.0)
        snapshot, measured = self._wait_for_state(cell)
        oracle = self.oracle_for(snapshot, self.config.planning_time_s)
        left_id, right_id = run.task_ids
        try:
            q = clip_measured(measured.q, self.limits)
        except ValueError as error:
            raise _Failed(ErrorCode.INVALID_JOINTS, str(error)) from None
        try:
            held = resolve_place_held(snapshot, left_id, right_id)
            if held is None and (left_id, right_id) == (IDLE, IDLE):
                phases = self._plan_return_home(oracle, q, run, cell)
            elif held is None:
                phases = self._plan_joint_action(snapshot, oracle, q, run, cell)
            else:
                phases = self._plan_place_held(oracle, q, held, run, cell)
        except InvalidGoal as error:
            raise _Failed(ErrorCode.INVALID_GOAL, str(error)) from None
        for phase in phases[:1]:
            self._validate(phase.trajectory, measured.q, phase.name)
        for previous, phase in zip(phases, phases[1:]):   # each later phase starts where one ends
            self._validate(phase.trajectory, previous.trajectory.positions[-1], phase.name)
        if goal.cancel_requested():
            run.stop_note = 'nothing moved'
            raise _Canceled()
        return phases

    def _plan_joint_action(self, snapshot, oracle: MotionOracle, q: np.ndarray, run: _Run,
                           cell: CellPort) -> list[Phase]:
        left_id, right_id = run.task_ids
        left, right = resolve_joint_action(snapshot, left_id, right_id)
        check_safety_rule(snapshot, left, right, oracle.safety_ok, oracle.safety_distance_m)
        if self.faults.should_fail(left_id, right_id):
            raise _Failed(ErrorCode.PLANNING_FAILED, f'injected failure of ({left_id}, {right_id}) '
                                                     '(fail_actions parameter)')
        t0 = cell.now_s()
        plan = oracle.plan_joint_action(q, left, right)
        run.planning_s = cell.now_s() - t0
        if not plan.feasible:
            stage = 'transit' if plan.transfer is None else 'transfer'
            raise _Failed(ErrorCode.PLANNING_FAILED, f'no feasible {stage} for ({left_id}, {right_id}): '
                                                     f'{plan.reason}')
        run.planned_s = plan.cost_s
        return execution_phases(plan)

    def _plan_return_home(self, oracle: MotionOracle, q: np.ndarray, run: _Run, cell: CellPort) -> list[Phase]:
        t0 = cell.now_s()
        motion = oracle.plan_return_home(q)
        run.planning_s = cell.now_s() - t0
        if not motion.feasible:
            raise _Failed(ErrorCode.PLANNING_FAILED, f'no feasible return home: {motion.reason}')
        run.planned_s = motion.duration_s
        return return_home_phases(motion)

    def _plan_place_held(self, oracle: MotionOracle, q: np.ndarray, held: tuple[int, int], run: _Run,
                         cell: CellPort) -> list[Phase]:
        t0 = cell.now_s()
        motion = plan_place_held(oracle, q, held)
        run.planning_s = cell.now_s() - t0
        if not motion.feasible:
            raise _Failed(ErrorCode.PLANNING_FAILED, f'no feasible transfer to place the held box(es) '
                                                     f'{run.task_ids}: {motion.reason}')
        run.planned_s = motion.duration_s
        arms = (held[0] != IDLE, held[1] != IDLE)
        return [Phase('transfer', motion.trajectory, 'release', arms, False)]

    def _validate(self, trajectory: Trajectory, q_start: np.ndarray, name: str) -> None:
        try:
            validate_planned(trajectory, self.limits, q_start, Tolerances(self.config.start_tolerance_rad))
        except TrajectoryRejected as error:
            raise _Failed(ErrorCode.PLANNING_FAILED,
                          f'the planned {name} trajectory failed validation: {error}') from None

    def _wait_for_state(self, cell: CellPort) -> tuple[WorkspaceSnapshot, Measured]:
        """The latest workspace state and a fresh measurement of arms at rest (bounded wait)."""
        deadline = cell.now_s() + self.config.state_wait_s
        while cell.now_s() < deadline:
            snapshot, measured = cell.workspace(), cell.measured()
            if snapshot is not None and self._fresh(measured) and self._at_rest(measured):
                return snapshot, measured
            cell.sleep(self.config.loop_period_s)
        snapshot, measured = cell.workspace(), cell.measured()
        if snapshot is None:
            raise _Failed(ErrorCode.INVALID_GOAL, f'no workspace/state received within '
                                                  f'{self.config.state_wait_s:.1f} s')
        if not self._fresh(measured):
            age = 'none' if measured is None else f'the latest {measured.age_s:.3f} s old'
            raise _Failed(ErrorCode.INVALID_JOINTS, f'no fresh joint_states for {list(self.limits.joint_names)} '
                                                    f'({age}; limit {self.config.max_state_age_s} s)')
        raise _Failed(ErrorCode.INVALID_JOINTS, f'the arms are still moving after {self.config.state_wait_s:.1f} s '
                                                f'(max {np.max(np.abs(measured.v)):.3f} rad/s)')

    def _await_fresh(self, cell: CellPort) -> Measured | None:
        """A measurement at most max_state_age_s old, waiting up to that long for one; None if none."""
        deadline = cell.now_s() + self.config.max_state_age_s
        measured = cell.measured()
        while not self._fresh(measured) and cell.now_s() < deadline:
            cell.sleep(self.config.loop_period_s)
            measured = cell.measured()
        return measured if self._fresh(measured) else None

    def _fresh(self, measured: Measured | None) -> bool:
        return measured is not None and measurement_fresh(measured.age_s, self.config.max_state_age_s)

    def _at_rest(self, measured: Measured) -> bool:
        return float(np.max(np.abs(measured.v))) <= self.config.execution.goal_velocity_tolerance_rad_s

    # ------------------------------------------------------------------ motion
    def _run_motion(self, phases: list[Phase], k: int, run: _Run, cell: CellPort, goal: GoalPort) -> None:
        """Send phase k's trajectory and watch it to the goal; _Failed / _Canceled otherwise."""
        phase = phases[k]
        config = run.execution
        run.phase = phase.name
        measured = self._await_fresh(cell)
        if measured is None:
            raise _Failed(ErrorCode.INVALID_JOINTS, f'{phase.name} not started: no joint_states fresher '
                                                    f'than {self.config.max_state_age_s} s')
        self._validate(phase.trajectory, measured.q, phase.name)   # where the arms are now
        motion_config = on_cell_clock(config) if cell.motion_clock_is_cell() else config
        sent_s = cell.now_s()
        run.cell_moved = True
        cell.send(phase.trajectory)
        monitor = TrajectoryMonitor(phase.trajectory, motion_config, cell.motion_now_s(), start_confirmed=False)
        next_feedback_s = sent_s
        while True:
            now, motion_now = cell.now_s(), cell.motion_now_s()
            if not monitor.start_confirmed:
                started_s = cell.motion_started_s(sent_s)
                if started_s is not None:
                    monitor.confirm_start(started_s)
            if goal.cancel_requested():
                run.motion_wall_s += now - sent_s
                self._hold(run, cell, 'canceled')
                raise _Canceled()
            rejected = cell.controller_error_since(sent_s)
            if rejected:
                run.motion_wall_s += now - sent_s
                self._hold(run, cell, 'controller rejected the trajectory')
                raise _Failed(ErrorCode.INVALID_GOAL, f'the controller rejected the {phase.name} trajectory: '
                                                      f'{rejected}; {run.stop_note}')
            measured = cell.measured()
            status = monitor.update(motion_now, measured.q, measured.v)
            if status is MotionStatus.SUCCEEDED:
                run.motion_wall_s += now - sent_s
                return
            if status is not MotionStatus.RUNNING:
                run.motion_wall_s += now - sent_s
                self._fail_motion(status, monitor, phase, run, cell)
            if now >= next_feedback_s:
                self._feedback(goal, run, phase.name, phase_progress(phases, k, monitor.progress(motion_now), False))
                next_feedback_s = now + self.config.feedback_period_s
            cell.sleep(self.config.loop_period_s)

    def _fail_motion(self, status: MotionStatus, monitor: TrajectoryMonitor, phase: Phase, run: _Run,
                     cell: CellPort) -> None:
        config = run.execution
        self._hold(run, cell, status.value)
        if status is MotionStatus.PATH_TOLERANCE_VIOLATED:
            raise _Failed(ErrorCode.PATH_TOLERANCE_VIOLATED,
                          f'{phase.name}: {monitor.max_path_deviation_rad:.4f} rad from the trajectory '
                          f'(tolerance {config.path_tolerance_rad} rad); {run.stop_note}')
        clock = ('on the cell\'s clock' if cell.motion_clock_is_cell()
                 else f'wall (trajectory {phase.duration_s:.3f} s cell at time_scale {config.time_scale})')
        raise _Failed(ErrorCode.TIMED_OUT,
                      f'{phase.name}: goal not reached within {monitor.time_limit_wall_s:.3f} s {clock} '
                      f'(trajectory {phase.duration_s:.3f} s; goal error {monitor.goal_error_rad:.4f} rad); '
                      f'{run.stop_note}')

    def _hold(self, run: _Run, cell: CellPort, why: str) -> None:
        """Stop the arms once a FRESH measurement shows where they are, and wait until still;
        HOLD_UNSAFE (and nothing sent) when joint_states stay stale for `max_state_age_s` more.
        The stop is the controller's own (`CellPort.stop`): it brakes from the state it has reached,
        so a command that arrives late can neither jump nor be refused for its start. A stop the
        controller refuses anyway is said so in the stop note: the arms then finish the validated
        trajectory they follow."""
        config = self.config
        measured = self._await_fresh(cell)
        if measured is None:
            latest = cell.measured()
            age = math.inf if latest is None else latest.age_s
            raise _Failed(ErrorCode.HOLD_UNSAFE,
                          f'{run.phase} {why}: cannot hold safely, joint_states are {age:.3f} s old (limit '
                          f'{config.max_state_age_s} s); no hold sent, the arms follow their last trajectory')
        scale = run.execution.time_scale
        _, braking_s = hold_target(measured.q, measured.v, self.limits)
        sent_s = cell.now_s()
        cell.stop()
        wait_until = sent_s + braking_s / scale + config.stop_margin_s
        while cell.now_s() < wait_until:
            refused = cell.controller_error_since(sent_s)
            if refused:
                run.stop_note = (f'the hold ({why}) was refused by the controller ({refused}); the arms '
                                 'follow their last trajectory')
                return
            m = cell.measured()
            if (m is not None and m.age_s < cell.now_s() - sent_s
                    and np.max(np.abs(m.v)) <= config.execution.goal_velocity_tolerance_rad_s):
                run.stop_note = f'arms held ({why}), stopped {cell.now_s() - sent_s:.3f} s wall after the hold'
                return
            cell.sleep(config.loop_period_s)
        run.stop_note = f'hold sent ({why}) but the arms still moved after {wait_until - sent_s:.3f} s wall'

    # ------------------------------------------------------------------ grippers
    def _run_gripper(self, phases: list[Phase], k: int, run: _Run, cell: CellPort, goal: GoalPort) -> None:
        """Close (after transit) or open (after transfer) the grippers of the arms with a task."""
        phase = phases[k]
        run.phase = phase.gripper_phase
        self._feedback(goal, run, phase.gripper_phase, phase_progress(phases, k, 0.0, True))
        arms = [a for a in (LEFT, RIGHT) if phase.gripper_arms[a]]
        t0 = cell.now_s()
        outcomes = cell.command_grippers(arms, phase.close) if arms else []
        run.gripper_wall_s += cell.now_s() - t0
        failed = [(a, why) for a, (ok, why) in zip(arms, outcomes) if not ok]
        if failed:
            if phase.close:   # put back what was grasped, so the workspace stays consistent
                grasped = [a for a, (ok, _) in zip(arms, outcomes) if ok]
                if grasped:
                    cell.command_grippers(grasped, False)
            detail = '; '.join(f'{ARM_NAMES[a]}: {why}' for a, why in failed)
            raise _Failed(ErrorCode.GRIPPER_FAILED, f'{phase.gripper_phase} refused ({detail})')
        self._feedback(goal, run, phase.gripper_phase, phase_progress(phases, k, 1.0, True))
        if goal.cancel_requested() and k + 1 < len(phases):
            run.stop_note = f'arms at rest after the {phase.gripper_phase}'
            raise _Canceled()

    def _confirm_placed(self, run: _Run, cell: CellPort, phases: list[Phase]) -> None:
        """After the release, workspace/state must show the released tasks DONE (placed within
        tolerance)."""
        run.phase = 'confirm'
        if not any(phases[-1].gripper_arms):
            return
        targets = [t for t in run.task_ids if t != IDLE]
        deadline = cell.now_s() + self.config.release_confirm_s
        snapshot = cell.workspace()
        while cell.now_s() < deadline:
            snapshot = cell.workspace()
            if all(snapshot.status[snapshot.index_of(t)] != ACTIVE for t in targets):
                break
            cell.sleep(self.config.loop_period_s)
        missed = [t for t in targets if snapshot.status[snapshot.index_of(t)] != DONE]
        if missed:
            raise _Failed(ErrorCode.GOAL_TOLERANCE_VIOLATED,
                          f'task(s) {missed} released but not DONE in workspace/state within '
                          f'{self.config.release_confirm_s} s (off the place pose?)')


def plan_place_held(oracle: MotionOracle, q: np.ndarray, held: tuple[int, int]) -> MotionResult:
    """The transfer that carries the held boxes (task indices per arm, IDLE = free arm, which
    keeps its configuration) from q to their pre-place configurations."""
    n = oracle.cell.n_joints
    q_goal = np.asarray(q, dtype=float).copy()
    for arm, task in ((LEFT, held[0]), (RIGHT, held[1])):
        if task == IDLE:
            continue
        target = oracle.preplace_q(arm, task)
        if target is None:
            return MotionResult(False, 'unreachable', math.nan, None, False, 0.0)
        q_goal[arm * n:(arm + 1) * n] = target
    sizes = tuple(None if t == IDLE else oracle.scenario.tasks[t].size_m for t in held)
    return oracle.plan_motion(q, q_goal, sizes)
