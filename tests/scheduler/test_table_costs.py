"""TableCostModel (what the scheduler node plans on) against the predictor it gets its tables from.

The specification is the in-process `PredictedCostModel`: over the tables and the transit answers
of the same predictor, every matrix, single cell and return home must agree with it, unreachable
tasks and impossible location pairs included; known answers are never asked for again; and a
deterministic method plans the same schedule on both.
"""
from __future__ import annotations

import numpy as np
import pytest

from dual_arm_scheduler.core.planning import PlanningConfig, run_planning
from dual_arm_scheduler.core.problem import RearrangementInstance
from dual_arm_scheduler.core.table_costs import ScenarioTables, TableCostModel
from dual_arm_scheduler.learning.predictor.inference import PredictedCostModel, table_cost_model
from dual_arm_scheduler.methods import make_allocator

from test_predictor_inference import make_geometry, make_predictor

N = 5


def instance_of(geometry) -> RearrangementInstance:
    n = geometry.n
    pick = np.concatenate([geometry.pick_xy, np.full((n, 1), 0.02), np.zeros((n, 1))], axis=1)
    place = np.concatenate([geometry.place_xy, np.full((n, 1), 0.02), np.zeros((n, 1))], axis=1)
    return RearrangementInstance.from_arrays(pick, place, np.array([[0.0, 0.4, 0.3], [0.0, -0.4, 0.3]]),
                                             reachable=geometry.reachable)


@pytest.fixture
def models():
    reachable = np.ones((2, N), bool)
    reachable[0, 1] = reachable[1, 3] = False   # each arm misses one task
    geometry = make_geometry(N, seed=2, reachable=reachable)
    predictor = make_predictor(seed=1)
    reference = PredictedCostModel(predictor, geometry)
    source = PredictedCostModel(predictor, geometry)
    return reference, TableCostModel(source.scenario_tables(instance_of(geometry)), source)


def every_pair(n: int) -> tuple[np.ndarray, np.ndarray]:
    locs = np.arange(-1, n)
    ll, rr = np.meshgrid(locs, locs, indexing='ij')
    return ll.ravel(), rr.ravel()


def test_matrices_agree_with_the_predictor_at_every_location_pair(models):
    reference, tables = models
    ll, rr = every_pair(N)
    expected = reference.step_costs_batch(ll, rr)
    got = tables.step_costs_batch(ll, rr)
    for name, want, have in zip(('transit_s', 'transit_ok', 'transfer_s', 'transfer_ok'), expected, got):
        if want.dtype == bool:
            np.testing.assert_array_equal(have, want, err_msg=name)
        else:
            np.testing.assert_allclose(have, want, rtol=1e-5, atol=1e-5, err_msg=name)
    assert got[1].any() and not got[1].all(), 'the fixture must have feasible and infeasible cells'
    for a, b in zip(ll.tolist(), rr.tolist()):
        want_s, want_ok = reference.return_home(a, b)
        have_s, have_ok = tables.return_home(a, b)
        assert have_ok == want_ok
        if want_ok:
            assert have_s == pytest.approx(want_s, rel=1e-5)


def test_single_cells_agree_with_the_matrices_and_answers_are_kept(models):
    reference, tables = models
    rng = np.random.default_rng(0)
    m = 200
    ll, rr = rng.integers(-1, N, m), rng.integers(-1, N, m)
    i, j = rng.integers(0, N + 1, m), rng.integers(0, N + 1, m)
    want_s, want_ok = reference.step_cells(ll, rr, i, j)
    have_s, have_ok = tables.step_cells(ll, rr, i, j)
    np.testing.assert_array_equal(have_ok, want_ok)
    np.testing.assert_allclose(have_s[want_ok], want_s[want_ok], rtol=1e-5)
    assert tables.requests == 1, 'all new cells in one request'
    tables.step_cells(ll, rr, i, j)
    assert tables.requests == 1, 'known cells are not asked for again'
    tables.step_costs_batch(np.array([-1, 0]), np.array([-1, 2]))
    tables.step_costs_batch(np.array([0, -1]), np.array([2, -1]))
    assert tables.requests == 2, 'known location pairs are not asked for again'


def test_locations_the_arms_cannot_be_in_get_nothing_and_bad_ones_are_refused(models):
    _, tables = models
    t_s, t_ok, f_s, f_ok = tables.step_costs_batch(np.array([1, 2]), np.array([-1, 2]))  # left cannot reach 1; same task
    assert not t_ok.any() and not f_ok.any() and not t_s.any()
    assert tables.return_home(1, -1) == (pytest.approx(float('nan'), nan_ok=True), False)
    with pytest.raises(ValueError, match='out of range'):
        tables.step_costs_batch(np.array([N]), np.array([-1]))
    with pytest.raises(ValueError, match='cells must be'):
        tables.step_cells(np.array([-1]), np.array([-1]), np.array([N + 1]), np.array([0]))


def test_tables_are_checked_and_so_are_the_sources_answers(models):
    _, tables = models
    t = tables.tables
    with pytest.raises(ValueError, match='transfer_s has shape'):
        ScenarioTables(**{**t.__dict__, 'transfer_s': t.transfer_s[:-1]})
    with pytest.raises(ValueError, match='location_q contains NaN'):
        ScenarioTables(**{**t.__dict__, 'location_q': np.full_like(t.location_q, np.nan)})

    class Short:
        def transit_tables(self, loc_left, loc_right):
            return np.zeros((1, N + 1, N + 1), np.float32), np.zeros((1, N + 1, N + 1), bool)

    bad = TableCostModel(t, Short())
    with pytest.raises(ValueError, match='answered shapes'):
        bad.step_costs_batch(np.array([-1, 0]), np.array([-1, 2]))


@pytest.mark.parametrize('method', ['matching', 'greedy', 'exact'])
def test_a_method_plans_the_same_schedule_on_the_tables(models, method):
    reference, tables = models
    instance = tables.instance
    direct = run_planning(instance, reference, make_allocator(method, ''), config=PlanningConfig(time_limit_s=60.0))
    on_tables = run_planning(instance, tables, make_allocator(method, ''), config=PlanningConfig(time_limit_s=60.0))
    assert direct.success, direct.reason
    assert on_tables.success
    assert on_tables.steps == direct.steps
    assert on_tables.predicted_cost_s == pytest.approx(direct.predicted_cost_s, rel=1e-5)


def test_table_cost_model_builds_the_deployed_model_from_a_predictor(models):
    reference, _ = models
    model = table_cost_model(reference, instance_of(reference.geometry))
    assert isinstance(model, TableCostModel) and model.source is reference
    np.testing.assert_array_equal(model.tables.location_q[:, N], reference.geometry.home_q)
