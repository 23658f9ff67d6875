"""Batched cost-matrix inference: per-cell agreement, the hard rules, the CostModel protocol, bad input.

These use a randomly initialized network on a hand-made scenario geometry: what is tested is how
matrices are assembled from model calls, which does not depend on the weights.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.learning.predictor.features import TRANSFER, TRANSIT, encode_motions
from dual_arm_scheduler.learning.predictor.inference import (
    CostPredictor,
    InferenceInputError,
    PredictedCostModel,
    TaskGeometry,
    native_bfloat16,
    predict_cost_matrices,
)
from dual_arm_scheduler.learning.predictor.model import CostPredictorNet, PredictorConfig
from dual_arm_sim import rules

J = 6


def make_predictor(seed: int = 0, hidden=(32, 32)) -> CostPredictor:
    torch.manual_seed(seed)
    net = CostPredictorNet(PredictorConfig(n_joints=J, hidden=hidden), np.full(2 * J, 3.14), np.full(2 * J, 6.0))
    with torch.no_grad():  # spread the outputs so that both feasible and infeasible cells occur
        net.mlp[-1].weight.mul_(20.0)
    return CostPredictor(net, precision="float32")  # assembly is tested, not numerics


def make_geometry(n: int = 5, seed: int = 0, reachable=None) -> TaskGeometry:
    rng = np.random.default_rng(seed)
    # Picks and places on a grid 0.2 m apart: no pair breaks the 0.1 m rule unless a test moves one.
    grid = np.array([[x, y] for x in (-0.2, 0.0, 0.2) for y in (-0.3, -0.1, 0.1, 0.3)])
    cells = rng.permutation(len(grid))[: 2 * n]
    return TaskGeometry(
        pregrasp_q=rng.uniform(-1, 1, (2, n, J)),
        preplace_q=rng.uniform(-1, 1, (2, n, J)),
        reachable=np.ones((2, n), bool) if reachable is None else reachable,
        box_size_m=np.full((n, 3), 0.05),
        pick_xy=grid[cells[:n]],
        place_xy=grid[cells[n:]],
        home_q=rng.uniform(-0.5, 0.5, (2, J)),
        task_ids=np.arange(n) + 100,
    )


def cell_prediction(predictor, geometry, q, i, j, kind):
    """The model's output for one cell, built by hand from the definition in docs/core_api.md."""
    n = geometry.n
    ql, qr = q[:J], q[J:]
    if kind == TRANSIT:
        start = q
        goal = np.concatenate([ql if i == n else geometry.pregrasp_q[0, i], qr if j == n else geometry.pregrasp_q[1, j]])
        held = np.zeros((1, 2), bool)
    else:
        start = np.concatenate([ql if i == n else geometry.pregrasp_q[0, i], qr if j == n else geometry.pregrasp_q[1, j]])
        goal = np.concatenate([ql if i == n else geometry.preplace_q[0, i], qr if j == n else geometry.preplace_q[1, j]])
        held = np.array([[i < n, j < n]])
    sizes = np.full((1, 2, 3), 0.05)
    row = encode_motions(predictor.layout, start[None], goal[None], held, sizes, np.array([kind]))
    p, d = predictor.predict_rows(row)
    return float(p[0]), float(d[0])


def test_matrices_equal_per_cell_model_output():
    predictor, geometry = make_predictor(), make_geometry(n=4)
    q = np.random.default_rng(3).uniform(-1, 1, 2 * J)
    m = PredictedCostModel(predictor, geometry).matrices(q, np.zeros(4, bool))
    n1 = geometry.n + 1
    for i in range(n1):
        for j in range(n1):
            p, d = cell_prediction(predictor, geometry, q, i, j, TRANSIT)
            assert m.transit_s[i, j] == pytest.approx(d, rel=1e-5, abs=1e-6)
            assert m.transit_ok[i, j] == (p >= 0.5)
            if i == j == geometry.n:
                continue  # both idle: no motion, masked by the hard rules
            p, d = cell_prediction(predictor, geometry, q, i, j, TRANSFER)
            assert m.transfer_s[i, j] == pytest.approx(d, rel=1e-5, abs=1e-6)
            assert m.transfer_ok[i, j] == (p >= 0.5)
    assert np.array_equal(m.feasible, m.transit_ok & m.transfer_ok & m.hard_ok)
    assert m.task_ids.tolist() == [100, 101, 102, 103, -1]
    assert 0 < m.transit_ok.mean() < 1, "the test network should predict both outcomes"


