"""OR-Tools routing for the baselines: a one-vehicle TSP and a two-vehicle mTSP.

Node 0 is the depot (the arms' start); costs are seconds, rounded to integer milliseconds for the
solver. Without a time limit the search stops at the first local optimum of OR-Tools' default
local search (deterministic, milliseconds for tens of nodes); with `time_limit_s > 0` guided local
search runs for that long.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from ortools.constraint_solver import pywrapcp, routing_enums_pb2


@dataclass(frozen=True)
class RoutingConfig:
    """time_limit_s: 0 = stop at the first local optimum; > 0 = guided local search that long.
    resolution_s: cost rounding for the integer solver."""

    time_limit_s: float = 0.0
    resolution_s: float = 1e-3


def _search_parameters(config: RoutingConfig):
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    if config.time_limit_s > 0:
        params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
        params.time_limit.FromMilliseconds(max(1, int(config.time_limit_s * 1000)))
    else:
        params.local_search_metaheuristic = routing_enums_pb2.LocalSearchMetaheuristic.GREEDY_DESCENT
    return params


def _to_int(arcs: np.ndarray, config: RoutingConfig) -> list[list[int]]:
    arcs = np.asarray(arcs, float)
    if not np.all(np.isfinite(arcs)):
        raise ValueError("routing arc costs must be finite (use a large penalty for infeasible arcs)")
    return np.rint(arcs / config.resolution_s).astype(np.int64).tolist()


def _route(routing, manager, solution, vehicle: int) -> list[int]:
    out, index = [], routing.Start(vehicle)
    index = solution.Value(routing.NextVar(index))
    while not routing.IsEnd(index):
        out.append(manager.IndexToNode(index))
        index = solution.Value(routing.NextVar(index))
    return out


def solve_tsp(arcs: np.ndarray, config: RoutingConfig = RoutingConfig()) -> list[int]:
    """Visit order of nodes 1..N-1 for the asymmetric arc costs `arcs` [N, N] (tour from and back
    to node 0)."""
    size = len(arcs)
    if size <= 2:
        return list(range(1, size))
    manager = pywrapcp.RoutingIndexManager(size, 1, 0)
    routing = pywrapcp.RoutingModel(manager)
    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitMatrix(_to_int(arcs, config)))
    solution = routing.SolveWithParameters(_search_parameters(config))
    if solution is None:
        raise RuntimeError(f"OR-Tools found no TSP tour over {size} nodes")
    return _route(routing, manager, solution, 0)


def solve_two_vehicle(
    arcs: np.ndarray,
    allowed: np.ndarray,
    span_coefficient: int = 100,
    config: RoutingConfig = RoutingConfig(),
) -> tuple[list[int], list[int]] | None:
    """Routes of two vehicles from depot 0 covering nodes 1..N-1.

    arcs [2, N, N]: each vehicle's own arc costs. allowed bool [2, N-1]: which vehicle may visit
    each node. `span_coefficient` weighs the longer route's length in the objective on top of the
    sum (the usual OR-Tools balancing of an mTSP; 0 = pure min-sum). None when some node is
    allowed to no vehicle.
    """
    arcs = np.asarray(arcs, float)
    size = arcs.shape[1]
    allowed = np.asarray(allowed, bool)
    if not allowed.any(axis=0).all():
        return None
    manager = pywrapcp.RoutingIndexManager(size, 2, 0)
    routing = pywrapcp.RoutingModel(manager)
    evaluators = [routing.RegisterTransitMatrix(_to_int(arcs[v], config)) for v in (0, 1)]
    for v in (0, 1):
        routing.SetArcCostEvaluatorOfVehicle(evaluators[v], v)
    horizon = int(np.rint(arcs.clip(min=0).sum() / config.resolution_s)) + 1
    routing.AddDimensionWithVehicleTransits(evaluators, 0, horizon, True, "duration")
    routing.GetDimensionOrDie("duration").SetGlobalSpanCostCoefficient(int(span_coefficient))
    for node in range(1, size):
        for v in (0, 1):
            if not allowed[v, node - 1]:
                routing.VehicleVar(manager.NodeToIndex(node)).RemoveValue(v)
    solution = routing.SolveWithParameters(_search_parameters(config))
    if solution is None:
        return None
    return _route(routing, manager, solution, 0), _route(routing, manager, solution, 1)
