"""Executing one joint action on real (or simulated) arms, without ROS: the executor node's core.

The executor node receives a joint action by task *ids*, plans it with the motion-planning oracle
from the arms' measured configuration, streams each phase's trajectory to the arms' controller and
watches the measured joint states. Everything here is the part of that which needs no ROS:

- `WorkspaceSnapshot`: the workspace state as plain data (what `/workspace/state` carries), with
  the scenario, task indices, done mask and arm locations the cores speak in;
- `resolve_joint_action`: goal validation (unknown / done / active task ids, the same task twice,
  an arm already holding, both arms idle) -> oracle task indices, or `InvalidGoal`;
- trajectories are checked by `dual_arm_sim.trajectory.validate_planned` (the one validator, the
  same the simulator applies) against the measured state before they are sent;
- `execution_phases` / `phase_progress`: the transit -> grasp -> transfer -> release bookkeeping;
- `TrajectoryMonitor`: goal tolerance, path tolerance and MoveIt's time limit
  (`duration / time_scale * scaling + margin`) against measured joint states;
- `measurement_fresh`: whether a joint_states sample is recent enough to stop the arms on;
- `FaultInjector`: joint actions whose first execution fails (step-back tests).

Times: trajectories are in *cell* seconds; the simulator plays them `time_scale` times faster than
real time, so wall-clock quantities (time limits, measured durations) convert with `time_scale`,
which the executor measures from the cell's stamps (`core.clocks.CellRate`) rather than being told.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from dual_arm_sim.motion import IDLE, JointActionPlan, MotionResult, Trajectory
from dual_arm_sim.scenario import Scenario, Task
from dual_arm_sim.trajectory import JointLimits

PENDING, ACTIVE, DONE = 0, 1, 2          # ObjectTask status values (dual_arm_msgs/ObjectTask)
STATUS_NAMES = {PENDING: 'PENDING', ACTIVE: 'ACTIVE', DONE: 'DONE'}
ARM_NAMES = ('left', 'right')
FEEDBACK_PHASES = ('planning', 'transit', 'grasp', 'transfer', 'release')


class InvalidGoal(ValueError):
    """A joint action that cannot be executed from the current workspace state (message says why)."""


# ---------------------------------------------------------------------------------------------
# The workspace state as plain data
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class WorkspaceSnapshot:
    """What `/workspace/state` says: every task with its status, and both arms.

    `tasks[k]` is task index k (the oracle's and the cost matrix's index); ids are what goals
    carry. `joint_names` / `positions` are both arms' joints in the message's order;
    `holding` and `location` are task ids per arm (-1 = none / home).
    """

    tasks: tuple[Task, ...]
    status: tuple[int, ...]
    joint_names: tuple[str, ...]
    positions: np.ndarray
    holding: tuple[int, int] = (IDLE, IDLE)
    location: tuple[int, int] = (IDLE, IDLE)
    stamp_s: float = 0.0

    def __post_init__(self) -> None:
        if len(self.status) != len(self.tasks):
            raise ValueError(f'workspace state: {len(self.tasks)} tasks but {len(self.status)} statuses')
        bad = [s for s in self.status if s not in STATUS_NAMES]
        if bad:
            raise ValueError(f'workspace state: unknown task status {bad[0]} (expected 0, 1 or 2)')
        ids = [t.id for t in self.tasks]
        if len(set(ids)) != len(ids):
            dup = next(i for i in ids if ids.count(i) > 1)
            raise ValueError(f'workspace state: task id {dup} appears twice')
        positions = np.asarray(self.positions, dtype=float)
        if positions.shape != (len(self.joint_names),):
            raise ValueError(f'workspace state: {len(self.joint_names)} joint names but '
                             f'{positions.size} positions')
        object.__setattr__(self, 'positions', positions)
        for what, pair in (('holding', self.holding), ('location', self.location)):
            for arm, task_id in enumerate(pair):
                if task_id != IDLE and task_id not in ids:
                    raise ValueError(f'workspace state: {ARM_NAMES[arm]} arm {what} unknown task '
                                     f'id {task_id}')

    @property
    def n(self) -> int:
        return len(self.tasks)

    @property
    def task_ids(self) -> list[int]:
        """Task index -> task id."""
        return [t.id for t in self.tasks]

    def index_of(self, task_id: int) -> int:
        """Task index of `task_id`, IDLE for IDLE; KeyError (naming the id) when unknown."""
        if task_id == IDLE:
            return IDLE
        for k, task in enumerate(self.tasks):
            if task.id == task_id:
                return k
        raise KeyError(f'task id {task_id} is not in the workspace state')

    def done_mask(self) -> np.ndarray:
        """bool [n]: the tasks already DONE (what `problem.RearrangementState.done` holds)."""
        return np.array([s == DONE for s in self.status], dtype=bool)

    def location_indices(self) -> tuple[int, int]:
        """Arm locations as task indices (-1 = home): `problem.RearrangementState.loc`."""
        return self.index_of(self.location[0]), self.index_of(self.location[1])

    def scenario(self, cell_hash: str) -> Scenario:
        """Every task (DONE ones too, so indices match the cost matrix) as a core Scenario.

        A task released away from its place pose is PENDING again with its pick pose where it
        lies: the scenario is rebuilt from each new state, never cached across changes.
        """
        return Scenario(tasks=tuple(self.tasks), seed=None, cell_hash=cell_hash)

    def configuration(self, joint_names: Sequence[str]) -> np.ndarray:
        """Joint positions in the order of `joint_names` (the cell's); ValueError naming a missing one."""
        return positions_in_order(self.joint_names, self.positions, joint_names, 'workspace state')


def positions_in_order(names: Sequence[str], values, order: Sequence[str], source: str) -> np.ndarray:
    """values (aligned with names) reordered as `order`; ValueError naming the first missing joint."""
    index = {name: k for k, name in enumerate(names)}
    missing = [name for name in order if name not in index]
    if missing:
        raise ValueError(f'{source}: joint {missing[0]} missing (has {list(names)})')
    values = np.asarray(values, dtype=float)
    return values[[index[name] for name in order]]


# ---------------------------------------------------------------------------------------------
# Goal validation
# ---------------------------------------------------------------------------------------------
def resolve_joint_action(snapshot: WorkspaceSnapshot, left_id: int, right_id: int) -> tuple[int, int]:
    """Task ids of a goal -> oracle task indices, or InvalidGoal with the reason.

    The safety rule needs the oracle (`check_safety_rule`); reachability is the planner's verdict
    (PLANNING_FAILED), not a malformed goal.
    """
    ids = (int(left_id), int(right_id))
    if ids == (IDLE, IDLE):
        raise InvalidGoal('both arms idle: a joint action needs at least one task '
                          '(the executor takes both idle as "return home")')
    if ids[0] == ids[1]:
        raise InvalidGoal(f'task id {ids[0]} given to both arms')
    indices = []
    for arm, task_id in enumerate(ids):
        if task_id == IDLE:
            indices.append(IDLE)
            continue
        try:
            k = snapshot.index_of(task_id)
        except KeyError:
            raise InvalidGoal(f'{ARM_NAMES[arm]} task id {task_id} is unknown (known ids: '
                              f'{snapshot.task_ids})') from None
        if snapshot.status[k] != PENDING:
            raise InvalidGoal(f'{ARM_NAMES[arm]} task id {task_id} is {STATUS_NAMES[snapshot.status[k]]}, '
                              'not PENDING')
        indices.append(k)
    for arm, held in enumerate(snapshot.holding):
        if held != IDLE:
            raise InvalidGoal(f'the {ARM_NAMES[arm]} arm already holds task id {held}: place it first '
                              f'(a goal giving each holding arm its held task, the other arm idle)')
    return indices[0], indices[1]


def resolve_place_held(snapshot: WorkspaceSnapshot, left_id: int, right_id: int) -> tuple[int, int] | None:
    """A goal that finishes placing the boxes the arms hold -> task indices; None when no arm holds.

    A box stays in a gripper when a transfer was canceled or aborted; the only joint action then
    is to carry every held box to its place pose (transfer and release, no transit): each holding
    arm gets its held task, a free arm is idle. Anything else is InvalidGoal, saying what to send.
    """
    held = tuple(int(h) for h in snapshot.holding)
    if held == (IDLE, IDLE):
        return None
    if (int(left_id), int(right_id)) != held:
        holding = ', '.join(f'the {ARM_NAMES[a]} arm holds task id {h}' for a, h in enumerate(held) if h != IDLE)
        raise InvalidGoal(f'{holding}: the next joint action must place it, goal ({held[0]}, {held[1]}); '
                          f'got ({left_id}, {right_id})')
    return snapshot.index_of(held[0]), snapshot.index_of(held[1])


def check_safety_rule(snapshot: WorkspaceSnapshot, left: int, right: int,
                      safety_ok: Callable[[int, int], bool], safety_distance_m: float) -> None:
    """InvalidGoal when the oracle's safety rule forbids the pair; the message gives the distances."""
    if safety_ok(left, right):
        return
    a, b = snapshot.tasks[left], snapshot.tasks[right]
    pick_m = math.hypot(a.pick.x - b.pick.x, a.pick.y - b.pick.y)
    place_m = math.hypot(a.place.x - b.place.x, a.place.y - b.place.y)
    raise InvalidGoal(f'tasks {a.id} and {b.id} break the safety rule: picks {pick_m:.3f} m and places '
                      f'{place_m:.3f} m apart, {safety_distance_m:.3f} m needed for both')


# ---------------------------------------------------------------------------------------------
# Measured configurations (trajectories are validated by dual_arm_sim.trajectory, the one validator)
# ---------------------------------------------------------------------------------------------
def clip_measured(q: np.ndarray, limits: JointLimits, tolerance_rad: float = 1e-3) -> np.ndarray:
    """A measured configuration clipped into the limits (encoders overshoot a hair); ValueError
    naming the joint when it lies more than `tolerance_rad` outside."""
    q = np.asarray(q, dtype=float)
    outside = (q < limits.lower - tolerance_rad) | (q > limits.upper + tolerance_rad)
    if np.any(outside):
        k = int(np.argmax(outside))
        raise ValueError(f'measured {limits.joint_names[k]} = {q[k]:.4f} rad is outside its limits '
                         f'[{limits.lower[k]:.4f}, {limits.upper[k]:.4f}]')
    return np.clip(q, limits.lower, limits.upper)


# ---------------------------------------------------------------------------------------------
# Phases and progress
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Phase:
    """One motion of a joint action and the gripper command that follows it.

    `gripper_arms[a]`: command arm a's gripper after the motion (the arms that have a task);
    `close`: True closes (grasp after transit), False opens (release after transfer).
    """

    name: str                      # 'transit' | 'transfer'
    trajectory: Trajectory
    gripper_phase: str             # 'grasp' | 'release'
    gripper_arms: tuple[bool, bool]
    close: bool

    @property
    def duration_s(self) -> float:
        return self.trajectory.duration_s


def execution_phases(plan: JointActionPlan) -> list[Phase]:
    """Transit (then grasp), transfer (then release) of a feasible plan; ValueError otherwise."""
    if not plan.feasible or plan.transfer is None:
        raise ValueError(f'cannot execute an infeasible joint action plan ({plan.reason})')
    if plan.transit.trajectory is None or plan.transfer.trajectory is None:
        raise ValueError('the plan carries no trajectories (OracleConfig.build_trajectories=False)')
    arms = (plan.left_task != IDLE, plan.right_task != IDLE)
    return [Phase('transit', plan.transit.trajectory, 'grasp', arms, True),
            Phase('transfer', plan.transfer.trajectory, 'release', arms, False)]


def return_home_phases(motion: MotionResult) -> list[Phase]:
    """The return home (a goal with both tasks IDLE): one motion, no gripper command."""
    if not motion.feasible or motion.trajectory is None:
        raise ValueError(f'cannot execute an infeasible return home ({motion.reason})')
    return [Phase('transit', motion.trajectory, 'release', (False, False), False)]


GRIPPER_WEIGHT_S = 0.5   # nominal cell seconds a gripper phase counts for in the progress


def phase_progress(phases: Sequence[Phase], phase_index: int, fraction: float, gripper: bool) -> float:
    """Progress 0..1 of the whole joint action: motions weighted by duration, gripper phases by
    GRIPPER_WEIGHT_S. `gripper`: inside phase `phase_index`'s gripper step (fraction of it)."""
    weights = []
    for phase in phases:
        weights += [phase.duration_s, GRIPPER_WEIGHT_S]
    k = 2 * phase_index + (1 if gripper else 0)
    done = sum(weights[:k]) + min(max(fraction, 0.0), 1.0) * weights[k]
    return float(min(1.0, done / sum(weights)))


# ---------------------------------------------------------------------------------------------
# Monitoring the arms against a trajectory
# ---------------------------------------------------------------------------------------------
def require_positive(config, names: Sequence[str]) -> None:
    """ValueError naming the first of `names` (attributes of config) that is not a finite number > 0."""
    for name in names:
        value = getattr(config, name)
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f'{name} must be a finite number > 0, got {value!r}')


