"""The predictor's exact endpoint checks (learning/predictor/endpoints.py): the oracle's collision
check on each motion's start and goal, cached, combined with the network's path probability."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from dual_arm_scheduler.learning.predictor.endpoints import EndpointChecker, EndpointChecks
from dual_arm_scheduler.learning.predictor.features import TRANSFER, TRANSIT, MotionLayout, encode_motions


PANDA_CELL = Path(__file__).resolve().parents[2] / "src" / "dual_arm_sim" / "config" / "cell_panda.yaml"


@pytest.fixture(scope="module", params=["default", "panda"])
def cell(request):
    from dual_arm_sim.cell import Cell, load_cell_config

    c = Cell(load_cell_config(None if request.param == "default" else str(PANDA_CELL)))
    yield c
    c.close()


def random_motions(cell, count: int, seed: int = 0):
    """Rows of random motions between random configurations (many collide), half of them
    transfers with boxes held, and the held sizes per row."""
    rng = np.random.default_rng(seed)
    lo, hi = cell.lower_limits, cell.upper_limits
    q_start = rng.uniform(lo, hi, (count, lo.size))
    q_goal = rng.uniform(lo, hi, (count, lo.size))
    held = rng.random((count, 2)) < 0.5
    sizes = rng.uniform(0.03, 0.08, (count, 2, 3))
    kind = np.where(held.any(axis=1), TRANSFER, TRANSIT)
    rows = encode_motions(MotionLayout(cell.n_joints), q_start, q_goal, held, sizes, kind)
    return rows


def direct_collisions(cell, rows: np.ndarray) -> np.ndarray:
    """The oracle's check (`Cell.check_collision`) on each row's start and goal, one by one."""
    lay = MotionLayout(cell.n_joints)
    out = []
    for row in rows:
        held = row[lay.held] > 0.5
        sizes = row[lay.box_size].reshape(2, 3).astype(float)
        boxes = tuple(tuple(sizes[a]) if held[a] else None for a in (0, 1))
        out.append(cell.check_collision(row[lay.q_start].astype(float), boxes)
                   or cell.check_collision(row[lay.q_goal].astype(float), boxes))
    return np.array(out)


def test_collides_is_the_oracles_check_of_start_and_goal(cell):
    rows = random_motions(cell, 200)
    checker = EndpointChecker(cell, MotionLayout(cell.n_joints))
    hit = checker.collides(rows)
    expected = direct_collisions(cell, rows)
    assert 20 < expected.sum() < 190, 'the sample should hold both colliding and free motions'
    np.testing.assert_array_equal(hit, expected)


def test_each_distinct_endpoint_is_checked_once(cell):
    rows = random_motions(cell, 30, seed=1)
    lay = MotionLayout(cell.n_joints)
    rows[10:, lay.q_start] = rows[0, lay.q_start]       # 20 more rows from the first row's start ...
    rows[10:, lay.held] = rows[0, lay.held]             # ... with its boxes
    rows[10:, lay.box_size] = rows[0, lay.box_size]
    checker = EndpointChecker(cell, lay)
    first = checker.collides(rows)
    assert checker.decided == checker.checks == 30 + 10    # 30 goals, 10 distinct starts
    again = checker.collides(rows[::-1])
    assert checker.checks == 40, 'a repeated endpoint was checked again'
    np.testing.assert_array_equal(again, first[::-1])


def test_feasible_needs_free_endpoints_and_the_path_threshold(cell):
    rows = random_motions(cell, 120, seed=2)
    checker = EndpointChecker(cell, MotionLayout(cell.n_joints), path_threshold=0.3, confidence=1.0)
    collides = direct_collisions(cell, rows)
    p = np.linspace(0.0, 1.0, len(rows))
    feasible = checker.feasible(rows, p)
    assert not feasible[collides].any(), 'a motion with a colliding endpoint counted as feasible'
    np.testing.assert_array_equal(feasible[~collides], p[~collides] >= 0.3)


def test_the_networks_sure_answers_stand_unchecked(cell):
    """Above `confidence` feasible, below 1 - `confidence` infeasible, whatever the endpoints; only
    the rows between are checked."""
    rows = random_motions(cell, 120, seed=5)
    collides = direct_collisions(cell, rows)
    p = np.where(np.arange(120) % 3 == 0, 0.9995, np.where(np.arange(120) % 3 == 1, 0.0005, 0.5))
    checker = EndpointChecker(cell, MotionLayout(cell.n_joints), path_threshold=0.01, confidence=0.999)
    feasible = checker.feasible(rows, p)
    np.testing.assert_array_equal(feasible[p > 0.999], True)
    np.testing.assert_array_equal(feasible[p < 0.001], False)
    middle = p == 0.5
    np.testing.assert_array_equal(feasible[middle], ~collides[middle])
    assert collides[p > 0.999].any() and not collides[p < 0.001].all(), 'the sample should test both overrides'
    assert checker.decided <= 2 * middle.sum(), 'a sure row was checked'


def test_bad_settings_are_refused(cell):
    with pytest.raises(ValueError, match="path_threshold"):
        EndpointChecker(cell, MotionLayout(cell.n_joints), path_threshold=1.0)
    with pytest.raises(ValueError, match="confidence"):
        EndpointChecker(cell, MotionLayout(cell.n_joints), confidence=0.4)
    with pytest.raises(ValueError, match="joints"):
        EndpointChecker(cell, MotionLayout(cell.n_joints + 1))


def test_the_predicted_model_never_offers_a_motion_into_collision():
    """On a real scenario, with a random network that calls most cells feasible (p about 0.9997):
    with every cell checked (confidence 1) no transit into collision is feasible, and every free
    cell the network calls feasible is; without the checks the network alone decides."""
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.motion import MotionOracle, OracleConfig
    from dual_arm_sim.scenario import sample_scenario

    from dual_arm_scheduler.learning.predictor.inference import CostPredictor, PredictedCostModel
    from dual_arm_scheduler.learning.predictor.model import CostPredictorNet, PredictorConfig

    cell = Cell()
    try:
        scenario = sample_scenario(cell, 8, seed=3)
        oracle = MotionOracle(cell, scenario, OracleConfig(build_trajectories=False))
        torch.manual_seed(0)
        j = cell.n_joints
        net = CostPredictorNet(PredictorConfig(n_joints=j, hidden=(16,)), np.full(2 * j, 3.14), np.full(2 * j, 6.0))
        with torch.no_grad():
            net.mlp[-1].bias.add_(torch.tensor([8.0, 0.0, 0.0]))   # feasibility logit high: 'feasible' nearly everywhere
        predictor = CostPredictor(net, precision="float32")
        checked = PredictedCostModel.from_oracle(predictor, oracle, scenario, checks=EndpointChecks(confidence=1.0))
        plain = PredictedCostModel.from_oracle(predictor, oracle, scenario, checks=EndpointChecks(enabled=False))
        geometry, n = checked.geometry, 8
        done = np.zeros(n, bool)
        starts = [cell.home_q()] + [np.concatenate([geometry.preplace_q[0, a], geometry.preplace_q[1, b]])
                                    for a in range(n) for b in range(n) if a != b]
        colliding = free = 0
        for q in starts:
            m_checked, m_plain = checked.matrices(q, done), plain.matrices(q, done)
            for i in range(n + 1):
                for k in range(n + 1):
                    if not m_plain.transit_ok[i, k]:
                        continue
                    goal = np.concatenate([q[:j] if i == n else geometry.pregrasp_q[0, i],
                                           q[j:] if k == n else geometry.pregrasp_q[1, k]])
                    hits = cell.check_collision(q) or cell.check_collision(goal)
                    colliding, free = colliding + hits, free + (not hits)
                    assert m_checked.transit_ok[i, k] == (not hits), (q, i, k)
        assert colliding > 0 and free > 0, 'the scenario should hold transits into collision and free ones'
        assert checked.endpoints.checks > 0 and plain.endpoints is None
    finally:
        cell.close()
