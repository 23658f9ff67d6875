"""Classical mTSP: two-vehicle OR-Tools routing on each arm's own single-arm costs.

Each arm is a vehicle. Its arc cost from a task u to a task t is what the arm alone would take:
the transit from u's place pose to t's pick pose plus t's transfer, with the other arm idle at its
start location -- the cooperative costs (how the arms slow or block each other) are ignored, which
is the point of this baseline. Routes end where they end (arcs back to the depot cost 0: the final
return home is one joint motion, not a per-arm leg). A span cost on the longer route balances the
two routes (the usual OR-Tools mTSP set-up), since the arms work in lockstep.

The two routes are executed as synchronized pairs: step k = (left route[k], right route[k]), the
shorter route's arm idling at the end. By default (`repair='none'`) a pair that breaks the safety
rule or is infeasible under the model/oracle ends the run as a failure, as in the paper;
`repair='replan'` re-routes the rest from the current state instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import zip_longest

import numpy as np

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.problem import RearrangementInstance
from dual_arm_scheduler.core.state import RearrangementState
from dual_arm_scheduler.methods.common import LocationCosts
from dual_arm_scheduler.methods.routing import RoutingConfig, solve_two_vehicle

INFEASIBLE_ARC_S = 1000.0


@dataclass(frozen=True)
class MTSPConfig:
    repair: str = "none"
    span_coefficient: int = 100
    routing: RoutingConfig = RoutingConfig()


class MTSPSolver:
    """`common.Solver`: per-arm routes on single-arm costs, zipped into joint actions."""

    name = "mtsp"

    def __init__(self, config: MTSPConfig = MTSPConfig()) -> None:
        self.config = config

    def prepare(self, instance: RearrangementInstance, model: CostModel) -> None:
        self.instance, self.costs = instance, LocationCosts(instance, model)

    def _single_arm_cost(self, arm: int, loc: int, other_loc: int, task: int) -> float:
        n = self.instance.n
        if arm == 0:
            cost, _ = self.costs.get(loc, other_loc)
            c = cost[task, n]
        else:
            cost, _ = self.costs.get(other_loc, loc)
            c = cost[n, task]
        return float(c) if np.isfinite(c) else INFEASIBLE_ARC_S

    def routes(self, start: RearrangementState) -> tuple[list[int], list[int]] | None:
        """Each arm's task order over the tasks not done at `start`."""
        n = self.instance.n
        remaining = [int(t) for t in np.flatnonzero(~np.asarray(start.done, bool))]
        size = len(remaining) + 1
        arcs = np.zeros((2, size, size))
        for arm in (0, 1):
            other = start.loc[1 - arm]
            for u in range(size):
                loc = start.loc[arm] if u == 0 else remaining[u - 1]
                for q in range(1, size):
                    if q != u:
                        arcs[arm, u, q] = self._single_arm_cost(arm, loc, other, remaining[q - 1])
        sm = self.instance.static_mask
        allowed = np.array([[sm[t, n] for t in remaining], [sm[n, t] for t in remaining]], bool)
        out = solve_two_vehicle(arcs, allowed, self.config.span_coefficient, self.config.routing)
        if out is None:
            return None
        return [remaining[k - 1] for k in out[0]], [remaining[k - 1] for k in out[1]]

    def solve(self, start: RearrangementState, first_mask: np.ndarray) -> list[tuple[int, int]] | None:
        routes = self.routes(start)
        if routes is None:
            return None
        n = self.instance.n
        return [(n if a is None else a, n if b is None else b) for a, b in zip_longest(*routes)]
