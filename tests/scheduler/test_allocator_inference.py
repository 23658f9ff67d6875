"""Inference tests of the allocator: views, batched search, the planning loop with step-back."""

import time

import numpy as np
import pytest
import torch

from dual_arm_scheduler.methods.rl import (
    MIRROR, SWAP, SWAP_MIRROR, SearchConfig, TableCache, _observe, apply_view, rl_allocator, search)
from dual_arm_scheduler.learning.allocator.instances import SyntheticCell, synthetic_instance
from dual_arm_scheduler.learning.allocator.policy import AllocatorPolicy, PolicyConfig, observation_from_state
from dual_arm_scheduler.core.planning import ModelExecutor, StepOutcome, run_planning
from dual_arm_scheduler.core.problem import (
    BatchedRearrangementEnv, RearrangementInstance, rollout_cost, wrap_angle)
from dual_arm_scheduler.core.state import BatchedState, RearrangementState, task_to_cell

FIELDS = ("task_x", "depot_x", "cell_x", "mask")


@pytest.fixture(scope="module")
def policy():
    torch.manual_seed(0)
    return AllocatorPolicy(PolicyConfig(f_task=37, f_depot=36, d_model=16, n_heads=2, d_coop=8,
                                        coop_heads=2)).eval()


def _same(a, b) -> bool:
    return all(torch.allclose(getattr(a, f).float(), getattr(b, f).float(), atol=1e-5) for f in FIELDS)


