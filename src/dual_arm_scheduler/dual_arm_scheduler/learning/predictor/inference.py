"""Batched cost-matrix inference with the learned predictor: no motion planning at scheduling time.

Three layers, from the lowest:
- `CostPredictor`: a loaded checkpoint; raw motion rows in, (feasibility probability, duration_s) out.
- `TaskGeometry`: what inference needs of a scenario, computed once (IK of every task for both arms,
  box sizes, pick/place positions), so a cost query never runs IK.
- `PredictedCostModel`: the `costs.CostModel` protocol over one scenario, and `matrices(q, done)`,
  the state -> (transit, transfer, feasibility) call the cost_predictor node uses. Every cell of a
  matrix whose tasks both arms can reach is one row of one batched forward pass; the task x task block of the transfer matrix does
  not depend on the state (an arm carrying a box goes pre-grasp -> pre-place whatever came before),
  so it is predicted once per scenario and cached.

Matrix convention (docs/core_api.md): row = left arm's choice, column = right arm's choice, index
n = idle. A model built `from_oracle` decides the start and goal collisions of each motion the
network is unsure of with the cell's own check (`endpoints.py`) and leaves the rest to the network.
The feasibility of `matrices()` combines the feasibility of both motions with the hard rules
(`dual_arm_sim.rules.global_mask`); the `CostModel` methods return predicted feasibility AND
reachability only, since the state's mask applies the other hard rules on top.
"""

from __future__ import annotations

import copy
import hashlib
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from dual_arm_scheduler.core.costs import BatchedCostViews, assemble_step_costs
from dual_arm_scheduler.learning.predictor.endpoints import EndpointChecker, EndpointChecks
from dual_arm_scheduler.learning.predictor.features import TRANSFER, TRANSIT, MotionLayout, encode_motions
from dual_arm_scheduler.learning.predictor.model import CheckpointInfo, CostPredictorNet, load_checkpoint
from dual_arm_sim import rules
from dual_arm_sim.rules import HOME, SAFETY_DISTANCE_M

if TYPE_CHECKING:   # the table types import this module's neighbours; named in annotations only
    from dual_arm_scheduler.core.table_costs import ScenarioTables, TableCostModel
DEFAULT_CHUNK_ROWS = 16384


class InferenceInputError(ValueError):
    """A bad argument to the inference API; the message names what is wrong."""


PRECISIONS = ("auto", "float32", "bfloat16")


def native_bfloat16() -> bool:
    """Whether this CPU multiplies bfloat16 matrices natively (AVX512-BF16 / AMX through oneDNN);
    elsewhere bfloat16 is emulated and slower than float32. (torch offers the check only as a
    private op; a build without it counts as no.)"""
    check = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    return bool(torch.backends.mkldnn.is_available() and check is not None and check())


def available_precisions() -> tuple[str, ...]:
    """The precisions worth timing on this CPU: float32, and bfloat16 where it is native."""
    return ("float32", "bfloat16") if native_bfloat16() else ("float32",)


def resolve_precision(precision: str) -> str:
    """'auto' -> 'bfloat16' where the CPU has native bfloat16, else 'float32'."""
    if precision not in PRECISIONS:
        raise InferenceInputError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "auto":
        return "bfloat16" if native_bfloat16() else "float32"
    return precision


class CostPredictor:
    """A predictor checkpoint ready for batched CPU inference.

    `precision`: the dtype of the MLP's matrix products. Features, normalization and the
    duration formula stay float32; in bfloat16 the shipped model's held-out feasibility metrics are
    unchanged (durations within 0.01 points) while the MLP runs ~4x faster on a CPU with AMX
    (models/cost_predictor.md).
    """

    def __init__(
        self, net: CostPredictorNet, info: CheckpointInfo | None = None, threshold: float = 0.5,
        precision: str = "auto",
    ) -> None:
        if not 0.0 < threshold < 1.0:
            raise InferenceInputError(f"feasibility threshold must be in (0, 1), got {threshold}")
        self.net = net.eval()
        self.info = info or CheckpointInfo()
        self.layout: MotionLayout = net.layout
        self.threshold = threshold
        self.precision = resolve_precision(precision)
        self._mlp = copy.deepcopy(net.mlp).to(torch.bfloat16) if self.precision == "bfloat16" else None

    @classmethod
    def load(
        cls, path: str | Path, threads: int | None = None, threshold: float = 0.5, precision: str = "auto"
    ) -> "CostPredictor":
        """Load a checkpoint; `threads` sets torch's intra-op threads (None: leave as is)."""
        if threads is not None:
            if int(threads) <= 0:
                raise InferenceInputError(f"threads must be positive, got {threads}")
            torch.set_num_threads(int(threads))
        net, info = load_checkpoint(path)
        return cls(net, info, threshold, precision)

    @property
    def n_joints(self) -> int:
        return self.layout.n_joints

    def predict_rows(self, rows: np.ndarray, chunk_rows: int = DEFAULT_CHUNK_ROWS) -> tuple[np.ndarray, np.ndarray]:
        """(p_feasible [B], duration_s [B]) for raw rows [B, D] (float32), in chunks of `chunk_rows`."""
        rows = np.asarray(rows, dtype=np.float32)
        if rows.ndim != 2 or rows.shape[1] != self.layout.dim:
            raise InferenceInputError(f"motion rows must be [B, {self.layout.dim}], got shape {rows.shape}")
        if not np.all(np.isfinite(rows)):
            raise InferenceInputError("motion rows contain NaN or inf")
        probs = np.empty(rows.shape[0], np.float32)
        durations = np.empty(rows.shape[0], np.float32)
        for start in range(0, rows.shape[0], chunk_rows):
            sl = slice(start, start + chunk_rows)
            p, d = self.net.predict(torch.from_numpy(rows[sl]), self._mlp)
            probs[sl], durations[sl] = p.numpy(), d.numpy()
        return probs, durations


