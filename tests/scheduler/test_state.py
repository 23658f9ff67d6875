"""The state and its transition (`core.state`) as a specification, and its consumers against it.

The spec: index helpers, `RearrangementState.update` / `mask`, and `BatchedState` row by row.
The consumers: the RL search's rollouts, local search's sequence evaluator, the exact search's
plans and every registered method's schedule, replayed through the one state on random instances
(same masks, same costs). The batched environment's agreement is tests/scheduler/test_problem.py's
`test_batched_env_equals_single_instance`.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dual_arm_scheduler.core.costs import EuclideanCostModel
from dual_arm_scheduler.core.problem import cost_matrix, rollout_cost, sample_geometric_instance
from dual_arm_scheduler.core.state import (
    HOME, IDLE, BatchedState, RearrangementState, cell_to_task, index_loc, index_locs, initial_state,
    loc_index, loc_indices, task_to_cell,
)
from dual_arm_sim import rules


def make(n: int, seed: int, crowded: bool = True):
    inst = sample_geometric_instance(n, seed, region_m=(0.3, 0.25) if crowded else (0.6, 0.5))
    return inst, EuclideanCostModel.from_instance(inst)


def random_walk(inst, model, rng, steps=None):
    """(states, actions): a random walk of legal actions (cost-model feasibility included)."""
    state = initial_state(inst)
    states, actions = [state], []
    while not state.complete and (steps is None or len(actions) < steps):
        cm = cost_matrix(inst, model, state)
        legal = np.argwhere(cm.mask)
        if len(legal) == 0:
            break
        action = tuple(int(x) for x in legal[rng.integers(len(legal))])
        state = state.update(action, cm.transit_s[action] + cm.transfer_s[action])
        states.append(state)
        actions.append(action)
    return states, actions


# -- index helpers -------------------------------------------------------------------------------
def test_index_helpers_round_trip():
    n = 4
    assert [cell_to_task(c, n) for c in range(n + 1)] == [0, 1, 2, 3, IDLE]
    assert [task_to_cell(t, n) for t in (0, 3, IDLE)] == [0, 3, n]
    assert [loc_index(x, n) for x in (HOME, 0, 3)] == [n, 0, 3]
    assert [index_loc(k, n) for k in (n, 0, 3)] == [HOME, 0, 3]
    assert loc_indices(np.array([HOME, 2]), n).tolist() == [n, 2]
    assert index_locs(np.array([n, 2]), n).tolist() == [HOME, 2]


# -- the scalar transition -----------------------------------------------------------------------
def test_update_marks_taken_tasks_moves_those_arms_and_adds_the_cost():
    s0 = RearrangementState.initial(4)
    s1 = s0.update((2, 4), 1.5)          # left takes task 2, right idles
    assert s1.done.tolist() == [False, False, True, False]
    assert s1.loc == (2, HOME) and s1.cost_s == 1.5
    s2 = s1.update((0, 3), 2.0)
    assert s2.done.tolist() == [True, False, True, True]
    assert s2.loc == (0, 3) and s2.cost_s == 3.5
    s3 = s2.update((4, 1))
    assert s3.loc == (0, 1) and s3.complete and s3.cost_s == 3.5
    assert s0.done.tolist() == [False] * 4 and s0.loc == (HOME, HOME), "states are immutable"
    assert s2.key() == (s2.done.tobytes(), 0, 3) and s2.key() != s1.key()
    assert s2.loc_indices() == (0, 3) and s0.loc_indices() == (4, 4)
    assert s2.at_locations((HOME, HOME), 1.0).loc == (HOME, HOME)


def test_mask_is_the_rules_global_mask_at_the_state():
    inst, model = make(5, 3)
    s = initial_state(inst).update((1, 5)).update((5, 3))
    t_s, t_ok = model.transit(*s.loc)
    assert np.array_equal(s.mask(inst.static_mask), rules.global_mask(inst.static_mask, s.done))
    assert np.array_equal(s.mask(inst.static_mask, t_ok), rules.global_mask(inst.static_mask, s.done) & t_ok)
    assert not s.mask(inst.static_mask)[1].any() and not s.mask(inst.static_mask)[:, 3].any()


# -- the batched transition ----------------------------------------------------------------------
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_batched_state_equals_the_scalar_state_row_by_row(seed):
    rng = np.random.default_rng(seed)
    n, rows = 6, 5
    pairs = [make(n, 10 * seed + b) for b in range(rows)]
    scalars = [initial_state(inst) for inst, _ in pairs]
    batched = BatchedState.initial(rows, n)
    static = torch.as_tensor(np.stack([inst.static_mask for inst, _ in pairs]))
    for _ in range(n + 1):
        masks = batched.mask(static)
        actions, active = [], []
        for b, (inst, _) in enumerate(pairs):
            expected = scalars[b].mask(inst.static_mask)
            assert np.array_equal(masks[b].numpy(), expected)
            legal = np.argwhere(expected)
            live = len(legal) > 0 and rng.random() < 0.8   # some rows sit a step out
            active.append(live)
            actions.append(tuple(int(x) for x in legal[rng.integers(len(legal))]) if live else (n, n))
            if live:
                scalars[b] = scalars[b].update(actions[-1])
        batched = batched.update(torch.tensor(actions), torch.tensor(active))
        for b in range(rows):
            row = batched.row(b)
            assert row.key() == scalars[b].key()
    assert all(s.done.any() for s in scalars) and any(s.complete for s in scalars)


def test_batched_state_round_trips_scalar_states():
    states = [RearrangementState.initial(3).update((0, 3)), RearrangementState.initial(3).update((3, 2))]
    batched = BatchedState.from_states(states)
    assert batched.loc.tolist() == [[0, 3], [3, 2]]
    assert [batched.row(b).key() for b in range(2)] == [s.key() for s in states]


# -- consumers ------------------------------------------------------------------------------------
def test_rl_search_rollouts_follow_the_state():
    """Every rollout of the RL search, replayed through the state: each action legal under the
    state's mask, its cost the problem's cost under the same model."""
    from dual_arm_scheduler.learning.allocator.policy import AllocatorPolicy, PolicyConfig
    from dual_arm_scheduler.methods.rl import SearchConfig, TableCache, _run_rollouts

    torch.manual_seed(0)
    policy = AllocatorPolicy(PolicyConfig(f_task=37, f_depot=36, d_model=16, n_heads=2, d_coop=8,
                                          coop_heads=2)).eval()
    inst, model = make(6, 4)
    views = torch.arange(2).repeat_interleave(4)
    greedy = torch.zeros(8, dtype=torch.bool)
    greedy[:2] = True
    with torch.no_grad():
        out = _run_rollouts(policy, TableCache(inst, model), initial_state(inst), None, views, greedy,
                            torch.Generator().manual_seed(SearchConfig().seed))
    checked = 0
    for r in range(len(views)):
        actions = [tuple(a) for a in out.history[r].tolist() if a[0] >= 0]
        state = initial_state(inst)
        for a in actions:
            assert cost_matrix(inst, model, state).mask[a], f"rollout {r}: {a} illegal at {state.key()}"
            state = state.update(a)
        assert out.tasks_done[r].item() == int(state.done.sum())
        cost, ok = rollout_cost(inst, model, actions)
        if np.isfinite(out.cost_s[r].item()):
            assert ok and out.cost_s[r].item() == pytest.approx(cost, rel=1e-5)
            checked += 1
        else:
            assert not ok
    assert checked > 0


@pytest.mark.parametrize("seed", [5, 6])
def test_local_search_sequence_costs_equal_the_state_rollout(seed):
    from dual_arm_scheduler.methods.common import LocationCosts, sequence_costs

    rng = np.random.default_rng(seed)
    inst, model = make(6, seed)
    start = initial_state(inst)
    walks = [random_walk(inst, model, rng)[1] for _ in range(6)]
    walks.append(walks[0][:-1])                    # leaves a task undone
    walks.append([walks[0][0], walks[0][0]])       # takes a done task
    got = sequence_costs(LocationCosts(inst, model), walks, start)
    for seq, value in zip(walks, got):
        cost, ok = rollout_cost(inst, model, seq)
        assert value == pytest.approx(cost) if ok else value == float("inf")
    assert np.isinf(got[-1]) and np.isinf(got[-2]) and np.isfinite(got[0])


@pytest.mark.parametrize("method", ["exact", "matching", "mtsp", "greedy", "greedy+ls", "matching+ls",
                                    "rl", "portfolio+ls"])
def test_every_method_plan_replays_through_the_state(method):
    """Each registered method's schedule (the RL ones with the shipped allocator), from a random
    mid-episode state: legal at every step under the state's mask, and its predicted cost is the
    state's accumulated cost."""
    from dual_arm_scheduler.core.planning import PlanningConfig, run_planning
    from dual_arm_scheduler.methods import ALLOCATOR_METHODS, MethodConfig, MTSPConfig, make_allocator, make_method
    from dual_arm_scheduler.methods.local_search import LocalSearchConfig

    rng = np.random.default_rng(7)
    inst, model = make(6, 8, crowded=False)
    start = random_walk(inst, model, rng, steps=1)[0][-1]
    start = RearrangementState(start.done, start.loc, 0.0)
    config = MethodConfig(mtsp=MTSPConfig(repair="replan"),   # without repair it may abandon
                          local_search=LocalSearchConfig(time_budget_s=0.2, max_iterations=2000))
    learned = method.partition("+")[0] in ALLOCATOR_METHODS
    allocator = make_allocator(method) if learned else make_method(method, config)
    sched = run_planning(inst, model, allocator, config=PlanningConfig(), start=start)
    assert sched.success, sched.reason
    state = start
    for left, right in sched.steps:
        action = (task_to_cell(left, inst.n), task_to_cell(right, inst.n))
        cm = cost_matrix(inst, model, state)
        assert cm.mask[action]
        state = state.update(action, cm.transit_s[action] + cm.transfer_s[action])
    assert state.complete
    home_s, _ = model.return_home(*state.loc)
    assert sched.predicted_cost_s == pytest.approx(state.cost_s + home_s)


def test_exact_plan_from_a_state_costs_its_value():
    from dual_arm_scheduler.methods import ExactValueTable

    rng = np.random.default_rng(9)
    inst, model = make(5, 9)
    table = ExactValueTable(inst, model)
    states, _ = random_walk(inst, model, rng, steps=2)
    for s in states:
        s = RearrangementState(s.done, s.loc, 0.0)
        plan = table.plan_from(s, s.mask(inst.static_mask))
        cost, ok = rollout_cost(inst, model, plan, start=s)
        assert ok and cost == pytest.approx(table.cost_to_go(s))