def test_the_hard_mask_is_the_one_rules_module():
    """The predictor applies `dual_arm_sim.rules` (specified in test_rules.py) to its geometry: a
    geometry that breaks every rule somewhere gives exactly the rules' mask."""
    n = 5
    reachable = np.ones((2, n), bool)
    reachable[0, 3] = False  # left cannot reach task 3
    reachable[1, 4] = False  # right cannot reach task 4
    geometry = make_geometry(n=n, reachable=reachable)
    pick = geometry.pick_xy.copy()
    pick[1] = pick[0] + [0.05, 0.0]  # tasks 0 and 1: picks 5 cm apart
    place = geometry.place_xy.copy()
    place[2] = place[0] + [0.0, 0.08]  # tasks 0 and 2: places 8 cm apart
    geometry = TaskGeometry(**{**geometry.__dict__, "pick_xy": pick, "place_xy": place})
    done_one = np.array([False, False, True, False, False])
    expected = rules.global_mask(rules.static_mask(pick, place, reachable, 0.1), done_one)
    m = PredictedCostModel(make_predictor(), geometry, safety_distance_m=0.1).matrices(np.zeros(2 * J), done_one)
    assert np.array_equal(m.hard_ok, expected)
    assert not m.hard_ok[0, 1] and not m.hard_ok[3, :].any() and not m.hard_ok[:, 4].any()
    assert not m.hard_ok[2, :].any() and m.hard_ok[0, 3]
    assert not (m.feasible & ~expected).any()


