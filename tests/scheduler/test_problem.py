"""The cooperative mTSP core: hard rules, step semantics, features, and batched == single env."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dual_arm_scheduler.core.costs import CostModel, EuclideanConfig, EuclideanCostModel, trapezoid_duration_s
from dual_arm_scheduler.core.problem import (
    DEPOT_FEATURES, TASK_FEATURES, BatchedRearrangementEnv, RearrangementInstance, cost_matrix,
    node_features, rollout_cost, sample_geometric_instance, step,
)
from dual_arm_scheduler.core.state import initial_state


def make(n: int, seed: int):
    inst = sample_geometric_instance(n, seed)
    return inst, EuclideanCostModel.from_instance(inst)


def test_trapezoid_duration_matches_closed_form():
    # short move: triangle profile; long move: cruise at max speed
    assert trapezoid_duration_s(0.5, 1.0, 2.0) == pytest.approx(2 * np.sqrt(0.25))
    assert trapezoid_duration_s(2.0, 1.0, 2.0) == pytest.approx(2.0 + 0.5)


def test_euclidean_model_is_a_cost_model_and_consistent():
    inst, model = make(5, 0)
    assert isinstance(model, CostModel)
    t_s, t_ok = model.transit(-1, 2)
    bt_s, bt_ok, bf_s, _ = model.step_costs_batch(np.array([-1, 3]), np.array([2, -1]))
    np.testing.assert_allclose(bt_s[0], t_s)
    assert (bt_ok[0] == t_ok).all()
    # an idle arm does not move: idle-idle costs nothing, synchronized cost = slower arm
    assert t_s[5, 5] == 0.0
    assert t_s[1, 4] == pytest.approx(max(t_s[1, 5], t_s[5, 4]))
    assert bf_s[1, 0, 3] == pytest.approx(max(bf_s[1, 0, 5], bf_s[1, 5, 3]))
    with pytest.raises(ValueError, match="locations"):
        model.transit(7, 0)


def test_joint_metric_slowest_joint_sets_the_pace():
    home = np.zeros((2, 2))
    pre_g = np.array([[[1.0, 0.1]], [[0.1, 0.1]]])
    pre_p = np.zeros((2, 1, 2))
    model = EuclideanCostModel(home, pre_g, pre_p, config=EuclideanConfig("joint", (1.0, 1.0), (2.0, 2.0)))
    t_s, _ = model.transit(-1, -1)
    assert t_s[0, 1] == pytest.approx(float(trapezoid_duration_s(1.0, 1.0, 2.0)))


def test_step_semantics_cost_and_termination():
    inst, model = make(3, 1)
    s = initial_state(inst)
    cm = cost_matrix(inst, model, s)
    i, j = map(int, np.argwhere(cm.mask)[0])
    res = step(inst, model, s, (i, j))
    assert res.step_cost_s == pytest.approx(cm.transit_s[i, j] + cm.transfer_s[i, j])
    assert res.state.loc == (i if i < 3 else -1, j if j < 3 else -1)
    with pytest.raises(ValueError, match="masked"):
        step(inst, model, res.state, (i if i < 3 else j, 3))
    # finish and check the return home is in the total (eq. 1)
    state, total = res.state, res.step_cost_s
    while not state.complete:
        cm = cost_matrix(inst, model, state)
        a = tuple(map(int, np.argwhere(cm.mask)[0]))
        r = step(inst, model, state, a)
        state, total = r.state, total + r.step_cost_s
    assert r.finished and r.success
    home_s, _ = model.return_home(*state.loc)
    assert home_s > 0 and state.cost_s == pytest.approx(total)


def test_early_termination_penalty():
    # Task 1 is reachable by nobody: after task 0 nothing is legal and 1 of 2 tasks is undone.
    inst, _ = make(2, 2)
    reach = np.array([[True, False], [False, False]])
    inst = RearrangementInstance.from_arrays(inst.pick, inst.place, inst.ee_pos[:, 2], inst.size_m, reach)
    model = EuclideanCostModel.from_instance(inst)
    res = step(inst, model, initial_state(inst), (0, 2))
    assert res.finished and not res.success
    assert res.reward == pytest.approx(-res.step_cost_s / 2 - 0.5)
    assert rollout_cost(inst, model, [(0, 2)]) == (float("inf"), False)


def test_node_features_shapes_and_relative_part():
    inst, _ = make(4, 3)
    task, depot = node_features(inst, (-1, 2))
    assert task.shape == (4, TASK_FEATURES) and depot.shape == (2, DEPOT_FEATURES)
    # relative to the right arm (at task 2's place pose): task 2's place position is right under it
    rel_right = task[2, 24:36]
    np.testing.assert_allclose(rel_right[6:8], 0.0, atol=1e-12)
    np.testing.assert_allclose(depot[1, 6:9], inst.ee_pos[1, 2])


@pytest.mark.parametrize("n", [3, 6])
def test_batched_env_equals_single_instance(n):
    rng = np.random.default_rng(n)
    pairs = [make(n, 100 + k) for k in range(5)]
    # one instance with an unreachable task, so early termination happens in the batch
    inst0 = pairs[0][0]
    reach = inst0.reachable.copy()
    reach[:, n - 1] = False
    inst0 = RearrangementInstance.from_arrays(inst0.pick, inst0.place, inst0.ee_pos[:, n], inst0.size_m, reach)
    pairs[0] = (inst0, EuclideanCostModel.from_instance(inst0))
    insts, models = zip(*pairs)
    env = BatchedRearrangementEnv(insts, models)
    es = env.reset()
    singles = [initial_state(i) for i in insts]
    finished_single = [False] * len(insts)
    for _ in range(2 * n + 2):
        actions = []
        for b, (inst, model) in enumerate(pairs):
            cm = cost_matrix(inst, model, singles[b])
            if finished_single[b]:
                assert not es.mask[b].any()
                actions.append((n, n))
                continue
            np.testing.assert_array_equal(es.mask[b].numpy(), cm.mask)
            np.testing.assert_allclose(es.transit_s[b].numpy(), cm.transit_s, rtol=1e-5, atol=1e-5)
            np.testing.assert_allclose(es.transfer_s[b].numpy(), cm.transfer_s, rtol=1e-5, atol=1e-5)
            tf, df = node_features(inst, singles[b].loc)
            np.testing.assert_allclose(es.task_features[b].numpy(), tf, atol=1e-5)
            np.testing.assert_allclose(es.depot_features[b].numpy(), df, atol=1e-5)
            legal = np.argwhere(cm.mask)
            actions.append(tuple(int(x) for x in legal[rng.integers(len(legal))]))
        es, reward, finished = env.step(torch.tensor(actions))
        for b, (inst, model) in enumerate(pairs):
            if finished_single[b]:
                assert reward[b] == 0.0
                continue
            r = step(inst, model, singles[b], actions[b])
            singles[b] = r.state
            finished_single[b] = r.finished
            assert reward[b].item() == pytest.approx(r.reward, rel=1e-5, abs=1e-5)
            assert bool(finished[b]) == r.finished
            assert es.loc[b].tolist() == [x if x >= 0 else n for x in r.state.loc]
            assert es.done[b].tolist() == r.state.done.tolist()
            assert es.cost_s[b].item() == pytest.approx(r.state.cost_s, rel=1e-5)
            assert bool(es.success[b]) == r.success
        if all(finished_single):
            break
    assert all(finished_single) and bool(finished.all())
    assert not bool(es.success[0])  # the instance with the unreachable task ended early


def test_batched_env_rejects_masked_action():
    insts, models = zip(*[make(3, 7), make(3, 8)])
    env = BatchedRearrangementEnv(insts, models)
    env.reset()
    with pytest.raises(ValueError, match="instance 0"):
        env.step(torch.tensor([[3, 3], [0, 3]]))
    with pytest.raises(ValueError, match="every instance"):
        BatchedRearrangementEnv([make(3, 1)[0], make(4, 1)[0]], [make(3, 1)[1], make(4, 1)[1]])
