"""Work budgets: the searching methods plan the same schedule whatever the clock says."""
from __future__ import annotations

import itertools
import time

import pytest

from dual_arm_scheduler.core.costs import EuclideanCostModel
from dual_arm_scheduler.core.planning import PlanningConfig, run_planning
from dual_arm_scheduler.core.problem import sample_geometric_instance
from dual_arm_scheduler.methods import WorkBudget, budget_of, local_search, make_allocator, portfolio, rl

BUDGETED = ["matching+ls", "greedy+ls", "rl", "rl+ls", "portfolio+ls"]
SMALL = WorkBudget(search_cells=20_000, replan_search_cells=5_000, ls_moves=2_000, replan_ls_moves=200)


def _plan(method: str, budget: WorkBudget | None):
    inst = sample_geometric_instance(8, 3)
    model = EuclideanCostModel.from_instance(inst)
    schedule = run_planning(inst, model, make_allocator(method, "", budget), config=PlanningConfig(time_limit_s=600.0))
    assert schedule.success, schedule.reason
    return schedule.steps, schedule.predicted_cost_s


class RacingTime:
    """The `time` module as the searches see it on a hopelessly slow machine: each read of the
    clock is 10 s after the last, so any wall-clock budget is spent at its first look."""

    def __init__(self) -> None:
        self._ticks = itertools.count(0.0, 10.0)

    def perf_counter(self) -> float:
        return next(self._ticks)

    def __getattr__(self, name: str):
        return getattr(time, name)


@pytest.fixture
def racing_clock(monkeypatch):
    """The searches' clock races (the planning loop's is left alone: it only bounds a run)."""
    for module in (local_search, portfolio, rl):
        monkeypatch.setattr(module, "time", RacingTime())


@pytest.mark.parametrize("method", BUDGETED)
def test_a_work_budget_plans_the_same_schedule_however_slow_the_machine(method, request):
    calm = _plan(method, SMALL)
    request.getfixturevalue("racing_clock")
    assert _plan(method, SMALL) == calm


def test_the_time_budget_is_what_a_racing_clock_cuts_short(racing_clock):
    """The control: on the wall-clock budget the local search gets no moves under the same clock,
    so the plan is the base method's own; the work budget's local search improves on it."""
    base = _plan("matching", None)
    assert _plan("matching+ls", None) == base
    steps, cost_s = _plan("matching+ls", SMALL)
    assert cost_s < base[1]


def test_budget_modes_are_named():
    assert budget_of("time") is None and budget_of("work") == WorkBudget()
    with pytest.raises(ValueError, match="expected one of time, work"):
        budget_of("cycles")
    with pytest.raises(ValueError, match=">= 0"):
        WorkBudget(ls_moves=-1)
    # the search's cells: a rollout reads (n+1)^2 cells at each of its n states, in each of 4 views
    budget = WorkBudget()
    assert [budget.samples_per_view(n, 4) for n in (6, 10, 20, 40)] == [68, 16, 2, 0]
    assert budget.samples_per_view(10, 4, replan=True) == 4
