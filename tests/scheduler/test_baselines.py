"""Baselines: the DP is exact (vs brute force), every method's joint actions are legal."""
from __future__ import annotations

import numpy as np
import pytest

from dual_arm_scheduler.methods import (
    BASE_METHODS, MethodConfig, ExactValueTable, LocationCosts, make_method, plan, sequence_cost,
)
from dual_arm_scheduler.methods.local_search import LocalSearchConfig, improve
from dual_arm_scheduler.methods.routing import solve_tsp, solve_two_vehicle
from dual_arm_scheduler.core.costs import EuclideanCostModel
from dual_arm_scheduler.core.problem import RearrangementInstance, cost_matrix, sample_geometric_instance, step
from dual_arm_scheduler.core.state import initial_state, task_to_cell


FAST = MethodConfig(local_search=LocalSearchConfig(time_budget_s=0.2, max_iterations=3000))


def make(n: int, seed: int, crowded: bool = False):
    # A crowded table (small region) makes the 0.1 m safety rule bite often.
    inst = sample_geometric_instance(n, seed, region_m=(0.3, 0.25) if crowded else (0.6, 0.5))
    return inst, EuclideanCostModel.from_instance(inst)


def brute_force(inst, model):
    """Minimum cost over every complete sequence of legal joint actions (plain enumeration)."""
    best = [np.inf]

    def rec(state):
        cm = cost_matrix(inst, model, state)
        for i, j in np.argwhere(cm.mask):
            res = step(inst, model, state, (int(i), int(j)))
            if res.finished:
                if res.success:
                    best[0] = min(best[0], res.state.cost_s)
            else:
                rec(res.state)

    rec(initial_state(inst))
    return best[0]


@pytest.mark.parametrize("n,seed,crowded", [(1, 0, False), (2, 1, False), (3, 2, True), (4, 3, False),
                                            (4, 4, True), (4, 6, True), (5, 5, False)])
def test_dp_equals_brute_force(n, seed, crowded):
    inst, model = make(n, seed, crowded)
    table = ExactValueTable(inst, model)
    start = initial_state(inst)
    bf = brute_force(inst, model)
    assert table.cost_to_go(start) == pytest.approx(bf, rel=1e-9)
    seq = table.plan_from(start)
    assert sequence_cost(LocationCosts(inst, model), seq, start) == pytest.approx(bf, rel=1e-9)
    sched = plan("exact", inst, model)
    assert sched.success and sched.cost_s == pytest.approx(bf, rel=1e-9)


@pytest.mark.parametrize("n,seed,crowded", [(3, 2, True), (4, 6, True), (5, 5, False)])
def test_action_values_are_each_first_actions_optimal_cost(n, seed, crowded):
    inst, model = make(n, seed, crowded)
    table = ExactValueTable(inst, model)
    state = initial_state(inst)
    for _ in range(n):                     # along the optimal plan, every state on it
        if state.complete:
            break
        q = table.action_values(state)
        cm = cost_matrix(inst, model, state)
        assert not np.isfinite(q[~cm.mask]).any()              # an illegal action has no value
        for i, j in np.argwhere(cm.mask):
            res = step(inst, model, state, (int(i), int(j)))
            if res.finished:                                   # done (return home in the step) or dead
                expected = res.step_cost_s if res.success else np.inf
            else:
                expected = res.step_cost_s + table.cost_to_go(res.state)
            assert q[i, j] == pytest.approx(expected, rel=1e-9)
        assert q.min() == pytest.approx(table.cost_to_go(state), rel=1e-12)
        state = state.update(divmod(int(q.argmin()), n + 1))


def test_dp_with_unreachable_task_and_first_mask():
    inst, _ = make(4, 9)
    reach = inst.reachable.copy()
    reach[:, :] = True
    reach[0, 1] = False  # only the right arm can do task 1
    inst = RearrangementInstance.from_arrays(inst.pick, inst.place, inst.ee_pos[:, 4], inst.size_m, reach)
    model = EuclideanCostModel.from_instance(inst)
    table = ExactValueTable(inst, model)
    assert table.cost_to_go(initial_state(inst)) == pytest.approx(brute_force(inst, model))
    seq = table.plan_from(initial_state(inst))
    first_mask = initial_state(inst).mask(inst.static_mask)
    first_mask[seq[0]] = False
    alt = table.plan_from(initial_state(inst), first_mask)
    assert alt[0] != seq[0]
    assert all(a[0] != 1 for a in alt)  # left never takes task 1
    with pytest.raises(ValueError, match="max_n"):
        ExactValueTable(*make(19, 0))


