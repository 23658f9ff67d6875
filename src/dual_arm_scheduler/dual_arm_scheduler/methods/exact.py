"""Exact search: dynamic programming over (done set, location_left, location_right).

The cost of a joint action depends only on the two arms' locations and the action, and the legal
actions only on the done set (plus the locations, through the model's feasibility). So the optimal
cost-to-go V(done, l, r) satisfies

    V(full, l, r) = c_rt(l, r)
    V(D, l, r)    = min over legal (i, j) of  c(l, r, i, j) + V(D + {i, j}, l', r')

with l' = i unless the left arm idles (likewise r'). The table has 2^n (n+1)^2 entries and each
takes a min over (n+1)^2 actions: O(2^n n^4) work, done layer by layer (descending number of done
tasks) with numpy over whole chunks of done sets at once. Only valid states are computed (an arm
rests at home or at a done task) and only useful actions (free tasks or idle), which divides the
work by about ten. The paper's exhaustive search needed more than 1000 s at n = 10; this takes
0.03 s there (Euclidean costs, one core of this 2-core machine): n = 14 1.4 s, n = 16 5.8 s,
n = 17 14 s, n = 18 36 s, so n = 18 (the `max_n` cap, ~1 GB of tables) is the largest within a
minute (bench/bench_table1.py measures it).

The whole cost-to-go table is kept, so re-planning from any state after a step-back is immediate.
The layers apply the state transition (`core.state`) to whole chunks of done bit sets at once;
`plan_from` walks the table with `RearrangementState.update` and `mask`, and the tests replay its
plans through the state (tests/scheduler/test_state.py, test_baselines.py's brute force).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.problem import RearrangementInstance
from dual_arm_scheduler.core.state import RearrangementState, index_locs


@dataclass(frozen=True)
class ExactConfig:
    """max_n: refuse larger instances (time grows as 2^n n^4, memory as 2^n n^2: 10 bytes per
    state, 1.1 GB at n = 18). chunk_elements: work-array size per numpy chunk (~40 bytes each)."""

    max_n: int = 18
    chunk_elements: int = 4_000_000


def joint_cost_tables(instance: RearrangementInstance, model: CostModel) -> tuple[np.ndarray, np.ndarray]:
    """Every step cost of an instance under a model, in one batched model call.

    Returns (cost [L, L, A, A], home_s [L, L]) with L = A = n + 1 (location index n = home, action
    index n = idle): cost[l, r, i, j] = c_mv + c_tf of joint action (i, j) from locations (l, r),
    inf where the hard rules or the model forbid it; home_s[l, r] = the return home, inf where
    infeasible. The DP and the lower bound read the same tables, so they price the same problem.
    """
    n = instance.n
    L = A = n + 1
    locs = index_locs(np.arange(L), n)
    ll, rr = np.meshgrid(locs, locs, indexing="ij")
    t_s, t_ok, f_s, f_ok = model.step_costs_batch(ll.ravel(), rr.ravel())
    legal = (np.asarray(t_ok, bool) & np.asarray(f_ok, bool)).reshape(L, L, A, A) & instance.static_mask[None, None]
    cost = np.where(legal, (np.asarray(t_s) + np.asarray(f_s)).reshape(L, L, A, A), np.inf)
    home = [model.return_home(int(a), int(b)) for a, b in zip(ll.ravel(), rr.ravel())]
    home_s = np.array([c if ok else np.inf for c, ok in home], float).reshape(L, L)
    return cost, home_s


class ExactValueTable:
    """The optimal cost-to-go of every state of one instance under one cost model."""

    def __init__(self, instance: RearrangementInstance, model: CostModel, config: ExactConfig = ExactConfig()) -> None:
        n = instance.n
        if n > config.max_n:
            raise ValueError(f"exact search refuses n={n}: above ExactConfig.max_n={config.max_n} (2^n n^4 work)")
        t0 = time.perf_counter()
        self.n, self.instance = n, instance
        L = n + 1  # locations: index n = home
        self.cost, home_s = joint_cost_tables(instance, model)

        full = (1 << n) - 1
        self.value = np.full((1 << n, L, L), np.inf)
        self.policy = np.zeros((1 << n, L, L), np.int16)                 # flat action index i * A + j (< 41^2)
        self.value[full] = home_s
        masks = np.arange(1 << n, dtype=np.int64)
        popcount = ((masks[:, None] >> np.arange(n)) & 1).sum(axis=1)
        for k in range(n - 1, -1, -1):
            self._layer(masks[popcount == k], k, config.chunk_elements)
        self.build_time_s = time.perf_counter() - t0

    def _layer(self, layer: np.ndarray, k: int, chunk_elements: int) -> None:
        """Fill V and the policy for every done set of `layer` (k tasks done each).

        Only valid states and useful actions are computed: an arm rests at home or at a done task
        (k + 1 locations), and takes a free task or idles (n - k + 1 choices), so a done set costs
        (k+1)^2 (n-k+1)^2 work instead of (n+1)^4.
        """
        n = self.n
        A = n + 1
        f = n - k
        per_mask = (k + 1) ** 2 * (f + 1) ** 2
        chunk = max(1, chunk_elements // per_mask)
        bit = np.array([1 << i for i in range(n)] + [0], np.int64)       # [A], idle adds nothing
        for c0 in range(0, len(layer), chunk):
            ms = layer[c0:c0 + chunk]                                     # [M]
            m = len(ms)
            bits = ((ms[:, None] >> np.arange(n)) & 1).astype(bool)       # [M, n]
            done_idx = np.argsort(~bits, axis=1, kind="stable")[:, :k]    # [M, k] done tasks
            free_idx = np.argsort(bits, axis=1, kind="stable")[:, :f]     # [M, f] free tasks
            home = np.full((m, 1), n)
            locs = np.concatenate([done_idx, home], axis=1)               # [M, k+1] (n = home)
            acts = np.concatenate([free_idx, home], axis=1)               # [M, f+1] (n = idle)
            cost = self.cost[locs[:, :, None, None, None], locs[:, None, :, None, None],
                             acts[:, None, None, :, None], acts[:, None, None, None, :]]  # [M, k+1, k+1, f+1, f+1]
            new = ms[:, None, None] | bit[acts][:, :, None] | bit[acts][:, None, :]      # [M, f+1, f+1]
            idle = acts == n                                              # [M, f+1]
            nxt = np.where(idle[:, None, :], locs[:, :, None], acts[:, None, :])         # [M, k+1, f+1]
            v_next = self.value[new[:, None, None, :, :], nxt[:, :, None, :, None], nxt[:, None, :, None, :]]
            q = (cost + v_next).reshape(m, k + 1, k + 1, (f + 1) ** 2)
            best = q.argmin(axis=-1)                                      # [M, k+1, k+1]
            bi, bj = np.divmod(best, f + 1)
            rows = np.arange(m)[:, None, None]
            flat = acts[rows, bi] * A + acts[rows, bj]
            li, ri = locs[:, :, None], locs[:, None, :]
            self.value[ms[:, None, None], li, ri] = np.take_along_axis(q, best[..., None], axis=-1)[..., 0]
            self.policy[ms[:, None, None], li, ri] = flat

    def _index(self, state: RearrangementState) -> tuple[int, int, int]:
        """(done bit set, left table index, right table index) of `state`."""
        mask = int(sum(1 << i for i in np.flatnonzero(state.done)))
        return (mask, *state.loc_indices())

    def cost_to_go(self, state: RearrangementState) -> float:
        """Optimal remaining cost (return home included) from `state`; inf when none exists."""
        return float(self.value[self._index(state)])

    def action_values(self, state: RearrangementState, feasible: np.ndarray | None = None) -> np.ndarray:
        """Q [A, A]: the optimal cost from `state` when its next joint action is (i, j), that
        action's cost plus the cost-to-go after it; inf where the action is not legal (or not in
        `feasible`). Its minimum is `cost_to_go(state)`. What an imitation learner is taught at
        every state it visits, ties and near-ties included."""
        n = self.n
        A = n + 1
        done_set, l, r = self._index(state)
        legal = state.mask(self.instance.static_mask, np.isfinite(self.cost[l, r]),
                           *(() if feasible is None else (feasible,)))
        bit = np.array([1 << i for i in range(n)] + [0], np.int64)        # idle adds nothing
        new = done_set | bit[:, None] | bit[None, :]
        cells = np.arange(A)
        next_l = np.where(cells == n, l, cells)[:, None]                  # an idle arm stays
        next_r = np.where(cells == n, r, cells)[None, :]
        q = self.cost[l, r] + self.value[new, next_l, next_r]
        return np.where(legal, q, np.inf)

    def plan_from(self, state: RearrangementState, first_mask: np.ndarray | None = None) -> list[tuple[int, int]] | None:
        """The optimal sequence from `state`; its first action restricted to `first_mask`."""
        A = self.n + 1
        cur = RearrangementState(np.array(state.done, bool), state.loc)
        actions: list[tuple[int, int]] = []
        if first_mask is not None and not cur.complete:
            q = self.action_values(cur, first_mask)
            flat = int(q.argmin())
            if not np.isfinite(q.flat[flat]):
                return None
            actions.append(divmod(flat, A))
            cur = cur.update(actions[-1])
        while not cur.complete:
            index = self._index(cur)
            if not np.isfinite(self.value[index]):
                return None
            actions.append(divmod(int(self.policy[index]), A))
            cur = cur.update(actions[-1])
        return actions


class ExactSolver:
    """`Solver` interface of the DP (see `common.Solver`)."""

    name = "exact"

    def __init__(self, config: ExactConfig = ExactConfig()) -> None:
        self.config = config
        self.table: ExactValueTable | None = None

    def prepare(self, instance: RearrangementInstance, model: CostModel) -> None:
        self.table = ExactValueTable(instance, model, self.config)

    def solve(self, start: RearrangementState, first_mask: np.ndarray) -> list[tuple[int, int]] | None:
        return self.table.plan_from(start, first_mask)
