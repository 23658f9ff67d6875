"""Local search over the sequence of joint actions, on the cost model, within a time budget.

Usable after any method (it improves whatever `Solver` it wraps). Moves, each drawn at random and
kept when it lowers the cumulative cost (eq. 1, return home included) under the model:

- swap: exchange two steps;
- 2-opt: reverse a run of steps;
- relocate: move one step elsewhere;
- pair-exchange: exchange the left (or right) arm's tasks of two steps;
- arm-swap: exchange the two arms' tasks within a step;
- split: a pair becomes two singles, one after the other;
- merge: two singles become one pair (in either arm assignment).

Illegal sequences (hard rules or the model's feasibility) cost inf and are never kept. The search
is simulated annealing cooling to a hill climb within the time budget (see `improve`): simple, and
a strong classical reference for the RL allocator because the moves are exactly the decisions it
makes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.planning import Allocator
from dual_arm_scheduler.core.problem import RearrangementInstance
from dual_arm_scheduler.core.state import RearrangementState, takes_task
from dual_arm_scheduler.methods.budget import WorkBudget, waited_s
from dual_arm_scheduler.methods.common import AllocatorSolver, LocationCosts, PlanFollower, Solver, sequence_costs

Seq = list[tuple[int, int]]


@dataclass(frozen=True)
class LocalSearchConfig:
    """time_budget_s: wall time of the first improvement (the whole plan); replan_budget_s: of
    each later one (re-planning the rest after a failure); max_iterations: moves tried at most
    (replan_max_iterations for a later one; None = the same); with infinite time budgets the
    moves alone bound the search (`methods.budget.WorkBudget`) and the annealing cools over them;
    start_temperature: simulated-annealing temperature at the start, as a fraction of the
    initial cost (0 = plain hill climbing), cooler for plans longer than anneal_steps steps
    (`_start_temperature`); seed: move sampling; moves_per_batch, max_moves_per_batch: the
    neighbours drawn and priced together (one cost-model call for the cells they visit first) are
    steps^2 clipped to these (`batch_moves`); stall_factor: stop before the
    budget once stall_factor x steps^2 moves in a row have not improved the best sequence (about
    20 draws of each neighbour: the neighbourhood has ~4 steps^2 moves; 0 = always use the whole
    budget). Short plans (small n, the end game of a re-plan) converge in milliseconds, and
    searching on for the rest of the budget only added planning time; long plans never stall
    within a budget.

    joint_budget: the two budgets cover the wrapped solver's time as well: the improvement gets
    what the solver left of them, and at least min_budget_s. A method whose own planning time
    grows with n (the RL search) then plans within one bound at every n, and the local search
    takes the time the search did not need at small n.
    """

    time_budget_s: float = 1.0
    replan_budget_s: float = 0.1
    max_iterations: int = 200_000
    replan_max_iterations: int | None = None
    start_temperature: float = 0.02
    seed: int = 0
    joint_budget: bool = False
    min_budget_s: float = 0.05
    moves_per_batch: int = 16
    max_moves_per_batch: int = 256
    anneal_steps: int = 8
    stall_factor: float = 80.0


def work_budgeted(budget: WorkBudget) -> LocalSearchConfig:
    """The local search bounded by a work budget's moves alone (no time budget: `methods.budget`)."""
    inf = float("inf")
    return LocalSearchConfig(time_budget_s=inf, replan_budget_s=inf, max_iterations=budget.ls_moves,
                             replan_max_iterations=budget.replan_ls_moves)


def _moves(seq: Seq, n: int, rng: np.random.Generator) -> Seq | None:
    """One random neighbour of `seq` (None when the drawn move does not apply)."""
    m = len(seq)
    if m == 0:
        return None
    kind = rng.integers(7)
    s = list(seq)
    a, b = sorted(rng.choice(m, size=2, replace=m < 2))
    if kind == 0 and a != b:                       # swap
        s[a], s[b] = s[b], s[a]
    elif kind == 1 and b - a >= 1:                 # 2-opt
        s[a:b + 1] = s[a:b + 1][::-1]
    elif kind == 2 and a != b:                     # relocate
        step = s.pop(a)
        s.insert(b, step)
    elif kind == 3 and a != b:                     # pair-exchange (one arm's tasks)
        arm = int(rng.integers(2))
        x, y = list(s[a]), list(s[b])
        x[arm], y[arm] = y[arm], x[arm]
        if tuple(x) == (n, n) or tuple(y) == (n, n):
            return None
        s[a], s[b] = (x[0], x[1]), (y[0], y[1])
    elif kind == 4:                                # arm-swap
        s[a] = (s[a][1], s[a][0])
    elif kind == 5 and takes_task(s[a][0], n) and takes_task(s[a][1], n):  # split
        i, j = s[a]
        first, second = ((i, n), (n, j)) if rng.integers(2) else ((n, j), (i, n))
        s[a:a + 1] = [first, second]
    elif kind == 6 and a != b:                     # merge two singles
        ta = [t for t in s[a] if takes_task(t, n)]
        tb = [t for t in s[b] if takes_task(t, n)]
        if len(ta) != 1 or len(tb) != 1:
            return None
        pair = (ta[0], tb[0]) if rng.integers(2) else (tb[0], ta[0])
        s[a] = pair
        del s[b]
    else:
        return None
    return s


def _start_temperature(cost_s: float, steps: int, config: LocalSearchConfig) -> float:
    """`start_temperature` x the plan's cost, cooled by (anneal_steps / steps)^2 for plans longer
    than `anneal_steps`: the neighbourhood grows with the square of the plan's length while the
    moves a budget affords do not, and on 25-step plans (n = 40) within a second a hot start only
    wandered (the plain hill climb found 2-3 % more, bench_local_search)."""
    if not np.isfinite(cost_s):
        return 0.0
    return config.start_temperature * cost_s * min(1.0, (config.anneal_steps / max(steps, 1)) ** 2)


