"""The dual-arm motion-planning oracle: feasibility, trajectories and durations of joint actions.

Every motion is planned in the 12-D joint space of both arms and time-parameterized on one
timeline, so both arms start and finish together (the synchronous setting). The straight
joint-space segment is tried first and checked at `check_resolution_rad` (largest joint step
between checked configurations); when it collides, OMPL's RRTConnect plans within a time budget,
the path is simplified and re-checked at the same resolution. Straight segments are timed by
ruckig (phase-synchronized, so the motion stays on the checked segment); multi-waypoint paths by
toppra (time-optimal along a spline through the waypoints, the sampled result re-checked), with
rest-to-rest ruckig segments as the fallback that follows the checked polyline exactly.

Determinism: every OMPL call reseeds OMPL's random generator from (seed, start, goal, held
boxes), and every OMPL object of the call is made after that, so the same query gives the same
answer in any process, whatever was planned before. Only a plan cut off by the wall-clock cap
(not by the collision-check budget) depends on the machine's speed.
"""

from __future__ import annotations

import hashlib
import logging
import math
import time
from dataclasses import dataclass

import numpy as np
import ruckig
import toppra
import toppra.algorithm
import toppra.constraint
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from dual_arm_sim import rules
from dual_arm_sim.cell import LEFT, RIGHT, Cell
from dual_arm_sim.rules import IDLE
from dual_arm_sim.scenario import Scenario

REASONS = ("ik_failed", "unreachable", "safety_rule", "start_in_collision", "goal_in_collision",
           "no_path", "timeout", "same_task")
_TOPPRA_LIMIT_MARGIN = 0.98       # toppra enforces limits at grid points only; keep a little slack
_END_VELOCITY_TOL = 1e-3          # rad/s: toppra's end velocity this close to zero is set to zero
_NOT_PLANNERS = {"PathGeometric", "PathSimplifier", "SimpleSetup", "Discretization",
                 "DiscretizationCellData"}

logging.getLogger("toppra").setLevel(logging.ERROR)
ou.setLogLevel(ou.LOG_WARN)       # OMPL's INFO lines ("RRTConnect: created 40 states") are noise


@dataclass
class Trajectory:
    """Both arms on one timeline: positions and velocities sampled at `times_s`."""

    joint_names: list[str]
    times_s: np.ndarray     # [T], starts at 0, strictly increasing
    positions: np.ndarray   # [T, 12]
    velocities: np.ndarray  # [T, 12], zero at both ends

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])


@dataclass
class MotionResult:
    """Outcome of one two-arm motion; `reason` is '' when feasible, else one of REASONS."""

    feasible: bool
    reason: str
    duration_s: float
    trajectory: Trajectory | None
    used_planner: bool
    planning_time_s: float


@dataclass
class JointActionPlan:
    """Transit then transfer of one joint action; `transfer` is None when the transit failed."""

    left_task: int
    right_task: int
    transit: MotionResult
    transfer: MotionResult | None
    feasible: bool
    reason: str
    cost_s: float
    q_end: np.ndarray


@dataclass(frozen=True)
class OracleConfig:
    """How the oracle plans.

    check_resolution_rad: largest joint step between two configurations checked for collision.
    planner: OMPL geometric planner class name (RRTConnect unless there is a reason).
    planning_time_s: OMPL wall-clock cap per motion; when it runs out the reason is 'timeout'.
    max_collision_checks: OMPL budget in collision checks (about 0.4 s of CPU at the default),
        the same on every machine, so results do not depend on machine load; when it runs out
        the reason is 'timeout' too. Measured: solved motions need 800-4,200 checks including
        simplification. The wall-clock cap is the binding one only on a very slow machine.
    simplify: shortcut and smooth OMPL's path (then re-checked).
    simplify_time_s, max_simplify_checks: budgets of the simplifier.
    planner_range_rad: RRT step length in the 12-D joint space (L2 norm).
    safety_distance_m: None = the cell's; two picks (or places) closer than this are infeasible.
    sample_rate_hz: rate at which trajectories are sampled.
    build_trajectories: False skips sampling; feasible results then carry trajectory=None
        (label generation needs only durations).
    seed: mixed with each query into the seed of its OMPL call.
    """

    check_resolution_rad: float = 0.02
    planner: str = "RRTConnect"
    planning_time_s: float = 5.0
    max_collision_checks: int = 10000
    simplify: bool = True
    simplify_time_s: float = 0.2
    max_simplify_checks: int = 5000
    planner_range_rad: float = 1.0
    safety_distance_m: float | None = None
    sample_rate_hz: float = 50.0
    build_trajectories: bool = True
    seed: int = 0


