"""Cost models: the cooperative costs every scheduling method plans on.

A cost model answers, for one scenario, "how long does the joint action (i, j) take from the arms'
current locations, and is it feasible?" as (n+1) x (n+1) matrices (row = left arm's choice, column =
right arm's choice, index n = idle). Locations follow docs/core_api.md: -1 = home, else the index of
the last task the arm placed.

Two models live here:

- `EuclideanCostModel`: durations from the distance each arm travels at nominal speeds (joint space
  or Cartesian), the slower arm setting the pace of the synchronized motion. It ignores that the
  arms slow or block each other: the paper's ablation baseline, and a cheap model for tests.
- `OracleCostModel`: the motion-planning oracle itself (`dual_arm_sim.motion.MotionOracle`), every
  cell planned once and cached. Ground truth, expensive: for scoring and small instances.

`PredictedCostModel` (the learned one) lives in `learning/predictor/inference.py` and follows the same
`CostModel` protocol. Hard rules (same task twice, done tasks, safety rule, unreachable tasks, both
idle) are not the models' business: `dual_arm_sim.rules` defines them and the state's `mask`
applies them on top (`problem.cost_matrix`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from dual_arm_scheduler.core.state import loc_index, loc_indices
from dual_arm_sim import rules
from dual_arm_sim.rules import HOME


@runtime_checkable
class CostModel(Protocol):
    """Cooperative costs of one scenario. Index n of each matrix axis = idle."""

    n: int

    def transit(self, loc_left: int, loc_right: int) -> tuple[np.ndarray, np.ndarray]:
        """(duration_s [n+1, n+1], feasible [n+1, n+1]) from the two locations to the pre-grasp
        configurations of (row task, column task)."""
        ...

    def transfer(self, loc_left: int, loc_right: int) -> tuple[np.ndarray, np.ndarray]:
        """(duration_s [n+1, n+1], feasible [n+1, n+1]) pre-grasp -> pre-place, boxes held."""
        ...

    def return_home(self, loc_left: int, loc_right: int) -> tuple[float, bool]:
        """(duration_s, feasible) of the final motion of both arms back to their home poses."""
        ...

    def step_costs_batch(
        self, loc_left: np.ndarray, loc_right: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Vectorized over B states: [B] locations -> (transit_s, transit_ok, transfer_s,
        transfer_ok), each [B, n+1, n+1]."""
        ...


def check_location(n: int, loc: int, what: str) -> int:
    """Return `loc` as int, or raise naming the bad location (valid: -1 = home, 0..n-1)."""
    loc_i = int(loc)
    if loc_i < HOME or loc_i >= n:
        raise ValueError(f"{what} location {loc} is out of range: expected -1 (home) or 0..{n - 1}")
    return loc_i


def trapezoid_duration_s(distance: np.ndarray, max_speed: np.ndarray, max_accel: np.ndarray) -> np.ndarray:
    """Minimum rest-to-rest time over `distance` under speed and acceleration bounds.

    The time-optimal profile of one axis: a triangle when the distance is too short to reach
    `max_speed` (t = 2 sqrt(d / a)), else a trapezoid (t = d / v + v / a). Element-wise, broadcasting.
    """
    d = np.abs(np.asarray(distance, dtype=float))
    v = np.asarray(max_speed, dtype=float)
    a = np.asarray(max_accel, dtype=float)
    short = d < v * v / a
    return np.where(short, 2.0 * np.sqrt(d / a), d / v + v / a)


@dataclass(frozen=True)
class EuclideanConfig:
    """Nominal speeds of the Euclidean model.

    metric: 'joint' -- points are joint configurations [6] per arm and each joint moves at its own
        limits (`max_speed`/`max_accel` per joint, [6] or scalar); an arm's move takes as long as its
        slowest joint. 'cartesian' -- points are fingertip positions [3] and the arm moves along the
        straight line at `max_speed` m/s, `max_accel` m/s^2.
    speed_scale: fraction of the limits used (real trajectories rarely run at the limit).
    """

    metric: str = "joint"
    max_speed: float | tuple[float, ...] = 1.0
    max_accel: float | tuple[float, ...] = 2.0
    speed_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.metric not in ("joint", "cartesian"):
            raise ValueError(f"EuclideanConfig.metric must be 'joint' or 'cartesian', got {self.metric!r}")
        if not 0.0 < self.speed_scale <= 1.0:
            raise ValueError(f"EuclideanConfig.speed_scale must be in (0, 1], got {self.speed_scale}")