def assert_legal(inst, model, steps):
    """Replay task-index steps: every action obeys the global mask and the 0.1 m rule."""
    n = inst.n
    state = initial_state(inst)
    for left, right in steps:
        action = (task_to_cell(left, n), task_to_cell(right, n))
        assert cost_matrix(inst, model, state).mask[action], f"{action} masked at {state.loc}"
        if left >= 0 and right >= 0:
            d_pick = np.linalg.norm(inst.pick[left, :2] - inst.pick[right, :2])
            d_place = np.linalg.norm(inst.place[left, :2] - inst.place[right, :2])
            assert d_pick >= 0.1 and d_place >= 0.1
        state = step(inst, model, state, action).state
    return state


@pytest.mark.parametrize("method", list(BASE_METHODS) + ["greedy+ls", "matching+ls"])
@pytest.mark.parametrize("seed,crowded", [(11, False), (12, True), (13, True)])
def test_every_method_outputs_legal_actions(method, seed, crowded):
    inst, model = make(6, seed, crowded)
    sched = plan(method, inst, model, FAST)
    state = assert_legal(inst, model, sched.steps)
    if sched.success:
        assert state.complete
        assert sched.cost_s == pytest.approx(state.cost_s)
        assert sched.predicted_cost_s == pytest.approx(sched.cost_s)
    else:
        assert method == "mtsp" and "abandoned" in sched.reason


def test_exact_is_a_lower_bound_and_local_search_never_hurts():
    for seed in range(3):
        inst, model = make(7, 20 + seed, crowded=True)
        best = plan("exact", inst, model).cost_s
        for method in ("greedy", "matching"):
            base = plan(method, inst, model)
            ls = plan(method + "+ls", inst, model, FAST)
            assert base.success and ls.success
            assert best <= ls.cost_s + 1e-9 <= base.cost_s + 2e-9


def test_local_search_improves_a_bad_sequence():
    inst, model = make(6, 31)
    costs = LocationCosts(inst, model)
    start = initial_state(inst)
    # one task at a time, by whichever arm reaches it: legal but slow
    serial = [(t, 6) if inst.reachable[0, t] else (6, t) for t in range(6)]
    serial_cost = sequence_cost(costs, serial, start)
    best, best_cost = improve(costs, serial, start, config=LocalSearchConfig(time_budget_s=1.0))
    assert np.isfinite(serial_cost) and best_cost < serial_cost
    assert best_cost == pytest.approx(sequence_cost(costs, best, start))