def _seed_ompl(seed: int, qa: np.ndarray, qb: np.ndarray, held) -> None:
    """Seed OMPL's generator for one query: a digest of (seed, start, goal, held), never 0.

    OMPL logs an error when reseeded after its first random number, yet reseeds; the objects a
    call makes afterwards draw their seeds from the new sequence. The log is silenced for it.
    """
    digest = hashlib.blake2b(digest_size=4)
    digest.update(int(seed).to_bytes(8, "little", signed=True))
    digest.update(np.ascontiguousarray(qa, dtype=float).tobytes())
    digest.update(np.ascontiguousarray(qb, dtype=float).tobytes())
    digest.update(repr(held).encode())
    value = int.from_bytes(digest.digest(), "little") or 1
    level = ou.getLogLevel()
    ou.setLogLevel(ou.LOG_NONE)
    try:
        ou.RNG.setSeed(value)
    finally:
        ou.setLogLevel(level)


def _bisection_order(n: int) -> list[int]:
    """Interior indices 1..n-1 coarse to fine (midpoints first): collisions show up early."""
    order, queue = [], [(0, n)]
    head = 0
    while head < len(queue):
        lo, hi = queue[head]
        head += 1
        if hi - lo < 2:
            continue
        mid = (lo + hi) // 2
        order.append(mid)
        queue.append((lo, mid))
        queue.append((mid, hi))
    return order


class _CheckCounter:
    """Validity checks of one planning call, counted: the deterministic part of its budget."""

    def __init__(self, check, held, n_dof: int) -> None:
        self.check, self.held, self.n_dof, self.count = check, held, n_dof, 0

    def q_of(self, state) -> np.ndarray:
        return np.fromiter((state[k] for k in range(self.n_dof)), float, self.n_dof)

    def collides(self, q: np.ndarray) -> bool:
        self.count += 1
        return self.check(q, self.held)

    def state_valid(self, state) -> bool:
        return not self.collides(self.q_of(state))


class _SegmentValidator(ob.MotionValidator):
    """OMPL motion validator with the oracle's straight-segment check (L-infinity resolution)."""

    def __init__(self, si, oracle: "MotionOracle", counter: _CheckCounter) -> None:
        super().__init__(si)
        self._oracle, self._counter = oracle, counter

    def checkMotion(self, s1, s2) -> bool:   # noqa: N802 (OMPL's name)
        qa, qb = self._counter.q_of(s1), self._counter.q_of(s2)
        if self._counter.collides(qb):
            return False
        return self._oracle._segment_free(qa, qb, self._counter.held, self._counter.collides)