def assemble_step_costs(index_pairs, n: int, pair_costs) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The four [B, n+1, n+1] arrays of `CostModel.step_costs_batch` from per-pair answers.

    index_pairs: B (left, right) location indices (n = home); pair_costs(a, c) gives that pair's
    (transit_s, transit_ok, transfer_s, transfer_ok), or None for a pair the arms cannot be in,
    which keeps durations 0 and all-False masks. Shared by the table-backed models so that their
    batched answers are assembled one way."""
    index_pairs = list(index_pairs)
    b, n1 = len(index_pairs), n + 1
    transit_s = np.zeros((b, n1, n1), np.float32)
    transit_ok = np.zeros((b, n1, n1), bool)
    transfer_s = np.zeros((b, n1, n1), np.float32)
    transfer_ok = np.zeros((b, n1, n1), bool)
    for k, (a, c) in enumerate(index_pairs):
        costs = pair_costs(a, c)
        if costs is not None:
            transit_s[k], transit_ok[k], transfer_s[k], transfer_ok[k] = costs
    return transit_s, transit_ok, transfer_s, transfer_ok


class BatchedCostViews:
    """`transit` / `transfer` of one state as views of `step_costs_batch` (for models whose batched
    call is the primary one: one code path, so single-state and batched answers cannot differ)."""

    def transit(self, loc_left: int, loc_right: int) -> tuple[np.ndarray, np.ndarray]:
        """See `CostModel.transit`."""
        t_s, t_ok, _, _ = self.step_costs_batch(np.array([loc_left]), np.array([loc_right]))
        return t_s[0], t_ok[0]

    def transfer(self, loc_left: int, loc_right: int) -> tuple[np.ndarray, np.ndarray]:
        """See `CostModel.transfer`."""
        _, _, f_s, f_ok = self.step_costs_batch(np.array([loc_left]), np.array([loc_right]))
        return f_s[0], f_ok[0]


class EuclideanCostModel(BatchedCostViews):
    """Durations from the distance each arm travels at nominal speeds; no arm-arm interaction.

    Each arm a has a home point, a pre-grasp point and a pre-place point per task (joint
    configurations or fingertip positions, see `EuclideanConfig.metric`). A synchronized motion of
    both arms lasts as long as the slower arm's move; an idle arm does not move. A cell is feasible
    when the arm(s) taking a task can reach it (`reachable`); everything else is left to the hard
    rules (`dual_arm_sim.rules`).
    """

    def __init__(
        self,
        home_points: np.ndarray,
        pregrasp_points: np.ndarray,
        preplace_points: np.ndarray,
        reachable: np.ndarray | None = None,
        config: EuclideanConfig = EuclideanConfig(),
    ) -> None:
        """home_points [2, D], pregrasp_points / preplace_points [2, n, D], reachable bool [2, n]
        (default: all reachable; unreachable tasks may hold any finite point)."""
        home = np.asarray(home_points, dtype=float)
        pre_g = np.asarray(pregrasp_points, dtype=float)
        pre_p = np.asarray(preplace_points, dtype=float)
        if home.ndim != 2 or home.shape[0] != 2:
            raise ValueError(f"home_points must be [2, D], got shape {home.shape}")
        if pre_g.shape != pre_p.shape or pre_g.ndim != 3 or pre_g.shape[0] != 2 or pre_g.shape[2] != home.shape[1]:
            raise ValueError(
                f"pregrasp_points and preplace_points must both be [2, n, {home.shape[1]}], "
                f"got {pre_g.shape} and {pre_p.shape}"
            )
        self.n = int(pre_g.shape[1])
        self.config = config
        reach = np.ones((2, self.n), bool) if reachable is None else np.asarray(reachable, bool)
        if reach.shape != (2, self.n):
            raise ValueError(f"reachable must be [2, {self.n}], got shape {reach.shape}")
        self.reachable = reach
        # Location points per arm: index k < n = pre-place of task k, index n = home.  [2, n+1, D]
        self._loc_points = np.concatenate([pre_p, home[:, None, :]], axis=1)
        self._pregrasp = pre_g
        speed = np.asarray(config.max_speed, float) * config.speed_scale
        accel = np.asarray(config.max_accel, float) * config.speed_scale
        self._speed, self._accel = speed, accel
        # Transfer durations per arm and task (pre-grasp -> pre-place): [2, n]
        self._transfer_arm = self._move_duration_s(pre_p - pre_g)
        # Transit durations per arm, location and task: [2, n+1, n]
        self._transit_arm = self._move_duration_s(pre_g[:, None, :, :] - self._loc_points[:, :, None, :])
        self._home_arm = self._move_duration_s(home[:, None, :] - self._loc_points)  # [2, n+1]

    # -- construction from the cell ------------------------------------------------------------
    @classmethod
    def from_oracle(cls, oracle, cell, config: EuclideanConfig | None = None) -> "EuclideanCostModel":
        """Build from a `MotionOracle`'s cached IK: joint-space points with the URDF limits, or
        fingertip positions (FK of the same configurations) when `config.metric == 'cartesian'`."""
        n = len(oracle.scenario.tasks)
        nj = cell.n_joints
        if config is None:
            config = EuclideanConfig(
                metric="joint",
                max_speed=tuple(np.asarray(cell.velocity_limits)[:nj].tolist()),
                max_accel=tuple(np.asarray(cell.acceleration_limits)[:nj].tolist()),
            )
        reachable = np.array([[oracle.reachable(a, t) for t in range(n)] for a in (0, 1)], bool)
        home_q = np.stack([np.asarray(cell.home(a), float) for a in (0, 1)])
        pre_g = np.zeros((2, n, nj))
        pre_p = np.zeros((2, n, nj))
        for a in (0, 1):
            for t in range(n):
                if reachable[a, t]:
                    pre_g[a, t] = oracle.pregrasp_q(a, t)
                    pre_p[a, t] = oracle.preplace_q(a, t)
                else:  # any finite point: the cell is masked infeasible anyway
                    pre_g[a, t] = home_q[a]
                    pre_p[a, t] = home_q[a]
        if config.metric == "cartesian":
            def fk_pos(a: int, q: np.ndarray) -> np.ndarray:
                return np.asarray(cell.fk(a, q)[0], float)
            home_pts = np.stack([fk_pos(a, home_q[a]) for a in (0, 1)])
            pre_g = np.stack([[fk_pos(a, pre_g[a, t]) for t in range(n)] for a in (0, 1)]).reshape(2, n, 3)
            pre_p = np.stack([[fk_pos(a, pre_p[a, t]) for t in range(n)] for a in (0, 1)]).reshape(2, n, 3)
            return cls(home_pts, pre_g, pre_p, reachable, config)
        return cls(home_q, pre_g, pre_p, reachable, config)

    @classmethod
    def from_instance(cls, instance, approach_height_m: float = 0.05,
                      config: EuclideanConfig | None = None) -> "EuclideanCostModel":
        """Cartesian model of a `problem.RearrangementInstance`: fingertip points from its
        end-effector table (pre-place, home) and `approach_height_m` above each box's top (pre-grasp)."""
        n = instance.n
        pre_g = instance.pick[:, :3].copy()
        pre_g[:, 2] += instance.size_m[:, 2] / 2 + approach_height_m
        pre_g = np.stack([pre_g, pre_g])
        pre_p = np.asarray(instance.ee_pos[:, :n], float)
        home = np.asarray(instance.ee_pos[:, n], float)
        cfg = config or EuclideanConfig(metric="cartesian", max_speed=0.5, max_accel=1.0)
        return cls(home, pre_g, pre_p, instance.reachable, cfg)

    # -- CostModel protocol ----------------------------------------------------------------------
    def _move_duration_s(self, delta: np.ndarray) -> np.ndarray:
        """Duration of one arm's move for displacement(s) `delta` [..., D] -> [...]."""
        if self.config.metric == "cartesian":
            return trapezoid_duration_s(np.linalg.norm(delta, axis=-1), self._speed, self._accel)
        return trapezoid_duration_s(delta, self._speed, self._accel).max(axis=-1)

    def _loc_index(self, loc: np.ndarray) -> np.ndarray:
        loc = np.asarray(loc, dtype=np.int64)
        if loc.size and (loc.min() < HOME or loc.max() >= self.n):
            raise ValueError(f"locations must be -1 (home) or 0..{self.n - 1}, got {loc.tolist()}")
        return loc_indices(loc, self.n)

    def step_costs_batch(self, loc_left, loc_right):
        """See `CostModel.step_costs_batch`."""
        il, ir = self._loc_index(loc_left), self._loc_index(loc_right)
        b = il.shape[0]
        zeros = np.zeros((b, 1))
        left = np.concatenate([self._transit_arm[0][il], zeros], axis=1)   # [B, n+1]
        right = np.concatenate([self._transit_arm[1][ir], zeros], axis=1)  # [B, n+1]
        transit_s = np.maximum(left[:, :, None], right[:, None, :])        # [B, n+1, n+1]
        tl = np.append(self._transfer_arm[0], 0.0)
        tr = np.append(self._transfer_arm[1], 0.0)
        transfer_s = np.broadcast_to(np.maximum(tl[:, None], tr[None, :]), transit_s.shape).copy()
        ok_l = np.append(self.reachable[0], True)
        ok_r = np.append(self.reachable[1], True)
        ok = np.broadcast_to(ok_l[:, None] & ok_r[None, :], transit_s.shape).copy()
        return transit_s, ok, transfer_s, ok.copy()

    def return_home(self, loc_left: int, loc_right: int) -> tuple[float, bool]:
        """See `CostModel.return_home`."""
        il, ir = self._loc_index(np.array([loc_left, loc_right]))
        return float(max(self._home_arm[0, il], self._home_arm[1, ir])), True


