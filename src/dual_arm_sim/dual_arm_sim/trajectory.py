"""The one trajectory validator: what a joint_trajectory_controller accepts, plus the cell's limits.

ROS-free, shared by both ends of `arm_controller/joint_trajectory`: the executor validates every
trajectory against the measured state before it sends it, and the simulator validates it again
against its own state before following it (a real robot driver would do the same). A trajectory
is rejected (`TrajectoryRejected`, one message naming the check, point and joint) before anything
moves when:

- joint names or points are empty; a joint is unknown or repeated;
- a point's arrays do not match the joint count (velocities, accelerations, effort: empty or one per
  joint; velocities at every point or at none);
- a value is NaN or infinite; `time_from_start` is negative or not strictly increasing; the
  trajectory ends in the past (a non-zero header stamp);
- a position lies beyond the joint limits; a point's velocity beyond the velocity limits; the last
  point is not at rest (non-zero velocity);
- the first point, WHEREVER it lies in time, is further from the current state than the start
  tolerance of its joint: a trajectory starts where the arms are (a first point at t > 0 is not a
  licence to jump there);
- a segment, including current state -> first point when the first point is at t > 0, needs a
  mean velocity above a joint's velocity limit (x `velocity_slack`): the arms could not follow it.

Tolerances follow control_msgs/JointTolerance: per joint, 0 = the default, -1 = no limit.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

DEFAULT_START_TOLERANCE_RAD = 0.05     # largest distance of the first point from the current state
VELOCITY_SLACK = 1.05                  # toppra/ruckig samples may touch the limit
FINAL_VELOCITY_TOL = float(np.finfo(np.float32).eps)   # the controller compares with float epsilon
POSITION_SLACK_RAD = 1e-6              # numerical slack on the position limits
NO_LIMIT = -1.0                        # JointTolerance: -1 = not checked
USE_DEFAULT = 0.0                      # JointTolerance: 0 = the default


class TrajectoryRejected(ValueError):
    """A trajectory failed validation; the message says which check and where."""


@dataclass(frozen=True)
class TrajectoryPoint:
    """One point as received: arrays may be empty (velocities, accelerations, effort optional)."""

    positions: Sequence[float]
    velocities: Sequence[float] = ()
    accelerations: Sequence[float] = ()
    effort: Sequence[float] = ()
    time_from_start_s: float = 0.0


@dataclass(frozen=True, eq=False)
class JointLimits:
    """The joints a controller drives, in state order: position [rad], velocity [rad/s] and
    acceleration [rad/s^2] limits. Velocity None = unchecked; acceleration is what a braking hold
    needs (the executor's)."""

    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray | None = None
    acceleration: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        object.__setattr__(self, 'joint_names', tuple(self.joint_names))
        for name in ('lower', 'upper', 'velocity', 'acceleration'):
            value = getattr(self, name)
            if value is None and name in ('velocity', 'acceleration'):
                continue
            array = np.asarray(value, dtype=float)
            if array.shape != (n,):
                raise ValueError(f'JointLimits: {name} must have {n} values, one per joint')
            object.__setattr__(self, name, array)

    @classmethod
    def from_cell(cls, cell) -> 'JointLimits':
        """Both arms' joints of a `dual_arm_sim.cell.Cell`, with its URDF / config limits."""
        return cls(tuple(cell.all_joint_names), cell.lower_limits, cell.upper_limits,
                   cell.velocity_limits, cell.acceleration_limits)


@dataclass(frozen=True)
class Tolerances:
    """How far a trajectory may start from the current state, and the velocity slack.

    start_tolerance_rad: the default start tolerance of every joint (> 0).
    joint_start_tolerances_rad: per joint name, as JointTolerance: 0 = the default, -1 = no limit,
        > 0 = this joint's tolerance; joints not named use the default.
    velocity_slack: a segment's mean velocity may reach velocity limit x this (>= 1).
    """

    start_tolerance_rad: float = DEFAULT_START_TOLERANCE_RAD
    joint_start_tolerances_rad: Mapping[str, float] = field(default_factory=dict)
    velocity_slack: float = VELOCITY_SLACK

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start_tolerance_rad) and self.start_tolerance_rad > 0):
            raise ValueError(f'start_tolerance_rad must be a finite number > 0, got '
                             f'{self.start_tolerance_rad!r}')
        if not (math.isfinite(self.velocity_slack) and self.velocity_slack >= 1.0):
            raise ValueError(f'velocity_slack must be >= 1, got {self.velocity_slack!r}')
        for name, value in self.joint_start_tolerances_rad.items():
            if not (value in (NO_LIMIT, USE_DEFAULT) or (math.isfinite(value) and value > 0)):
                raise ValueError(f'start tolerance of {name} must be -1 (no limit), 0 (default) or '
                                 f'> 0, got {value!r}')

    def start_rad(self, names: Sequence[str]) -> np.ndarray:
        """Start tolerance per joint of `names` (inf = no limit)."""
        out = np.full(len(names), float(self.start_tolerance_rad))
        for k, name in enumerate(names):
            value = float(self.joint_start_tolerances_rad.get(name, USE_DEFAULT))
            if value == NO_LIMIT:
                out[k] = math.inf
            elif value > 0:
                out[k] = value
        return out


