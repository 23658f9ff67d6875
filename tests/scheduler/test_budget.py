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


# ------------------------------------------------------------------------------------------------
# A first plan's budgets counted from the request's arrival (`budget.waited_s`, `count_budget_from`)
# ------------------------------------------------------------------------------------------------
def test_waited_is_the_time_from_the_arrival_to_the_solve():
    from dual_arm_scheduler.methods.budget import waited_s

    assert waited_s(None, 12.0) == 0.0
    assert waited_s(10.5, 12.0) == pytest.approx(1.5)
    assert waited_s(12.5, 12.0) == 0.0      # an arrival after the solve started waited nothing


class _BudgetSpy:
    """A budgeted solver (one whose solve takes time_budget_s, as the RL search's): the budgets it
    was given, and a fixed plan."""

    name, budgeted = "spy", True

    def __init__(self, plan) -> None:
        self.plan, self.budgets = plan, []

    def prepare(self, instance, model) -> None:
        pass

    def solve(self, start, first_mask, time_budget_s=None):
        self.budgets.append(time_budget_s)
        return list(self.plan)


def _serial(inst):
    n = inst.n
    return [(t, n) if inst.reachable[0, t] else (n, t) for t in range(n)]


def test_the_portfolio_gives_its_budgeted_solver_what_the_wait_left_of_the_first_budget():
    import time

    import numpy as np

    from dual_arm_scheduler.core.state import initial_state
    from dual_arm_scheduler.methods.portfolio import PortfolioConfig, PortfolioSolver

    inst = sample_geometric_instance(5, 1)
    model = EuclideanCostModel.from_instance(inst)
    mask = np.ones((6, 6), bool)
    spy = _BudgetSpy(_serial(inst))
    portfolio = PortfolioSolver([spy], PortfolioConfig(time_budget_s=1.0, replan_budget_s=0.2))
    portfolio.prepare(inst, model)
    portfolio.solve(initial_state(inst), mask)
    assert 0.9 < spy.budgets[-1] <= 1.0               # no arrival given: the whole budget
    portfolio.prepare(inst, model)
    portfolio.count_budget_from(time.perf_counter() - 0.6)
    portfolio.solve(initial_state(inst), mask)
    assert 0.3 < spy.budgets[-1] <= 0.4               # 0.6 s of it spent waiting
    portfolio.solve(initial_state(inst), mask)
    assert 0.1 < spy.budgets[-1] <= 0.2               # a re-plan's budget: its own
    portfolio.prepare(inst, model)
    portfolio.count_budget_from(time.perf_counter() - 5.0)
    portfolio.solve(initial_state(inst), mask)
    assert spy.budgets[-1] == pytest.approx(portfolio.config.min_budget_s)   # spent: the floor


@pytest.mark.parametrize("joint", [True, False])
def test_the_local_search_improves_within_what_the_wait_left(joint, monkeypatch):
    import time

    import numpy as np

    from dual_arm_scheduler.core.state import initial_state
    from dual_arm_scheduler.methods import local_search
    from dual_arm_scheduler.methods.local_search import LocalSearchConfig, LocalSearchSolver

    budgets = []
    real_improve = local_search.improve

    def improve(costs, seq, start, first_mask, cfg):
        budgets.append(cfg.time_budget_s)
        return real_improve(costs, seq, start, first_mask, cfg)

    monkeypatch.setattr(local_search, "improve", improve)
    inst = sample_geometric_instance(6, 2)
    model = EuclideanCostModel.from_instance(inst)
    mask = np.ones((7, 7), bool)
    solver = LocalSearchSolver(_BudgetSpy(_serial(inst)),
                               LocalSearchConfig(time_budget_s=1.0, replan_budget_s=0.1, joint_budget=joint))
    solver.prepare(inst, model)
    solver.count_budget_from(time.perf_counter() - 0.7)
    plan = solver.solve(initial_state(inst), mask)
    assert plan and 0.2 < budgets[-1] <= 0.3                # 1.0 s less the 0.7 s waited
    solver.solve(initial_state(inst), mask)
    assert 0.05 <= budgets[-1] <= 0.1                       # a re-plan: no wait counted
    solver.prepare(inst, model)
    solver.solve(initial_state(inst), mask)
    assert 0.9 < budgets[-1] <= 1.0                         # prepared anew: no arrival


def test_the_rl_search_runs_only_its_first_round_when_the_wait_spent_its_budget():
    import time

    import numpy as np

    from dual_arm_scheduler.core.state import initial_state
    from dual_arm_scheduler.methods.rl import RLSolver, SearchConfig, load_cached_policy

    inst = sample_geometric_instance(8, 4)
    model = EuclideanCostModel.from_instance(inst)
    mask = np.ones((9, 9), bool)
    solver = RLSolver(load_cached_policy(), SearchConfig(samples=8, samples_per_round=2, time_budget_s=30.0))
    solver.prepare(inst, model)
    solver.solve(initial_state(inst), mask)
    rounds = solver.last.stats["rounds"]
    assert rounds > 1                                       # 30 s: every round fits
    solver.prepare(inst, model)
    solver.count_budget_from(time.perf_counter() - 60.0)    # the request waited longer than that
    plan = solver.solve(initial_state(inst), mask)
    assert plan and solver.last.stats["rounds"] == 1 < rounds


