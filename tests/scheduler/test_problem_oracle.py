"""The core on the real cell: instances from scenarios, the oracle as a cost model and as executor."""
from __future__ import annotations

import numpy as np
import pytest

from dual_arm_scheduler.methods import make_method, plan
from dual_arm_scheduler.core.costs import CostModel, EuclideanCostModel, OracleCostModel
from dual_arm_scheduler.core.planning import OracleExecutor, StepOutcome, run_planning
from dual_arm_scheduler.core.problem import BatchedRearrangementEnv, RearrangementInstance, cost_matrix, node_features
from dual_arm_scheduler.core.state import initial_state, task_to_cell
from dual_arm_sim.rules import safety_mask


@pytest.fixture(scope="module")
def cell():
    from dual_arm_sim.cell import Cell

    c = Cell()
    yield c
    c.close()


@pytest.fixture(scope="module")
def world(cell):
    from dual_arm_sim.motion import MotionOracle, OracleConfig
    from dual_arm_sim.scenario import sample_scenario

    scenario = sample_scenario(cell, 4, seed=5)
    oracle = MotionOracle(cell, scenario, OracleConfig(build_trajectories=False, planning_time_s=0.1))
    instance = RearrangementInstance.from_scenario(scenario, cell, oracle)
    return scenario, oracle, instance


def test_instance_from_scenario(world, cell):
    scenario, oracle, inst = world
    assert inst.n == 4 and inst.task_ids == tuple(t.id for t in scenario.tasks)
    for a in (0, 1):
        for k in range(4):
            assert inst.reachable[a, k] == oracle.reachable(a, k)
    assert inst.reachable.any(axis=0).all()
    pos, _ = cell.fk(0, cell.home(0))
    np.testing.assert_allclose(inst.ee_pos[0, 4], pos)
    for k in range(4):
        if inst.reachable[1, k]:
            # resting after a place: the fingertip is above that box's place pose
            np.testing.assert_allclose(inst.ee_pos[1, k, :2], inst.place[k, :2], atol=5e-3)
    for a, b in [(0, 1), (2, 3), (1, 3)]:
        assert safety_mask(inst.pick[:, :2], inst.place[:, :2], inst.safety_distance_m)[a, b] == oracle.safety_ok(a, b)
    task, depot = node_features(inst, (-1, -1))
    assert np.isfinite(task).all() and np.isfinite(depot).all()


def test_oracle_cost_model_matches_joint_action_plans(world):
    _, oracle, inst = world
    model = OracleCostModel(oracle)
    assert isinstance(model, CostModel)
    t_s, t_ok = model.transit(-1, -1)
    f_s, f_ok = model.transfer(-1, -1)
    n = inst.n
    legal = inst.static_mask & t_ok & f_ok
    assert legal.any()
    q_home = np.concatenate([oracle.location_q(0, -1), oracle.location_q(1, -1)])
    checked = 0
    for i, j in np.argwhere(legal):
        p = oracle.plan_joint_action(q_home, -1 if i == n else int(i), -1 if j == n else int(j))
        if not p.feasible or p.transit.used_planner or p.transfer.used_planner:
            continue  # OMPL is randomized: only straight motions are reproducible
        assert t_s[i, j] + f_s[i, j] == pytest.approx(p.cost_s, rel=1e-6)
        checked += 1
    assert checked >= 1
    calls = model.planner_calls
    model.transit(-1, -1)
    assert model.planner_calls == calls  # cached
    b = model.step_costs_batch(np.array([-1]), np.array([-1]))
    np.testing.assert_allclose(b[0][0][legal], t_s[legal])
    home_s, ok = model.return_home(-1, -1)
    assert ok and home_s == pytest.approx(0.0, abs=1e-9)


def test_euclidean_from_oracle_is_a_lower_bound_of_straight_motions(world, cell):
    _, oracle, inst = world
    eu = EuclideanCostModel.from_oracle(oracle, cell)
    np.testing.assert_array_equal(eu.reachable, inst.reachable)
    orc = OracleCostModel(oracle)
    e_s, _ = eu.transit(-1, -1)
    o_s, o_ok = orc.transit(-1, -1)
    legal = inst.static_mask & o_ok
    # the per-joint bang-bang time at the limits cannot beat a time-optimal planner's motion
    assert np.all(e_s[legal] <= o_s[legal] + 1e-6)


