"""Validate and follow joint trajectories the way ros2_controllers' joint_trajectory_controller does.

ROS-free: the simulator node converts `trajectory_msgs/JointTrajectory` into `TrajectoryPoint`s and
calls `validate_trajectory`, which rejects (raises `TrajectoryRejected` with one message) before
anything moves when: joint names or points are empty; a joint is unknown or repeated; a point's
arrays do not match the joint count; `time_from_start` is not strictly increasing; a value is NaN
or infinite; a position lies beyond the joint limits; the last point's velocity is not zero; the
trajectory ends in the past (a non-zero header stamp); the first point, when it is at t = 0, is
more than `start_tolerance_rad` away from the current state (the arm would jump).

`TrajectoryFollower` then samples positions and velocities at any time (in cell seconds):
positions + velocities give cubic Hermite interpolation (scipy's `CubicHermiteSpline`), positions
alone give linear interpolation, as the controller does. A first point later than t = 0 is reached
from the current state. A new trajectory replaces the running one from the state it has reached;
joints the trajectory does not name hold where they are; at the end every joint holds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.interpolate import CubicHermiteSpline, make_interp_spline

# The controller compares the final velocity with float epsilon; the same here.
FINAL_VELOCITY_TOL = float(np.finfo(np.float32).eps)
_LIMIT_TOL_RAD = 1e-6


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


@dataclass(frozen=True)
class JointLimits:
    """The joints a follower drives, in state order, with their position limits [rad]."""

    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.joint_names)
        if np.shape(self.lower) != (n,) or np.shape(self.upper) != (n,):
            raise ValueError(f"JointLimits: lower/upper must have {n} values, one per joint")


@dataclass(frozen=True)
class CheckedTrajectory:
    """A validated trajectory, mapped onto the follower's joint order."""

    joint_indices: np.ndarray        # [k] index of each trajectory joint in the state vector
    times_s: np.ndarray              # [T] strictly increasing, >= 0
    positions: np.ndarray            # [T, k]
    velocities: np.ndarray | None    # [T, k], None = positions only (linear interpolation)
    start_delay_s: float = 0.0       # when it starts, relative to acceptance (cell seconds)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])


def _check_lengths(names: Sequence[str], points: Sequence[TrajectoryPoint]) -> None:
    k = len(names)
    for i, p in enumerate(points):
        if len(p.positions) != k:
            raise TrajectoryRejected(f"point {i} has {len(p.positions)} positions for {k} joints")
        for field in ("velocities", "accelerations", "effort"):
            n = len(getattr(p, field))
            if n not in (0, k):
                raise TrajectoryRejected(f"point {i} has {n} {field} for {k} joints "
                                         "(must be empty or one per joint)")
    has_vel = [len(p.velocities) > 0 for p in points]
    if any(has_vel) and not all(has_vel):
        raise TrajectoryRejected("velocities must be given at every point or at none")


def _check_finite(points: Sequence[TrajectoryPoint]) -> None:
    for i, p in enumerate(points):
        if not math.isfinite(p.time_from_start_s):
            raise TrajectoryRejected(f"point {i} time_from_start is not finite")
        for field in ("positions", "velocities", "accelerations", "effort"):
            values = np.asarray(getattr(p, field), dtype=float)
            if values.size and not np.all(np.isfinite(values)):
                raise TrajectoryRejected(f"point {i} {field} contain NaN or inf")


def _check_times(times_s: np.ndarray) -> None:
    if times_s[0] < 0.0:
        raise TrajectoryRejected(f"point 0 time_from_start {times_s[0]:.6f} s is negative")
    steps = np.diff(times_s)
    if steps.size and np.any(steps <= 0.0):
        i = int(np.argmax(steps <= 0.0)) + 1
        raise TrajectoryRejected(f"time_from_start is not strictly increasing at point {i} "
                                 f"({times_s[i - 1]:.6f} s then {times_s[i]:.6f} s)")


def _joint_indices(names: Sequence[str], limits: JointLimits) -> np.ndarray:
    index = {n: i for i, n in enumerate(limits.joint_names)}
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise TrajectoryRejected(f"joint {name!r} appears twice")
        seen.add(name)
        if name not in index:
            raise TrajectoryRejected(f"unknown joint {name!r} (expected some of "
                                     f"{', '.join(limits.joint_names)})")
    return np.array([index[n] for n in names], dtype=int)


def _check_limits(names: Sequence[str], positions: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray) -> None:
    bad = (positions < lower - _LIMIT_TOL_RAD) | (positions > upper + _LIMIT_TOL_RAD)
    if np.any(bad):
        i, j = (int(v) for v in np.argwhere(bad)[0])
        raise TrajectoryRejected(f"point {i} joint {names[j]!r} position {positions[i, j]:.4f} rad is "
                                 f"beyond its limits [{lower[j]:.4f}, {upper[j]:.4f}]")