def test_the_planning_loop_hands_the_arrival_down_to_every_budgeted_layer():
    """run_planning(started_s=...) reaches the local search and the portfolio of 'portfolio+ls'
    (the portfolio caps its RL search with what is left, so that one counts nothing itself), and
    only with a reset: a re-plan of the rest of a run counts from its own start."""
    import time

    from dual_arm_scheduler.core.planning import ModelExecutor

    inst = sample_geometric_instance(6, 5)
    model = EuclideanCostModel.from_instance(inst)
    arrived_s = time.perf_counter() - 30.0
    follower = make_allocator("portfolio+ls")
    schedule = run_planning(inst, model, follower, ModelExecutor(inst, model), started_s=arrived_s)
    assert schedule.success
    ls, portfolio = follower.solver, follower.solver.base
    assert (ls._started_s, portfolio._started_s, portfolio.solvers[1].started_s) == (arrived_s, arrived_s, None)
    follower.reset(inst, model)
    run_planning(inst, model, follower, ModelExecutor(inst, model), started_s=arrived_s, reset_allocator=False)
    assert ls._started_s is None
    rl = make_allocator("rl")
    run_planning(inst, model, rl, ModelExecutor(inst, model), started_s=arrived_s)
    assert rl.solver.started_s == arrived_s


def test_the_online_loop_counts_only_its_first_plan_from_the_arrival():
    import time

    from dual_arm_scheduler.core.online import run_online
    from dual_arm_scheduler.core.planning import ModelExecutor

    inst = sample_geometric_instance(6, 6)
    model = EuclideanCostModel.from_instance(inst)
    arrived_s = time.perf_counter() - 30.0
    for started_s in (None, arrived_s):
        rl = make_allocator("rl")
        result = run_online(inst, model, rl, ModelExecutor(inst, model), started_s=started_s)
        assert result.success and rl.solver.started_s == started_s


def test_the_search_stops_the_rollouts_under_way_at_its_deadline(monkeypatch):
    """search(deadline_s=...): a rollout still under way then stops there and scores inf (inside a
    portfolio matching's plan stands in); without a deadline the greedy rollout always ends."""
    import numpy as np

    from dual_arm_scheduler.methods.rl import SearchConfig, load_cached_policy, search

    inst = sample_geometric_instance(12, 7)
    model = EuclideanCostModel.from_instance(inst)
    policy = load_cached_policy()
    slow_the_searches(monkeypatch, 0.2, real=False)     # the clock reads 0.2, 0.4, ... s
    config = SearchConfig(samples=0, views=1, time_budget_s=0.0)
    loose = search(policy, inst, model, config)
    far = search(policy, inst, model, config, deadline_s=1.0e9)
    assert np.isfinite(loose.cost_s) and len(loose.actions) >= inst.n // 2 and far.actions == loose.actions
    slow_the_searches(monkeypatch, 0.2, real=False)     # the clock from 0 again
    cut = search(policy, inst, model, config, deadline_s=1.5)
    assert cut.actions and 0 < len(cut.actions) < len(loose.actions)        # stopped part-way
    assert cut.actions == loose.actions[:len(cut.actions)] and np.isinf(cut.cost_s)


def test_the_joint_budgets_end_is_handed_down_to_the_search_inside_the_portfolio(monkeypatch):
    """'portfolio+ls': the local search's joint budget ends at arrival + 1.5 s; the portfolio hands
    that deadline to its capped RL search (plain 'portfolio': its own budget's end); the RL search
    alone has none (it must return a plan)."""
    import time

    from dual_arm_scheduler.core.planning import ModelExecutor
    from dual_arm_scheduler.methods import rl as rl_module
    from dual_arm_scheduler.methods.rl import PLAN_BUDGET_S

    deadlines = []
    real_search = rl_module.search

    def spy(*args, **kwargs):
        deadlines.append((time.perf_counter(), kwargs.get("deadline_s")))
        return real_search(*args, **kwargs)

    monkeypatch.setattr(rl_module, "search", spy)
    inst = sample_geometric_instance(6, 8)
    model = EuclideanCostModel.from_instance(inst)
    arrived_s = time.perf_counter() - 0.25
    run_planning(inst, model, make_allocator("portfolio+ls"), ModelExecutor(inst, model), started_s=arrived_s)
    assert deadlines[0][1] == pytest.approx(arrived_s + PLAN_BUDGET_S)
    deadlines.clear()
    run_planning(inst, model, make_allocator("portfolio"), ModelExecutor(inst, model))
    called_s, deadline_s = deadlines[0]
    assert 0.0 < deadline_s - called_s <= 1.0       # the portfolio's own 1 s, matching's time taken
    deadlines.clear()
    run_planning(inst, model, make_allocator("rl"), ModelExecutor(inst, model), started_s=arrived_s)
    assert deadlines[0][1] is None
