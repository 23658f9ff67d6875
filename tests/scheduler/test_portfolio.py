"""The portfolio solver: the cheapest plan under the model wins, budgets, fallbacks."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from dual_arm_scheduler.methods import AllocatorSolver, GreedyAllocator, LocationCosts, MatchingSolver, sequence_cost
from dual_arm_scheduler.methods.portfolio import PortfolioConfig, PortfolioSolver
from dual_arm_scheduler.core.costs import EuclideanCostModel
from dual_arm_scheduler.methods import make_allocator, method_names
from dual_arm_scheduler.core.planning import run_planning
from dual_arm_scheduler.core.problem import initial_state, sample_geometric_instance
from harness import slow_the_searches


def make(n: int, seed: int):
    inst = sample_geometric_instance(n, seed)
    return inst, EuclideanCostModel.from_instance(inst)


class FixedSolver:
    """A solver that always hands back the same plan after `delay_s` (records the budgets it got)."""

    def __init__(self, name: str, plan, delay_s: float = 0.0, budgeted: bool = False) -> None:
        self.name, self.plan, self.delay_s, self.budgeted = name, plan, delay_s, budgeted
        self.budgets: list[float] = []
        self.calls_at: list[float] = []

    def prepare(self, instance, model) -> None:
        pass

    def solve(self, start, first_mask, time_budget_s=None):
        self.calls_at.append(time.perf_counter())
        if time_budget_s is not None:
            self.budgets.append(time_budget_s)
        time.sleep(self.delay_s)
        return list(self.plan) if self.plan is not None else None


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_portfolio_keeps_the_plan_the_model_prices_lowest(seed):
    inst, model = make(7, seed)
    start = initial_state(inst)
    mask = np.ones((8, 8), bool)
    solvers = [MatchingSolver(), AllocatorSolver(GreedyAllocator())]
    plans = []
    for solver in solvers:
        solver.prepare(inst, model)
        plans.append(solver.solve(start, mask))
    costs = LocationCosts(inst, model)
    cost_s = [sequence_cost(costs, p, start) for p in plans]
    assert all(np.isfinite(cost_s))

    portfolio = PortfolioSolver([MatchingSolver(), AllocatorSolver(GreedyAllocator())])
    portfolio.prepare(inst, model)
    chosen = portfolio.solve(start, mask)
    best = int(np.argmin(cost_s))
    assert chosen == plans[best]
    assert sequence_cost(costs, chosen, start) == pytest.approx(min(cost_s))
    assert portfolio.wins == {solvers[best].name: 1}


def serial_plans(inst):
    """Two complete plans, one arm at a time (no safety rule applies), in opposite orders."""
    n = inst.n
    serial = [(t, n) if inst.reachable[0, t] else (n, t) for t in range(n)]
    return serial, serial[::-1]


def test_a_plan_whose_first_action_is_masked_ranks_after_an_allowed_one():
    inst, model = make(4, 3)
    start = initial_state(inst)
    plan_a, plan_b = serial_plans(inst)
    costs = LocationCosts(inst, model)
    cheap, dear = sorted([plan_a, plan_b], key=lambda p: sequence_cost(costs, p, start))
    assert sequence_cost(costs, cheap, start) < sequence_cost(costs, dear, start)
    mask = np.ones((5, 5), bool)
    portfolio = PortfolioSolver([FixedSolver("cheap", cheap), FixedSolver("dear", dear)])
    portfolio.prepare(inst, model)
    assert portfolio.solve(start, mask) == cheap
    mask[cheap[0]] = False            # the cheaper plan's first action failed at this state
    assert portfolio.solve(start, mask) == dear
    assert portfolio.wins == {"cheap": 1, "dear": 1}


def test_an_incomplete_plan_is_only_the_fallback_and_the_first_solver_breaks_ties():
    inst, model = make(4, 3)
    start = initial_state(inst)
    mask = np.ones((5, 5), bool)
    complete, _ = serial_plans(inst)
    partial = complete[:1]
    assert np.isfinite(sequence_cost(LocationCosts(inst, model), complete, start))
    portfolio = PortfolioSolver([FixedSolver("partial", partial), FixedSolver("complete", complete)])
    portfolio.prepare(inst, model)
    assert portfolio.solve(start, mask) == complete
    twins = PortfolioSolver([FixedSolver("first", partial), FixedSolver("second", complete[:2])])
    twins.prepare(inst, model)
    assert twins.solve(start, mask) == partial      # both incomplete (inf): the first solver's


def test_a_budgeted_solver_runs_last_with_what_the_others_left():
    inst, model = make(4, 3)
    start = initial_state(inst)
    mask = np.ones((5, 5), bool)
    plan_a, plan_b = serial_plans(inst)
    budgeted = FixedSolver("search", plan_a, budgeted=True)
    fixed = FixedSolver("matching", plan_b, delay_s=0.1)
    config = PortfolioConfig(time_budget_s=0.4, replan_budget_s=0.15, min_budget_s=0.02)
    portfolio = PortfolioSolver([budgeted, fixed], config)   # listed first, run last
    portfolio.prepare(inst, model)
    portfolio.solve(start, mask)
    assert fixed.calls_at[0] < budgeted.calls_at[0]
    # what matching's 0.1 s (or more, on a loaded machine) left of the 0.4 s, at the call
    fixed_took_s = budgeted.calls_at[0] - fixed.calls_at[0]
    assert budgeted.budgets[0] == pytest.approx(0.4 - fixed_took_s, abs=0.01)
    assert budgeted.budgets[0] <= 0.3
    portfolio.solve(start, mask)                             # a re-plan: its own, smaller budget
    fixed_took_s = budgeted.calls_at[1] - fixed.calls_at[1]
    assert budgeted.budgets[1] == pytest.approx(max(0.15 - fixed_took_s, config.min_budget_s), abs=0.01)
    assert budgeted.budgets[1] <= 0.05
    portfolio.prepare(inst, model)                           # a new run starts with the first budget
    portfolio.solve(start, mask)
    assert budgeted.budgets[2] > 0.2


def test_no_plan_from_any_solver_says_why():
    inst, model = make(4, 3)
    portfolio = PortfolioSolver([FixedSolver("a", None), FixedSolver("b", None)])
    portfolio.prepare(inst, model)
    assert portfolio.solve(initial_state(inst), np.ones((5, 5), bool)) is None
    assert "a: no plan" in portfolio.last_reason and "b: no plan" in portfolio.last_reason
    with pytest.raises(ValueError):
        PortfolioSolver([])
    with pytest.raises(ValueError):
        PortfolioConfig(replan_budget_s=0)


def test_portfolio_methods_are_named_and_plan_complete_schedules():
    assert {"portfolio", "portfolio+ls"} <= set(method_names())
    inst, model = make(6, 5)
    for name in ("portfolio", "portfolio+ls"):
        alloc = make_allocator(name)
        assert alloc.name == name
        sched = run_planning(inst, model, alloc)
        assert sched.success, sched.reason
        assert sched.tasks_done == 6


def test_on_a_starved_machine_the_portfolio_falls_back_on_matching_not_on_a_dead_end(monkeypatch):
    """Found in the Panda cell's calibration run on a loaded machine: n = 10 instance 4, where
    matching's first plan and the search's greedy rollout both break under the model. Falling back
    on the search's rollout (a dead end) used up the 200 step-backs in 51 s; matching's partial
    plan is repaired by re-planning, as plain `matching` solves the instance."""
    from dual_arm_scheduler.learning.predictor.inference import CostPredictor, PredictedCostModel, table_cost_model
    from dual_arm_scheduler.core.planning import PlanningConfig
    from dual_arm_scheduler.core.problem import RearrangementInstance
    from dual_arm_scheduler.paths import package_data_dir, shipped_model
    from dual_arm_scheduler.tools.evaluation import load_set
    from dual_arm_sim.cell import Cell, load_cell_config
    from dual_arm_sim.motion import MotionOracle, OracleConfig
    from dual_arm_sim.scenario import scenario_from_dict

    panda = Cell(load_cell_config(str(Path(__file__).resolve().parents[2] / "src" / "dual_arm_sim" / "config" / "cell_panda.yaml")))
    try:
        cell_hash = panda.config.config_hash()
        scenario = scenario_from_dict(load_set(package_data_dir("models") / "cell_panda" / "sets" / "table1_n10.json")[4])
        oracle = MotionOracle(panda, scenario, OracleConfig(build_trajectories=False))
        instance = RearrangementInstance.from_scenario(scenario, panda, oracle)
        predictor = CostPredictor.load(shipped_model("cost_predictor.pt", cell_hash), threads=1)
        model = table_cost_model(PredictedCostModel.from_oracle(predictor, oracle), instance)
        slow_the_searches(monkeypatch, 0.02)   # each clock read 20 ms late: a heavily loaded machine
        schedule = run_planning(instance, model, make_allocator("portfolio+ls", str(shipped_model("allocator.pt", cell_hash))),
                                config=PlanningConfig(time_limit_s=120.0))
        assert schedule.success, schedule.reason
        assert schedule.step_backs < 20
    finally:
        panda.close()