@dataclass(frozen=True)
class ExecutionConfig:
    """Tolerances and limits of execution (the executor node's parameters).

    time_scale: the cell runs this many times faster than real time (the executor measures it:
        `core.clocks.CellRate`).
    goal_tolerance_rad: every joint within this of the final point = goal reached (also the
        start-state tolerance, as MoveIt's 0.01 rad).
    goal_velocity_tolerance_rad_s: every joint slower than this = stopped (success needs it).
    path_tolerance_rad: largest joint deviation from the trajectory while moving; <= 0: unchecked.
    path_lag_s: wall seconds of measurement lag allowed when comparing with the trajectory
        (joint_states period + transport): the measured position is compared with the commanded
        positions of the last `path_lag_s`.
    time_limit_scaling, time_limit_margin_s: the time limit of a motion is
        duration / time_scale * scaling + margin wall seconds (MoveIt: 1.1 and 0.5 s).
    """

    time_scale: float = 1.0
    goal_tolerance_rad: float = 0.01
    goal_velocity_tolerance_rad_s: float = 0.05
    path_tolerance_rad: float = 0.1
    path_lag_s: float = 0.1
    time_limit_scaling: float = 1.1
    time_limit_margin_s: float = 0.5

    def __post_init__(self) -> None:
        require_positive(self, ('time_scale', 'goal_tolerance_rad', 'goal_velocity_tolerance_rad_s',
                                'time_limit_scaling'))
        for name in ('path_lag_s', 'time_limit_margin_s', 'path_tolerance_rad'):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f'{name} must be a finite number, got {value!r}')
        if self.path_lag_s < 0 or self.time_limit_margin_s < 0:
            raise ValueError('path_lag_s and time_limit_margin_s must be >= 0')

    def time_limit_wall_s(self, duration_s: float) -> float:
        """Wall seconds a motion of `duration_s` cell seconds may take before TIMED_OUT."""
        return duration_s / self.time_scale * self.time_limit_scaling + self.time_limit_margin_s