def test_cost_model_protocol_matches_state_api():
    predictor, geometry = make_predictor(1), make_geometry(n=4)
    model = PredictedCostModel(predictor, geometry)
    assert isinstance(model, CostModel)
    locs = np.array([-1, 0, 1, 2, 3])
    ll, lr = [a.ravel() for a in np.meshgrid(locs, locs, indexing="ij")]
    t_s, t_ok, f_s, f_ok = model.step_costs_batch(ll, lr)
    assert t_s.shape == (25, 5, 5) and f_ok.dtype == bool
    for k, (a, b) in enumerate(zip(ll, lr)):
        if a == b and a != -1:  # both arms at one task: impossible state
            assert not t_ok[k].any() and not f_ok[k].any()
            continue
        m = model.matrices(model.location_q(int(a), int(b)), np.zeros(4, bool))
        np.testing.assert_allclose(t_s[k], m.transit_s, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(f_s[k], m.transfer_s, rtol=1e-5, atol=1e-6)
        assert np.array_equal(t_ok[k], m.transit_ok) and np.array_equal(f_ok[k], m.transfer_ok)
        single = model.transit(int(a), int(b))
        np.testing.assert_array_equal(single[0], t_s[k])
    # the task x task transfer block does not depend on the (possible) state
    possible = (ll != lr) | (ll == -1)
    assert np.allclose(f_s[possible, :4, :4], f_s[0, :4, :4])
    home_s, home_ok = model.return_home(0, 1)
    assert home_s > 0 and isinstance(home_ok, bool)
    one_shot = predict_cost_matrices(predictor, geometry, np.zeros(2 * J), np.zeros(4, bool))
    np.testing.assert_allclose(one_shot.transit_s, model.matrices(np.zeros(2 * J), np.zeros(4, bool)).transit_s)


@pytest.mark.parametrize("matrices_first", [False, True])
def test_single_cells_equal_the_matrices(matrices_first):
    """`step_cells` prices any joint action from any location pair as `step_costs_batch` does
    (transit + transfer, both feasible), with or without the pair's matrices cached, including
    idle arms, unreachable tasks and impossible states."""
    reachable = np.ones((2, 4), bool)
    reachable[1, 2] = False
    model = PredictedCostModel(make_predictor(7), make_geometry(n=4, reachable=reachable))
    locs = np.array([-1, 0, 1, 2, 3])
    ll, lr, ii, jj = [a.ravel() for a in np.meshgrid(locs, locs, np.arange(5), np.arange(5), indexing="ij")]
    fresh = PredictedCostModel(model.predictor, model.geometry)
    if matrices_first:
        fresh.step_costs_batch(locs, locs[::-1])
    cost_s, ok = fresh.step_cells(ll, lr, ii, jj)
    t_s, t_ok, f_s, f_ok = model.step_costs_batch(ll, lr)
    rows = np.arange(len(ll))
    expected_ok = t_ok[rows, ii, jj] & f_ok[rows, ii, jj]
    assert np.array_equal(ok, expected_ok) and 0 < ok.sum() < len(ok)
    np.testing.assert_allclose(cost_s[ok], (t_s + f_s)[rows, ii, jj][ok], rtol=1e-5, atol=1e-6)
    with pytest.raises(InferenceInputError, match="cells must be 0..4"):
        model.step_cells(np.array([0]), np.array([1]), np.array([5]), np.array([0]))


def test_unreachable_location_gives_an_empty_mask():
    reachable = np.ones((2, 3), bool)
    reachable[0, 1] = False
    model = PredictedCostModel(make_predictor(), make_geometry(n=3, reachable=reachable))
    t_s, t_ok, f_s, f_ok = model.step_costs_batch(np.array([1, 0]), np.array([-1, -1]))
    assert not t_ok[0].any() and not f_ok[0].any()
    assert model.return_home(1, -1) == (pytest.approx(float("nan"), nan_ok=True), False)
    with pytest.raises(InferenceInputError, match="left arm cannot be at task 1"):
        model.location_q(1, -1)


def test_cells_with_unreachable_tasks_are_not_predicted_and_the_rest_is_unchanged():
    """Rows of cells the reach mask discards are left out of the forward pass: every reachable cell
    still equals the per-cell model output, unreachable ones are 0 / False, and the network saw
    exactly the reachable transit rows and idle transfers."""
    reachable = np.ones((2, 5), bool)
    reachable[0, [1, 3]] = False
    reachable[1, 2] = False
    predictor, geometry = make_predictor(4), make_geometry(n=5, reachable=reachable)
    seen = []
    predict_rows = predictor.predict_rows
    predictor.predict_rows = lambda rows, **kw: (seen.append(len(rows)), predict_rows(rows, **kw))[1]
    model = PredictedCostModel(predictor, geometry)
    model._transfer_tasks()
    seen.clear()
    q = np.random.default_rng(8).uniform(-1, 1, 2 * J)
    m = model.matrices(q, np.zeros(5, bool))
    reach = np.append(reachable[0], True)[:, None] & np.append(reachable[1], True)[None, :]
    assert seen == [int(reach.sum()) + int(reachable[1].sum()) + int(reachable[0].sum())]
    for i in range(6):
        for j in range(6):
            if reach[i, j]:
                _, d = cell_prediction(predictor, geometry, q, i, j, TRANSIT)
                assert m.transit_s[i, j] == pytest.approx(d, rel=1e-5, abs=1e-6)
            else:
                assert m.transit_s[i, j] == 0.0 and not m.transit_ok[i, j] and not m.transfer_ok[i, j]


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda m: m.matrices(np.zeros(11), np.zeros(3, bool)), "q_current must hold 12 joint positions"),
        (lambda m: m.matrices(np.full(12, np.nan), np.zeros(3, bool)), "q_current contains NaN"),
        (lambda m: m.matrices(np.zeros(12), np.zeros(4, bool)), r"done must have one flag per task \(3\)"),
        (lambda m: m.matrices(np.zeros(12), np.array([0.0, 0.5, 1.0])), "done flags must be booleans"),
        (lambda m: m.step_costs_batch(np.array([3]), np.array([0])), "left location out of range"),
        (lambda m: m.step_costs_batch(np.array([0]), np.array([-2])), "right location out of range"),
        (lambda m: m.step_costs_batch(np.array([0.5]), np.array([0])), "left locations must be integers"),
        (lambda m: m.step_costs_batch(np.array([0, 1]), np.array([0])), "must be \\[B\\] of equal length"),
        (lambda m: m.predictor.predict_rows(np.zeros((2, 5))), r"motion rows must be \[B, 33\]"),
        (lambda m: m.predictor.predict_rows(np.full((1, 33), np.inf)), "motion rows contain NaN or inf"),
    ],
)
def test_bad_input_gets_its_message(call, message):
    model = PredictedCostModel(make_predictor(), make_geometry(n=3))
    with pytest.raises(InferenceInputError, match=message):
        call(model)


@pytest.mark.parametrize(
    "change, message",
    [
        ({"reachable": np.ones((2, 3))}, "reachable must be bool"),
        ({"pregrasp_q": np.zeros((2, 3, 5))}, r"pregrasp_q must be \[2, 3, 6\]"),
        ({"preplace_q": np.full((2, 3, 6), np.nan)}, "preplace_q is not finite for a task marked reachable"),
        ({"pick_xy": np.zeros((3, 3))}, r"pick_xy must be finite \[3, 2\]"),
        ({"task_ids": np.array([1, 1, 2])}, "duplicate task ids"),
        ({"home_q": np.full((2, 6), np.inf)}, "home_q must be finite"),
    ],
)
def test_bad_geometry_gets_its_message(change, message):
    fields = dict(make_geometry(n=3).__dict__)
    fields.update(change)
    with pytest.raises(InferenceInputError, match=message):
        TaskGeometry(**fields)


