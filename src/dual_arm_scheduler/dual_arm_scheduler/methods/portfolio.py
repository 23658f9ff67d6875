"""Portfolio: several solvers plan from the same state, and the plan the cost model prices lowest wins.

No one method is best on every instance. On the Table I benchmark (oracle-executed, 100 instances per
set) the RL search's plan beats perfect matching + TSP on most instances up to n = 10 and on a
minority from n = 30 on, but on a share at every n. Both plans are priced under the planning cost
model (eq. 1, return home included, `common.sequence_cost`); their cells are already in the model's
cache, so the choice costs one solve of each. Wrapped in the local search
(`local_search.LocalSearchSolver`, joint budget), the chosen plan is then improved.

Time: solvers with a fixed cost (matching + TSP) run first; a *budgeted* solver (one whose `solve`
takes `time_budget_s`, the RL search) gets what is left of the portfolio's budget. The RL search's
plan rarely wins at n = 40, where matching alone takes 0.5 s, and the local search on the winner
is the better use of the rest of the time there.

The order of `solvers` breaks ties and is the fallback: when no plan completes under the model (the
RL search then returns its furthest rollout into a dead end), the first solver's partial plan is kept.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.problem import RearrangementInstance
from dual_arm_scheduler.core.state import RearrangementState
from dual_arm_scheduler.methods.budget import waited_s
from dual_arm_scheduler.methods.common import LocationCosts, Solver, sequence_cost

Seq = list[tuple[int, int]]


@dataclass(frozen=True)
class PortfolioConfig:
    """time_budget_s: the first solve's wall time for all solvers together (what a budgeted solver
    may use is this minus what the others took, at least min_budget_s); replan_budget_s: the same
    for each later solve (a re-plan after a failure or a step-back)."""

    time_budget_s: float = 1.0
    replan_budget_s: float = 0.2
    min_budget_s: float = 0.05

    def __post_init__(self) -> None:
        if min(self.time_budget_s, self.replan_budget_s, self.min_budget_s) <= 0:
            raise ValueError("PortfolioConfig budgets must be > 0")


class PortfolioSolver:
    """`common.Solver`: every solver's plan from `start`, the cheapest under the model returned.

    A plan whose first action the mask forbids ranks after every plan whose first action is allowed
    (the planning loop would have to split it); among those, finite costs before infinite ones,
    then the lower cost, then the earlier solver. `wins` counts, per solver name, the solves it won.
    """

    def __init__(self, solvers: Sequence[Solver], config: PortfolioConfig = PortfolioConfig(),
                 name: str = "portfolio") -> None:
        if not solvers:
            raise ValueError("a portfolio needs at least one solver")
        self.solvers, self.config, self.name = list(solvers), config, name
        self.wins: Counter[str] = Counter()
        self.last_reason = ""

    def prepare(self, instance: RearrangementInstance, model: CostModel) -> None:
        for solver in self.solvers:
            solver.prepare(instance, model)
        self.costs = LocationCosts(instance, model)
        self.wins = Counter()
        self._solves = 0
        self._started_s: float | None = None
        self._stop_by_s: float | None = None

    def count_budget_from(self, started_s: float) -> None:
        """The first solve's budget counts from ``started_s`` (`budget.waited_s`); the budgeted
        solvers get what is left of it, as always."""
        self._started_s = started_s

    def stop_by(self, deadline_s: float) -> None:
        """The next solve ends by ``deadline_s`` (the joint budget's end, from the local search
        around it): the budgeted solvers' work under way stops then (``RLSolver.stop_by``). Without
        it the deadline is the end of this solve's own budget."""
        self._stop_by_s = deadline_s

    def _plans(self, start: RearrangementState, first_mask: np.ndarray) -> list[tuple[int, Solver, Seq | None]]:
        """(rank in `solvers`, solver, its plan), the fixed-cost solvers run first."""
        t0 = time.perf_counter()
        budget_s = self.config.time_budget_s - waited_s(self._started_s, t0) if self._solves == 0 \
            else self.config.replan_budget_s
        self._solves += 1
        deadline_s = self._stop_by_s if self._stop_by_s is not None else t0 + budget_s
        self._stop_by_s = None
        run_order = sorted(enumerate(self.solvers), key=lambda r: bool(getattr(r[1], "budgeted", False)))
        plans = []
        for rank, solver in run_order:
            if getattr(solver, "budgeted", False):
                left_s = max(budget_s - (time.perf_counter() - t0), self.config.min_budget_s)
                cap_s = left_s if np.isfinite(left_s) else None      # no time budget: the solver's own
                if cap_s is not None and np.isfinite(deadline_s) and hasattr(solver, "stop_by"):
                    solver.stop_by(deadline_s)
                plans.append((rank, solver, solver.solve(start, first_mask, time_budget_s=cap_s)))
            else:
                plans.append((rank, solver, solver.solve(start, first_mask)))
        return plans

    def solve(self, start: RearrangementState, first_mask: np.ndarray) -> Seq | None:
        ranked, reasons = [], []
        for rank, solver, plan in self._plans(start, first_mask):
            if not plan:
                reasons.append(f"{solver.name}: {getattr(solver, 'last_reason', '') or 'no plan'}")
                continue
            cost_s = sequence_cost(self.costs, plan, start)
            key = (not bool(first_mask[plan[0]]), not np.isfinite(cost_s), cost_s, rank)
            ranked.append((key, solver.name, plan))
        if not ranked:
            self.last_reason = "; ".join(reasons)
            return None
        _, winner, plan = min(ranked, key=lambda r: r[0])
        self.wins[winner] += 1
        return plan
