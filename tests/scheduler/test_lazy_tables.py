"""Lazy per-location-pair tables of the batched environment: the same episodes as the eager tables,
with memory for the visited pairs only (what lets n = 40 batches fit)."""
from __future__ import annotations

import torch

from dual_arm_scheduler.core.costs import EuclideanCostModel
from dual_arm_scheduler.core.problem import BatchedRearrangementEnv, sample_geometric_instance
from dual_arm_scheduler.learning.allocator.instances import synthetic_instance


def _random_legal(mask: torch.Tensor, finished: torch.Tensor, n: int, gen: torch.Generator) -> torch.Tensor:
    """One uniformly drawn legal joint action per unfinished instance (idle pair for finished)."""
    flat = mask.flatten(1).float()
    flat[finished] = 0.0
    flat[finished, -1] = 1.0  # finished instances ignore their action
    pick = torch.multinomial(flat, 1, generator=gen).squeeze(1)
    return torch.stack([pick // (n + 1), pick % (n + 1)], dim=1)


def test_lazy_tables_give_the_same_episodes_as_eager_ones():
    pairs = [synthetic_instance(6, seed=40 + k) for k in range(5)]
    eager = BatchedRearrangementEnv([p[0] for p in pairs], [p[1] for p in pairs])
    lazy = BatchedRearrangementEnv([p[0] for p in pairs], [p[1] for p in pairs], lazy_tables=True)
    assert lazy.tables.tabulated_pairs == 0
    gen = torch.Generator().manual_seed(3)
    for _episode in range(3):  # later episodes reuse the pairs earlier ones tabulated
        se, sl = eager.reset(), lazy.reset()
        while not bool(se.finished.all()):
            for name in ("transit_s", "transfer_s", "mask", "done", "loc", "cost_s", "task_features"):
                assert torch.equal(getattr(se, name), getattr(sl, name)), name
            act = _random_legal(se.mask, se.finished, 6, gen)
            se, re_, fe = eager.step(act)
            sl, rl, fl = lazy.step(act)
            assert torch.equal(re_, rl) and torch.equal(fe, fl)
        assert torch.equal(se.cost_s, sl.cost_s) and torch.equal(se.success, sl.success)
        assert bool(se.success.any())
    visited = lazy.tables.tabulated_pairs
    assert 0 < visited <= 3 * 6 * 5 < eager.tables.tabulated_pairs == 5 * 7 * 7


def test_lazy_tables_hold_an_n40_batch_in_a_few_megabytes():
    # the synthetic source cannot pack 40 boxes in its region: geometric instances on a wider table
    insts = [sample_geometric_instance(40, 70 + k, region_m=(0.8, 0.6)) for k in range(4)]
    env = BatchedRearrangementEnv(insts, [EuclideanCostModel.from_instance(i) for i in insts], lazy_tables=True)
    gen = torch.Generator().manual_seed(0)
    state = env.reset()
    steps = 0
    while not bool(state.finished.all()):
        state, _, _ = env.step(_random_legal(state.mask, state.finished, 40, gen))
        steps += 1
    assert bool(state.success.all()) and steps >= 20
    # at most one new pair per instance and step, instead of all 41^2 per instance
    assert env.tables.tabulated_pairs <= 4 * (steps + 1)
    held_bytes = sum(t.element_size() * t.numel() for t in (env.tables._transit, env.tables._transfer, env.tables._ok))
    eager_bytes = 4 * 41 ** 4 * (4 + 4 + 1)
    assert held_bytes < eager_bytes / 20  # one episode: <= n + 1 of the 41^2 pairs per instance