def validate_trajectory(names: Sequence[str], points: Sequence[TrajectoryPoint], limits: JointLimits,
                        current_q: np.ndarray, start_tolerance_rad: float = 0.05,
                        start_delay_s: float = 0.0) -> CheckedTrajectory:
    """Run the controller's checks (module docstring); return the trajectory in state order.

    start_delay_s: when the trajectory starts relative to now (from a non-zero header stamp),
    in the follower's time unit; a trajectory whose end lies before now is rejected.
    """
    if not names:
        raise TrajectoryRejected("empty joint_names")
    if not points:
        raise TrajectoryRejected("empty points")
    indices = _joint_indices(names, limits)
    _check_lengths(names, points)
    _check_finite(points)
    times_s = np.array([p.time_from_start_s for p in points], dtype=float)
    _check_times(times_s)
    if not math.isfinite(start_delay_s):
        raise TrajectoryRejected("header stamp is not a finite time")
    if start_delay_s + times_s[-1] < 0.0:
        raise TrajectoryRejected(f"trajectory ends in the past ({-(start_delay_s + times_s[-1]):.3f} s "
                                 "ago: header.stamp too old)")
    positions = np.array([p.positions for p in points], dtype=float)
    _check_limits(names, positions, limits.lower[indices], limits.upper[indices])
    velocities = None
    if len(points[0].velocities):
        velocities = np.array([p.velocities for p in points], dtype=float)
        final = np.abs(velocities[-1])
        if np.any(final > FINAL_VELOCITY_TOL):
            j = int(np.argmax(final))
            raise TrajectoryRejected(f"last point velocity of joint {names[j]!r} is "
                                     f"{velocities[-1, j]:.6g} rad/s, not zero")
    if times_s[0] == 0.0:
        offset = np.abs(positions[0] - np.asarray(current_q, dtype=float)[indices])
        if np.any(offset > start_tolerance_rad):
            j = int(np.argmax(offset))
            raise TrajectoryRejected(f"first point of joint {names[j]!r} is {offset[j]:.4f} rad from "
                                     f"the current state (tolerance {start_tolerance_rad} rad)")
    return CheckedTrajectory(indices, times_s, positions, velocities, float(start_delay_s))


class _Motion:
    """One accepted trajectory anchored at an absolute start time, with the joints it drives."""

    def __init__(self, traj: CheckedTrajectory, t_start_s: float, q0: np.ndarray, v0: np.ndarray):
        self.indices = traj.joint_indices
        self.t_start_s = t_start_s
        self.q_base = q0.copy()           # every joint before the start; undriven joints forever
        times, pos = traj.times_s, traj.positions
        vel = traj.velocities
        if times[0] > 0.0:                # reach the first point from the current state
            times = np.concatenate([[0.0], times])
            pos = np.vstack([q0[self.indices], pos])
            if vel is not None:
                vel = np.vstack([v0[self.indices], vel])
        self.t_end_s = t_start_s + float(times[-1])
        self.q_end = pos[-1].copy()
        if len(times) == 1:
            self.spline = None
        elif vel is None:
            self.spline = make_interp_spline(times, pos, k=1, axis=0)
        else:
            self.spline = CubicHermiteSpline(times, pos, vel, axis=0)

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        q = self.q_base.copy()
        v = np.zeros_like(q)
        if t_s < self.t_start_s:
            return q, v
        if t_s >= self.t_end_s or self.spline is None:
            q[self.indices] = self.q_end
            return q, v
        tau = t_s - self.t_start_s
        q[self.indices] = self.spline(tau)
        v[self.indices] = self.spline(tau, 1)
        return q, v


class TrajectoryFollower:
    """The state of the driven joints over time; see the module docstring for the semantics."""

    def __init__(self, q0: np.ndarray) -> None:
        self._hold_q = np.asarray(q0, dtype=float).copy()
        self._motion: _Motion | None = None

    def reset(self, q: np.ndarray) -> None:
        """Jump to q and hold (a new scenario, a reset)."""
        self._hold_q = np.asarray(q, dtype=float).copy()
        self._motion = None

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities of every joint at time t_s."""
        if self._motion is None:
            return self._hold_q.copy(), np.zeros_like(self._hold_q)
        return self._motion.sample(t_s)

    def start(self, traj: CheckedTrajectory, t_s: float) -> None:
        """Replace whatever runs by `traj`, accepted at t_s, from the state reached at t_s."""
        q, v = self.sample(t_s)
        self._motion = _Motion(traj, t_s + traj.start_delay_s, q, v)

    def hold(self, t_s: float) -> None:
        """Stop where the joints are at t_s (velocities jump to zero, as a controller's hold)."""
        q, _ = self.sample(t_s)
        self.reset(q)

    def moving(self, t_s: float) -> bool:
        """True while a trajectory has not reached (or not started toward) its end."""
        return self._motion is not None and t_s < self._motion.t_end_s

    def end_time_s(self) -> float | None:
        """When the running trajectory ends; None when holding."""
        return None if self._motion is None else self._motion.t_end_s
