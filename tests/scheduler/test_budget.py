"""Work budgets: the searching methods plan the same schedule whatever the clock says."""
from __future__ import annotations

import pytest

from dual_arm_scheduler.core.costs import EuclideanCostModel
from dual_arm_scheduler.core.planning import PlanningConfig, run_planning
from dual_arm_scheduler.core.problem import sample_geometric_instance
from dual_arm_scheduler.methods import BUDGET_MODES, WorkBudget, budget_of, make_allocator
from harness import slow_the_searches

BUDGETED = ["matching+ls", "greedy+ls", "rl", "rl+ls", "portfolio+ls"]
SMALL = WorkBudget(search_cells=20_000, replan_search_cells=5_000, ls_moves=2_000, replan_ls_moves=200)


def _plan(method: str, budget: WorkBudget | None):
    inst = sample_geometric_instance(8, 3)
    model = EuclideanCostModel.from_instance(inst)
    schedule = run_planning(inst, model, make_allocator(method, "", budget), config=PlanningConfig(time_limit_s=600.0))
    assert schedule.success, schedule.reason
    return schedule.steps, schedule.predicted_cost_s


@pytest.fixture
def racing_clock(monkeypatch):
    """Each read of the searches' clock is 10 s after the last: any wall-clock budget is spent at
    its first look."""
    slow_the_searches(monkeypatch, 10.0, real=False)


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
    _, cost_s = _plan("matching+ls", SMALL)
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


def test_the_eval_cli_takes_every_budget_mode():
    """`dual-arm-eval run --planning-budget` spells the modes out (its start stays light): they
    must be `BUDGET_MODES`."""
    from dual_arm_scheduler.tools.evaluation import build_parser

    for mode in BUDGET_MODES:
        assert build_parser().parse_args(["run", "--planning-budget", mode]).planning_budget == mode
    with pytest.raises(SystemExit):
        build_parser().parse_args(["run", "--planning-budget", "cycles"])
