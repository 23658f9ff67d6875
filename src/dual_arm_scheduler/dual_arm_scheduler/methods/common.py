"""What every baseline shares: cached cost lookups, sequence evaluation, and the two adapters
between offline plans and the online planning loop.

- A `Solver` plans a whole sequence of joint actions from a state (exact DP, matching, mTSP, local
  search). `PlanFollower` turns it into an `Allocator` for `planning.run_planning`: it follows the
  plan while the plan stays legal and re-plans (or gives up, if told not to repair) when it does not.
- An `Allocator` decides step by step (greedy, the RL policy). `AllocatorSolver` turns it into a
  `Solver` by running it in the planning loop on the cost model, so that e.g. local search can
  improve any method's plan.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.planning import Allocator, PlanAbandoned, PlanningConfig, run_planning
from dual_arm_scheduler.core.problem import CostMatrix, RearrangementInstance
from dual_arm_scheduler.core.state import RearrangementState, advance, task_to_cell


class LocationCosts:
    """Per-location-pair cost matrices of a model, fetched once and cached.

    `get(l, r)` -> (cost_s [n+1, n+1], legal [n+1, n+1]): step cost c_mv + c_tf (inf where not
    legal) and the static hard rules AND the model's feasibility (done tasks not applied: that is
    the caller's state). Locations in the model's form (-1 = home).

    `steps(keys)` prices single joint actions (l, r, i, j) the same way; with a model that offers
    `step_cells` (the learned predictor) only the asked-for cells are computed, which is what local
    search needs, since each move visits a few new location pairs.
    """

    def __init__(self, instance: RearrangementInstance, model: CostModel) -> None:
        self.instance, self.model, self.n = instance, model, instance.n
        self._cache: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._cells: dict[tuple[int, int, int, int], float] = {}
        self._home: dict[tuple[int, int], float] = {}

    def get(self, loc_left: int, loc_right: int) -> tuple[np.ndarray, np.ndarray]:
        key = (int(loc_left), int(loc_right))
        if key not in self._cache:
            t_s, t_ok = self.model.transit(*key)
            f_s, f_ok = self.model.transfer(*key)
            legal = self.instance.static_mask & np.asarray(t_ok, bool) & np.asarray(f_ok, bool)
            self._cache[key] = (np.where(legal, t_s + f_s, np.inf), legal)
        return self._cache[key]

    def steps(self, keys: list[tuple[int, int, int, int]]) -> list[float]:
        """Step cost (inf = not legal) of each joint action (loc_left, loc_right, cell_i, cell_j)."""
        missing = [k for k in dict.fromkeys(keys) if k not in self._cells and k[:2] not in self._cache]
        if missing and hasattr(self.model, "step_cells"):
            cols = np.array(missing, np.int64).T
            cost_s, ok = self.model.step_cells(cols[0], cols[1], cols[2], cols[3])
            ok &= self.instance.static_mask[cols[2], cols[3]]
            self._cells.update(zip(missing, np.where(ok, cost_s, np.inf).tolist()))
        out = []
        for k in keys:
            if k in self._cells:
                out.append(self._cells[k])
            else:
                out.append(float(self.get(k[0], k[1])[0][k[2], k[3]]))
        return out

    def return_home_s(self, loc_left: int, loc_right: int) -> float:
        key = (int(loc_left), int(loc_right))
        if key not in self._home:
            cost, ok = self.model.return_home(*key)
            self._home[key] = float(cost) if ok else float("inf")
        return self._home[key]


def _sequence_keys(costs: LocationCosts, actions: list[tuple[int, int]], start: RearrangementState):
    """The (loc_left, loc_right, i, j) of each step and the final locations, or None when a step
    takes a done task, breaks a static hard rule, or tasks are left undone (no model needed)."""
    n = costs.n
    done = [bool(d) for d in start.done] + [False]   # cell n (idle) is never done
    loc = [int(start.loc[0]), int(start.loc[1])]
    static = costs.instance.static_mask
    keys = []
    for i, j in actions:   # the locations follow from the actions alone
        if done[i] or done[j] or not static[i, j]:
            return None
        keys.append((loc[0], loc[1], int(i), int(j)))
        advance(done, loc, (i, j), n)   # RearrangementState.update's rule, in place (hot loop)
    return (keys, loc) if all(done[:n]) else None


def sequence_costs(costs: LocationCosts, sequences: list[list[tuple[int, int]]], start: RearrangementState) -> list[float]:
    """Cumulative cost (eq. 1, return home included) of each action sequence (cell indices) from
    `start` under the cached model; inf where an action is illegal or tasks are left undone. The
    cells no sequence has priced yet are priced in one model call (local search evaluates its
    moves in batches)."""
    walks = [_sequence_keys(costs, seq, start) for seq in sequences]
    step_s = costs.steps([k for w in walks if w for k in w[0]])
    out, at = [], 0
    for w in walks:
        if w is None:
            out.append(float("inf"))
            continue
        keys, loc = w
        out.append(float(sum(step_s[at:at + len(keys)])) + costs.return_home_s(loc[0], loc[1]))
        at += len(keys)
    return out


def sequence_cost(costs: LocationCosts, actions: list[tuple[int, int]], start: RearrangementState) -> float:
    """`sequence_costs` of one sequence."""
    return sequence_costs(costs, [actions], start)[0]


class Solver(Protocol):
    """An offline method: a whole sequence of joint actions from a state."""

    name: str

    def prepare(self, instance: RearrangementInstance, model: CostModel) -> None:
        """Build whatever the method needs for this instance (caches, tables)."""
        ...

    def solve(self, start: RearrangementState, first_mask: np.ndarray) -> list[tuple[int, int]] | None:
        """Cell-index joint actions from `start` to done; the first must obey `first_mask` where
        the method can honour it (a mask of legal, not-yet-failed actions at `start`). None: no plan."""
        ...


REPAIR_MODES = ("replan", "none")


class PlanFollower:
    """An offline `Solver` as an `Allocator`: follow the plan; re-plan when it breaks.

    repair='replan': when the next planned action is masked (it failed, or the model forbids it)
        or the loop stepped back to a state off the plan, call the solver again from the current
        state; if its first action is still masked, split the pair (one arm at a time); else
        report a dead end (the loop steps back).
    repair='none': the plan is executed as it is; the first break ends the run (`PlanAbandoned`).
        How the paper runs classical mTSP: its failures are the point.
    """

    def __init__(self, solver: Solver, repair: str = "replan", name: str | None = None) -> None:
        if repair not in REPAIR_MODES:
            raise ValueError(f"repair must be one of {REPAIR_MODES}, got {repair!r}")
        self.solver, self.repair = solver, repair
        self.name = name or solver.name
        self._plan: list[tuple[int, int]] = []
        self._expect: tuple | None = None
        self._last: tuple | None = None
        self.replans = 0

    def reset(self, instance: RearrangementInstance, model: CostModel) -> None:
        self.instance = instance
        self.solver.prepare(instance, model)
        self._plan, self._expect, self._last, self.replans = [], None, None, 0

    def count_budget_from(self, started_s: float) -> None:
        """The first plan's wall-clock budgets count from ``started_s`` (``budget.waited_s``), for
        a solver that has budgets (``LocalSearchSolver``, ``PortfolioSolver``, ``RLSolver``)."""
        if hasattr(self.solver, "count_budget_from"):
            self.solver.count_budget_from(started_s)

    def _advance(self, state: RearrangementState, action: tuple[int, int]) -> tuple[int, int]:
        self._expect = state.update(action).key()
        self._last = (state.key(), action)
        return action

    def propose(self, instance: RearrangementInstance, state: RearrangementState,
                matrix: CostMatrix) -> tuple[int, int] | None:
        n = instance.n
        key = state.key()
        started = self._expect is not None
        rejected = self._last is not None and self._last[0] == key  # asked again: our action failed
        on_plan = not rejected and self._expect == key and bool(self._plan)
        if on_plan and matrix.mask[self._plan[0]]:
            return self._advance(state, self._plan.pop(0))
        if started and self.repair == "none":
            done = f"{int(np.sum(state.done))}/{n} done"
            if rejected:
                raise PlanAbandoned(f"planned action {self._last[1]} failed at {done} (no repair)")
            if on_plan:
                raise PlanAbandoned(f"planned action {self._plan[0]} is infeasible at {done} (no repair)")
            raise PlanAbandoned(f"stepped back off the plan at {done} (no repair)")
        if started:
            self.replans += 1
        plan = self.solver.solve(state, matrix.mask)
        if not plan:
            if self.repair == "none" or not started:  # nothing to step back to from the start
                why = getattr(self.solver, "last_reason", "")
                raise PlanAbandoned(f"{self.name} found no plan" + (f" ({why})" if why else ""))
            return None
        first, rest = plan[0], list(plan[1:])
        if matrix.mask[first]:
            self._plan = rest
            return self._advance(state, first)
        if self.repair == "none":
            raise PlanAbandoned(f"first planned action {first} is infeasible (no repair)")
        i, j = first
        for piece, other in (((i, n), (n, j)), ((n, j), (i, n))):
            if piece != (n, n) and matrix.mask[piece]:
                self._plan = ([other] if other != (n, n) else []) + rest
                return self._advance(state, piece)
        return None


class AllocatorSolver:
    """A step-by-step `Allocator` as a `Solver`: run it in the planning loop on the cost model
    (step-back on the model's dead ends) and return the sequence it took."""

    def __init__(self, allocator: Allocator, config: PlanningConfig = PlanningConfig()) -> None:
        self.allocator, self.config = allocator, config
        self.name = allocator.name
        self.last_reason = ""  # why the last solve found no plan

    def prepare(self, instance: RearrangementInstance, model: CostModel) -> None:
        self.instance, self.model = instance, model
        self.allocator.reset(instance, model)

    def solve(self, start: RearrangementState, first_mask: np.ndarray) -> list[tuple[int, int]] | None:
        banned = {start.key(): {tuple(int(x) for x in a) for a in np.argwhere(~first_mask)}}
        sched = run_planning(self.instance, self.model, self.allocator, config=self.config,
                             start=start, banned=banned, reset_allocator=False)
        if not sched.success:
            self.last_reason = sched.reason
            return None
        n = self.instance.n
        return [(task_to_cell(a, n), task_to_cell(b, n)) for a, b in sched.steps]
