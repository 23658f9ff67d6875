"""Classical scheduling methods behind one interface.

Every method is an `planning.Allocator` for the online loop (`planning.run_planning`), built by
`make_method(name)`; `plan(name, instance, model)` runs it on the cost model alone and returns a
`planning.Schedule`. Names: 'exact' (DP, `exact.py`), 'matching' (perfect matching + TSP,
`matching.py`), 'mtsp' (classical two-vehicle routing, `mtsp.py`), 'greedy' (`greedy.py`), and any
of them with '+ls' appended for local search afterwards (`local_search.py`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ..costs import CostModel
from ..planning import Allocator, PlanningConfig, Schedule, run_planning
from ..problem import RearrangementInstance
from .common import AllocatorSolver, LocationCosts, PlanFollower, Solver, sequence_cost
from .exact import ExactConfig, ExactSolver, ExactValueTable
from .greedy import GreedyAllocator, GreedyConfig
from .local_search import LocalSearchConfig, LocalSearchSolver, with_local_search
from .matching import MatchingConfig, MatchingSolver
from .mtsp import MTSPConfig, MTSPSolver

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


__all__ = [
    "BASE_METHODS", "MethodConfig", "make_method", "plan", "AllocatorSolver", "LocationCosts",
    "PlanFollower", "Solver", "sequence_cost", "ExactConfig", "ExactSolver", "ExactValueTable",
    "GreedyAllocator", "GreedyConfig", "LocalSearchConfig", "LocalSearchSolver", "with_local_search",
    "MatchingConfig", "MatchingSolver", "MTSPConfig", "MTSPSolver",
]
