"""The lower bound: never above the exact DP's optimum, on structured and on arbitrary cost tables,
close to it, infinite exactly when no schedule exists, and anytime (fewer steps, a lower bound)."""
from __future__ import annotations

import numpy as np
import pytest

from dual_arm_scheduler.core.costs import BatchedCostViews, EuclideanCostModel
from dual_arm_scheduler.core.problem import RearrangementInstance, sample_geometric_instance
from dual_arm_scheduler.core.state import HOME, initial_state
from dual_arm_scheduler.methods.exact import ExactValueTable, joint_cost_tables
from dual_arm_scheduler.methods.lower_bound import (
    LowerBoundConfig, QPathRelaxation, bound_from_tables, lower_bound,
)


class RandomTableCostModel(BatchedCostViews):
    """Arbitrary cooperative costs: every (location pair, joint action) drawn independently, some
    infeasible. No triangle inequality, no max-of-both-arms structure: the bound may use neither."""

    def __init__(self, n: int, seed: int, infeasible: float = 0.2) -> None:
        rng = np.random.default_rng(seed)
        L = n + 1
        self.n = n
        self._transit = rng.uniform(0.2, 3.0, (L, L, L, L))
        self._transfer = rng.uniform(0.2, 3.0, (L, L, L, L))
        self._ok = rng.random((L, L, L, L)) >= infeasible
        self._home = rng.uniform(0.2, 3.0, (L, L))

    def _idx(self, loc: np.ndarray) -> np.ndarray:
        loc = np.asarray(loc, np.int64)
        return np.where(loc == HOME, self.n, loc)

    def step_costs_batch(self, loc_left, loc_right):
        il, ir = self._idx(loc_left), self._idx(loc_right)
        ok = self._ok[il, ir]
        return self._transit[il, ir], ok, self._transfer[il, ir], ok.copy()

    def return_home(self, loc_left: int, loc_right: int) -> tuple[float, bool]:
        return float(self._home[self._idx(loc_left), self._idx(loc_right)]), True


def optimum(inst, model) -> float:
    return ExactValueTable(inst, model).cost_to_go(initial_state(inst))


@pytest.mark.parametrize("n,seed,crowded", [(1, 0, False), (2, 1, False), (3, 2, True), (4, 3, False),
                                            (5, 4, True), (6, 5, False), (6, 6, True), (7, 7, False),
                                            (8, 8, True), (9, 9, False), (10, 10, False)])
def test_bound_never_exceeds_the_dp_optimum_and_is_tight(n, seed, crowded):
    inst = sample_geometric_instance(n, seed, region_m=(0.3, 0.25) if crowded else (0.6, 0.5))
    model = EuclideanCostModel.from_instance(inst)
    opt = optimum(inst, model)
    res = lower_bound(inst, model)
    assert res.bound_s <= opt * (1 + 1e-9)
    assert res.root_bound_s <= res.bound_s
    # measured: >= 0.985 x optimum on these instances; the multipliers do real work
    assert res.bound_s >= 0.97 * opt
    assert (res.iterations > 0 or res.bound_s == res.root_bound_s) and res.time_s > 0


@pytest.mark.parametrize("n,seed", [(2, 20), (3, 21), (4, 22), (5, 23), (6, 24), (7, 25)])
def test_bound_holds_on_arbitrary_tables(n, seed):
    inst = sample_geometric_instance(n, seed)
    model = RandomTableCostModel(n, seed)
    opt = optimum(inst, model)
    assert np.isfinite(opt)
    res = lower_bound(inst, model)
    assert res.bound_s <= opt * (1 + 1e-9)
    assert res.bound_s >= 0.5 * opt  # not the trivial 0: on random tables it is looser, still real


def test_unreachable_task_gives_infinite_bound_and_a_reachable_one_does_not():
    base = sample_geometric_instance(5, 3)
    reach = np.ones((2, 5), bool)
    reach[:, 2] = False  # neither arm reaches task 2: no schedule at all
    inst = RearrangementInstance.from_arrays(base.pick, base.place, base.ee_pos[:, 5], base.size_m, reach)
    model = EuclideanCostModel.from_instance(inst)
    assert optimum(inst, model) == np.inf
    assert lower_bound(inst, model).bound_s == np.inf
    reach[0, 2] = True   # only the left arm reaches it: feasible again, and still below the optimum
    inst = RearrangementInstance.from_arrays(base.pick, base.place, base.ee_pos[:, 5], base.size_m, reach)
    model = EuclideanCostModel.from_instance(inst)
    opt = optimum(inst, model)
    assert np.isfinite(opt) and lower_bound(inst, model).bound_s <= opt * (1 + 1e-9)


def test_anytime_every_multiplier_gives_a_bound_and_search_improves_it():
    inst = sample_geometric_instance(8, 31)
    model = EuclideanCostModel.from_instance(inst)
    opt = optimum(inst, model)
    cost, home_s = joint_cost_tables(inst, model)
    relax = QPathRelaxation(cost, home_s)
    rng = np.random.default_rng(0)
    for _ in range(20):  # the theorem holds for any multipliers, of any sign
        value, grad = relax.evaluate(rng.normal(0.0, 2.0, inst.n))
        assert value <= opt * (1 + 1e-9)
        assert grad.shape == (inst.n,) and np.all(grad <= 1.0)
    short = bound_from_tables(cost, home_s, LowerBoundConfig(iterations=3))
    long = bound_from_tables(cost, home_s, LowerBoundConfig(iterations=100))
    assert short.root_bound_s == long.root_bound_s <= short.bound_s <= long.bound_s <= opt * (1 + 1e-9)
    assert long.bound_s > long.root_bound_s
    # a known plan's cost only steers the search: the result is a bound whatever is passed
    for guess in (0.5 * opt, opt, 3.0 * opt):
        assert bound_from_tables(cost, home_s, upper_bound_s=guess).bound_s <= opt * (1 + 1e-9)


def test_bad_tables_are_refused():
    with pytest.raises(ValueError, match="tables must be"):
        QPathRelaxation(np.zeros((3, 3, 3, 2)), np.zeros((3, 3)))