@dataclass(frozen=True)
class TaskGeometry:
    """Per-scenario kinematics for inference, computed once (IK is the expensive part)."""

    pregrasp_q: np.ndarray  # [2, n, J] radians; rows of unreachable tasks are ignored
    preplace_q: np.ndarray  # [2, n, J]
    reachable: np.ndarray  # bool [2, n]: both pre-grasp and pre-place have IK for that arm
    box_size_m: np.ndarray  # [n, 3]
    pick_xy: np.ndarray  # [n, 2] box centres in the table plane (safety rule)
    place_xy: np.ndarray  # [n, 2]
    home_q: np.ndarray  # [2, J]
    task_ids: np.ndarray  # int64 [n]

    @property
    def n(self) -> int:
        return int(self.reachable.shape[1])

    @property
    def n_joints(self) -> int:
        return int(self.home_q.shape[1])

    def __post_init__(self) -> None:
        reach = np.asarray(self.reachable)
        if reach.ndim != 2 or reach.shape[0] != 2 or reach.dtype != bool:
            raise InferenceInputError(f"reachable must be bool [2, n], got {reach.dtype} {reach.shape}")
        n = reach.shape[1]
        if n == 0:
            raise InferenceInputError("a scenario needs at least one task")
        home = np.asarray(self.home_q)
        if home.ndim != 2 or home.shape[0] != 2 or not np.all(np.isfinite(home)):
            raise InferenceInputError(f"home_q must be finite [2, J], got shape {home.shape}")
        j = home.shape[1]
        for name in ("pregrasp_q", "preplace_q"):
            q = np.asarray(getattr(self, name))
            if q.shape != (2, n, j):
                raise InferenceInputError(f"{name} must be [2, {n}, {j}], got shape {q.shape}")
            if not np.all(np.isfinite(q[reach])):
                raise InferenceInputError(f"{name} is not finite for a task marked reachable")
        for name, shape in (("box_size_m", (n, 3)), ("pick_xy", (n, 2)), ("place_xy", (n, 2))):
            a = np.asarray(getattr(self, name))
            if a.shape != shape or not np.all(np.isfinite(a)):
                raise InferenceInputError(f"{name} must be finite {list(shape)}, got shape {a.shape}")
        ids = np.asarray(self.task_ids)
        if ids.shape != (n,):
            raise InferenceInputError(f"task_ids must be [{n}], got shape {ids.shape}")
        if np.unique(ids).size != n:
            raise InferenceInputError(f"duplicate task ids {sorted(ids.tolist())}")

    @classmethod
    def from_oracle(cls, oracle, scenario=None) -> "TaskGeometry":
        """From a `dual_arm_sim.motion.MotionOracle` (whose IK is cached) and its scenario."""
        scenario = scenario if scenario is not None else oracle.scenario
        tasks = scenario.tasks
        n = len(tasks)
        home = np.stack([np.asarray(oracle.location_q(a, HOME), float) for a in (0, 1)])
        j = home.shape[1]
        pre_g = np.zeros((2, n, j))
        pre_p = np.zeros((2, n, j))
        reach = np.zeros((2, n), bool)
        for a in (0, 1):
            for t in range(n):
                g, p = oracle.pregrasp_q(a, t), oracle.preplace_q(a, t)
                if g is not None and p is not None:
                    reach[a, t] = True
                    pre_g[a, t], pre_p[a, t] = g, p
                else:
                    pre_g[a, t] = pre_p[a, t] = home[a]
        return cls(
            pregrasp_q=pre_g,
            preplace_q=pre_p,
            reachable=reach,
            box_size_m=np.array([t.size_m for t in tasks], float).reshape(n, 3),
            pick_xy=np.array([[t.pick.x, t.pick.y] for t in tasks], float).reshape(n, 2),
            place_xy=np.array([[t.place.x, t.place.y] for t in tasks], float).reshape(n, 2),
            home_q=home,
            task_ids=np.array([t.id for t in tasks], np.int64),
        )