class MotionStatus(enum.Enum):
    RUNNING = 'running'
    SUCCEEDED = 'succeeded'
    PATH_TOLERANCE_VIOLATED = 'path tolerance violated'
    TIMED_OUT = 'timed out'


def interpolate_positions(traj: Trajectory, t_s: np.ndarray) -> np.ndarray:
    """Commanded positions [len(t_s), n_dof] at cell times t_s (linear between samples, clamped)."""
    times = np.asarray(traj.times_s, dtype=float)
    t = np.clip(np.atleast_1d(np.asarray(t_s, dtype=float)), times[0], times[-1])
    k = np.clip(np.searchsorted(times, t, side='right') - 1, 0, max(len(times) - 2, 0))
    if len(times) == 1:
        return np.repeat(traj.positions[:1], len(t), axis=0)
    span = times[k + 1] - times[k]
    w = ((t - times[k]) / span)[:, None]
    return traj.positions[k] * (1.0 - w) + traj.positions[k + 1] * w


@dataclass
class TrajectoryMonitor:
    """Watches measured joint states against one trajectory sent at wall time `start_wall_s`.

    Success = the trajectory's time has elapsed, every joint is within the goal tolerance of the
    final point and the arms have stopped; a path deviation beyond the tolerance, or the time
    limit running out first, ends the motion with that status.

    `start_confirmed` False: the controller has not yet said when it started the trajectory (its
    acceptance report travels apart, and a loaded machine delays the start by more than
    `path_lag_s`). Until `confirm_start` gives that time, the measured state is compared with the
    whole commanded path so far, so arms that have not yet started are not off their path.
    """

    trajectory: Trajectory
    config: ExecutionConfig
    start_wall_s: float
    start_confirmed: bool = True
    max_path_deviation_rad: float = field(default=0.0, init=False)
    goal_error_rad: float = field(default=math.inf, init=False)

    @property
    def time_limit_wall_s(self) -> float:
        return self.config.time_limit_wall_s(self.trajectory.duration_s)

    def confirm_start(self, start_wall_s: float) -> None:
        """The controller started the trajectory at `start_wall_s` (on this monitor's clock)."""
        self.start_wall_s = float(start_wall_s)
        self.start_confirmed = True

    def elapsed_cell_s(self, now_wall_s: float) -> float:
        return (now_wall_s - self.start_wall_s) * self.config.time_scale

    def progress(self, now_wall_s: float) -> float:
        """Fraction 0..1 of the trajectory's time elapsed."""
        duration = self.trajectory.duration_s
        return 1.0 if duration <= 0 else min(1.0, max(0.0, self.elapsed_cell_s(now_wall_s) / duration))

    def path_deviation_rad(self, now_wall_s: float, q: np.ndarray) -> float:
        """Distance (largest joint error) from q to the commanded path of the last `path_lag_s`
        (of everything so far while the start is unconfirmed).

        The commanded path over that window is a polyline through the trajectory's samples; q is
        compared with every vertex and with its projection onto every segment, so a measurement
        that lies on the path, however late, has deviation 0.
        """
        t1 = self.elapsed_cell_s(now_wall_s)
        t0 = t1 - self.config.path_lag_s * self.config.time_scale if self.start_confirmed else 0.0
        times = self.trajectory.times_s
        knots = np.concatenate([[t0], times[(times > t0) & (times < t1)], [t1]])
        vertices = interpolate_positions(self.trajectory, knots)             # [K, n_dof]
        start, step = vertices[:-1], np.diff(vertices, axis=0)
        length2 = np.sum(step * step, axis=1)
        s = np.sum((q[None, :] - start) * step, axis=1) / np.where(length2 > 0, length2, 1.0)
        projections = start + np.clip(s, 0.0, 1.0)[:, None] * step
        candidates = np.vstack([vertices, projections])
        return float(np.min(np.max(np.abs(candidates - q[None, :]), axis=1)))

    def update(self, now_wall_s: float, q: np.ndarray, v: np.ndarray) -> MotionStatus:
        """Status of the motion given the latest measured positions q and velocities v [n_dof]."""
        q = np.asarray(q, dtype=float)
        v = np.asarray(v, dtype=float)
        self.goal_error_rad = float(np.max(np.abs(q - self.trajectory.positions[-1])))
        stopped = float(np.max(np.abs(v))) <= self.config.goal_velocity_tolerance_rad_s
        if (self.elapsed_cell_s(now_wall_s) >= self.trajectory.duration_s
                and self.goal_error_rad <= self.config.goal_tolerance_rad and stopped):
            return MotionStatus.SUCCEEDED
        if self.config.path_tolerance_rad > 0:
            deviation = self.path_deviation_rad(now_wall_s, q)
            self.max_path_deviation_rad = max(self.max_path_deviation_rad, deviation)
            if deviation > self.config.path_tolerance_rad:
                return MotionStatus.PATH_TOLERANCE_VIOLATED
        if now_wall_s - self.start_wall_s > self.time_limit_wall_s:
            return MotionStatus.TIMED_OUT
        return MotionStatus.RUNNING


