"""Follow validated joint trajectories the way ros2_controllers' joint_trajectory_controller does.

ROS-free. The simulator node validates every `trajectory_msgs/JointTrajectory` with the one
validator (`dual_arm_sim.trajectory.validate_trajectory`) and hands the `CheckedTrajectory` to
`TrajectoryFollower`, which samples positions and velocities at any time (in cell seconds):
positions + velocities give cubic Hermite interpolation (scipy's `CubicHermiteSpline`), positions
alone give linear interpolation, as the controller does. A first point later than t = 0 is reached
from the current state (the validator has bounded that segment's speed). A new trajectory replaces
the running one from the state it has reached; joints the trajectory does not name hold where they
are; at the end every joint holds.

`brake` is the controller's own stop (an empty trajectory, ROS 1 joint_trajectory_controller's
topic convention for "stop and hold"): every joint decelerates from the state the follower has
reached, uniformly at its acceleration limit, to rest (`hold_target`). Built from the controller's
own state, it can neither jump nor be refused, however late the command arrives.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicHermiteSpline, make_interp_spline

from dual_arm_sim.trajectory import CheckedTrajectory, JointLimits

MIN_BRAKING_S = 0.05         # a braking hold lasts at least this long (cell s), even from rest


def hold_target(q: np.ndarray, v: np.ndarray, limits: JointLimits,
                min_duration_s: float = MIN_BRAKING_S) -> tuple[np.ndarray, float]:
    """Where and when (cell s after now) the arms come to rest when braked now at their limits.

    All joints decelerate uniformly over the same time t = max |v_k| / a_k, so each stops
    v_k t / 2 further on (clipped to the position limits).
    """
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    t_stop = max(min_duration_s, float(np.max(np.abs(v) / limits.acceleration)))
    q_stop = np.clip(q + 0.5 * v * t_stop, limits.lower, limits.upper)
    return q_stop, t_stop


def braking_trajectory(q: np.ndarray, v: np.ndarray, limits: JointLimits) -> CheckedTrajectory:
    """The braking hold from state (q, v) over every joint of `limits`: two points, (q, v) at
    t = 0 and the rest point of `hold_target`; cubic interpolation between them is the uniform
    deceleration."""
    q = np.clip(np.asarray(q, dtype=float), limits.lower, limits.upper)
    v = np.asarray(v, dtype=float)
    q_stop, t_stop = hold_target(q, v, limits)
    return CheckedTrajectory(np.arange(len(q)), np.array([0.0, t_stop]), np.vstack([q, q_stop]),
                             np.vstack([v, np.zeros_like(v)]))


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

    def brake(self, t_s: float, limits: JointLimits) -> CheckedTrajectory:
        """Replace whatever runs by the braking hold from the state at t_s; returns it."""
        q, v = self.sample(t_s)
        stop = braking_trajectory(q, v, limits)
        self.start(stop, t_s)
        return stop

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