def test_lazy_tables_match_the_batched_environment():
    inst, model = synthetic_instance(6, seed=3)
    env = BatchedRearrangementEnv([inst], [model])
    state = env.reset()
    cache = TableCache(inst, model)
    for _ in range(2):
        obs, _ = _observe(cache, BatchedState(state.done, state.loc), None)
        assert _same(obs, observation_from_state(state))
        flat = obs.mask.flatten(1).float().argmax(1)
        state, _, _ = env.step(torch.stack([flat // 7, flat % 7], 1))


def test_views_are_involutions_and_swap_matches_the_turned_cell():
    cell = SyntheticCell()
    inst, model = synthetic_instance(5, seed=11, cell=cell)
    obs, _ = _observe(TableCache(inst, model), BatchedState.initial(1, 5), None)
    for view in (SWAP, MIRROR, SWAP_MIRROR):
        assert _same(apply_view(apply_view(obs, view), view), obs)
    # the same boxes turned by pi about z, arms exchanged: its features equal the swap view's
    turn = np.array([-1.0, -1.0, 1.0])
    pick, place = inst.pick.copy(), inst.place.copy()
    for arr in (pick, place):
        arr[:, :3] *= turn
        arr[:, 3] = wrap_angle(arr[:, 3] + np.pi)
    ee_pos = inst.ee_pos[::-1] * turn
    ee_euler = inst.ee_euler[::-1].copy()
    ee_euler[..., 2] = wrap_angle(ee_euler[..., 2] + np.pi)
    turned = RearrangementInstance(pick, place, inst.size_m, inst.reachable[::-1], ee_pos, ee_euler)
    t_obs, _ = _observe(TableCache(turned, model), BatchedState.initial(1, 5), None)
    swapped = apply_view(obs, SWAP)
    assert torch.allclose(swapped.task_x, t_obs.task_x, atol=1e-5)
    assert torch.allclose(swapped.depot_x, t_obs.depot_x, atol=1e-5)


@pytest.mark.parametrize("config", [SearchConfig(samples=0, views=1), SearchConfig(samples=8, views=4, time_budget_s=0)])
def test_search_returns_a_complete_schedule_costed_like_the_problem(policy, config):
    inst, model = synthetic_instance(7, seed=5)
    res = search(policy, inst, model, config)
    assert res.actions is not None
    cost, ok = rollout_cost(inst, model, res.actions)
    assert ok and cost == pytest.approx(res.cost_s, rel=1e-5)
    assert res.rollout_costs_s.shape == (config.views * config.rollouts_per_view,)
    assert res.cost_s == pytest.approx(float(np.min(res.rollout_costs_s)))


def test_more_samples_never_cost_more(policy):
    inst, model = synthetic_instance(8, seed=2)
    few = search(policy, inst, model, SearchConfig(samples=0, views=1))
    many = search(policy, inst, model, SearchConfig(samples=16, views=4, time_budget_s=0))
    assert many.cost_s <= few.cost_s + 1e-9       # the greedy identity rollout is among them


class FailingExecutor(ModelExecutor):
    """Takes the model's word, except that its first ``failures`` joint actions fail (as motion
    planner failures would), wherever they are."""

    def __init__(self, instance, model, failures: int):
        super().__init__(instance, model)
        self.failures = failures

    def execute(self, state, action):
        if self.failures > 0:
            self.failures -= 1
            self.calls += 1
            return StepOutcome(False, float("nan"), "injected")
        return super().execute(state, action)


@pytest.mark.parametrize("local_search", [False, True])
def test_planning_loop_recovers_from_injected_failures(policy, local_search):
    inst, model = synthetic_instance(6, seed=9)
    alloc = rl_allocator(policy, SearchConfig(samples=4, views=2), local_search=local_search,
                         plan_budget_s=0.4)
    executor = FailingExecutor(inst, model, failures=3)
    sched = run_planning(inst, model, alloc, executor)
    assert sched.success, sched.reason
    assert sched.rejected_actions == 3
    cells = [(task_to_cell(a, 6), task_to_cell(b, 6)) for a, b in sched.steps]
    cost, ok = rollout_cost(inst, model, cells)
    assert ok and cost == pytest.approx(sched.cost_s, rel=1e-5)
    assert sched.tasks_done == 6


class TrapModel:
    """A cost model in which the left arm is stuck once it has placed task 0: from there on every
    joint action is infeasible, so any rollout that gives task 0 to the left arm early dead-ends."""

    def __init__(self, base):
        self.base, self.n = base, base.n

    def step_costs_batch(self, loc_left, loc_right):
        t_s, t_ok, f_s, f_ok = self.base.step_costs_batch(loc_left, loc_right)
        stuck = np.asarray(loc_left) == 0
        t_ok = t_ok & ~stuck[:, None, None]
        return t_s, t_ok, f_s, f_ok

    def transit(self, loc_left, loc_right):
        t_s, t_ok, _, _ = self.step_costs_batch(np.array([loc_left]), np.array([loc_right]))
        return t_s[0], t_ok[0]

    def transfer(self, loc_left, loc_right):
        _, _, f_s, f_ok = self.step_costs_batch(np.array([loc_left]), np.array([loc_right]))
        return f_s[0], f_ok[0]

    def return_home(self, loc_left, loc_right):
        return self.base.return_home(loc_left, loc_right)


def test_dead_end_rollouts_are_handed_to_step_back(policy):
    inst, base = synthetic_instance(5, seed=4)
    model = TrapModel(base)
    first = np.zeros((6, 6), bool)
    first[0, 5] = True                                   # only "left takes task 0" allowed first
    res = search(policy, inst, model, SearchConfig(samples=2, views=2), first_mask=first)
    assert not np.isfinite(res.cost_s) and res.actions[0] == (0, 5)
    sched = run_planning(inst, model, rl_allocator(policy, SearchConfig(samples=0, views=1)))
    assert sched.success, sched.reason
    cells = [(task_to_cell(a, 5), task_to_cell(b, 5)) for a, b in sched.steps]
    assert rollout_cost(inst, model, cells)[1]


def test_a_sampled_round_starts_only_when_it_is_expected_to_end_within_the_budget():
    from dual_arm_scheduler.methods.rl import _round_fits

    assert _round_fits(0.5, 0.4, greedy_round=False, budget_s=1.0)
    assert not _round_fits(0.5, 0.6, greedy_round=False, budget_s=1.0)
    assert _round_fits(0.5, 0.6, greedy_round=True, budget_s=1.0)      # the views' greedy rollouts
    assert not _round_fits(1.1, 0.0, greedy_round=True, budget_s=1.0)  # nothing after the budget


def test_the_round_estimate_uses_the_rounds_run_so_far():
    from dual_arm_scheduler.methods.rl import _round_estimate_s

    assert _round_estimate_s([], 16) == 0.0
    assert _round_estimate_s([(1, 0.2)], 3) == pytest.approx(0.6)                  # per rollout
    assert _round_estimate_s([(1, 0.2), (3, 0.3)], 16) == pytest.approx(0.3 + 0.05 * 13)  # the line
    assert _round_estimate_s([(1, 0.2), (3, 0.3), (16, 0.5)], 16) == pytest.approx(0.5)  # same size
    assert _round_estimate_s([(1, 0.3), (3, 0.2)], 16) == pytest.approx(0.2)        # never a falling line


def _trapped_solver(policy, monkeypatch):
    """(solver, first mask, configs searched): an RL solver on an n = 5 instance whose first mask
    allows only "left takes task 0", after which every rollout dead-ends; each search's config is
    recorded."""
    from dual_arm_scheduler.methods import rl as inference

    inst, base = synthetic_instance(5, seed=4)
    trapped = np.zeros((6, 6), bool)
    trapped[0, 5] = True
    searched = []

    def recording_search(*args, **kwargs):
        searched.append(args[3])
        return search(*args, **kwargs)

    monkeypatch.setattr(inference, "search", recording_search)
    solver = inference.RLSolver(policy, SearchConfig(samples=0, views=1))
    solver.prepare(inst, TrapModel(base))
    return solver, trapped, searched


def test_a_search_whose_rollouts_all_dead_end_is_widened_a_bounded_number_of_times(policy, monkeypatch):
    from dual_arm_scheduler.methods import rl as inference

    solver, trapped, searched = _trapped_solver(policy, monkeypatch)
    start = RearrangementState.initial(5)
    solves = inference.DEAD_END_RETRIES + 2
    for _ in range(solves):
        assert solver.solve(start, trapped)[0] == (0, 5)    # the furthest dead-end rollout, as before
        assert not np.isfinite(solver.last.cost_s)
    assert len(searched) == solves + inference.DEAD_END_RETRIES
    widened = [c for c in searched if c.samples > 0]
    assert len(widened) == inference.DEAD_END_RETRIES and all(c.samples >= 16 for c in widened)
    assert len({c.seed for c in widened}) == len(widened)


def test_under_a_portfolios_cap_a_dead_ended_search_is_not_widened(policy, monkeypatch):
    """The portfolio's other plans stand in for the wider search, within the portfolio's budget."""
    from dual_arm_scheduler.methods import rl as inference

    solver, trapped, searched = _trapped_solver(policy, monkeypatch)
    assert solver.solve(RearrangementState.initial(5), trapped, time_budget_s=0.5)[0] == (0, 5)
    assert not np.isfinite(solver.last.cost_s)
    assert len(searched) == 1 and searched[0].strict_budget and searched[0].time_budget_s <= 0.5
    assert solver.retries_left == inference.DEAD_END_RETRIES


@pytest.mark.parametrize("strict, rounds", [(False, 2), (True, 1)])
def test_a_strict_budget_starts_no_round_expected_to_overrun_it(policy, monkeypatch, strict, rounds):
    # Each round made to take 0.1 s: after the identity view's greedy rollout (0.1 s of a 0.3 s
    # budget) the other views' greedy rollouts (3 rollouts, expected 0.3 s) start unless the budget
    # is strict, the portfolio's share of a joint budget. No sampled rounds: only that one decision.
    from dual_arm_scheduler.methods import rl as inference

    calls = []
    run = inference._run_rollouts

    def slow(*args):
        calls.append(time.perf_counter())
        time.sleep(0.1)
        return run(*args)

    monkeypatch.setattr(inference, "_run_rollouts", slow)
    inst, model = synthetic_instance(5, seed=2)
    config = SearchConfig(samples=0, views=4, time_budget_s=0.3, strict_budget=strict)
    res = search(policy, inst, model, config)
    assert len(calls) == rounds and res.actions
    assert len(res.rollout_costs_s) == (1 if strict else 4)


def test_a_budget_handed_down_caps_the_search_and_makes_it_strict(policy, monkeypatch):
    from dual_arm_scheduler.methods import rl as inference

    seen = []
    real = inference.search
    monkeypatch.setattr(inference, "search", lambda *a, **k: seen.append(a[3]) or real(*a, **k))
    inst, model = synthetic_instance(5, seed=2)
    solver = inference.RLSolver(policy, SearchConfig(samples=2, views=2, time_budget_s=1.0))
    solver.prepare(inst, model)
    start = RearrangementState(np.zeros(5, bool), (-1, -1), 0.0)
    mask = np.ones((6, 6), bool)
    assert solver.solve(start, mask, time_budget_s=0.25)
    assert solver.solve(start, mask)
    assert (seen[0].time_budget_s, seen[0].strict_budget) == (0.25, True)
    assert (seen[1].time_budget_s, seen[1].strict_budget) == (inference.REPLAN_SEARCH_BUDGET_S, False)