@dataclass(frozen=True)
class CheckedTrajectory:
    """A validated trajectory, mapped onto the controller's joint order."""

    joint_indices: np.ndarray        # [k] index of each trajectory joint in the state vector
    times_s: np.ndarray              # [T] strictly increasing, >= 0
    positions: np.ndarray            # [T, k]
    velocities: np.ndarray | None    # [T, k], None = positions only (linear interpolation)
    start_delay_s: float = 0.0       # when it starts, relative to acceptance (cell seconds)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])


def validate_trajectory(names: Sequence[str], points: Sequence[TrajectoryPoint], limits: JointLimits,
                        current_q: np.ndarray, tolerances: Tolerances = Tolerances(),
                        start_delay_s: float = 0.0) -> CheckedTrajectory:
    """Run every check of the module docstring; return the trajectory in the limits' joint order.

    current_q: every joint of `limits`, measured now. start_delay_s: when the trajectory starts
    relative to now (a non-zero header stamp), in the controller's time unit.
    """
    if not names:
        raise TrajectoryRejected('empty joint_names')
    if not points:
        raise TrajectoryRejected('empty points')
    indices = _joint_indices(names, limits)
    _check_lengths(names, points)
    _check_finite(points)
    times_s = np.array([p.time_from_start_s for p in points], dtype=float)
    _check_times(times_s, start_delay_s)
    positions = np.array([p.positions for p in points], dtype=float)
    _check_bounds(names, positions, limits.lower[indices] - POSITION_SLACK_RAD,
                  limits.upper[indices] + POSITION_SLACK_RAD, 'position', 'rad')
    velocities = None
    if len(points[0].velocities):
        velocities = np.array([p.velocities for p in points], dtype=float)
        _check_at_rest(names, velocities[-1])
    q_now = np.asarray(current_q, dtype=float)[indices]
    _check_start(names, positions[0], q_now, tolerances.start_rad(names))
    if limits.velocity is not None:
        vmax = limits.velocity[indices] * tolerances.velocity_slack
        if velocities is not None:
            _check_bounds(names, velocities, -vmax, vmax, 'velocity', 'rad/s')
        _check_segment_speeds(names, times_s, positions, q_now, vmax)
    return CheckedTrajectory(indices, times_s, positions, velocities, float(start_delay_s))


def points_of(trajectory) -> list[TrajectoryPoint]:
    """The points of a planned trajectory (`dual_arm_sim.motion.Trajectory`: times_s, positions,
    velocities) as the controller receives them."""
    return [TrajectoryPoint(p, v, (), (), float(t)) for t, p, v in
            zip(np.asarray(trajectory.times_s, float), np.asarray(trajectory.positions, float),
                np.asarray(trajectory.velocities, float))]


def validate_planned(trajectory, limits: JointLimits, current_q: np.ndarray,
                     tolerances: Tolerances = Tolerances()) -> CheckedTrajectory:
    """`validate_trajectory` of a planned trajectory, which must name every joint of `limits` in
    order (the executor commands both arms as one)."""
    if list(trajectory.joint_names) != list(limits.joint_names):
        raise TrajectoryRejected(f'joint names {list(trajectory.joint_names)} differ from the '
                                 f"controller's {list(limits.joint_names)}")
    shape = np.shape(trajectory.positions)
    if np.shape(trajectory.velocities) != shape or len(shape) != 2:
        raise TrajectoryRejected(f'positions {shape} and velocities {np.shape(trajectory.velocities)} '
                                 'must both be [points, joints]')
    return validate_trajectory(trajectory.joint_names, points_of(trajectory), limits, current_q, tolerances)


# ------------------------------------------------------------------ the checks, one block each
def _joint_indices(names: Sequence[str], limits: JointLimits) -> np.ndarray:
    index = {n: i for i, n in enumerate(limits.joint_names)}
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise TrajectoryRejected(f'joint {name!r} appears twice')
        seen.add(name)
        if name not in index:
            raise TrajectoryRejected(f'unknown joint {name!r} (expected some of '
                                     f'{", ".join(limits.joint_names)})')
    return np.array([index[n] for n in names], dtype=int)


