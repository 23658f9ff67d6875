"""Every scheduling method behind one registry: the classical methods and the RL allocator.

`make_allocator(name)` is what the scheduler node's `method` parameter, the benchmark and the demo
call. Names: 'exact' (DP, `exact.py`), 'matching' (perfect matching + TSP, `matching.py`), 'mtsp'
(classical two-vehicle routing, `mtsp.py`), 'greedy' (`greedy.py`), 'rl' (the attention allocator's
search, `rl.py`; the shipped model or `allocator_model`), 'portfolio' (the RL search and matching
from the same state, the cheaper plan under the cost model kept, `portfolio.py`); any of them with
'+ls' appended for local search on the plan afterwards (`local_search.py`). Every method is a
`core.planning.Allocator` for the planning loops; `plan(name, instance, model)` runs a classical one
on the cost model alone and returns a `core.planning.Schedule`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.planning import Allocator, PlanningConfig, Schedule, run_planning
from dual_arm_scheduler.core.problem import RearrangementInstance
from dual_arm_scheduler.methods.budget import BUDGET_MODES, WorkBudget, budget_of
from dual_arm_scheduler.methods.common import AllocatorSolver, LocationCosts, PlanFollower, Solver, sequence_cost
from dual_arm_scheduler.methods.exact import ExactConfig, ExactSolver, ExactValueTable
from dual_arm_scheduler.methods.greedy import GreedyAllocator, GreedyConfig
from dual_arm_scheduler.methods.local_search import LocalSearchConfig, LocalSearchSolver, with_local_search, work_budgeted
from dual_arm_scheduler.methods.matching import MatchingConfig, MatchingSolver
from dual_arm_scheduler.methods.mtsp import MTSPConfig, MTSPSolver

BASE_METHODS = ("exact", "matching", "mtsp", "greedy")


@dataclass(frozen=True)
class MethodConfig:
    """Per-method settings, one field per method."""

    exact: ExactConfig = ExactConfig()
    matching: MatchingConfig = MatchingConfig()
    mtsp: MTSPConfig = MTSPConfig()
    greedy: GreedyConfig = GreedyConfig()
    local_search: LocalSearchConfig = field(default_factory=LocalSearchConfig)


def make_method(name: str, config: MethodConfig = MethodConfig()) -> Allocator:
    """The allocator of method `name` ('exact', 'matching', 'mtsp', 'greedy', each optionally
    with '+ls')."""
    base, _, suffix = name.partition("+")
    if base not in BASE_METHODS or suffix not in ("", "ls"):
        raise ValueError(f"unknown method {name!r}: expected one of {BASE_METHODS}, optionally with '+ls'")
    if base == "greedy":
        method: Allocator | Solver = GreedyAllocator(config.greedy)
    elif base == "exact":
        method = ExactSolver(config.exact)
    elif base == "matching":
        method = MatchingSolver(config.matching)
    else:
        method = MTSPSolver(config.mtsp)
    if suffix == "ls":
        alloc = with_local_search(method, config.local_search)
        alloc.name = name
        return alloc
    if base == "greedy":
        return method
    repair = config.mtsp.repair if base == "mtsp" else "replan"
    return PlanFollower(method, repair=repair, name=name)


def plan(method: str | Allocator, instance: RearrangementInstance, model: CostModel,
         config: MethodConfig = MethodConfig(), planning: PlanningConfig = PlanningConfig()) -> Schedule:
    """Plan with `method` on `model` alone (no motion planner): the method's own schedule."""
    alloc = make_method(method, config) if isinstance(method, str) else method
    return run_planning(instance, model, alloc, config=planning)



RL_METHOD = 'rl'
PORTFOLIO_METHOD = 'portfolio'
ALLOCATOR_METHODS = (RL_METHOD, PORTFOLIO_METHOD)  # the methods that load the RL allocator


def method_names() -> list[str]:
    """Every accepted name, in the order the README lists them."""
    bases = [*ALLOCATOR_METHODS, *BASE_METHODS]
    return bases + [f'{b}+ls' for b in bases]


def check_method(name: str) -> str:
    """The name, or ValueError listing the accepted ones."""
    if name not in method_names():
        raise ValueError(f"unknown method {name!r}: expected one of {', '.join(method_names())}")
    return name


def work_budget_config(budget: WorkBudget) -> MethodConfig:
    """The classical methods' settings under a work budget: the local search bounded by moves
    alone (`methods.budget`)."""
    return MethodConfig(local_search=work_budgeted(budget))


def make_allocator(name: str, allocator_model: str = '', budget: WorkBudget | None = None) -> Allocator:
    """A fresh allocator of method `name` (one per planning run: allocators keep per-run state).
    `budget`: None = the methods' wall-clock budgets; a `WorkBudget` = fixed amounts of search, the
    same plan on any machine and under any load."""
    check_method(name)
    base, _, suffix = name.partition('+')
    if base not in ALLOCATOR_METHODS:
        return make_method(name, work_budget_config(budget)) if budget is not None else make_method(name)
    from dual_arm_scheduler.methods.rl import make_rl_allocator  # torch model: loaded only when asked for
    return make_rl_allocator(allocator_model or None, local_search=(suffix == 'ls'),
                             portfolio=(base == PORTFOLIO_METHOD), budget=budget)


__all__ = [
    "BASE_METHODS", "MethodConfig", "make_method", "plan", "AllocatorSolver", "LocationCosts",
    "PlanFollower", "Solver", "sequence_cost", "ExactConfig", "ExactSolver", "ExactValueTable",
    "GreedyAllocator", "GreedyConfig", "LocalSearchConfig", "LocalSearchSolver", "with_local_search",
    "MatchingConfig", "MatchingSolver", "MTSPConfig", "MTSPSolver", "RL_METHOD", "PORTFOLIO_METHOD", "ALLOCATOR_METHODS",
    "method_names", "check_method", "make_allocator", "BUDGET_MODES", "WorkBudget", "budget_of",
    "work_budget_config",
]
