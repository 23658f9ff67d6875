"""Planning budgets counted in work instead of wall time.

The searching methods (`+ls`, `rl`, `portfolio`) stop on wall-clock budgets by default: what
a plan is worth depends on how much search the machine affords in that time, so the same method
on the same cost model plans differently under load, on another machine, or through the
scheduler node instead of in-process. With a `WorkBudget` they stop after a fixed amount of work
(sampled rollouts, local-search moves) and no clock is read to decide anything: the same method,
model and start state give the same plan everywhere. That is what makes the node path and the
benchmark comparable plan for plan, and a benchmark reproducible on another machine; the planning
time then varies instead of the plan.

The RL search's amount is counted in cost-model cells its rollouts read (a rollout reads the
(n+1)^2 cells of each of its n states), which is what its time goes into: at a fixed amount it
samples 16 rollouts per view at n = 10, 2 at n = 20 and none beyond the greedy ones at n = 40,
about what the wall-clock budget affords on this project's 2-core machine. The local search's is
counted in moves (20,000: at n = 40 about its time budget; earlier at small n, where it stalls).
"""

from __future__ import annotations

from dataclasses import dataclass

BUDGET_MODES = ("time", "work")


@dataclass(frozen=True)
class WorkBudget:
    """search_cells / replan_search_cells: the cost-model cells the RL search's sampled rollouts
    may read, first plan / each re-plan; ls_moves / replan_ls_moves: the local search's moves
    tried, first plan / each re-plan."""

    search_cells: int = 80_000
    replan_search_cells: int = 20_000
    ls_moves: int = 20_000
    replan_ls_moves: int = 2_000

    def __post_init__(self) -> None:
        if min(self.search_cells, self.replan_search_cells, self.ls_moves, self.replan_ls_moves) < 0:
            raise ValueError("WorkBudget amounts must be >= 0")

    def samples_per_view(self, n: int, views: int, replan: bool = False) -> int:
        """Sampled rollouts per view that fit the search's cells at n tasks (beside the greedy
        rollout of each view, which always runs)."""
        cells = self.replan_search_cells if replan else self.search_cells
        return cells // (max(views, 1) * max(n, 1) * (n + 1) ** 2)


def waited_s(started_s: float | None, solve_start_s: float) -> float:
    """What a first plan's wall-clock budget has already spent before its solve started: the time
    from the request's arrival (``started_s``, a ``time.perf_counter()`` instant; None = budgets
    count from the solve's start) to ``solve_start_s``. The scheduler node passes the arrival of a
    request that had to wait for its scenario's cost tables, so that the answer still comes within
    the budget (``core.planning.run_planning``'s ``started_s``)."""
    return 0.0 if started_s is None else max(0.0, solve_start_s - started_s)


def budget_of(mode: str) -> WorkBudget | None:
    """The budget of a mode name: None for 'time' (the methods' wall-clock budgets), the default
    `WorkBudget` for 'work'; ValueError naming the modes otherwise."""
    if mode not in BUDGET_MODES:
        raise ValueError(f"unknown planning budget {mode!r}: expected one of {', '.join(BUDGET_MODES)}")
    return WorkBudget() if mode == "work" else None