@dataclass(frozen=True)
class CostMatrices:
    """The cooperative cost matrix of one state (all [n+1, n+1], row = left, column = right)."""

    transit_s: np.ndarray  # float32; 0 where a task is unreachable (read the masks, not the value)
    transfer_s: np.ndarray
    transit_ok: np.ndarray  # learned feasibility of the transit motion (and reachability)
    transfer_ok: np.ndarray
    hard_ok: np.ndarray  # the hard rules alone (dual_arm_sim.rules.global_mask)
    feasible: np.ndarray  # transit_ok & transfer_ok & hard_ok
    task_ids: np.ndarray  # int64 [n+1], -1 for idle


def _check_done(done, n: int) -> np.ndarray:
    arr = np.asarray(done)
    if arr.shape != (n,):
        raise InferenceInputError(f"done must have one flag per task ({n}), got shape {arr.shape}")
    if arr.dtype != bool:
        if not np.all(np.isin(arr, (0, 1))):
            raise InferenceInputError("done flags must be booleans (or 0/1)")
        arr = arr.astype(bool)
    return arr


class PredictedCostModel(BatchedCostViews):
    """Learned cooperative costs of one scenario (the `costs.CostModel` protocol, and more)."""

    def __init__(
        self,
        predictor: CostPredictor,
        geometry: TaskGeometry,
        safety_distance_m: float = SAFETY_DISTANCE_M,
        endpoints: EndpointChecker | None = None,
    ) -> None:
        if geometry.n_joints != predictor.n_joints:
            raise InferenceInputError(
                f"the scenario's arms have {geometry.n_joints} joints, the predictor expects {predictor.n_joints}"
            )
        if not np.isfinite(safety_distance_m) or safety_distance_m < 0:
            raise InferenceInputError(f"safety_distance_m must be finite and >= 0, got {safety_distance_m}")
        self.predictor = predictor
        self.geometry = geometry
        self.endpoints = endpoints
        self.safety_distance_m = float(safety_distance_m)
        self.n = geometry.n
        self._static = rules.static_mask(geometry.pick_xy, geometry.place_xy, geometry.reachable,
                                         self.safety_distance_m)
        j = geometry.n_joints
        # Location configurations per arm: index k < n = pre-place of task k, index n = home. [2, n+1, J]
        self._loc_q = np.concatenate([geometry.preplace_q, geometry.home_q[:, None, :]], axis=1)
        self._reach_ext = np.concatenate([geometry.reachable, np.ones((2, 1), bool)], axis=1)  # [2, n+1], home last
        self._j = j
        self._transfer_block: tuple[np.ndarray, np.ndarray] | None = None  # (dur [n, n], p [n, n])
        self._transit_cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._idle_transfer_cache: dict[tuple[int, bytes], tuple[np.ndarray, np.ndarray]] = {}
        self._home_cache: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    @classmethod
    def from_oracle(cls, predictor: CostPredictor, oracle, scenario=None, safety_distance_m: float | None = None,
                    checks: EndpointChecks = EndpointChecks()):
        """Build from a `MotionOracle` (IK cached there) with its safety distance unless given;
        `checks`: the exact start/goal collision checks on the oracle's cell (`endpoints.py`)."""
        if safety_distance_m is None:  # the oracle's resolved value (its config's, else the cell's)
            safety_distance_m = float(oracle.safety_distance_m)
        return cls(predictor, TaskGeometry.from_oracle(oracle, scenario), safety_distance_m,
                   checks.checker(oracle.cell, predictor.layout))

    # --- row building (vectorized over cells) ---------------------------------------------------
    def _transit_rows(self, q_left: np.ndarray, q_right: np.ndarray) -> np.ndarray:
        """Rows [B*(n+1)^2, D] of the transit motions from B start pairs ([B, J] each)."""
        n1, b = self.n + 1, q_left.shape[0]
        ii, jj = (a.ravel() for a in np.meshgrid(np.arange(n1), np.arange(n1), indexing="ij"))
        return self._transit_cell_rows(np.repeat(q_left, n1 * n1, axis=0), np.repeat(q_right, n1 * n1, axis=0),
                                       np.tile(ii, b), np.tile(jj, b))

    def _transit_cell_rows(self, q_left: np.ndarray, q_right: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """Rows [M, D] of single transits: from (q_left, q_right) [M, J] to the pre-grasps of cells
        (i, j) [M]; an idle arm (cell n) stays where it is."""
        g, n = self.geometry, self.n
        goal_l = np.where((i == n)[:, None], q_left, g.pregrasp_q[0][np.minimum(i, n - 1)])
        goal_r = np.where((j == n)[:, None], q_right, g.pregrasp_q[1][np.minimum(j, n - 1)])
        m = i.shape[0]
        return encode_motions(self.predictor.layout, np.concatenate([q_left, q_right], axis=1),
                              np.concatenate([goal_l, goal_r], axis=1), np.zeros((m, 2), bool),
                              np.zeros((m, 2, 3)), np.full(m, TRANSIT))

    def _transfer_rows(self, left: np.ndarray, right: np.ndarray, q_idle: np.ndarray | None, idle_arm: int | None):
        """Rows of transfers for task pairs (left[k], right[k]); an idle side (index n) stays at q_idle."""
        g = self.geometry
        m = left.shape[0]
        starts, goals, held, boxes = [], [], [], []
        for arm, tasks in ((0, left), (1, right)):
            is_idle = tasks == self.n
            t = np.where(is_idle, 0, tasks)
            start = g.pregrasp_q[arm][t].copy()
            goal = g.preplace_q[arm][t].copy()
            if is_idle.any():
                if q_idle is None or idle_arm != arm:
                    raise AssertionError("idle transfer rows need the idle arm's configuration")
                start[is_idle] = q_idle
                goal[is_idle] = q_idle
            starts.append(start)
            goals.append(goal)
            held.append(~is_idle)
            boxes.append(np.where(is_idle[:, None], 0.0, g.box_size_m[t]))
        return encode_motions(
            self.predictor.layout,
            np.concatenate(starts, axis=1),
            np.concatenate(goals, axis=1),
            np.stack(held, axis=1),
            np.stack(boxes, axis=1),
            np.full(m, TRANSFER),
        )

    def _predict(self, rows: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_feasible, duration_s) of the rows where `keep`, zeros elsewhere.

        `keep` is False for cells with a task the arm cannot reach: `_finish` discards those
        cells anyway, and on a typical table they are about half of a matrix (each arm reaches
        60-75% of the tasks), so leaving them out roughly halves the network's work."""
        keep = np.asarray(keep, bool).ravel()
        prob = np.zeros(rows.shape[0], np.float32)
        dur = np.zeros(rows.shape[0], np.float32)
        if keep.any():
            prob[keep], dur[keep] = self.predictor.predict_rows(rows[keep])
            if self.endpoints is not None:   # the decision itself, as 1 / 0 (`endpoints.py`)
                prob[keep] = self.endpoints.feasible(rows[keep], prob[keep])
        return prob, dur

    # --- cached pieces ------------------------------------------------------------------------------
    def _transfer_tasks(self) -> tuple[np.ndarray, np.ndarray]:
        """(duration_s [n, n], p_feasible [n, n]) of task x task transfers, predicted once."""
        if self._transfer_block is None:
            ii, jj = np.meshgrid(np.arange(self.n), np.arange(self.n), indexing="ij")
            rows = self._transfer_rows(ii.ravel(), jj.ravel(), None, None)
            reach = self.geometry.reachable[0][:, None] & self.geometry.reachable[1][None, :]
            p, d = self._predict(rows, reach)
            self._transfer_block = (d.reshape(self.n, self.n), p.reshape(self.n, self.n))
        return self._transfer_block

    def _idle_transfer_rows(self, idle_arm: int, q_idle: np.ndarray) -> np.ndarray:
        """Rows [n, D] of the other arm's transfers while `idle_arm` rests at q_idle."""
        tasks = np.arange(self.n)
        idle = np.full(self.n, self.n)
        left, right = (idle, tasks) if idle_arm == 0 else (tasks, idle)
        return self._transfer_rows(left, right, q_idle, idle_arm)

    def _idle_transfer(self, idle_arm: int, q_idle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(duration_s [n], p [n]) of the other arm's transfers while `idle_arm` rests at q_idle."""
        key = (idle_arm, np.ascontiguousarray(q_idle, np.float64).tobytes())
        if key not in self._idle_transfer_cache:
            p, d = self._predict(self._idle_transfer_rows(idle_arm, q_idle), self.geometry.reachable[1 - idle_arm])
            self._idle_transfer_cache[key] = (d, p)
        return self._idle_transfer_cache[key]

    def _transfer_matrix(
        self, q_left: np.ndarray, q_right: np.ndarray, idle_pred: tuple | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(duration_s, p_feasible) [n+1, n+1] of the transfer from the given arm configurations.

        `idle_pred`: ((dur, p) left idle, (dur, p) right idle) when already predicted by the caller.
        """
        n = self.n
        dur = np.zeros((n + 1, n + 1), np.float32)
        prob = np.zeros((n + 1, n + 1), np.float32)
        dur[:n, :n], prob[:n, :n] = self._transfer_tasks()
        left_idle, right_idle = idle_pred or (self._idle_transfer(0, q_left), self._idle_transfer(1, q_right))
        dur[n, :n], prob[n, :n] = left_idle
        dur[:n, n], prob[:n, n] = right_idle
        # both idle: nothing moves, nothing to predict (a hard rule forbids it anyway)
        prob[n, n] = 1.0
        return dur, prob

    def _reach_mask(self) -> np.ndarray:
        return self._reach_ext[0][:, None] & self._reach_ext[1][None, :]

    def _finish(self, dur: np.ndarray, prob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        reach = self._reach_mask()
        ok = (prob >= self.predictor.threshold) & reach
        return np.where(reach, dur, 0.0).astype(np.float32), ok

    # --- the state API (node) ---------------------------------------------------------------------
    def matrices(self, q_current: np.ndarray, done: np.ndarray) -> CostMatrices:
        """Transit, transfer and feasibility matrices from both arms' current configurations.

        q_current: [2J] radians (left then right); done: bool [n]. An idle arm stays at its current
        configuration through both motions.
        """
        q = self._check_q(q_current)
        hard = rules.global_mask(self._static, _check_done(done, self.n))
        j, n1 = self._j, self.n + 1
        self._transfer_tasks()
        # One forward pass for every state-dependent cell: transit (n+1)^2, idle transfers 2n.
        rows = np.concatenate(
            [
                self._transit_rows(q[None, :j], q[None, j:]),
                self._idle_transfer_rows(0, q[:j]),
                self._idle_transfer_rows(1, q[j:]),
            ]
        )
        keep = np.concatenate([self._reach_mask().ravel(), self.geometry.reachable[1], self.geometry.reachable[0]])
        p, d = self._predict(rows, keep)
        t, n = n1 * n1, self.n
        transit_s, transit_ok = self._finish(d[:t].reshape(n1, n1), p[:t].reshape(n1, n1))
        idle_pred = ((d[t : t + n], p[t : t + n]), (d[t + n :], p[t + n :]))
        transfer_s, transfer_ok = self._finish(*self._transfer_matrix(q[:j], q[j:], idle_pred))
        return CostMatrices(
            transit_s=transit_s,
            transfer_s=transfer_s,
            transit_ok=transit_ok,
            transfer_ok=transfer_ok,
            hard_ok=hard,
            feasible=transit_ok & transfer_ok & hard,
            task_ids=np.append(self.geometry.task_ids, -1).astype(np.int64),
        )

    def _check_q(self, q_current) -> np.ndarray:
        q = np.asarray(q_current, dtype=np.float64)
        if q.shape != (2 * self._j,):
            raise InferenceInputError(
                f"q_current must hold {2 * self._j} joint positions (left then right), got shape {q.shape}"
            )
        if not np.all(np.isfinite(q)):
            raise InferenceInputError("q_current contains NaN or inf")
        return q

    # --- the CostModel protocol (locations) -----------------------------------------------------
    def _loc_index(self, loc, arm: int) -> np.ndarray:
        """Location(s) -> index into _loc_q (n = home); raises on a non-integer or out-of-range one.

        A location the arm cannot reach (it can never have placed that task) is accepted: the
        batched environment asks for every location pair, and such states get all-False masks.
        """
        side = ("left", "right")[arm]
        loc = np.asarray(loc)
        if loc.dtype.kind not in "iu":
            raise InferenceInputError(f"{side} locations must be integers, got dtype {loc.dtype}")
        loc = loc.astype(np.int64)
        if loc.size and (loc.min() < HOME or loc.max() >= self.n):
            raise InferenceInputError(
                f"{side} location out of range: expected -1 (home) or 0..{self.n - 1}, got {sorted(set(loc.ravel().tolist()))}"
            )
        return np.where(loc == HOME, self.n, loc)

    def _possible(self, il: int, ir: int) -> bool:
        """Whether both arms can rest at these location indices (`rules.locations_possible`)."""
        return rules.locations_possible(self.geometry.reachable, il, ir)

    def location_q(self, loc_left: int, loc_right: int) -> np.ndarray:
        """Both arms' configurations [2J] at the given locations."""
        il = int(self._loc_index(np.array([loc_left]), 0)[0])
        ir = int(self._loc_index(np.array([loc_right]), 1)[0])
        for arm, idx, loc in ((0, il, loc_left), (1, ir, loc_right)):
            if not self._reach_ext[arm, idx]:
                raise InferenceInputError(f"{('left', 'right')[arm]} arm cannot be at task {loc}: it cannot reach it")
        return np.concatenate([self._loc_q[0, il], self._loc_q[1, ir]])

    def _transit_pairs(self, il: np.ndarray, ir: np.ndarray) -> None:
        """Predict (and cache) the transit matrices of the location-index pairs not cached yet."""
        pairs = sorted({(int(a), int(b)) for a, b in zip(il, ir)} - self._transit_cache.keys())
        if not pairs:
            return
        a = np.array([p[0] for p in pairs])
        b = np.array([p[1] for p in pairs])
        rows = self._transit_rows(self._loc_q[0, a], self._loc_q[1, b])
        possible = np.array([self._possible(x, y) for x, y in pairs])  # the others are never read
        prob, dur = self._predict(rows, possible[:, None] & self._reach_mask().ravel()[None, :])
        shape = (len(pairs), self.n + 1, self.n + 1)
        dur, prob = dur.reshape(shape), prob.reshape(shape)
        for k, pair in enumerate(pairs):
            self._transit_cache[pair] = self._finish(dur[k], prob[k])

    def _transfer_at(self, il: int, ir: int) -> tuple[np.ndarray, np.ndarray]:
        return self._finish(*self._transfer_matrix(self._loc_q[0, il], self._loc_q[1, ir]))

    def step_costs_batch(self, loc_left, loc_right):
        """See `costs.CostModel.step_costs_batch`: [B] locations -> four [B, n+1, n+1] arrays.

        Unique location pairs are predicted in one batched pass and cached, so the exact search and
        the batched environment pay for each pair once per scenario. States the arms cannot be in
        (an unreachable location, both at one task) get durations 0 and all-False masks.
        """
        il = self._loc_index(loc_left, 0)
        ir = self._loc_index(loc_right, 1)
        if il.ndim != 1 or il.shape != ir.shape:
            raise InferenceInputError(f"loc_left and loc_right must be [B] of equal length, got {il.shape} and {ir.shape}")
        self._transit_pairs(il, ir)
        return assemble_step_costs(zip(il.tolist(), ir.tolist()), self.n, self._pair_costs)

    def _pair_costs(self, il: int, ir: int):
        """One possible pair's (transit_s, transit_ok, transfer_s, transfer_ok); None otherwise."""
        if not self._possible(il, ir):
            return None
        return (*self._transit_cache[(il, ir)], *self._transfer_at(il, ir))

    def step_cells(self, loc_left, loc_right, left_cell, right_cell) -> tuple[np.ndarray, np.ndarray]:
        """Single joint actions instead of whole matrices: [B] locations and cells (index n = idle)
        -> (transit_s + transfer_s [B], transit_ok & transfer_ok [B]), the entries `step_costs_batch`
        would give. Local search prices a handful of new cells per move; predicting the (n+1)^2
        cells of each location pair it visits made it ~100 moves a second at n = 40.
        Cells of cached matrices are read from them, the rest predicted in one pass (not cached:
        the caller caches what it asked for)."""
        il = self._loc_index(loc_left, 0)
        ir = self._loc_index(loc_right, 1)
        i = np.asarray(left_cell, np.int64)
        j = np.asarray(right_cell, np.int64)
        if not (il.ndim == 1 and il.shape == ir.shape == i.shape == j.shape):
            raise InferenceInputError("step_cells needs four [B] arrays of equal length")
        if i.size and (min(i.min(), j.min()) < 0 or max(i.max(), j.max()) > self.n):
            raise InferenceInputError(f"cells must be 0..{self.n} (n = idle)")
        b, n = il.shape[0], self.n
        possible = np.array([self._possible(a, c) for a, c in zip(il.tolist(), ir.tolist())], bool)
        possible &= self._reach_ext[0][i] & self._reach_ext[1][j]
        transit_d = np.zeros(b, np.float32)
        transit_ok = np.zeros(b, bool)
        cached = np.array([(a, c) in self._transit_cache for a, c in zip(il.tolist(), ir.tolist())], bool)
        for k in np.flatnonzero(possible & cached):
            dur, ok = self._transit_cache[(int(il[k]), int(ir[k]))]
            transit_d[k], transit_ok[k] = dur[i[k], j[k]], ok[i[k], j[k]]
        todo = np.flatnonzero(possible & ~cached)
        if todo.size:
            rows = self._transit_cell_rows(self._loc_q[0, il[todo]], self._loc_q[1, ir[todo]], i[todo], j[todo])
            prob, transit_d[todo] = self.predictor.predict_rows(rows)
            transit_ok[todo] = prob >= self.predictor.threshold
        transfer_d = np.zeros(b, np.float32)
        transfer_p = np.zeros(b, np.float32)
        both = possible & (i < n) & (j < n)
        if both.any():
            dur, prob = self._transfer_tasks()
            transfer_d[both], transfer_p[both] = dur[i[both], j[both]], prob[i[both], j[both]]
        for k in np.flatnonzero(possible & ((i == n) ^ (j == n))):
            idle_arm = 0 if i[k] == n else 1
            q_idle = self._loc_q[idle_arm, (il if idle_arm == 0 else ir)[k]]
            dur, prob = self._idle_transfer(idle_arm, q_idle)
            task = j[k] if idle_arm == 0 else i[k]
            transfer_d[k], transfer_p[k] = dur[task], prob[task]
        transfer_p[possible & (i == n) & (j == n)] = 1.0   # nothing moves (a hard rule forbids it)
        ok = possible & transit_ok & (transfer_p >= self.predictor.threshold)
        return (transit_d + transfer_d).astype(np.float64), ok

    def _home_table(self) -> tuple[np.ndarray, np.ndarray]:
        """(duration_s, p_feasible) [n+1, n+1] of returning home from every location pair, one pass."""
        if not self._home_cache:
            n1, j = self.n + 1, self._j
            il, ir = np.meshgrid(np.arange(n1), np.arange(n1), indexing="ij")
            q_start = np.concatenate([self._loc_q[0, il.ravel()], self._loc_q[1, ir.ravel()]], axis=1)
            q_goal = np.broadcast_to(self.geometry.home_q.reshape(1, 2 * j), q_start.shape)
            rows = encode_motions(self.predictor.layout, q_start, q_goal, np.zeros((n1 * n1, 2), bool),
                                  np.zeros((n1 * n1, 2, 3)), np.full(n1 * n1, TRANSIT))
            p, d = self.predictor.predict_rows(rows)
            self._home_cache["table"] = (d.reshape(n1, n1), p.reshape(n1, n1))
        return self._home_cache["table"]

    def return_home(self, loc_left: int, loc_right: int) -> tuple[float, bool]:
        """See `costs.CostModel.return_home`: both arms from their locations to home (no boxes)."""
        il = int(self._loc_index(np.array([loc_left]), 0)[0])
        ir = int(self._loc_index(np.array([loc_right]), 1)[0])
        if not self._possible(il, ir):
            return float("nan"), False
        dur, prob = self._home_table()
        return float(dur[il, ir]), bool(prob[il, ir] >= self.predictor.threshold)

    # --- the tables a scheduler in another process plans on (core/table_costs.py) ----------------
    def scenario_tables(self, instance) -> "ScenarioTables":
        """Every state-independent table of this scenario (`table_costs.ScenarioTables`), each
        predicted in one pass; `instance` is the scenario's `problem.RearrangementInstance`."""
        from dual_arm_scheduler.core.table_costs import ScenarioTables

        if instance.n != self.n:
            raise InferenceInputError(f"the instance has {instance.n} tasks, this model {self.n}")
        n, n1 = self.n, self.n + 1
        block_s, block_ok = self._finish_block(*self._transfer_tasks())
        idle_s = np.zeros((2, n1, n), np.float32)
        idle_ok = np.zeros((2, n1, n), bool)
        for arm in (0, 1):
            rows = np.concatenate([self._idle_transfer_rows(arm, self._loc_q[arm, k]) for k in range(n1)])
            keep = np.tile(self.geometry.reachable[1 - arm], n1) & np.repeat(self._reach_ext[arm], n)
            p, d = self._predict(rows, keep)
            ok = (p >= self.predictor.threshold) & keep
            idle_s[arm], idle_ok[arm] = np.where(keep, d, 0.0).reshape(n1, n), ok.reshape(n1, n)
        home_d, home_p = self._home_table()
        return ScenarioTables(
            instance=instance, reachable=self.geometry.reachable.copy(), location_q=self._loc_q.copy(),
            transfer_s=block_s, transfer_ok=block_ok, idle_transfer_s=idle_s, idle_transfer_ok=idle_ok,
            home_s=np.asarray(home_d, np.float32), home_ok=home_p >= self.predictor.threshold)

    def _finish_block(self, dur: np.ndarray, prob: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        reach = self.geometry.reachable[0][:, None] & self.geometry.reachable[1][None, :]
        return np.where(reach, dur, 0.0).astype(np.float32), (prob >= self.predictor.threshold) & reach

    def transit_tables(self, loc_left, loc_right) -> tuple[np.ndarray, np.ndarray]:
        """`table_costs.TransitSource.transit_tables`: the transit matrices of [k] location pairs,
        predicted now in one pass (never read from a cache, so an answer depends on the request
        alone and a remote and an in-process scheduler get the same numbers)."""
        il, ir = self._loc_index(loc_left, 0), self._loc_index(loc_right, 1)
        if il.ndim != 1 or il.shape != ir.shape:
            raise InferenceInputError(f"location pairs must be [k] of equal length, got {il.shape} and {ir.shape}")
        n1 = self.n + 1
        if il.size == 0:
            return np.zeros((0, n1, n1), np.float32), np.zeros((0, n1, n1), bool)
        rows = self._transit_rows(self._loc_q[0, il], self._loc_q[1, ir])
        possible = np.array([self._possible(int(a), int(b)) for a, b in zip(il, ir)])
        prob, dur = self._predict(rows, possible[:, None] & self._reach_mask().ravel()[None, :])
        out_s = np.zeros((il.size, n1, n1), np.float32)
        out_ok = np.zeros((il.size, n1, n1), bool)
        for k in range(il.size):
            out_s[k], out_ok[k] = self._finish(dur.reshape(-1, n1, n1)[k], prob.reshape(-1, n1, n1)[k])
        return out_s, out_ok

    def transit_cells(self, loc_left, loc_right, left_cell, right_cell) -> tuple[np.ndarray, np.ndarray]:
        """`table_costs.TransitSource.transit_cells`: single transit cells, predicted now in one
        pass (duration_s [m] float32, ok [m]); cells the arms cannot be in get 0 and False."""
        il, ir = self._loc_index(loc_left, 0), self._loc_index(loc_right, 1)
        i, j = np.asarray(left_cell, np.int64), np.asarray(right_cell, np.int64)
        if not (il.ndim == 1 and il.shape == ir.shape == i.shape == j.shape):
            raise InferenceInputError("transit cells need four [m] arrays of equal length")
        if i.size and (min(i.min(), j.min()) < 0 or max(i.max(), j.max()) > self.n):
            raise InferenceInputError(f"cells must be 0..{self.n} (n = idle)")
        possible = np.array([self._possible(int(a), int(b)) for a, b in zip(il, ir)], bool)
        if i.size:
            possible &= self._reach_ext[0][i] & self._reach_ext[1][j]
        dur = np.zeros(i.size, np.float32)
        ok = np.zeros(i.size, bool)
        todo = np.flatnonzero(possible)
        if todo.size:
            rows = self._transit_cell_rows(self._loc_q[0, il[todo]], self._loc_q[1, ir[todo]], i[todo], j[todo])
            prob, dur[todo] = self._predict(rows, np.ones(todo.size, bool))
            ok[todo] = prob >= self.predictor.threshold
        return dur, ok


def predict_cost_matrices(
    predictor: CostPredictor,
    geometry: TaskGeometry,
    q_current: np.ndarray,
    done: np.ndarray,
    safety_distance_m: float = SAFETY_DISTANCE_M,
) -> CostMatrices:
    """One-shot form of `PredictedCostModel.matrices` (no cache kept between calls: for repeated
    queries on one scenario keep a `PredictedCostModel`). Without a cell there are no endpoint
    checks: the network alone decides feasibility."""
    return PredictedCostModel(predictor, geometry, safety_distance_m).matrices(q_current, done)


@dataclass
class PreparedScenario:
    """One scenario's oracle (IK cached), its predicted cost model and, once asked for, its
    state-independent tables (`table_costs.ScenarioTables`)."""

    scenario: object
    oracle: object
    model: PredictedCostModel
    _tables: "ScenarioTables | None" = None

    @property
    def prepared(self) -> bool:
        """Whether the tables were computed already."""
        return self._tables is not None

    def tables(self, cell) -> "ScenarioTables":
        """The scenario's tables, computed on the first call."""
        if self._tables is None:
            from dual_arm_scheduler.core.problem import RearrangementInstance

            instance = RearrangementInstance.from_scenario(self.scenario, cell, self.oracle)
            self._tables = self.model.scenario_tables(instance)
        return self._tables


class PredictedCostCache:
    """One `PreparedScenario` per scenario, built once and reused while the tasks stay the same.

    What the cost_predictor node needs: a request carries the tasks and the arms' configurations;
    IK of the tasks (the slow part, seconds at n = 40) and the scenario's tables are computed only
    when the task set changes; the least recently used scenarios beyond `max_scenarios` go.
    """

    def __init__(self, predictor: CostPredictor, cell, max_scenarios: int = 8,
                 checks: EndpointChecks = EndpointChecks()) -> None:
        if max_scenarios <= 0:
            raise InferenceInputError(f"max_scenarios must be positive, got {max_scenarios}")
        self.predictor = predictor
        self.cell = cell
        self.checks = checks
        self.max_scenarios = int(max_scenarios)
        self._scenarios: dict = {}
        self._tasks_by_key: dict[str, tuple] = {}
        self._key_by_tasks: dict[tuple, str] = {}
        # keys name a scenario in this cache only: another process (a restarted predictor, maybe
        # with another model) knows none of them
        self._key_prefix = uuid.uuid4().hex[:12]

    def scenario_for(self, scenario) -> PreparedScenario:
        """What is kept of `scenario` (a `dual_arm_sim.scenario.Scenario`), cached by its tasks."""
        key = scenario.tasks
        prepared = self._scenarios.pop(key, None)
        if prepared is None:
            from dual_arm_sim.motion import MotionOracle, OracleConfig

            oracle = MotionOracle(self.cell, scenario, OracleConfig(build_trajectories=False))
            model = PredictedCostModel.from_oracle(self.predictor, oracle, scenario, checks=self.checks)
            prepared = PreparedScenario(scenario, oracle, model)
            digest = hashlib.sha1(repr(key).encode()).hexdigest()[:16]
            self._key_by_tasks[key] = f"{self._key_prefix}-{digest}"
            self._tasks_by_key[self._key_by_tasks[key]] = key
        self._scenarios[key] = prepared  # most recently used last
        while len(self._scenarios) > self.max_scenarios:
            gone = next(iter(self._scenarios))
            del self._scenarios[gone]
            self._tasks_by_key.pop(self._key_by_tasks.pop(gone), None)
        return prepared

    def key_of(self, prepared: PreparedScenario) -> str:
        """The key a client sends instead of the scenario's tasks (`by_key`)."""
        return self._key_by_tasks[prepared.scenario.tasks]

    def by_key(self, key: str) -> PreparedScenario | None:
        """The scenario a `key_of` key names, if still kept (None: unknown here, or evicted)."""
        tasks = self._tasks_by_key.get(key)
        if tasks is None:
            return None
        prepared = self._scenarios.pop(tasks)
        self._scenarios[tasks] = prepared  # most recently used last
        return prepared

    def model_for(self, scenario) -> PredictedCostModel:
        """The cost model of `scenario`."""
        return self.scenario_for(scenario).model

    def matrices(self, scenario, q_current: np.ndarray, done: np.ndarray) -> CostMatrices:
        """Transit, transfer and feasibility matrices of a state (see `PredictedCostModel.matrices`)."""
        return self.model_for(scenario).matrices(q_current, done)


def table_cost_model(model: PredictedCostModel, instance) -> "TableCostModel":
    """The cost model the scheduler node plans on, with this process's predictor as its source:
    what the benchmark plans on, so that it measures the deployed path (core/table_costs.py)."""
    from dual_arm_scheduler.core.table_costs import TableCostModel

    return TableCostModel(model.scenario_tables(instance), model)
