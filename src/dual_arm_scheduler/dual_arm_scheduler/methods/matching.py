"""Perfect matching (after Shome et al.): pair the transfers, then order the pairs by a TSP.

1. Matching. A graph over the remaining tasks: an edge (a, b) for every pair the two arms may
   transfer together (hard rules and the model's transfer feasibility, either arm assignment),
   weighted by the pair's transfer duration (the better assignment). To let a task go alone (an
   odd one out, or one no partner fits) each task t also gets its own dummy node d_t, the edge
   (t, d_t) weighted by t's transfer with the other arm idle, and the dummies are joined to each
   other at weight 0. A min-weight perfect matching (networkx, blossom) of that graph is then the
   cheapest split into pairs and singles.
2. Order. The pairs (and singles) are visited by a one-vehicle OR-Tools TSP from the arms' current
   locations, the arc cost from pair u to pair q being the transit duration from where u leaves
   the arms to q's pre-grasp poses (an arm idle in u is taken to stay at its start location: the
   TSP cannot know where it will be), plus the return home from the last pair.
3. Repair. Pairs that turn out infeasible in sequence (the model's transit, or the oracle) are
   repaired by the planning loop: re-matching the remaining tasks from the current state with the
   failed pairs forbidden, splitting a pair, and step-back (`common.PlanFollower`).
"""

from __future__ import annotations

from dataclasses import dataclass

import networkx as nx
import numpy as np

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.problem import RearrangementInstance
from dual_arm_scheduler.core.state import RearrangementState
from dual_arm_scheduler.methods.common import LocationCosts
from dual_arm_scheduler.methods.routing import RoutingConfig, solve_tsp

INFEASIBLE_ARC_S = 1000.0  # arc cost of an infeasible transit: the TSP avoids it when it can


@dataclass(frozen=True)
class MatchingConfig:
    routing: RoutingConfig = RoutingConfig()


class MatchingSolver:
    """`common.Solver`: min-cost perfect matching of transfers, then pair order by TSP."""

    name = "matching"

    def __init__(self, config: MatchingConfig = MatchingConfig()) -> None:
        self.config = config

    def prepare(self, instance: RearrangementInstance, model: CostModel) -> None:
        self.instance, self.model = instance, model
        self.costs = LocationCosts(instance, model)

    def match(self, start: RearrangementState, first_mask: np.ndarray) -> list[tuple[int, int]] | None:
        """The matched actions (cell indices, unordered). Pairs masked in `first_mask` at `start`
        for a reason other than the state (done tasks) are left out: they failed."""
        n = self.instance.n
        remaining = [int(t) for t in np.flatnonzero(~np.asarray(start.done, bool))]
        f_s, f_ok = self.model.transfer(*start.loc)
        legal = self.instance.static_mask & np.asarray(f_ok, bool) & np.asarray(first_mask, bool)
        g = nx.Graph()
        options: dict[frozenset, tuple[float, tuple[int, int]]] = {}

        def add(u, v, key, cands):
            cands = [(float(f_s[c]), c) for c in cands if legal[c]]
            if cands:
                best = min(cands)
                g.add_edge(u, v, weight=best[0])
                options[key] = best

        for ia, a in enumerate(remaining):
            for b in remaining[ia + 1:]:
                add(a, b, frozenset((a, b)), [(a, b), (b, a)])
            add(a, ("dummy", a), frozenset((a, ("dummy", a))), [(a, n), (n, a)])
        dummies = [("dummy", t) for t in remaining]
        for ia, u in enumerate(dummies):
            for v in dummies[ia + 1:]:
                g.add_edge(u, v, weight=0.0)
        if any(t not in g for t in remaining):
            return None
        matching = nx.min_weight_matching(g, weight="weight")
        actions = []
        covered = set()
        for u, v in matching:
            if isinstance(u, tuple) and isinstance(v, tuple):
                continue
            key = frozenset((u, v))
            actions.append(options[key][1])
            covered.update(x for x in (u, v) if not isinstance(x, tuple))
        if covered != set(remaining):
            return None  # some task has no legal way to be transferred
        return actions

    def order(self, start: RearrangementState, actions: list[tuple[int, int]]) -> list[tuple[int, int]]:
        """Order `actions` by a TSP on transit durations from the arms' locations at `start`."""
        if len(actions) <= 1:
            return actions

        def leaves(k: int) -> tuple[int, int]:
            """The arms' locations after action k - 1 alone (each pair is one step from `start`)."""
            return start.loc if k == 0 else start.update(actions[k - 1]).loc

        size = len(actions) + 1
        locs = [leaves(k) for k in range(size)]
        t_s, t_ok, _, _ = self.model.step_costs_batch(np.array([l for l, _ in locs]), np.array([r for _, r in locs]))
        arcs = np.zeros((size, size))
        for u in range(size):
            for q in range(1, size):
                if u == q:
                    continue
                i, j = actions[q - 1]
                arcs[u, q] = float(t_s[u, i, j]) if t_ok[u, i, j] else INFEASIBLE_ARC_S
            arcs[u, 0] = 0.0 if u == 0 else min(self.costs.return_home_s(*locs[u]), INFEASIBLE_ARC_S)
        tour = solve_tsp(arcs, self.config.routing)
        return [actions[k - 1] for k in tour]

    def solve(self, start: RearrangementState, first_mask: np.ndarray) -> list[tuple[int, int]] | None:
        actions = self.match(start, first_mask)
        if actions is None:
            return None
        return self.order(start, actions)
