"""A `costs.CostModel` whose matrices come from somewhere else: the cost_predictor service.

The scheduler node plans on the matrices the cost_predictor node serves. A query names both arms'
locations; the answer (transit, transfer, feasibility, return home) depends only on the scenario's
geometry and those locations (done tasks are masked by the state, `dual_arm_sim.rules`), so each location
pair is asked once per planning run and remembered.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from dual_arm_scheduler.core.costs import check_location


@dataclass(frozen=True)
class RemoteMatrices:
    """One answer: [n+1, n+1] durations and feasibility (row left, column right, n = idle)."""

    transit_s: np.ndarray
    transfer_s: np.ndarray
    feasible: np.ndarray
    return_home_s: float
    return_home_ok: bool


Query = Callable[[int, int], RemoteMatrices]


class RemoteCostModel:
    """CostModel over a `query(loc_left, loc_right) -> RemoteMatrices` callable, cached per pair."""

    def __init__(self, n: int, query: Query) -> None:
        if n < 1:
            raise ValueError(f'a cost model needs at least one task, got n = {n}')
        self.n = int(n)
        self._query = query
        self._cache: dict[tuple[int, int], RemoteMatrices] = {}
        self.queries = 0

    def matrices(self, loc_left: int, loc_right: int) -> RemoteMatrices:
        key = (check_location(self.n, loc_left, 'left'), check_location(self.n, loc_right, 'right'))
        if key not in self._cache:
            answer = self._query(*key)
            shape = (self.n + 1, self.n + 1)
            for name in ('transit_s', 'transfer_s', 'feasible'):
                if np.shape(getattr(answer, name)) != shape:
                    raise ValueError(f'remote cost model: {name} has shape '
                                     f'{np.shape(getattr(answer, name))}, expected {shape}')
            self._cache[key] = answer
            self.queries += 1
        return self._cache[key]

    def transit(self, loc_left: int, loc_right: int) -> tuple[np.ndarray, np.ndarray]:
        m = self.matrices(loc_left, loc_right)
        return m.transit_s, m.feasible

    def transfer(self, loc_left: int, loc_right: int) -> tuple[np.ndarray, np.ndarray]:
        m = self.matrices(loc_left, loc_right)
        return m.transfer_s, m.feasible

    def return_home(self, loc_left: int, loc_right: int) -> tuple[float, bool]:
        m = self.matrices(loc_left, loc_right)
        return m.return_home_s, m.return_home_ok

    def step_costs_batch(self, loc_left, loc_right):
        answers = [self.matrices(int(a), int(b)) for a, b in zip(np.ravel(loc_left), np.ravel(loc_right))]
        transit_s = np.stack([m.transit_s for m in answers])
        feasible = np.stack([m.feasible for m in answers])
        transfer_s = np.stack([m.transfer_s for m in answers])
        return transit_s, feasible, transfer_s, feasible.copy()
