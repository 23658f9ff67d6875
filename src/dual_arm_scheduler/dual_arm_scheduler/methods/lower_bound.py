"""A certified lower bound on the optimal cumulative cost of an instance under a cost model.

The exact DP (`exact.py`) stops at n = 18; beyond it nobody would know how far a method is from the
optimum. This module gives a number that no schedule can beat, computed on the same tables the DP
reads (`exact.joint_cost_tables`): c[l, r, i, j], the cost of joint action (i, j) from locations
(l, r) (index n = home for a location, idle for an action; inf where the hard rules or the model
forbid it), and h[l, r], the return home. Nothing is assumed about c beyond that: the bound holds
for the learned predictor's tables as for the Euclidean or the oracle's.

The problem. A schedule is a sequence of steps t = 1..T, each a joint action (i_t, j_t) taken from
locations (l_t, r_t), with cost C = sum_t c[l_t, r_t, i_t, j_t] + h[l_{T+1}, r_{T+1}]. What every
feasible schedule satisfies and the relaxation keeps:

(F1) k_t, the number of tasks taken before step t, starts at 0, grows by the number of tasks in
     (i_t, j_t) (1 or 2) and ends at n;
(F2) an arm's location is home or a task it placed, and the tasks it takes are not done yet, so
     neither l_t nor r_t is one of the tasks of step t, and l_t != r_t unless both arms are home
     (a task's location is held by the one arm that placed it); the same for the final pair;
(F3) the arm that takes a task moves to it (l_{t+1} = i_t unless the left arm idles, then
     l_{t+1} = l_t; likewise r), and the step cost is the table's, synchronized as it is.

What it drops: that each task is taken exactly once (a relaxed path may take a task twice and
another never), priced back in by Lagrange multipliers.

Theorem (state-space relaxation with multipliers, after Christofides, Mingozzi and Toth's q-paths).
Let G be the graph on states (k, l, r), k in 0..n, l and r locations obeying (F2), with an arc for
every joint action (i, j) that (F2) allows from (l, r), of finite cost, taking k to k + #tasks <= n
and (l, r) to the locations (F3) gives, and terminal cost h[l, r] at k = n. For any real
multipliers pi (one per task, any sign) price each arc c[l, r, i, j] - pi_i - pi_j (pi of an idle
arm = 0) and let V_pi be the cheapest path cost from (0, home, home) to a terminal, terminal cost
included. Then

    LB(pi) = V_pi + sum_t pi_t  <=  C  for every feasible schedule, hence <= the optimum.

Proof. A feasible schedule is a path of G: its states obey (F1)-(F3), so each step is an arc and
its last state is terminal. It takes every task exactly once, so its priced cost is
C - sum_t pi_t, which is >= V_pi, the minimum over all paths of G. []

Computing it. V_pi is a DP over (k, l, r), k from n down to 0: n (n+1)^2 states, each a min over
(n+1)^2 actions, O(n^5) = 1.1e8 additions at n = 40, vectorized in numpy (~0.1 s in float32 on this
machine). LB is concave in pi (a minimum of affine functions) and 1 - (times each task is taken on
the cheapest path) is a supergradient, so subgradient ascent with Polyak steps raises it; the best
multipliers seen are kept, and the reported bound is that pi's value recomputed in float64 (the
search runs in float32), so it is certified up to float64 rounding (relative 1e-12) and anytime:
stopping early still leaves a valid bound. At pi = 0 it is the plain relaxation (root_bound_s).
Against the DP on small instances it is within about 1 % of the optimum (tests and
bench/bench_lower_bound.py measure it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.problem import RearrangementInstance
from dual_arm_scheduler.methods.exact import joint_cost_tables


@dataclass(frozen=True)
class LowerBoundConfig:
    """iterations: subgradient steps on the multipliers (one DP over (k, l, r) each: ~0.1 s at
        n = 40). time_budget_s: stop earlier once spent (the bound stays certified).
    step_scale: the Polyak factor theta, halved after `patience` steps without improvement."""

    iterations: int = 100
    time_budget_s: float = 60.0
    step_scale: float = 1.0
    patience: int = 8


@dataclass(frozen=True)
class BoundResult:
    """bound_s: certified lower bound on the optimal cumulative cost (inf: no schedule exists).
    root_bound_s: the relaxation at zero multipliers (the multipliers' share is the difference).
    iterations: multiplier steps taken; time_s: wall time of the bound (the tables excluded)."""

    bound_s: float
    root_bound_s: float
    iterations: int
    time_s: float


class QPathRelaxation:
    """LB(pi) of one instance's tables (module docstring), for any multipliers pi [n]."""

    def __init__(self, cost: np.ndarray, home_s: np.ndarray) -> None:
        """cost [L, L, A, A] and home_s [L, L] as `exact.joint_cost_tables` returns them."""
        L = cost.shape[0]
        n = L - 1
        if cost.shape != (L, L, L, L) or home_s.shape != (L, L):
            raise ValueError(f"tables must be [L, L, L, L] and [L, L], got {cost.shape} and {home_s.shape}")
        self.n = n
        c = np.array(cost, dtype=float)
        idx = np.arange(L)
        li, ri = idx[:, None, None, None], idx[None, :, None, None]
        ii, jj = idx[None, None, :, None], idx[None, None, None, :]
        # (F2): neither location is a task taken, and the arms stand apart unless both are home
        apart = (idx[:, None] == idx[None, :]) & (idx[:, None] < n)                   # [L, L]
        c[((li < n) & ((li == ii) | (li == jj))) | ((ri < n) & ((ri == ii) | (ri == jj))) | apart[:, :, None, None]] = np.inf
        h = np.array(home_s, dtype=float)
        h[apart] = np.inf
        self._tables = {np.float64: (c[:, :, :n, :n].copy(), c[:, :, :n, n].copy(), c[:, :, n, :n].copy(), h)}
        self._tables[np.float32] = tuple(t.astype(np.float32) for t in self._tables[np.float64])

    def untakeable(self) -> np.ndarray:
        """bool [n]: tasks that no legal step of any state takes (then no schedule exists; the
        relaxation alone would only see it as LB growing without limit in pi)."""
        both, left, right, _ = self._tables[np.float64]
        fin = np.isfinite
        return ~(fin(left).any((0, 1)) | fin(right).any((0, 1)) | fin(both).any((0, 1, 3)) | fin(both).any((0, 1, 2)))

    def value_table(self, pi: np.ndarray, dtype=np.float64) -> np.ndarray:
        """V_pi [n+1, L, L]: the cheapest priced cost-to-go of every relaxed state (k, l, r)."""
        both, left, right, h = self._tables[dtype]  # [L, L, n, n], [L, L, n], [L, L, n], [L, L]
        n, L = self.n, self.n + 1
        pi = np.asarray(pi, dtype)
        V = np.empty((n + 1, L, L), dtype)
        V[n] = h
        buf = np.empty(both.shape, dtype)
        for k in range(n - 1, -1, -1):
            nxt = V[k + 1]
            v = (left - pi + nxt[:n, :].T[None, :, :]).min(-1)               # left takes i: to (i, r)
            np.minimum(v, (right - pi + nxt[:, :n][:, None, :]).min(-1), out=v)  # right takes j: (l, j)
            if k + 2 <= n:                                                     # both: to (i, j)
                np.add(both, V[k + 2][:n, :n] - pi[:, None] - pi[None, :], out=buf)
                np.minimum(v, buf.reshape(L, L, n * n).min(-1), out=v)
            V[k] = v
        return V

    def evaluate(self, pi: np.ndarray, dtype=np.float64) -> tuple[float, np.ndarray]:
        """(LB(pi), supergradient [n]: 1 - times each task is taken on the cheapest relaxed path)."""
        both, left, right, _ = self._tables[dtype]
        n = self.n
        pi = np.asarray(pi, dtype)
        V = self.value_table(pi, dtype)
        value = float(V[0, n, n]) + float(np.asarray(pi, float).sum())
        taken = np.zeros(n)
        if not np.isfinite(value):
            return value, 1.0 - taken
        k, l, r = 0, n, n
        while k < n:  # follow the cheapest path, re-deriving each argmin at the visited state only
            options = [left[l, r] - pi + V[k + 1][:n, r], right[l, r] - pi + V[k + 1][l, :n]]
            if k + 2 <= n:
                options.append((both[l, r] - pi[:, None] - pi[None, :] + V[k + 2][:n, :n]).ravel())
            kind = int(np.argmin([o.min() for o in options]))
            a = int(options[kind].argmin())
            if kind == 0:
                taken[a] += 1
                k, l = k + 1, a
            elif kind == 1:
                taken[a] += 1
                k, r = k + 1, a
            else:
                i, j = divmod(a, n)
                taken[[i, j]] += 1
                k, l, r = k + 2, i, j
        return value, 1.0 - taken


def bound_from_tables(cost: np.ndarray, home_s: np.ndarray, config: LowerBoundConfig = LowerBoundConfig(),
                      upper_bound_s: float = float("inf")) -> BoundResult:
    """The certified bound of `QPathRelaxation` after subgradient ascent on the multipliers.

    upper_bound_s: the cost of any known schedule on the same tables (e.g. a method's plan), the
    Polyak step's target; without it the target is 5 % above the best bound so far. It only steers
    the search: the result is a lower bound whatever is passed.
    """
    t0 = time.perf_counter()
    relax = QPathRelaxation(cost, home_s)
    if relax.untakeable().any():
        return BoundResult(float("inf"), float("inf"), 0, time.perf_counter() - t0)
    pi = np.zeros(relax.n)
    value, grad = relax.evaluate(pi, np.float32)
    root_s = relax.evaluate(pi)[0]
    best_s, best_pi = value, pi.copy()
    theta, stale, steps = config.step_scale, 0, 0
    for _ in range(config.iterations):
        norm2 = float(grad @ grad)
        if not np.isfinite(value) or norm2 == 0.0 or time.perf_counter() - t0 > config.time_budget_s:
            break  # infeasible, or every task taken once on the relaxed path (it is optimal), or out of time
        target = upper_bound_s if np.isfinite(upper_bound_s) else best_s + 0.05 * abs(best_s) + 1e-9
        pi = pi + theta * max(target - value, 1e-6 * abs(target)) / norm2 * grad
        value, grad = relax.evaluate(pi, np.float32)
        steps += 1
        if value > best_s:
            best_s, best_pi, stale = value, pi.copy(), 0
        else:
            stale += 1
            if stale >= config.patience:
                theta, stale = theta / 2.0, 0
    bound_s = max(root_s, relax.evaluate(best_pi)[0])  # certified in float64
    return BoundResult(float(bound_s), float(root_s), steps, time.perf_counter() - t0)


def lower_bound(instance: RearrangementInstance, model: CostModel, config: LowerBoundConfig = LowerBoundConfig(),
                upper_bound_s: float = float("inf")) -> BoundResult:
    """Certified lower bound on the optimal cumulative cost (eq. 1) of `instance` under `model`
    from the initial state (both arms home, nothing done). See the module docstring."""
    cost, home_s = joint_cost_tables(instance, model)
    return bound_from_tables(cost, home_s, config, upper_bound_s)
