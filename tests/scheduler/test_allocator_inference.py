"""Inference tests of the allocator: views, batched search, the planning loop with step-back."""

import numpy as np
import pytest
import torch

from dual_arm_scheduler.allocator.inference import (
    MIRROR, SWAP, SWAP_MIRROR, SearchConfig, TableCache, _observe, apply_view, rl_allocator, search)
from dual_arm_scheduler.allocator.instances import SyntheticCell, synthetic_instance
from dual_arm_scheduler.allocator.policy import AllocatorPolicy, PolicyConfig, observation_from_state
from dual_arm_scheduler.planning import ModelExecutor, StepOutcome, run_planning
from dual_arm_scheduler.problem import (
    BatchedRearrangementEnv, RearrangementInstance, rollout_cost, task_to_cell, wrap_angle)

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
        obs, _ = _observe(cache, state.done, state.loc, None)
        assert _same(obs, observation_from_state(state))
        flat = obs.mask.flatten(1).float().argmax(1)
        state, _, _ = env.step(torch.stack([flat // 7, flat % 7], 1))


def test_views_are_involutions_and_swap_matches_the_turned_cell():
    cell = SyntheticCell()
    inst, model = synthetic_instance(5, seed=11, cell=cell)
    obs, _ = _observe(TableCache(inst, model), torch.zeros(1, 5, dtype=torch.bool),
                      torch.tensor([[5, 5]]), None)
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
    t_obs, _ = _observe(TableCache(turned, model), torch.zeros(1, 5, dtype=torch.bool),
                        torch.tensor([[5, 5]]), None)
    swapped = apply_view(obs, SWAP)
    assert torch.allclose(swapped.task_x, t_obs.task_x, atol=1e-5)
    assert torch.allclose(swapped.depot_x, t_obs.depot_x, atol=1e-5)


@pytest.mark.parametrize("config", [SearchConfig(samples=0, views=1), SearchConfig(samples=8, views=4)])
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
    many = search(policy, inst, model, SearchConfig(samples=16, views=4))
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
                         local_search_budget_s=0.2)
    executor = FailingExecutor(inst, model, failures=3)
    sched = run_planning(inst, model, alloc, executor)
    assert sched.success, sched.reason
    assert sched.rejected_actions == 3
    cells = [(task_to_cell(a, 6), task_to_cell(b, 6)) for a, b in sched.steps]
    cost, ok = rollout_cost(inst, model, cells)
    assert ok and cost == pytest.approx(sched.cost_s, rel=1e-5)
    assert sched.tasks_done == 6
