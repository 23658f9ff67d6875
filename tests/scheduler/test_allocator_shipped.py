"""The shipped allocator checkpoint: loads, fits its size budget, and beats a random policy."""

import numpy as np
import torch

from dual_arm_scheduler.methods.rl import SearchConfig, default_model_path, search
from dual_arm_scheduler.learning.allocator.instances import synthetic_instance
from dual_arm_scheduler.learning.allocator.policy import load_policy
from dual_arm_scheduler.core.problem import BatchedRearrangementEnv, rollout_cost


def random_policy_costs(instances, rollouts: int, seed: int) -> np.ndarray:
    """Mean cost of uniformly random legal joint actions, per instance."""
    gen = torch.Generator().manual_seed(seed)
    out = []
    for inst, model in instances:
        env = BatchedRearrangementEnv([inst] * rollouts, [model] * rollouts)
        state = env.reset()
        n1 = inst.n + 1
        while not bool(state.finished.all()):
            weights = state.mask.flatten(1).float()
            weights[state.finished] = 1.0
            flat = torch.multinomial(weights, 1, generator=gen).squeeze(1)
            act = torch.stack([flat // n1, flat % n1], 1)
            act[state.finished] = inst.n
            state, _, _ = env.step(act)
        assert bool(state.success.all())
        out.append(float(state.cost_s.mean()))
    return np.array(out)


def test_shipped_checkpoint_loads_and_beats_a_random_policy():
    path = default_model_path()
    assert path.stat().st_size < 20e6
    policy, meta = load_policy(path)
    assert meta.get("costs"), "the model card's training record is missing from the checkpoint"
    instances = [synthetic_instance(8, seed=500 + k) for k in range(6)]
    greedy_costs = []
    for inst, model in instances:
        res = search(policy, inst, model, SearchConfig(samples=0, views=1))
        cost, ok = rollout_cost(inst, model, res.actions)
        assert ok
        greedy_costs.append(cost)
    random_costs = random_policy_costs(instances, rollouts=32, seed=0)
    assert np.mean(greedy_costs) < 0.95 * np.mean(random_costs), (greedy_costs, random_costs)