def batch_moves(steps: int, config: LocalSearchConfig) -> int:
    """Neighbours per cost-model call: steps^2 (a quarter of the ~4 steps^2 neighbourhood), within
    [moves_per_batch, max_moves_per_batch]. Each call has a fixed cost, and from a good plan (matching
    + TSP at n = 30-40) few moves improve, so drawing them against a slightly stale current
    sequence costs little: on matching plans at n = 40 a 0.5 s search gained 0.74 % with 256 moves a
    call against 0.34 % with 16; at n = 10, 49 moves a call did as well as 16."""
    return int(np.clip(steps * steps, config.moves_per_batch, max(config.moves_per_batch, config.max_moves_per_batch)))


def improve(costs: LocationCosts, seq: Seq, start: RearrangementState, first_mask: np.ndarray | None = None,
            config: LocalSearchConfig = LocalSearchConfig()) -> tuple[Seq, float]:
    """Improve `seq` (cell indices from `start`); returns (best sequence found, its cost).

    Simulated annealing over the moves above: a worse neighbour is accepted with probability
    exp(-delta / T), T falling linearly from `_start_temperature` to 0 over the time budget (hill
    climbing at the end); the best sequence seen is returned, so the result is never worse than
    `seq`.
    """
    rng = np.random.default_rng(config.seed)
    n = costs.n

    def price(seqs: list[Seq]) -> list[float]:
        values = sequence_costs(costs, seqs, start)
        if first_mask is not None:
            values = [c if s and first_mask[s[0]] else float("inf") for s, c in zip(seqs, values)]
        return values

    cur, cur_cost = list(seq), price([seq])[0]
    best, best_cost = cur, cur_cost
    t0 = time.perf_counter()
    budget = max(config.time_budget_s, 1e-6)
    t_start = _start_temperature(cur_cost, len(seq), config)
    stall_moves = config.stall_factor * len(seq) ** 2 if config.stall_factor > 0 else float("inf")
    since_best = 0
    per_batch = batch_moves(len(seq), config)
    for tried in range(0, config.max_iterations, per_batch):
        # progress through whichever budget runs out first: time, or moves (a work budget)
        frac = max((time.perf_counter() - t0) / budget, tried / config.max_iterations)
        if frac >= 1.0 or since_best >= stall_moves:
            break
        temperature = t_start * (1.0 - frac)
        # a batch of neighbours of the current sequence, priced together; each is then accepted
        # or not in turn against the (possibly already moved) current sequence: every candidate
        # is a legal sequence with its exact cost, so the search stays an annealing walk
        cands = [c for c in (_moves(cur, n, rng) for _ in range(per_batch)) if c is not None]
        since_best += per_batch
        for cand, c in zip(cands, price(cands)):
            if not np.isfinite(c):
                continue
            if c < cur_cost or (temperature > 0 and rng.random() < np.exp(-(c - cur_cost) / temperature)):
                cur, cur_cost = cand, c
                if c < best_cost - 1e-12:
                    best, best_cost, since_best = cand, c, 0
    return best, best_cost


class LocalSearchSolver:
    """`common.Solver`: the wrapped solver's plan, improved by `improve`."""

    def __init__(self, base: Solver, config: LocalSearchConfig = LocalSearchConfig()) -> None:
        self.base, self.config = base, config
        self.name = f"{base.name}+ls"

    def prepare(self, instance: RearrangementInstance, model: CostModel) -> None:
        self.base.prepare(instance, model)
        self.costs = LocationCosts(instance, model)
        self._solves = 0
        self._started_s: float | None = None

    def count_budget_from(self, started_s: float) -> None:
        """The first solve's budgets (this one and the wrapped solver's) count from ``started_s``
        (``budget.waited_s``), not from the solve's start."""
        self._started_s = started_s
        if hasattr(self.base, "count_budget_from"):
            self.base.count_budget_from(started_s)

    def solve(self, start: RearrangementState, first_mask: np.ndarray) -> Seq | None:
        t0 = time.perf_counter()
        first = self._solves == 0
        waited = waited_s(self._started_s, t0) if first else 0.0
        budget = self.config.time_budget_s if first else self.config.replan_budget_s
        if self.config.joint_budget and np.isfinite(budget) and hasattr(self.base, "stop_by"):
            self.base.stop_by(t0 - waited + budget)    # the joint budget's end: a portfolio's capped search stops there
        seq = self.base.solve(start, first_mask)
        if not seq:
            return seq
        if self.config.joint_budget:
            budget -= time.perf_counter() - t0
        if self.config.joint_budget or waited > 0:
            budget = max(budget - waited, self.config.min_budget_s)
        moves = self.config.max_iterations if first or self.config.replan_max_iterations is None \
            else self.config.replan_max_iterations
        self._solves += 1
        cfg = replace(self.config, time_budget_s=budget, replan_budget_s=budget, max_iterations=moves,
                      seed=self.config.seed + self._solves)
        best, best_cost = improve(self.costs, seq, start, first_mask, cfg)
        return best if np.isfinite(best_cost) else seq


def with_local_search(method: Allocator | Solver, config: LocalSearchConfig = LocalSearchConfig()) -> PlanFollower:
    """Any method (a step-by-step allocator or an offline solver) followed by local search."""
    base = method if hasattr(method, "solve") else AllocatorSolver(method)
    return PlanFollower(LocalSearchSolver(base, config))