def test_local_search_stops_once_the_best_stalls_and_otherwise_uses_its_budget(monkeypatch):
    from dual_arm_scheduler.methods import local_search

    inst, model = make(6, 31)
    costs = LocationCosts(inst, model)
    start = initial_state(inst)
    serial = [(t, 6) if inst.reachable[0, t] else (6, t) for t in range(6)]
    priced = []

    def counting_costs(costs, seqs, start):
        priced.append(len(seqs))
        return sequence_cost_batch(costs, seqs, start)

    sequence_cost_batch = local_search.sequence_costs
    monkeypatch.setattr(local_search, "sequence_costs", counting_costs)
    stalled = LocalSearchConfig(time_budget_s=60.0, max_iterations=50_000, stall_factor=5.0)
    best, best_cost = improve(costs, serial, start, config=stalled)
    assert best_cost < sequence_cost(costs, serial, start)
    # it stopped long before 50,000 moves: at most 5 x steps^2 moves after the last improvement
    # (the best plan has at most 6 steps), each of which took at least one batch
    assert sum(priced) < 50_000 / 4
    priced.clear()
    improve(costs, serial, start, config=LocalSearchConfig(time_budget_s=60.0, max_iterations=2_000,
                                                           stall_factor=0.0))
    per_batch = local_search.batch_moves(len(serial), LocalSearchConfig())
    assert per_batch == 36                                    # 6 steps: steps^2 moves a batch
    assert len(priced) == -(-2_000 // per_batch) + 1          # the start, then every batch


def test_mtsp_without_repair_fails_honestly_with_repair_recovers():
    # crowded tables: the per-arm routes ignore the safety rule and collide
    failures = 0
    for seed in range(6):
        inst, model = make(8, 40 + seed, crowded=True)
        sched = plan("mtsp", inst, model)
        if not sched.success:
            failures += 1
            assert sched.reason.startswith("plan abandoned")
    assert failures >= 1
    from dual_arm_scheduler.methods import MTSPConfig
    cfg = MethodConfig(mtsp=MTSPConfig(repair="replan"))
    for seed in range(6):
        inst, model = make(8, 40 + seed, crowded=True)
        assert plan(make_method("mtsp", cfg), inst, model).success


def test_routing_helpers():
    pts = np.array([[0, 0], [3, 0], [1, 0], [2, 0]], float)
    arcs = np.linalg.norm(pts[:, None] - pts[None], axis=-1)
    tour = solve_tsp(arcs)
    assert sorted(tour) == [1, 2, 3]
    length = sum(arcs[u, v] for u, v in zip([0, *tour], [*tour, 0]))
    assert length == pytest.approx(6.0)  # the line there and back: both directions are optimal
    allowed = np.array([[True, True, False], [True, True, True]])
    left, right = solve_two_vehicle(np.stack([arcs, arcs]), allowed)
    assert sorted(left + right) == [1, 2, 3] and 3 not in left
    with pytest.raises(ValueError, match="finite"):
        solve_tsp(np.full((3, 3), np.inf))


def test_unknown_method_is_rejected():
    with pytest.raises(ValueError, match="unknown method"):
        make_method("simulated_annealing")


def test_a_wrapped_method_that_finds_no_plan_says_why():
    """`+ls` runs its base method on the predicted costs first; when that finds no plan from the
    start state, the run ends with the base's reason, not a bare 'no feasible joint action'."""
    from dual_arm_scheduler.methods.common import AllocatorSolver, PlanFollower
    from dual_arm_scheduler.core.planning import PlanningConfig, run_planning

    inst, model = make(4, 3)
    inner = AllocatorSolver(make_method("greedy"), PlanningConfig(time_limit_s=1e-9))
    sched = run_planning(inst, model, PlanFollower(inner, name="greedy+ls"))
    assert not sched.success
    assert sched.reason == "plan abandoned: greedy+ls found no plan (time limit (0 s) reached)"


def test_a_joint_budget_leaves_the_local_search_what_the_solver_left(monkeypatch):
    """With ``joint_budget`` the improvement's budget is the plan budget less the wrapped solver's
    time (never below ``min_budget_s``); without it, the whole budget."""
    import time

    from dual_arm_scheduler.methods import local_search
    from dual_arm_scheduler.methods.common import AllocatorSolver
    from dual_arm_scheduler.core.planning import PlanningConfig

    class SlowSolver(AllocatorSolver):
        def solve(self, start, first_mask):
            time.sleep(0.3)
            return super().solve(start, first_mask)

    budgets = []

    def recording_improve(costs, seq, start, first_mask=None, config=LocalSearchConfig()):
        budgets.append(config.time_budget_s)
        return seq, sequence_cost(costs, seq, start)

    monkeypatch.setattr(local_search, "improve", recording_improve)
    inst, model = make(5, 2)
    start = initial_state(inst)
    for joint, budget_s, expected in ((True, 1.0, (0.0, 0.7)), (False, 1.0, (1.0, 1.0)), (True, 0.2, (0.05, 0.05))):
        solver = local_search.LocalSearchSolver(
            SlowSolver(make_method("greedy"), PlanningConfig()),
            LocalSearchConfig(time_budget_s=budget_s, joint_budget=joint, min_budget_s=0.05))
        solver.prepare(inst, model)
        assert solver.solve(start, np.ones((6, 6), bool))
        low, high = expected
        assert low <= budgets[-1] <= high + 1e-12, (joint, budget_s, budgets[-1])


def test_the_start_temperature_cools_with_the_plan_length():
    from dual_arm_scheduler.methods.local_search import _start_temperature

    cfg = LocalSearchConfig(start_temperature=0.02, anneal_steps=8)
    assert _start_temperature(10.0, 6, cfg) == pytest.approx(0.2)            # short plans: as configured
    assert _start_temperature(10.0, 16, cfg) == pytest.approx(0.2 / 4)       # twice as long: a quarter
    assert _start_temperature(float("inf"), 6, cfg) == 0.0