def test_bad_model_arguments_get_their_message(tmp_path):
    geometry = make_geometry(n=3)
    with pytest.raises(InferenceInputError, match="safety_distance_m must be finite and >= 0"):
        PredictedCostModel(make_predictor(), geometry, safety_distance_m=-0.1)
    torch.manual_seed(0)
    net = CostPredictorNet(PredictorConfig(n_joints=7, hidden=(8,)), np.ones(14), np.ones(14))
    with pytest.raises(InferenceInputError, match="the scenario's arms have 6 joints, the predictor expects 7"):
        PredictedCostModel(CostPredictor(net), geometry)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        CostPredictor.load(tmp_path / "missing.pt")
    with pytest.raises(InferenceInputError, match="threads must be positive"):
        CostPredictor.load(tmp_path / "missing.pt", threads=0)


def test_geometry_from_the_oracle_and_the_per_scenario_cache():
    """IK comes from the oracle once per scenario; a new task set builds a new model."""
    from dual_arm_scheduler.learning.predictor.inference import PredictedCostCache
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.scenario import sample_scenario

    cell = Cell()
    try:
        cache = PredictedCostCache(make_predictor(), cell, max_scenarios=1)
        scenario = sample_scenario(cell, 3, seed=11)
        model = cache.model_for(scenario)
        assert cache.model_for(scenario) is model
        g = model.geometry
        assert g.task_ids.tolist() == [t.id for t in scenario.tasks]
        for arm in (0, 1):
            for t in range(3):
                if g.reachable[arm, t]:
                    q = g.pregrasp_q[arm, t]
                    pos, _ = cell.fk(arm, q)
                    task = scenario.tasks[t]
                    assert np.linalg.norm(pos[:2] - [task.pick.x, task.pick.y]) < 2e-3
        assert g.reachable.any(axis=0).all(), "every sampled task is reachable by some arm"
        m = cache.matrices(scenario, np.concatenate([cell.home(0), cell.home(1)]), np.zeros(3, bool))
        assert m.feasible.shape == (4, 4)
        prepared = cache.scenario_for(scenario)
        assert not prepared.prepared
        tables = prepared.tables(cell)
        assert prepared.prepared and prepared.tables(cell) is tables, "tables are computed once"
        assert list(tables.instance.task_ids) == [t.id for t in scenario.tasks]
        key = cache.key_of(prepared)
        assert cache.by_key(key) is prepared
        other = sample_scenario(cell, 3, seed=12)
        assert cache.model_for(other) is not model
        assert cache.key_of(cache.scenario_for(other)) != key
        assert cache.by_key(key) is None, "an evicted scenario's key is unknown"
        assert cache.model_for(scenario) is not model, "max_scenarios=1 keeps only the latest"
        assert cache.key_of(cache.scenario_for(scenario)) == key, "the same tasks, the same key"
        again = PredictedCostCache(make_predictor(), cell)     # another process, as a restarted node
        assert again.key_of(again.scenario_for(scenario)) != key, "keys name one cache"
    finally:
        cell.close()


def test_bfloat16_inference_stays_close_to_float32_and_bad_precision_is_named():
    """bfloat16 changes only the MLP's matrix products: the same rows give durations within bfloat16
    rounding of float32 and the same outputs dtype; an unknown precision is refused by name."""
    fp32 = make_predictor(2)
    bf16 = CostPredictor(fp32.net, precision="bfloat16")
    assert bf16.precision == "bfloat16" and next(bf16._mlp.parameters()).dtype == torch.bfloat16
    assert next(fp32.net.mlp.parameters()).dtype == torch.float32  # the checkpoint's net is untouched
    rng = np.random.default_rng(5)
    m = 256
    rows = encode_motions(fp32.layout, rng.uniform(-1, 1, (m, 2 * J)), rng.uniform(-1, 1, (m, 2 * J)),
                          rng.random((m, 2)) < 0.5, np.full((m, 2, 3), 0.05), rng.integers(0, 2, m))
    p32, d32 = fp32.predict_rows(rows)
    p16, d16 = bf16.predict_rows(rows)
    assert d16.dtype == np.float32 and p16.dtype == np.float32
    assert np.median(np.abs(d16 - d32) / d32) < 0.02
    assert np.mean((p16 >= 0.5) == (p32 >= 0.5)) > 0.95
    assert not np.array_equal(d16, d32)  # it did run in another dtype
    with pytest.raises(InferenceInputError, match="precision must be one of"):
        CostPredictor(fp32.net, precision="fp8")
    assert CostPredictor(fp32.net, precision="auto").precision == ("bfloat16" if native_bfloat16() else "float32")