class OracleCostModel:
    """The motion-planning oracle as a cost model: every cell planned once, then cached.

    Transit cells are keyed by (loc_left, loc_right, task_left, task_right), transfer cells by
    (task_left, task_right) plus the idle arm's location (an idle arm stays where it is, so only the
    idle row/column depend on the state). Cells that break a static hard rule
    (`dual_arm_sim.rules.static_mask` at the oracle's safety distance) are reported infeasible
    without planning: the hard rules mask them anyway, and planning them would waste most of the
    oracle's time.
    """

    def __init__(self, oracle, scenario=None) -> None:
        """`oracle`: a `dual_arm_sim.motion.MotionOracle` (its scenario is used unless given)."""
        self.oracle = oracle
        self.scenario = scenario if scenario is not None else oracle.scenario
        self.n = len(self.scenario.tasks)
        self._sizes = [tuple(t.size_m) for t in self.scenario.tasks]
        self._reach = np.array([[oracle.reachable(a, t) for t in range(self.n)] for a in (0, 1)], bool)
        tasks = self.scenario.tasks
        self._static = rules.static_mask(
            np.array([[t.pick.x, t.pick.y] for t in tasks], float).reshape(-1, 2),
            np.array([[t.place.x, t.place.y] for t in tasks], float).reshape(-1, 2),
            self._reach, oracle.safety_distance_m)
        # (duration_s, feasible, MotionResult | None) per cell
        self._transit_cache: dict[tuple[int, int, int, int], tuple[float, bool, object]] = {}
        self._transfer_cache: dict[tuple[int, int, int, int], tuple[float, bool, object]] = {}
        self._home_cache: dict[tuple[int, int], object] = {}  # MotionResult
        self.planner_calls = 0

    @property
    def reachable(self) -> np.ndarray:
        """bool [2, n]: the oracle's IK reachability of each task by each arm."""
        return self._reach

    def _arm_q(self, arm: int, task: int, loc: int, which: str) -> np.ndarray:
        """Goal configuration of one arm: its location's configuration when idle."""
        if task == self.n:  # idle
            return np.asarray(self.oracle.location_q(arm, loc), float)
        q = self.oracle.pregrasp_q(arm, task) if which == "pregrasp" else self.oracle.preplace_q(arm, task)
        return np.asarray(q, float)

    def _hard_ok(self, i: int, j: int) -> bool:
        return bool(self._static[i, j])

    def _plan(self, q_start: np.ndarray, q_goal: np.ndarray, held) -> tuple[float, bool, object]:
        self.planner_calls += 1
        res = self.oracle.plan_motion(q_start, q_goal, held=held)
        return (float(res.duration_s), True, res) if res.feasible else (float("nan"), False, res)

    def _transit_cell(self, ll: int, lr: int, i: int, j: int) -> tuple[float, bool, object]:
        key = (ll, lr, i, j)
        if key not in self._transit_cache:
            if not self._hard_ok(i, j):
                self._transit_cache[key] = (float("nan"), False, None)
            else:
                q0 = np.concatenate([self.oracle.location_q(0, ll), self.oracle.location_q(1, lr)])
                q1 = np.concatenate([self._arm_q(0, i, ll, "pregrasp"), self._arm_q(1, j, lr, "pregrasp")])
                self._transit_cache[key] = self._plan(q0, q1, (None, None))
        return self._transit_cache[key]

    def _transfer_cell(self, ll: int, lr: int, i: int, j: int) -> tuple[float, bool, object]:
        # Only an idle arm's location matters: key it, and drop the other arm's location.
        key = (ll if i == self.n else -2, lr if j == self.n else -2, i, j)
        if key not in self._transfer_cache:
            if not self._hard_ok(i, j):
                self._transfer_cache[key] = (float("nan"), False, None)
            else:
                q0 = np.concatenate([self._arm_q(0, i, ll, "pregrasp"), self._arm_q(1, j, lr, "pregrasp")])
                q1 = np.concatenate([self._arm_q(0, i, ll, "preplace"), self._arm_q(1, j, lr, "preplace")])
                held = (self._sizes[i] if i < self.n else None, self._sizes[j] if j < self.n else None)
                self._transfer_cache[key] = self._plan(q0, q1, held)
        return self._transfer_cache[key]

    def cell_motions(self, loc_left: int, loc_right: int, i: int, j: int) -> tuple[object, object]:
        """The oracle's (transit, transfer) `MotionResult`s behind cell (i, j) at these locations
        (cell indices, n = idle; None where a hard rule made planning pointless). Lets an executor
        reuse exactly the motions these costs came from, instead of re-planning them (OMPL is
        randomized, so a re-plan may differ)."""
        ll = check_location(self.n, loc_left, "left")
        lr = check_location(self.n, loc_right, "right")
        if not self._possible(ll, lr):
            return None, None
        transit = self._transit_cell(ll, lr, i, j)[2]
        if transit is None or not transit.feasible:
            return transit, None
        return transit, self._transfer_cell(ll, lr, i, j)[2]

    def _possible(self, ll: int, lr: int) -> bool:
        """Whether both arms can be at these locations (`rules.locations_possible`; exhaustive
        callers such as the exact search still ask about impossible ones)."""
        return rules.locations_possible(self._reach, loc_index(ll, self.n), loc_index(lr, self.n))

    def _matrix(self, cell_fn, loc_left: int, loc_right: int) -> tuple[np.ndarray, np.ndarray]:
        ll = check_location(self.n, loc_left, "left")
        lr = check_location(self.n, loc_right, "right")
        size = self.n + 1
        dur = np.full((size, size), np.nan)
        ok = np.zeros((size, size), bool)
        if not self._possible(ll, lr):
            return dur, ok
        for i in range(size):
            for j in range(size):
                dur[i, j], ok[i, j], _ = cell_fn(ll, lr, i, j)
        return dur, ok

    def transit(self, loc_left: int, loc_right: int) -> tuple[np.ndarray, np.ndarray]:
        """See `CostModel.transit`; plans each uncached cell with the oracle."""
        return self._matrix(self._transit_cell, loc_left, loc_right)

    def transfer(self, loc_left: int, loc_right: int) -> tuple[np.ndarray, np.ndarray]:
        """See `CostModel.transfer`; plans each uncached cell with the oracle."""
        return self._matrix(self._transfer_cell, loc_left, loc_right)

    def return_home(self, loc_left: int, loc_right: int) -> tuple[float, bool]:
        """See `CostModel.return_home`; one oracle call per location pair, cached."""
        key = (check_location(self.n, loc_left, "left"), check_location(self.n, loc_right, "right"))
        if not self._possible(*key):
            return float("nan"), False
        res = self.home_motion(*key)
        return (float(res.duration_s), True) if res.feasible else (float("nan"), False)

    def home_motion(self, loc_left: int, loc_right: int):
        """The oracle's cached return-home `MotionResult` from these (possible) locations."""
        key = (int(loc_left), int(loc_right))
        if key not in self._home_cache:
            q = np.concatenate([self.oracle.location_q(0, key[0]), self.oracle.location_q(1, key[1])])
            self.planner_calls += 1
            self._home_cache[key] = self.oracle.plan_return_home(q)
        return self._home_cache[key]

    def step_costs_batch(self, loc_left, loc_right):
        """See `CostModel.step_costs_batch` (a loop over states: the oracle is not vectorizable)."""
        loc_left = np.asarray(loc_left, np.int64)
        loc_right = np.asarray(loc_right, np.int64)
        out = [self.transit(a, b) + self.transfer(a, b) for a, b in zip(loc_left.tolist(), loc_right.tolist())]
        if not out:
            e = np.zeros((0, self.n + 1, self.n + 1))
            return e, e.astype(bool), e.copy(), e.astype(bool)
        return tuple(np.stack([o[k] for o in out]) for k in range(4))