def _check_lengths(names: Sequence[str], points: Sequence[TrajectoryPoint]) -> None:
    k = len(names)
    for i, p in enumerate(points):
        if len(p.positions) != k:
            raise TrajectoryRejected(f'point {i} has {len(p.positions)} positions for {k} joints')
        for what in ('velocities', 'accelerations', 'effort'):
            n = len(getattr(p, what))
            if n not in (0, k):
                raise TrajectoryRejected(f'point {i} has {n} {what} for {k} joints '
                                         '(must be empty or one per joint)')
    has_vel = [len(p.velocities) > 0 for p in points]
    if any(has_vel) and not all(has_vel):
        raise TrajectoryRejected('velocities must be given at every point or at none')


def _check_finite(points: Sequence[TrajectoryPoint]) -> None:
    for i, p in enumerate(points):
        if not math.isfinite(p.time_from_start_s):
            raise TrajectoryRejected(f'point {i} time_from_start is not finite')
        for what in ('positions', 'velocities', 'accelerations', 'effort'):
            values = np.asarray(getattr(p, what), dtype=float)
            if values.size and not np.all(np.isfinite(values)):
                raise TrajectoryRejected(f'point {i} {what} contain NaN or inf')


def _check_times(times_s: np.ndarray, start_delay_s: float) -> None:
    if times_s[0] < 0.0:
        raise TrajectoryRejected(f'point 0 time_from_start {times_s[0]:.6f} s is negative')
    steps = np.diff(times_s)
    if steps.size and np.any(steps <= 0.0):
        i = int(np.argmax(steps <= 0.0)) + 1
        raise TrajectoryRejected(f'time_from_start is not strictly increasing at point {i} '
                                 f'({times_s[i - 1]:.6f} s then {times_s[i]:.6f} s)')
    if not math.isfinite(start_delay_s):
        raise TrajectoryRejected('header stamp is not a finite time')
    if start_delay_s + times_s[-1] < 0.0:
        raise TrajectoryRejected(f'trajectory ends in the past ({-(start_delay_s + times_s[-1]):.3f} s '
                                 'ago: header.stamp too old)')


def _check_bounds(names: Sequence[str], values: np.ndarray, low: np.ndarray, high: np.ndarray,
                  what: str, unit: str) -> None:
    bad = (values < low) | (values > high)
    if np.any(bad):
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise TrajectoryRejected(f'point {i} joint {names[j]!r} {what} {values[i, j]:.4f} {unit} is '
                                 f'beyond its limits [{low[j]:.4f}, {high[j]:.4f}]')


def _check_at_rest(names: Sequence[str], final_velocity: np.ndarray) -> None:
    final = np.abs(final_velocity)
    if np.any(final > FINAL_VELOCITY_TOL):
        j = int(np.argmax(final))
        raise TrajectoryRejected(f'last point velocity of joint {names[j]!r} is '
                                 f'{final_velocity[j]:.6g} rad/s, not zero')


def _check_start(names: Sequence[str], first: np.ndarray, q_now: np.ndarray,
                 tolerance_rad: np.ndarray) -> None:
    offset = np.abs(first - q_now)
    bad = offset > tolerance_rad
    if np.any(bad):
        j = int(np.argmax(np.where(bad, offset, -1.0)))
        raise TrajectoryRejected(f'first point of joint {names[j]!r} is {offset[j]:.4f} rad from the '
                                 f'current state (start tolerance {tolerance_rad[j]:.4f} rad)')


def _check_segment_speeds(names: Sequence[str], times_s: np.ndarray, positions: np.ndarray,
                          q_now: np.ndarray, vmax: np.ndarray) -> None:
    """Mean velocity of every segment (from the current state too, when the first point is later
    than t = 0) within the velocity limits: a lower bound of what following it needs."""
    from_current = times_s[0] > 0.0
    if from_current:
        times_s = np.concatenate([[0.0], times_s])
        positions = np.vstack([q_now, positions])
    if times_s.size < 2:
        return
    speed = np.abs(np.diff(positions, axis=0)) / np.diff(times_s)[:, None]     # [T-1, k]
    bad = speed > vmax
    if np.any(bad):
        i, j = (int(v) for v in np.argwhere(bad)[0])
        k = i - 1 if from_current else i          # index of the segment's first point
        start = 'the current state' if k < 0 else f'point {k}'
        raise TrajectoryRejected(f'segment {start} -> point {k + 1} of joint {names[j]!r} needs '
                                 f'{speed[i, j]:.3f} rad/s, beyond its velocity limit {vmax[j]:.3f} rad/s')