def test_oracle_failure_injection_recovered_by_step_back(world, cell):
    _, oracle, inst = world

    class FailingOracle(OracleExecutor):
        """The real oracle, except that every action out of the first state reached after the
        start fails (a dead end the planner must back out of)."""

        def __init__(self, instance, oracle):
            super().__init__(instance, oracle)
            self.trap, self.injected = None, 0

        def execute(self, state, action):
            if self.trap is None and state.done.any():
                self.trap = state.key()
            if state.key() == self.trap:
                self.injected += 1
                return StepOutcome(False, float("nan"), "no_path")
            return super().execute(state, action)

    eu = EuclideanCostModel.from_oracle(oracle, cell)
    ex = FailingOracle(inst, oracle)
    sched = run_planning(inst, eu, make_method("greedy"), ex)
    assert sched.success, sched.reason
    assert ex.injected >= 1 and sched.step_backs >= 1
    assert sched.cost_s > 0 and len(sched.executed) == len(sched.steps)
    assert all(s.detail is not None and s.detail.feasible for s in sched.executed)
    state = initial_state(inst)
    for left, right in sched.steps:
        state = state.update((task_to_cell(left, 4), task_to_cell(right, 4)))
        assert state.key() != ex.trap


def test_batched_env_on_oracle_costs(cell):
    from dual_arm_sim.motion import MotionOracle, OracleConfig
    from dual_arm_sim.scenario import sample_scenario

    # n = 2: the environment plans every cell of every location pair up front
    oracle = MotionOracle(cell, sample_scenario(cell, 2, seed=3), OracleConfig(build_trajectories=False, planning_time_s=0.1))
    inst = RearrangementInstance.from_scenario(oracle.scenario, cell, oracle)
    model = OracleCostModel(oracle)
    env = BatchedRearrangementEnv([inst], [model])
    es = env.reset()
    cm = cost_matrix(inst, model, initial_state(inst))
    np.testing.assert_array_equal(es.mask[0].numpy(), cm.mask)
    np.testing.assert_allclose(es.transit_s[0].numpy(), cm.transit_s, rtol=1e-5, atol=1e-5)
    sched = plan("exact", inst, model)
    assert sched.success


def test_predicted_model_plugs_into_dp_env_and_loop(world):
    """A (randomly initialized) learned cost model drives the DP, the batched env and the loop."""
    import torch

    from dual_arm_scheduler.methods import ExactValueTable, LocationCosts, sequence_cost
    from dual_arm_scheduler.learning.predictor.inference import CostPredictor, PredictedCostModel
    from dual_arm_scheduler.learning.predictor.model import CostPredictorNet, PredictorConfig

    _, oracle, inst = world
    torch.manual_seed(0)
    net = CostPredictorNet(PredictorConfig(n_joints=6, hidden=(32, 32)), np.full(12, 3.14), np.full(12, 6.0))
    model = PredictedCostModel.from_oracle(CostPredictor(net), oracle)
    table = ExactValueTable(inst, model)
    start = initial_state(inst)
    seq = table.plan_from(start)
    assert seq is not None and np.isfinite(table.cost_to_go(start))
    assert sequence_cost(LocationCosts(inst, model), seq, start) == pytest.approx(table.cost_to_go(start), rel=1e-6)
    env = BatchedRearrangementEnv([inst], [model])
    es = env.reset()
    cm = cost_matrix(inst, model, start)
    np.testing.assert_array_equal(es.mask[0].numpy(), cm.mask)
    sched = run_planning(inst, model, make_method("greedy"), OracleExecutor(inst, oracle))
    assert sched.success, sched.reason
    assert len(sched.executed) == len(sched.steps) and sched.cost_s > 0


def test_planning_on_oracle_costs_executes_the_same_motions(world):
    _, oracle, inst = world
    model = OracleCostModel(oracle)
    ex = OracleExecutor(inst, oracle, model)
    sched = run_planning(inst, model, make_method("greedy"), ex)
    assert sched.success, sched.reason
    # the executor re-used the model's motions: what was planned on is what was measured
    assert sched.cost_s == pytest.approx(sched.predicted_cost_s, rel=1e-9)
    with pytest.raises(ValueError, match="same MotionOracle"):
        from dual_arm_sim.motion import MotionOracle
        OracleExecutor(inst, oracle, OracleCostModel(MotionOracle(oracle.cell, oracle.scenario)))
