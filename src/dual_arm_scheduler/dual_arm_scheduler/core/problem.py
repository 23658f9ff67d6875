"""The cooperative mTSP itself: instances, the task state graph, the cost matrix, and step.

Index conventions and the state live in `core/state.py` (cells 0..n-1 = tasks, n = idle;
locations -1 = home, table index n = home); the hard rules live in `dual_arm_sim.rules`. This
module puts them together with a cost model: `cost_matrix` applies the rules on top of whatever
feasibility the model reports, `step` is one episode step (reward, return home, dead ends), and
`BatchedRearrangementEnv` is the same step for B instances in torch, built on `BatchedState`.
The cost of a rearrangement is the paper's equation (1): C = sum_t c_mv_t + sum_t c_tf_t + c_rt.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np
import torch

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.state import (
    HOME, BatchedState, RearrangementState, index_loc, index_locs, initial_state, loc_index,
)
from dual_arm_sim import rules
from dual_arm_sim.rules import SAFETY_DISTANCE_M

BASE_FEATURES = 12  # [p, euler, p, euler]
TASK_FEATURES = 36  # base 12 + relative to the left arm's EE (12) + relative to the right arm's EE (12)
DEPOT_FEATURES = 36


def wrap_angle(a):
    """Wrap angles to [-pi, pi) (numpy arrays or torch tensors)."""
    return (a + np.pi) % (2 * np.pi) - np.pi


def _quat_to_euler(quat_xyzw: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(np.asarray(quat_xyzw, float)).as_euler("xyz")


# ---------------------------------------------------------------------------------------------
# Instance
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RearrangementInstance:
    """Static data of one rearrangement: what the hard rules and the task state graph need.

    pick, place: [n, 4] box centres (x, y, z, yaw_rad). size_m: [n, 3].
    reachable: bool [2, n], whether each arm can reach both poses of each task.
    ee_pos, ee_euler: [2, n+1, 3], each arm's fingertip pose at each location (index k < n: after
        placing task k; index n: home). Euler angles are extrinsic 'xyz' in radians.
    """

    pick: np.ndarray
    place: np.ndarray
    size_m: np.ndarray
    reachable: np.ndarray
    ee_pos: np.ndarray
    ee_euler: np.ndarray
    safety_distance_m: float = SAFETY_DISTANCE_M
    task_ids: tuple[int, ...] = ()
    scenario: Any = None
    static_mask: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n = self.pick.shape[0]
        checks = {
            "pick": (self.pick.shape, (n, 4)),
            "place": (self.place.shape, (n, 4)),
            "size_m": (self.size_m.shape, (n, 3)),
            "reachable": (self.reachable.shape, (2, n)),
            "ee_pos": (self.ee_pos.shape, (2, n + 1, 3)),
            "ee_euler": (self.ee_euler.shape, (2, n + 1, 3)),
        }
        for name, (got, want) in checks.items():
            if tuple(got) != want:
                raise ValueError(f"RearrangementInstance.{name} must have shape {want}, got {tuple(got)}")
        if n < 1:
            raise ValueError("RearrangementInstance needs at least one task")
        if not self.task_ids:
            object.__setattr__(self, "task_ids", tuple(range(n)))
        if len(self.task_ids) != n:
            raise ValueError(f"RearrangementInstance.task_ids has {len(self.task_ids)} ids for {n} tasks")
        static = rules.static_mask(self.pick[:, :2], self.place[:, :2], self.reachable, self.safety_distance_m)
        object.__setattr__(self, "static_mask", static)

    @property
    def n(self) -> int:
        return int(self.pick.shape[0])

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_arrays(
        cls,
        pick: np.ndarray,
        place: np.ndarray,
        home_ee_pos: np.ndarray,
        size_m: np.ndarray | None = None,
        reachable: np.ndarray | None = None,
        approach_height_m: float = 0.05,
        safety_distance_m: float = SAFETY_DISTANCE_M,
    ) -> "RearrangementInstance":
        """An instance from box poses alone, with geometric end-effector poses: each arm's
        fingertip rests `approach_height_m` above the top of the box it placed, pointing down
        (euler (pi, 0, yaw)); at home it is at `home_ee_pos` [2, 3], pointing down with yaw 0.
        For tests and cells without a kinematic model; `from_scenario` uses the robot's FK."""
        pick = np.asarray(pick, float)
        place = np.asarray(place, float)
        n = pick.shape[0]
        size = np.full((n, 3), 0.04) if size_m is None else np.asarray(size_m, float)
        reach = np.ones((2, n), bool) if reachable is None else np.asarray(reachable, bool)
        home = np.asarray(home_ee_pos, float)
        if home.shape != (2, 3):
            raise ValueError(f"home_ee_pos must be [2, 3], got shape {home.shape}")
        ee_pos = np.zeros((2, n + 1, 3))
        ee_euler = np.zeros((2, n + 1, 3))
        above = place[:, :3].copy()
        above[:, 2] += size[:, 2] / 2 + approach_height_m
        for a in (0, 1):
            ee_pos[a, :n] = above
            ee_pos[a, n] = home[a]
            ee_euler[a, :n, 0] = np.pi
            ee_euler[a, :n, 2] = place[:, 3]
            ee_euler[a, n, 0] = np.pi
        return cls(pick, place, size, reach, ee_pos, wrap_angle(ee_euler), safety_distance_m)

    @classmethod
    def from_scenario(cls, scenario, cell, oracle) -> "RearrangementInstance":
        """An instance of a `dual_arm_sim.scenario.Scenario` on a `Cell`, with the oracle's IK for
        reachability and the robot's FK for end-effector poses."""
        tasks = scenario.tasks
        n = len(tasks)
        pick = np.array([[t.pick.x, t.pick.y, t.pick.z, t.pick.yaw_rad] for t in tasks], float)
        place = np.array([[t.place.x, t.place.y, t.place.z, t.place.yaw_rad] for t in tasks], float)
        size = np.array([t.size_m for t in tasks], float)
        reach = np.array([[oracle.reachable(a, k) for k in range(n)] for a in (0, 1)], bool)
        ee_pos = np.zeros((2, n + 1, 3))
        ee_euler = np.zeros((2, n + 1, 3))
        for a in (0, 1):
            for k in range(n + 1):
                loc = index_loc(k, n)
                if loc != HOME and not reach[a, k]:
                    # Never a location of this arm; a geometric stand-in keeps features finite.
                    ee_pos[a, k] = place[k, :3] + np.array([0.0, 0.0, size[k, 2] / 2 + cell.config.approach_height_m])
                    ee_euler[a, k] = (np.pi, 0.0, place[k, 3])
                    continue
                pos, quat = cell.fk(a, oracle.location_q(a, loc))
                ee_pos[a, k] = pos
                ee_euler[a, k] = _quat_to_euler(quat)
        return cls(
            pick, place, size, reach, ee_pos, wrap_angle(ee_euler),
            float(cell.config.safety_distance_m), tuple(int(t.id) for t in tasks), scenario,
        )