class MotionOracle:
    """Plans the motions of one scenario in one cell; IK results are cached per (arm, task)."""

    def __init__(self, cell: Cell, scenario: Scenario, config: OracleConfig = OracleConfig()) -> None:
        if config.check_resolution_rad <= 0 or config.planning_time_s <= 0:
            raise ValueError("OracleConfig: check_resolution_rad and planning_time_s must be > 0")
        if config.max_collision_checks < 1 or config.sample_rate_hz <= 0:
            raise ValueError("OracleConfig: max_collision_checks and sample_rate_hz must be > 0")
        if not isinstance(getattr(og, config.planner, None), type):
            planners = sorted(n for n in dir(og) if n[:1].isupper() and n not in _NOT_PLANNERS)
            raise ValueError(f"OracleConfig: planner {config.planner!r} is not an OMPL geometric "
                             f"planner; available: {planners}")
        self.cell = cell
        self.scenario = scenario
        self.config = config
        self.n = len(scenario.tasks)
        self.n_dof = 2 * cell.n_joints
        self.safety_distance_m = (cell.config.safety_distance_m if config.safety_distance_m is None
                                  else config.safety_distance_m)
        self._pick_xy = np.array([[t.pick.x, t.pick.y] for t in scenario.tasks], float).reshape(-1, 2)
        self._place_xy = np.array([[t.place.x, t.place.y] for t in scenario.tasks], float).reshape(-1, 2)
        self._approach: dict[tuple[int, int, bool], tuple[np.ndarray | None, str]] = {}
        self._orders: dict[int, list[int]] = {}
        self._home = cell.home_q()
        self._vmax = cell.velocity_limits.copy()
        self._amax = cell.acceleration_limits.copy()
        self._ruckig = ruckig.Ruckig(self.n_dof)
        self._ruckig_traj = ruckig.Trajectory(self.n_dof)
        self._ruckig_input = self._make_ruckig_input()

    # ------------------------------------------------------------------ set-up
    def _make_ruckig_input(self) -> ruckig.InputParameter:
        inp = ruckig.InputParameter(self.n_dof)
        inp.max_velocity = self._vmax.tolist()
        inp.max_acceleration = self._amax.tolist()
        inp.max_jerk = [math.inf] * self.n_dof     # acceleration-limited, like toppra
        inp.current_velocity = [0.0] * self.n_dof
        inp.current_acceleration = [0.0] * self.n_dof
        inp.target_velocity = [0.0] * self.n_dof
        inp.target_acceleration = [0.0] * self.n_dof
        inp.synchronization = ruckig.Synchronization.Phase   # all joints on the straight segment
        return inp

    def _make_space(self) -> ob.RealVectorStateSpace:
        space = ob.RealVectorStateSpace(self.n_dof)
        bounds = ob.RealVectorBounds(self.n_dof)
        for k in range(self.n_dof):
            bounds.setLow(k, float(self.cell.lower_limits[k]))
            bounds.setHigh(k, float(self.cell.upper_limits[k]))
        space.setBounds(bounds)
        return space

    # ------------------------------------------------------------------ task configurations
    def _task_q(self, arm: int, task: int, holding: bool) -> tuple[np.ndarray | None, str]:
        if not 0 <= task < self.n:
            raise ValueError(f"task index {task} out of range 0..{self.n - 1}")
        key = (arm, task, holding)
        hit = self._approach.get(key)
        if hit is None:
            t = self.scenario.tasks[task]
            pose = t.place if holding else t.pick
            hit = self.cell.approach_q(arm, pose.xyz(), pose.yaw_rad, t.size_m, holding)
            self._approach[key] = hit
        return hit

    def pregrasp_q(self, arm: int, task: int) -> np.ndarray | None:
        """Cached pre-grasp configuration of `arm` for `task`; None = unreachable."""
        q, _ = self._task_q(arm, task, False)
        return None if q is None else q.copy()

    def preplace_q(self, arm: int, task: int) -> np.ndarray | None:
        """Cached pre-place configuration (box held); None = unreachable."""
        q, _ = self._task_q(arm, task, True)
        return None if q is None else q.copy()

    def reachable(self, arm: int, task: int) -> bool:
        """True when the arm has both a pre-grasp and a pre-place configuration for the task."""
        return self._task_q(arm, task, False)[0] is not None and self._task_q(arm, task, True)[0] is not None

    def unreachable_reason(self, arm: int, task: int) -> str:
        """'' when reachable, else why not ('unreachable', 'ik_failed', 'goal_in_collision')."""
        for holding in (False, True):
            q, reason = self._task_q(arm, task, holding)
            if q is None:
                return reason
        return ""

    def location_q(self, arm: int, location: int) -> np.ndarray:
        """Where an arm rests: home for -1, else the pre-place configuration of that task."""
        n = self.cell.n_joints
        if location == IDLE:
            return self._home[arm * n:(arm + 1) * n].copy()
        q = self.preplace_q(arm, location)
        if q is None:
            raise ValueError(f"arm {arm} cannot rest at task {location}: it cannot reach it")
        return q

    def safety_ok(self, left_task: int, right_task: int) -> bool:
        """The safety rule between simultaneous picks and between simultaneous places
        (`dual_arm_sim.rules.safety_ok` at this oracle's safety distance; task indices)."""
        return rules.safety_ok(self._pick_xy, self._place_xy, left_task, right_task, self.safety_distance_m)

    # ------------------------------------------------------------------ collision checking
    def _segment_free(self, qa: np.ndarray, qb: np.ndarray, held, collides=None) -> bool:
        """Interior of the straight segment qa->qb collision-free at check_resolution_rad.

        `collides(q)` replaces the cell's check (the planner counts its checks that way).
        """
        delta = qb - qa
        n = int(math.ceil(float(np.max(np.abs(delta))) / self.config.check_resolution_rad))
        if n < 2:
            return True
        order = self._orders.get(n)
        if order is None:
            order = self._orders[n] = _bisection_order(n)
        step = delta / n
        if collides is None:
            check = self.cell.check_collision
            for k in order:
                if check(qa + k * step, held):
                    return False
            return True
        for k in order:
            if collides(qa + k * step):
                return False
        return True

    def path_collision_free(self, waypoints: np.ndarray, held=(None, None)) -> bool:
        """Every waypoint and every segment between them collision-free at the check resolution."""
        check = self.cell.check_collision
        if any(check(np.asarray(w, dtype=float), held) for w in waypoints):
            return False
        return all(self._segment_free(waypoints[k], waypoints[k + 1], held)
                   for k in range(len(waypoints) - 1))

    # ------------------------------------------------------------------ planning
    def plan_motion(self, q_start, q_goal, held=(None, None)) -> MotionResult:
        """Plan both arms from q_start [12] to q_goal [12]; held = box sizes (or None) per arm."""
        t0 = time.perf_counter()
        qa = np.asarray(q_start, dtype=float)
        qb = np.asarray(q_goal, dtype=float)
        self._check_q(qa, "q_start")
        self._check_q(qb, "q_goal")
        held = (None if held[0] is None else tuple(held[0]), None if held[1] is None else tuple(held[1]))
        check = self.cell.check_collision
        if check(qa, held):
            return self._fail("start_in_collision", t0)
        if check(qb, held):
            return self._fail("goal_in_collision", t0)
        if self._segment_free(qa, qb, held):
            traj, duration = self._straight_trajectory(qa, qb)
            return MotionResult(True, "", duration, traj, False, time.perf_counter() - t0)
        waypoints, reason = self._plan_ompl(qa, qb, held)
        if waypoints is None:
            return self._fail(reason, t0, used_planner=True)
        traj, duration = self._path_trajectory(waypoints, held)
        return MotionResult(True, "", duration, traj, True, time.perf_counter() - t0)

    def _check_q(self, q: np.ndarray, name: str) -> None:
        if q.shape != (self.n_dof,) or not np.all(np.isfinite(q)):
            raise ValueError(f"{name} must be {self.n_dof} finite joint values, got shape {q.shape}")
        if np.any(q < self.cell.lower_limits - 1e-6) or np.any(q > self.cell.upper_limits + 1e-6):
            bad = int(np.argmax((q < self.cell.lower_limits - 1e-6) | (q > self.cell.upper_limits + 1e-6)))
            raise ValueError(f"{name}: joint {self.cell.all_joint_names[bad]} = {q[bad]:.4f} is "
                             "outside its limits")

    @staticmethod
    def _fail(reason: str, t0: float, used_planner: bool = False) -> MotionResult:
        return MotionResult(False, reason, math.nan, None, used_planner, time.perf_counter() - t0)

    def _plan_ompl(self, qa: np.ndarray, qb: np.ndarray, held) -> tuple[np.ndarray | None, str]:
        """RRTConnect (or the configured planner), simplify, re-check; (waypoints [K, 12], '').

        Every OMPL object lives only for this call (none is left for nanobind to report at exit).
        Motions are checked by `_SegmentValidator`, the same L-infinity resolution and
        coarse-to-fine order as the straight segment. The budget is `max_collision_checks`
        (deterministic) and `planning_time_s` (wall clock), whichever ends first.
        """
        cfg = self.config
        _seed_ompl(cfg.seed, qa, qb, held)
        space = self._make_space()
        ss = og.SimpleSetup(space)
        counter = _CheckCounter(self.cell.check_collision, held, self.n_dof)
        ss.setStateValidityChecker(counter.state_valid)
        si = ss.getSpaceInformation()
        validator = _SegmentValidator(si, self, counter)
        si.setMotionValidator(validator)
        planner = getattr(og, cfg.planner)(si)
        if hasattr(planner, "setRange"):
            planner.setRange(cfg.planner_range_rad)
        ss.setPlanner(planner)
        start, goal = space.allocState(), space.allocState()
        for k in range(self.n_dof):
            start[k], goal[k] = float(qa[k]), float(qb[k])
        ss.setStartAndGoalStates(start, goal)
        deadline = time.perf_counter() + cfg.planning_time_s
        budget = cfg.max_collision_checks
        status = ss.solve(ob.PlannerTerminationCondition(
            lambda: counter.count >= budget or time.perf_counter() >= deadline))
        exact = status == ob.PlannerStatus.EXACT_SOLUTION
        timed_out = status == ob.PlannerStatus.TIMEOUT or counter.count >= budget
        if exact and cfg.simplify:
            simplify_budget = counter.count + cfg.max_simplify_checks
            simplify_deadline = time.perf_counter() + cfg.simplify_time_s
            ss.simplifySolution(ob.PlannerTerminationCondition(
                lambda: counter.count >= simplify_budget or time.perf_counter() >= simplify_deadline))
        waypoints = None
        if exact:
            path = ss.getSolutionPath()
            waypoints = np.array([[path.getState(i)[k] for k in range(self.n_dof)]
                                  for i in range(path.getStateCount())])
        del ss, si, validator, planner, start, goal, space
        if not exact:
            return None, "timeout" if timed_out else "no_path"
        waypoints[0], waypoints[-1] = qa, qb
        if not self.path_collision_free(waypoints, held):
            return None, "no_path"
        return waypoints, ""

    # ------------------------------------------------------------------ time parameterization
    def _ruckig_segment(self, qa: np.ndarray, qb: np.ndarray) -> ruckig.Trajectory:
        inp = self._ruckig_input
        inp.current_position = qa.tolist()
        inp.target_position = qb.tolist()
        result = self._ruckig.calculate(inp, self._ruckig_traj)
        if result not in (ruckig.Result.Working, ruckig.Result.Finished):
            raise RuntimeError(f"ruckig failed on a rest-to-rest segment: {result}")
        return self._ruckig_traj

    def _sample_times(self, duration_s: float) -> np.ndarray:
        dt = 1.0 / self.config.sample_rate_hz
        times = np.arange(0.0, duration_s, dt)
        if duration_s - times[-1] < 1e-6 and len(times) > 1:
            times = times[:-1]
        return np.append(times, duration_s)

    def _straight_trajectory(self, qa: np.ndarray, qb: np.ndarray,
                             build: bool | None = None) -> tuple[Trajectory | None, float]:
        """Rest-to-rest, phase-synchronized ruckig profile along the straight segment."""
        build = self.config.build_trajectories if build is None else build
        if np.array_equal(qa, qb):
            traj = Trajectory(list(self.cell.all_joint_names), np.zeros(1), qa[None].copy(),
                              np.zeros((1, self.n_dof)))
            return (traj if build else None), 0.0
        rt = self._ruckig_segment(qa, qb)
        duration = float(rt.duration)
        if not build:
            return None, duration
        times = self._sample_times(duration)
        pos = np.empty((len(times), self.n_dof))
        vel = np.empty((len(times), self.n_dof))
        for i, t in enumerate(times):
            p, v, _ = rt.at_time(float(t))
            pos[i], vel[i] = p, v
        pos[0], pos[-1] = qa, qb
        vel[0] = vel[-1] = 0.0
        return Trajectory(list(self.cell.all_joint_names), times, pos, vel), duration

    def _path_trajectory(self, waypoints: np.ndarray, held) -> tuple[Trajectory | None, float]:
        """toppra along a spline through the waypoints; rest-to-rest segments if that collides."""
        if len(waypoints) == 2:
            return self._straight_trajectory(waypoints[0], waypoints[1])
        traj = self._toppra_trajectory(waypoints)
        if traj is not None and self.path_collision_free(traj.positions, held):
            return (traj if self.config.build_trajectories else None), traj.duration_s
        traj = self._segments_trajectory(waypoints)
        return (traj if self.config.build_trajectories else None), traj.duration_s

    def _toppra_trajectory(self, waypoints: np.ndarray) -> Trajectory | None:
        seg = np.linalg.norm(np.diff(waypoints, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-9])
        waypoints, seg = waypoints[keep], seg[seg > 1e-9]
        if len(waypoints) < 2:
            return None
        ss = np.concatenate([[0.0], np.cumsum(seg)])
        ss /= ss[-1]
        path = toppra.SplineInterpolator(ss, waypoints, bc_type="clamped")
        vlim = _TOPPRA_LIMIT_MARGIN * self._vmax
        alim = _TOPPRA_LIMIT_MARGIN * self._amax
        constraints = [toppra.constraint.JointVelocityConstraint(np.stack([-vlim, vlim], axis=1)),
                       toppra.constraint.JointAccelerationConstraint(np.stack([-alim, alim], axis=1))]
        gridpoints = np.linspace(0.0, 1.0, max(101, 20 * len(waypoints)))
        algo = toppra.algorithm.TOPPRA(constraints, path, gridpoints=gridpoints,
                                       parametrizer="ParametrizeConstAccel")
        jt = algo.compute_trajectory(0.0, 0.0)
        if jt is None:
            return None
        duration = float(jt.path_interval[1])
        times = self._sample_times(duration)
        pos = np.asarray(jt(times))
        vel = np.asarray(jt(times, 1))
        if np.max(np.abs(vel[[0, -1]])) > _END_VELOCITY_TOL:
            return None
        pos[0], pos[-1] = waypoints[0], waypoints[-1]
        vel[0] = vel[-1] = 0.0
        return Trajectory(list(self.cell.all_joint_names), times, pos, vel)

    def _segments_trajectory(self, waypoints: np.ndarray) -> Trajectory:
        """Rest-to-rest ruckig segments through every waypoint: exactly the checked polyline."""
        times, pos, vel = [np.zeros(1)], [waypoints[:1]], [np.zeros((1, self.n_dof))]
        t_offset = 0.0
        for qa, qb in zip(waypoints[:-1], waypoints[1:]):
            if np.array_equal(qa, qb):
                continue
            seg, duration = self._straight_trajectory(qa, qb, build=True)
            times.append(seg.times_s[1:] + t_offset)
            pos.append(seg.positions[1:])
            vel.append(seg.velocities[1:])
            t_offset += duration
        return Trajectory(list(self.cell.all_joint_names), np.concatenate(times),
                          np.concatenate(pos), np.concatenate(vel))

    # ------------------------------------------------------------------ joint actions
    def _targets(self, q: np.ndarray, tasks: tuple[int, int], holding: bool) -> np.ndarray:
        n = self.cell.n_joints
        goal = q.copy()
        for arm, task in ((LEFT, tasks[0]), (RIGHT, tasks[1])):
            if task != IDLE:
                goal[arm * n:(arm + 1) * n] = self._task_q(arm, task, holding)[0]
        return goal

    def joint_action_targets(self, q: np.ndarray, left_task: int,
                             right_task: int) -> tuple[np.ndarray, np.ndarray]:
        """(pre-grasp [12], pre-place [12]) goals of a joint action whose tasks are reachable.

        An idle arm keeps its configuration in q.
        """
        tasks = (int(left_task), int(right_task))
        for arm, task in zip((LEFT, RIGHT), tasks):
            if task != IDLE and not self.reachable(arm, task):
                raise ValueError(f"arm {arm} cannot reach task {task}")
        q_grasp = self._targets(np.asarray(q, dtype=float), tasks, False)
        return q_grasp, self._targets(q_grasp, tasks, True)

    def plan_joint_action(self, q: np.ndarray, left_task: int, right_task: int) -> JointActionPlan:
        """Transit to both pre-grasps, then transfer to both pre-places holding the boxes.

        Cheap checks come first (same task, safety rule, reachability); an idle arm's goal is
        its current configuration in both motions.
        """
        q = np.asarray(q, dtype=float)
        self._check_q(q, "q")
        tasks = (int(left_task), int(right_task))
        for t in tasks:
            if t != IDLE and not 0 <= t < self.n:
                raise ValueError(f"task index {t} out of range: expected IDLE (-1) or 0..{self.n - 1}")
        early = self._early_reason(tasks)
        if early:
            failed = MotionResult(False, early, math.nan, None, False, 0.0)
            return JointActionPlan(tasks[0], tasks[1], failed, None, False, early, math.nan, q.copy())
        q_grasp, q_place = self.joint_action_targets(q, *tasks)
        transit = self.plan_motion(q, q_grasp)
        if not transit.feasible:
            return JointActionPlan(tasks[0], tasks[1], transit, None, False, transit.reason,
                                   math.nan, q.copy())
        held = tuple(None if t == IDLE else self.scenario.tasks[t].size_m for t in tasks)
        transfer = self.plan_motion(q_grasp, q_place, held)
        if not transfer.feasible:
            return JointActionPlan(tasks[0], tasks[1], transit, transfer, False, transfer.reason,
                                   math.nan, q.copy())
        return JointActionPlan(tasks[0], tasks[1], transit, transfer, True, "",
                               transit.duration_s + transfer.duration_s, q_place)

    def _early_reason(self, tasks: tuple[int, int]) -> str:
        if tasks[0] != IDLE and tasks[0] == tasks[1]:
            return "same_task"
        if not self.safety_ok(*tasks):
            return "safety_rule"
        for arm, task in ((LEFT, tasks[0]), (RIGHT, tasks[1])):
            if task != IDLE:
                reason = self.unreachable_reason(arm, task)
                if reason:
                    return "ik_failed" if reason == "goal_in_collision" else reason
        return ""

    def plan_return_home(self, q: np.ndarray) -> MotionResult:
        """Both arms from q [12] back to their home configurations, holding nothing."""
        return self.plan_motion(q, self._home)
