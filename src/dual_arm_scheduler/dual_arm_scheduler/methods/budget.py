"""Planning budgets counted in work instead of wall time.

The searching methods (`+ls`, `rl`, `portfolio`) stop on wall-clock budgets by default: what
a plan is worth depends on how much search the machine affords in that time, so the same method
on the same cost model plans differently under load, on another machine, or through the
scheduler node instead of in-process. With a `WorkBudget` they stop after a fixed amount of work
(sampled rollouts, local-search moves) and no clock is read to decide anything: the same method,
model and start state give the same plan everywhere. That is what makes the node path and the
benchmark comparable plan for plan, and a benchmark reproducible on another machine; the planning
time then varies instead of the plan.

The default amounts are about what the time budgets buy at n = 20 on this project's 2-core
machine; at n = 40 a work-budgeted plan takes longer than the time-budgeted one.
"""

from __future__ import annotations

from dataclasses import dataclass

BUDGET_MODES = ("time", "work")


@dataclass(frozen=True)
class WorkBudget:
    """search_samples / replan_search_samples: the RL search's sampled rollouts per view, first
    plan / each re-plan; ls_moves / replan_ls_moves: the local search's moves tried, first plan /
    each re-plan."""

    search_samples: int = 16
    replan_search_samples: int = 4
    ls_moves: int = 20_000
    replan_ls_moves: int = 2_000

    def __post_init__(self) -> None:
        if min(self.search_samples, self.replan_search_samples, self.ls_moves, self.replan_ls_moves) < 0:
            raise ValueError("WorkBudget amounts must be >= 0")


def budget_of(mode: str) -> WorkBudget | None:
    """The budget of a mode name: None for 'time' (the methods' wall-clock budgets), the default
    `WorkBudget` for 'work'; ValueError naming the modes otherwise."""
    if mode not in BUDGET_MODES:
        raise ValueError(f"unknown planning budget {mode!r}: expected one of {', '.join(BUDGET_MODES)}")
    return WorkBudget() if mode == "work" else None
