"""The state of a rearrangement and its one transition, with the index helpers around it.

Modelled on attention-learn-to-route's `StateTSP`: a state knows how to `update` itself with an
action and which actions its `mask` allows. Every consumer goes through it: the planning loops
(`core/planning.py`, `core/online.py`), the batched training environment (`core/problem.py`), the
RL search's rollouts (`methods/rl.py`), the baselines and local search (`methods/*`) and the
scheduler node.

Index conventions (docs/core_api.md):

- a *cell* addresses the (n+1) x (n+1) cost matrix: 0..n-1 = task index, n = idle. Joint actions
  of the state, the environment and the methods are pairs of cells (left, right);
- a *task index* form uses `IDLE = -1` for idle (schedules, the oracle): `cell_to_task` /
  `task_to_cell` convert;
- a *location* is `HOME = -1` or the index of the last task the arm placed; tables and tensors
  index locations with home at n instead: `loc_index` / `index_loc` convert.

Two classes share the transition: `RearrangementState` (one instance, numpy, immutable) and
`BatchedState` (B instances, torch, for the environment and the RL rollouts). They are separate so
the scalar path stays cheap in local search's inner loop, and they share the rule code: both decide
which arm takes a task with `takes_task`, and both mask with `dual_arm_sim.rules.mask_done`
(tests/scheduler/test_state.py checks that they agree on random rollouts).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch

from dual_arm_sim.rules import HOME, IDLE, global_mask, mask_done

__all__ = [
    "HOME", "IDLE", "BatchedState", "RearrangementState", "advance", "cell_to_task", "index_loc",
    "initial_state", "loc_index", "loc_indices", "takes_task", "task_to_cell",
]


# ---------------------------------------------------------------------------------------------
# Index helpers
# ---------------------------------------------------------------------------------------------
def takes_task(cell: Any, n: int) -> Any:
    """Whether matrix cell `cell` is a task (not idle); ints, numpy arrays or tensors."""
    return cell < n


def cell_to_task(cell: int, n: int) -> int:
    """Cost-matrix cell -> task index (`IDLE` for the idle cell n)."""
    return int(cell) if takes_task(int(cell), n) else IDLE


def task_to_cell(task: int, n: int) -> int:
    """Task index (or `IDLE`) -> cost-matrix cell (n for idle)."""
    return n if int(task) == IDLE else int(task)


def loc_index(loc: int, n: int) -> int:
    """Location (`HOME` = -1, else a task index) -> table index (n = home)."""
    return n if int(loc) == HOME else int(loc)


def index_loc(index: int, n: int) -> int:
    """Table index (n = home) -> location (`HOME` = -1, else a task index)."""
    return HOME if int(index) == n else int(index)


def loc_indices(locs: np.ndarray, n: int) -> np.ndarray:
    """`loc_index` element-wise over an integer array of locations."""
    locs = np.asarray(locs, np.int64)
    return np.where(locs == HOME, n, locs)


def index_locs(indices: np.ndarray, n: int) -> np.ndarray:
    """`index_loc` element-wise over an integer array of table indices."""
    indices = np.asarray(indices, np.int64)
    return np.where(indices == n, HOME, indices)


# ---------------------------------------------------------------------------------------------
# The scalar state
# ---------------------------------------------------------------------------------------------
def advance(done: np.ndarray | list[bool], loc: list[int], action: tuple[int, int], n: int) -> None:
    """The transition in place: each arm that takes a task marks it done and rests at it
    afterwards; an idle arm stays where it is. `loc` in location form (`HOME` = -1)."""
    for arm, cell in enumerate(action):
        if takes_task(cell, n):
            done[cell] = True
            loc[arm] = int(cell)


@dataclass(frozen=True)
class RearrangementState:
    """One instance's discrete state (done tasks, both arms' locations) and the cost so far.

    Immutable: `update` returns the next state."""

    done: np.ndarray           # bool [n]
    loc: tuple[int, int]       # HOME = -1, else task index
    cost_s: float = 0.0        # cumulative so far

    @classmethod
    def initial(cls, n: int) -> "RearrangementState":
        """Nothing done, both arms home."""
        return cls(np.zeros(int(n), bool), (HOME, HOME), 0.0)

    @property
    def n(self) -> int:
        return int(np.asarray(self.done).shape[0])

    def key(self) -> tuple[bytes, int, int]:
        """Hashable identity of the discrete state (cost excluded): what step-back masks attach to."""
        return (np.asarray(self.done, bool).tobytes(), int(self.loc[0]), int(self.loc[1]))

    @property
    def complete(self) -> bool:
        return bool(np.all(self.done))

    def loc_indices(self) -> tuple[int, int]:
        """Both locations as table indices (n = home)."""
        n = self.n
        return loc_index(self.loc[0], n), loc_index(self.loc[1], n)

    def update(self, action: tuple[int, int], step_cost_s: float = 0.0) -> "RearrangementState":
        """The state after joint action `action` (cells, n = idle) that cost `step_cost_s`."""
        done = np.array(self.done, bool)
        loc = [int(self.loc[0]), int(self.loc[1])]
        advance(done, loc, (int(action[0]), int(action[1])), self.n)
        return RearrangementState(done, (loc[0], loc[1]), self.cost_s + float(step_cost_s))

    def at_locations(self, loc: tuple[int, int], step_cost_s: float = 0.0) -> "RearrangementState":
        """The same done tasks with the arms at `loc` (e.g. both home after a retreat)."""
        return RearrangementState(np.array(self.done, bool), (int(loc[0]), int(loc[1])),
                                  self.cost_s + float(step_cost_s))

    def mask(self, static_mask: np.ndarray, *feasible: np.ndarray | None) -> np.ndarray:
        """bool [n+1, n+1]: the joint actions legal here (`dual_arm_sim.rules.global_mask`), given
        the instance's `static_mask` and any cost model's feasibility masks at this state."""
        return global_mask(static_mask, self.done, *feasible)


def initial_state(instance_or_n: Any) -> RearrangementState:
    """Nothing done, both arms home (an instance with `.n`, or n itself)."""
    n = getattr(instance_or_n, "n", instance_or_n)
    return RearrangementState.initial(int(n))


# ---------------------------------------------------------------------------------------------
# The batched state
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BatchedState:
    """B states of equal n as tensors: the same transition as `RearrangementState.update` and the
    same mask rule, row by row, with no Python loop over rows.

    Locations are table indices (n = home) so they can index per-location tables directly."""

    done: torch.Tensor   # bool [B, n]
    loc: torch.Tensor    # long [B, 2], n = home

    @property
    def n(self) -> int:
        return int(self.done.shape[1])

    @classmethod
    def initial(cls, batch_size: int, n: int, device: str | torch.device = "cpu") -> "BatchedState":
        """Nothing done, both arms home, in every row."""
        return cls(torch.zeros(batch_size, n, dtype=torch.bool, device=device),
                   torch.full((batch_size, 2), n, dtype=torch.long, device=device))

    @classmethod
    def from_states(cls, states: Sequence[RearrangementState],
                    device: str | torch.device = "cpu") -> "BatchedState":
        """Rows of scalar states (equal n)."""
        done = torch.as_tensor(np.stack([np.asarray(s.done, bool) for s in states]), device=device)
        loc = torch.tensor([s.loc_indices() for s in states], dtype=torch.long, device=device)
        return cls(done, loc)

    def row(self, b: int) -> RearrangementState:
        """Row `b` as a scalar state (cost 0: costs are the caller's)."""
        n = self.n
        loc = self.loc[b].tolist()
        return RearrangementState(self.done[b].cpu().numpy().copy(), (index_loc(loc[0], n), index_loc(loc[1], n)))

    def update(self, actions: torch.Tensor, active: torch.Tensor | None = None) -> "BatchedState":
        """The states after joint actions `actions` long [B, 2] (cells, n = idle); rows where
        `active` (bool [B]) is False keep their state."""
        n = self.n
        actions = torch.as_tensor(actions, dtype=torch.long, device=self.done.device)
        take = takes_task(actions, n)                                       # [B, 2]
        if active is not None:
            take = take & active[:, None]
        rows = torch.arange(actions.shape[0], device=self.done.device)
        done = self.done.clone()
        loc = self.loc.clone()
        for arm in (0, 1):
            hit = take[:, arm]
            done[rows[hit], actions[hit, arm]] = True
            loc[hit, arm] = actions[hit, arm]
        return BatchedState(done, loc)

    def mask(self, static_mask: torch.Tensor, feasible: torch.Tensor | None = None) -> torch.Tensor:
        """bool [B, n+1, n+1]: `dual_arm_sim.rules.mask_done` of the static masks ([B] or shared)
        AND the per-row feasibility `feasible` [B, n+1, n+1] when given."""
        base = static_mask if feasible is None else static_mask & feasible
        base = base.expand(self.done.shape[0], self.n + 1, self.n + 1)
        return mask_done(base, self.done)