def sample_geometric_instance(
    n: int,
    seed: int,
    region_m: tuple[float, float] = (0.6, 0.5),
    box_size_m: float = 0.04,
    reach_radius_m: float = 0.6,
) -> RearrangementInstance:
    """A random instance without a robot model: n boxes in a table region centred at the origin,
    picks and places at least one box diagonal apart, arms' homes 0.3 m above the table at
    y = +-(region_y/2 + 0.15), each arm reaching the boxes within `reach_radius_m` of its base.
    For unit tests and quick experiments; benchmark sets use `dual_arm_sim.scenario`."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    rng = np.random.default_rng(seed)
    half = np.array(region_m) / 2
    min_sep = box_size_m * np.sqrt(2)
    bases = np.array([[0.0, half[1] + 0.15, 0.0], [0.0, -half[1] - 0.15, 0.0]])
    home = bases + np.array([0.0, 0.0, 0.3])

    def reaches(p: np.ndarray) -> np.ndarray:  # [2] per arm
        return np.linalg.norm(bases[:, :2] - p, axis=1) <= reach_radius_m

    picks: list[np.ndarray] = []
    places: list[np.ndarray] = []
    attempts = 0
    while len(picks) < n:  # rejection sampling: no overlaps, every task reachable by some arm
        attempts += 1
        if attempts > 10000 * n:
            raise ValueError(f"cannot place {n} tasks without overlap in a {region_m} m region")
        p, q = rng.uniform(-half, half), rng.uniform(-half, half)
        taken = picks + places
        if np.linalg.norm(p - q) < min_sep or any(min(np.linalg.norm(p - t), np.linalg.norm(q - t)) < min_sep for t in taken):
            continue
        if not (reaches(p) & reaches(q)).any():
            continue
        picks.append(p)
        places.append(q)
    xy = np.array(picks + places)
    z = np.full((2 * n, 1), box_size_m / 2)
    yaw = rng.uniform(-np.pi / 4, np.pi / 4, size=(2 * n, 1))
    poses = np.concatenate([xy, z, yaw], axis=1)
    reach = np.stack([reaches(p) & reaches(q) for p, q in zip(picks, places)], axis=1)
    return RearrangementInstance.from_arrays(poses[:n], poses[n:], home, np.full((n, 3), box_size_m), reach)


# ---------------------------------------------------------------------------------------------
# Task state graph
# ---------------------------------------------------------------------------------------------
def task_node_features(instance: RearrangementInstance) -> np.ndarray:
    """[n, 12]: p_pick, euler_pick, p_place, euler_place (boxes lie flat: euler = (0, 0, yaw))."""
    n = instance.n
    zeros = np.zeros((n, 2))
    return np.concatenate(
        [instance.pick[:, :3], zeros, instance.pick[:, 3:4], instance.place[:, :3], zeros, instance.place[:, 3:4]],
        axis=1,
    )


def depot_node_features(instance: RearrangementInstance, loc: tuple[int, int]) -> np.ndarray:
    """[2, 12]: per arm p_init, euler_init (home fingertip pose), p_current, euler_current."""
    n = instance.n
    rows = []
    for a in (0, 1):
        k = loc_index(loc[a], n)
        rows.append(np.concatenate([instance.ee_pos[a, n], instance.ee_euler[a, n], instance.ee_pos[a, k], instance.ee_euler[a, k]]))
    return np.stack(rows)


def _relative(base: np.ndarray, ee_pos: np.ndarray, ee_euler: np.ndarray) -> np.ndarray:
    """Base features [..., 12] ([p, e, p, e]) relative to one end effector: position differences in
    the world frame and wrapped Euler-angle differences."""
    out = base.copy()
    for off in (0, 6):
        out[..., off:off + 3] = base[..., off:off + 3] - ee_pos
        out[..., off + 3:off + 6] = wrap_angle(base[..., off + 3:off + 6] - ee_euler)
    return out


def node_features(instance: RearrangementInstance, loc: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """The task state graph's node features at locations `loc`.

    Returns (task [n, 36], depot [2, 36]): each node's base features (12), then the same relative to
    the left arm's current end effector (12), then relative to the right arm's (12). The relative
    part lets a network see where each box is from each arm without learning the kinematics.
    """
    n = instance.n
    task = task_node_features(instance)
    depot = depot_node_features(instance, loc)
    t_parts, d_parts = [task], [depot]
    for a in (0, 1):
        k = loc_index(loc[a], n)
        t_parts.append(_relative(task, instance.ee_pos[a, k], instance.ee_euler[a, k]))
        d_parts.append(_relative(depot, instance.ee_pos[a, k], instance.ee_euler[a, k]))
    return np.concatenate(t_parts, axis=1), np.concatenate(d_parts, axis=1)


# ---------------------------------------------------------------------------------------------
# State, mask, step
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class CostMatrix:
    """The cooperative cost matrix at one state: what an allocator decides on."""

    transit_s: np.ndarray   # [n+1, n+1]
    transfer_s: np.ndarray  # [n+1, n+1]
    mask: np.ndarray        # bool [n+1, n+1], global mask

    @property
    def cost_s(self) -> np.ndarray:
        """[n+1, n+1] step cost c_mv + c_tf (inf where masked)."""
        c = self.transit_s + self.transfer_s
        return np.where(self.mask, c, np.inf)


def cost_matrix(instance: RearrangementInstance, model: CostModel, state: RearrangementState) -> CostMatrix:
    """The cost matrix and global mask at `state`."""
    t_s, t_ok = model.transit(*state.loc)
    f_s, f_ok = model.transfer(*state.loc)
    mask = state.mask(instance.static_mask, t_ok, f_ok)
    return CostMatrix(np.where(mask, t_s, 0.0), np.where(mask, f_s, 0.0), mask)


@dataclass(frozen=True)
class StepResult:
    """What one `step` did; the same quantities the batched environment returns per instance."""

    state: RearrangementState
    step_cost_s: float        # c_mv + c_tf (+ c_rt on completion)
    reward: float             # -(step_cost_s)/2 - c_p
    finished: bool
    success: bool
    next_mask: np.ndarray     # bool [n+1, n+1] at the new state (all False when finished)


def step(instance: RearrangementInstance, model: CostModel, state: RearrangementState, action: tuple[int, int]) -> StepResult:
    """Take joint action `action` (cell indices); raise ValueError when the global mask forbids it.

    On completing the last task the return-home cost is added (and counted in the reward). When no
    legal action is left with tasks undone, the episode ends early with the failure penalty
    c_p = n_undone / n in the reward.
    """
    n = instance.n
    i, j = int(action[0]), int(action[1])
    if not (0 <= i <= n and 0 <= j <= n):
        raise ValueError(f"joint action {action} out of range: cell indices are 0..{n} (n = idle)")
    cm = cost_matrix(instance, model, state)
    if not cm.mask[i, j]:
        raise ValueError(f"joint action {action} is masked at state done={state.done.astype(int).tolist()} loc={state.loc}")
    cost = float(cm.transit_s[i, j] + cm.transfer_s[i, j])
    nxt = state.update((i, j), cost)
    if nxt.complete:
        home_s, _ = model.return_home(*nxt.loc)
        nxt = nxt.at_locations(nxt.loc, home_s)
        return StepResult(nxt, cost + home_s, -(cost + home_s) / 2, True, True, np.zeros_like(cm.mask))
    next_mask = cost_matrix(instance, model, nxt).mask
    if not next_mask.any():
        penalty = float((~nxt.done).sum()) / n
        return StepResult(nxt, cost, -cost / 2 - penalty, True, False, next_mask)
    return StepResult(nxt, cost, -cost / 2, False, False, next_mask)


def rollout_cost(instance: RearrangementInstance, model: CostModel, actions: Sequence[tuple[int, int]],
                 start: RearrangementState | None = None) -> tuple[float, bool]:
    """Cumulative cost (eq. 1, return home included) of a sequence of joint actions (cell indices)
    under `model`; (inf, False) if any action is masked or the sequence leaves tasks undone."""
    state = initial_state(instance) if start is None else start
    for a in actions:
        try:
            res = step(instance, model, state, a)
        except ValueError:
            return float("inf"), False
        state = res.state
        if res.finished and not res.success:
            return float("inf"), False
    if not state.complete:
        return float("inf"), False
    return state.cost_s, True


# ---------------------------------------------------------------------------------------------
# Batched torch environment
# ---------------------------------------------------------------------------------------------
@dataclass
class EnvState:
    """Batched state as tensors; location index n = home in tensor form."""

    task_features: torch.Tensor    # [B, n, TASK_FEATURES]  base + relative to each arm's EE
    depot_features: torch.Tensor   # [B, 2, DEPOT_FEATURES]
    done: torch.Tensor             # bool [B, n]
    loc: torch.Tensor              # long [B, 2], n = home
    transit_s: torch.Tensor        # [B, n+1, n+1], 0 where masked
    transfer_s: torch.Tensor       # [B, n+1, n+1], 0 where masked
    mask: torch.Tensor             # bool [B, n+1, n+1], global mask (hard rules and feasibility)
    finished: torch.Tensor         # bool [B]
    cost_s: torch.Tensor           # [B], cumulative cost (eq. 1; return home added on completion)
    success: torch.Tensor          # bool [B], all tasks done


class PairCostTables:
    """The cost tables of B instances, indexed by the arms' location pair (tensor form, n = home).

    eager: every instance's model is queried once for all L^2 location pairs (L = n+1) at
        construction: [B, L, L, n+1, n+1] tensors, about 10 B (n+1)^4 bytes (n = 10: 146 kB an
        instance; n = 40: 28 MB an instance, 3.6 GB for a batch of 128).
    lazy: a pair is tabulated when an episode first stands on it (one `step_costs_batch` call per
        instance that needs one, per step) and kept for later episodes: about 10 (n+1)^2 bytes per
        visited pair, and an episode visits at most n pairs per instance, so n = 40 batches fit.
    Both give the same numbers (the same model call per pair); a test checks it.
    """

    def __init__(self, cost_models: Sequence[CostModel], n: int, device: torch.device, lazy: bool = False) -> None:
        self.n, self.device, self.lazy = n, device, lazy
        self.models = list(cost_models) if lazy else []  # eager tables need no model after construction
        B, L = len(cost_models), n + 1
        self._rows = torch.arange(B, device=device)
        if lazy:
            self._slot = torch.full((B, L, L), -1, dtype=torch.long, device=device)  # -1 = not yet tabulated
            self._used = 0
            self._transit = torch.zeros((0, L, L), device=device)
            self._transfer = torch.zeros((0, L, L), device=device)
            self._ok = torch.zeros((0, L, L), dtype=torch.bool, device=device)
            self._home: list[dict[tuple[int, int], float]] = [{} for _ in range(B)]
            return
        grid_l, grid_r = np.meshgrid(np.arange(L), np.arange(L), indexing="ij")
        model_l, model_r = index_locs(grid_l.ravel(), n), index_locs(grid_r.ravel(), n)
        tables = {"transit_s": [], "ok": [], "transfer_s": [], "home_s": []}
        shape = (L, L, L, L)
        for model in cost_models:
            t_s, t_ok, f_s, f_ok = model.step_costs_batch(model_l, model_r)
            tables["transit_s"].append(np.nan_to_num(t_s, nan=0.0).reshape(shape))
            tables["transfer_s"].append(np.nan_to_num(f_s, nan=0.0).reshape(shape))
            tables["ok"].append((np.asarray(t_ok, bool) & np.asarray(f_ok, bool)).reshape(shape))
            tables["home_s"].append(np.array([model.return_home(a, b)[0] for a, b in zip(model_l, model_r)]).reshape(L, L))
        f32 = torch.float32
        self._transit = torch.as_tensor(np.stack(tables["transit_s"]), dtype=f32, device=device)
        self._transfer = torch.as_tensor(np.stack(tables["transfer_s"]), dtype=f32, device=device)
        self._ok = torch.as_tensor(np.stack(tables["ok"]), device=device)
        self._home_s = torch.as_tensor(np.nan_to_num(np.stack(tables["home_s"]), nan=0.0), dtype=f32, device=device)

    @property
    def tabulated_pairs(self) -> int:
        """Location pairs held in memory over all instances."""
        return int(self._used) if self.lazy else int(self._rows.numel()) * (self.n + 1) ** 2

    def _tabulate(self, loc: torch.Tensor) -> torch.Tensor:
        """Slots [B] of the current pairs, tabulating the missing ones."""
        b = self._rows
        slot = self._slot[b, loc[:, 0], loc[:, 1]]
        missing = (slot < 0).nonzero().squeeze(1).tolist()
        if missing:
            need = self._used + len(missing)
            if need > self._transit.shape[0]:  # grow by doubling: amortized O(1) per pair
                cap = max(need, 2 * self._transit.shape[0], 16)
                grow = cap - self._transit.shape[0]
                L = self.n + 1
                self._transit = torch.cat([self._transit, torch.zeros((grow, L, L), device=self.device)])
                self._transfer = torch.cat([self._transfer, torch.zeros((grow, L, L), device=self.device)])
                self._ok = torch.cat([self._ok, torch.zeros((grow, L, L), dtype=torch.bool, device=self.device)])
            for k in missing:
                l, r = (int(x) for x in loc[k])
                t_s, t_ok, f_s, f_ok = self.models[k].step_costs_batch(index_locs(np.array([l]), self.n),
                                                                      index_locs(np.array([r]), self.n))
                at = self._used
                self._transit[at] = torch.as_tensor(np.nan_to_num(t_s[0], nan=0.0), dtype=torch.float32)
                self._transfer[at] = torch.as_tensor(np.nan_to_num(f_s[0], nan=0.0), dtype=torch.float32)
                self._ok[at] = torch.as_tensor(np.asarray(t_ok[0], bool) & np.asarray(f_ok[0], bool))
                self._slot[k, l, r] = at
                self._used += 1
            slot = self._slot[b, loc[:, 0], loc[:, 1]]
        return slot

    def at(self, loc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(transit_s, transfer_s, feasible), each [B, n+1, n+1], at locations loc long [B, 2]."""
        if self.lazy:
            slot = self._tabulate(loc)
            return self._transit[slot], self._transfer[slot], self._ok[slot]
        b = self._rows
        return self._transit[b, loc[:, 0], loc[:, 1]], self._transfer[b, loc[:, 0], loc[:, 1]], self._ok[b, loc[:, 0], loc[:, 1]]

    def home_at(self, loc: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """[B] return-home durations at loc for the instances where `rows` (bool [B]), 0 elsewhere."""
        if not self.lazy:
            return self._home_s[self._rows, loc[:, 0], loc[:, 1]] * rows
        out = torch.zeros(len(self.models), device=self.device)
        for k in rows.nonzero().squeeze(1).tolist():
            key = (int(loc[k, 0]), int(loc[k, 1]))
            if key not in self._home[k]:
                cost, _ = self.models[k].return_home(*(int(x) for x in index_locs(np.array(key), self.n)))
                self._home[k][key] = float(np.nan_to_num(cost, nan=0.0))
            out[k] = self._home[k][key]
        return out


class BatchedRearrangementEnv:
    """B instances of equal n stepped together in torch, for training allocators. The transition
    and the mask are `core.state.BatchedState`'s (the rule code of the scalar state).

    The cost tables (`PairCostTables`): by default every instance's cost model is queried once for
    every pair of locations at construction, and `step` is then pure tensor indexing (no Python
    loop over instances, no cost-model call), at about 10 * B * (n+1)^4 bytes (n = 40: 28 MB per
    instance). `lazy_tables=True` tabulates a location pair when an episode first stands on it
    and keeps it: memory grows with the pairs visited (at most n per instance and episode), which
    is what lets n = 40 batches fit; a step then calls the model for the instances on new pairs.

    Semantics equal `problem.step` per instance (a test checks it): reward
    R_t = -(c_mv + c_tf)/2 - c_p with c_p = n_undone/n when an episode ends early (no legal action
    left), the return-home cost added (halved, like the step costs) on the completing step. Finished
    instances ignore their actions and get reward 0. Infeasible cells hold cost 0 in the returned
    cost matrices: the mask, not the value, says they are illegal.
    """

    def __init__(self, instances: Sequence[RearrangementInstance], cost_models: Sequence[CostModel],
                 device: str | torch.device = "cpu", lazy_tables: bool = False) -> None:
        if len(instances) == 0 or len(instances) != len(cost_models):
            raise ValueError(f"need one cost model per instance and at least one: got {len(instances)} instances, {len(cost_models)} models")
        n = instances[0].n
        for k, (inst, model) in enumerate(zip(instances, cost_models)):
            if inst.n != n or model.n != n:
                raise ValueError(f"instance {k} has n={inst.n} (model n={model.n}); every instance must have n={n}")
        self.n, self.batch_size, self.device = n, len(instances), torch.device(device)
        self.instances = list(instances)
        dev = self.device
        f32 = torch.float32
        self.tables = PairCostTables(cost_models, n, dev, lazy=lazy_tables)
        self._static_mask = torch.as_tensor(np.stack([i.static_mask for i in instances]), device=dev)
        self._task_base = torch.as_tensor(np.stack([task_node_features(i) for i in instances]), dtype=f32, device=dev)
        self._ee_pos = torch.as_tensor(np.stack([i.ee_pos for i in instances]), dtype=f32, device=dev)      # [B, 2, L, 3]
        self._ee_euler = torch.as_tensor(np.stack([i.ee_euler for i in instances]), dtype=f32, device=dev)  # [B, 2, L, 3]
        self._arange = torch.arange(self.batch_size, device=dev)
        self.state: EnvState | None = None

    # -- helpers ---------------------------------------------------------------------------------
    def _mask(self, state: BatchedState) -> torch.Tensor:
        """The global mask of each row: `BatchedState.mask` with the model's feasibility there."""
        loc = state.loc
        return state.mask(self._static_mask, self.tables.at(loc)[2])

    @staticmethod
    def _relative(base: torch.Tensor, ee_pos: torch.Tensor, ee_euler: torch.Tensor) -> torch.Tensor:
        """base [B, N, 12] relative to one EE pose per instance (ee_* [B, 3])."""
        p, e = ee_pos[:, None, :], ee_euler[:, None, :]
        parts = [base[..., 0:3] - p, wrap_angle(base[..., 3:6] - e), base[..., 6:9] - p, wrap_angle(base[..., 9:12] - e)]
        return torch.cat(parts, dim=-1)

    def _features(self, loc: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, n = self._arange, self.n
        cur_pos = torch.stack([self._ee_pos[b, a, loc[:, a]] for a in (0, 1)], dim=1)      # [B, 2, 3]
        cur_eul = torch.stack([self._ee_euler[b, a, loc[:, a]] for a in (0, 1)], dim=1)    # [B, 2, 3]
        depot = torch.cat([self._ee_pos[:, :, n], self._ee_euler[:, :, n], cur_pos, cur_eul], dim=-1)  # [B, 2, 12]
        t_parts, d_parts = [self._task_base], [depot]
        for a in (0, 1):
            t_parts.append(self._relative(self._task_base, cur_pos[:, a], cur_eul[:, a]))
            d_parts.append(self._relative(depot, cur_pos[:, a], cur_eul[:, a]))
        return torch.cat(t_parts, dim=-1), torch.cat(d_parts, dim=-1)

    def _make_state(self, state: BatchedState, finished, cost_s, success) -> EnvState:
        done, loc = state.done, state.loc
        mask = self._mask(state) & ~finished[:, None, None]
        transit_s, transfer_s, _ = self.tables.at(loc)
        transit = torch.where(mask, transit_s, 0.0)
        transfer = torch.where(mask, transfer_s, 0.0)
        task_f, depot_f = self._features(loc)
        return EnvState(task_f, depot_f, done, loc, transit, transfer, mask, finished, cost_s, success)

    # -- API -------------------------------------------------------------------------------------
    def reset(self) -> EnvState:
        """All instances at the start: nothing done, both arms home (location n)."""
        B, dev = self.batch_size, self.device
        start = BatchedState.initial(B, self.n, dev)
        finished = ~self._mask(start).flatten(1).any(1)  # nothing legal from the start
        self.state = self._make_state(start, finished, torch.zeros(B, device=dev), torch.zeros(B, dtype=torch.bool, device=dev))
        return self.state

    def step(self, actions: torch.Tensor) -> tuple[EnvState, torch.Tensor, torch.Tensor]:
        """actions long [B, 2] (cell indices, n = idle) -> (state, reward [B], finished [B]).

        Raises ValueError if an unfinished instance is given a masked action."""
        if self.state is None:
            raise RuntimeError("BatchedRearrangementEnv.step called before reset")
        s, n, b = self.state, self.n, self._arange
        actions = torch.as_tensor(actions, dtype=torch.long, device=self.device)
        if actions.shape != (self.batch_size, 2):
            raise ValueError(f"actions must be [{self.batch_size}, 2], got {tuple(actions.shape)}")
        i, j = actions[:, 0].clamp(0, n), actions[:, 1].clamp(0, n)
        active = ~s.finished
        legal = s.mask[b, i, j]
        bad = active & (~legal | (actions[:, 0] != i) | (actions[:, 1] != j))
        if bad.any():
            k = int(bad.nonzero()[0, 0])
            raise ValueError(f"instance {k}: joint action {actions[k].tolist()} is masked")
        cost = (s.transit_s[b, i, j] + s.transfer_s[b, i, j]) * active
        nxt = BatchedState(s.done, s.loc).update(torch.stack([i, j], dim=1), active)
        complete = active & nxt.done.all(1)
        home = self.tables.home_at(nxt.loc, complete)
        dead = active & ~complete & ~self._mask(nxt).flatten(1).any(1)
        penalty = (~nxt.done).sum(1).float() / n * dead
        reward = -(cost + home) / 2 - penalty
        finished = s.finished | complete | dead
        self.state = self._make_state(nxt, finished, s.cost_s + cost + home, s.success | complete)
        return self.state, reward, finished