def start_deviation_rad(traj: Trajectory, q: np.ndarray) -> float:
    """Largest joint distance between the measured q and the trajectory's first point."""
    return float(np.max(np.abs(np.asarray(q, dtype=float) - traj.positions[0])))


def measurement_fresh(age_s: float, max_age_s: float) -> bool:
    """A joint_states sample may anchor a hold only when at most `max_age_s` old: a hold built on
    a stale one (a stalled driver, a paused simulator) commands the arms back to where they were."""
    return math.isfinite(age_s) and 0.0 <= age_s <= max_age_s


# ---------------------------------------------------------------------------------------------
# Fault injection (step-back tests)
# ---------------------------------------------------------------------------------------------
def parse_fail_actions(entries: Sequence[str]) -> frozenset[tuple[int, int]]:
    """'left_id,right_id' strings -> id pairs; ValueError naming the malformed entry."""
    pairs = set()
    for entry in entries:
        parts = str(entry).split(',')
        try:
            if len(parts) != 2:
                raise ValueError
            pairs.add((int(parts[0]), int(parts[1])))
        except ValueError:
            raise ValueError(f'fail_actions entry {entry!r} is not "left_id,right_id" '
                             '(two integers, -1 = idle)') from None
    return frozenset(pairs)


class FaultInjector:
    """Joint actions (by task ids) whose FIRST execution fails with PLANNING_FAILED.

    As Nav2's system tests inject failures into servers: the scheduler must then step back and
    may retry the same action later, which succeeds.
    """

    def __init__(self, pairs: frozenset[tuple[int, int]] = frozenset()) -> None:
        self._pending = set(pairs)
        self.injected: list[tuple[int, int]] = []

    def should_fail(self, left_id: int, right_id: int) -> bool:
        """True (once) when (left_id, right_id) is configured to fail."""
        key = (int(left_id), int(right_id))
        if key in self._pending:
            self._pending.discard(key)
            self.injected.append(key)
            return True
        return False
