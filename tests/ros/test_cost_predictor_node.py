"""The cost_predictor node over DDS: matrices from the shipped model, and a message for each bad state."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from harness import wait_for
from suite_helpers import node_command, scenario_state

pytestmark = pytest.mark.ros


@pytest.fixture
def predictor_client(ros_context, spin_node, ros_process):
    from rclpy.node import Node
    from dual_arm_msgs.srv import PredictCosts

    ros_process(node_command('dual_arm_scheduler.ros.cost_predictor', '-p', 'max_tasks:=12'),
                name='cost_predictor')
    node = spin_node(Node('predictor_test_client', context=ros_context))
    client = node.create_client(PredictCosts, 'cost_predictor/predict_costs')
    assert client.wait_for_service(timeout_sec=60.0), 'cost_predictor never came up'

    def call(state):
        future = client.call_async(PredictCosts.Request(state=state))
        assert wait_for(future.done, 30.0), 'no answer from cost_predictor'
        return future.result()
    return call


def test_matrix_from_the_shipped_model(predictor_client):
    from dual_arm_scheduler.learning.predictor.inference import CostPredictor, PredictedCostModel
    from dual_arm_scheduler.paths import shipped_model
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.motion import MotionOracle

    state, scenario = scenario_state(8, seed=5)
    state.tasks[2].status = state.tasks[2].DONE
    response = predictor_client(state)
    assert response.success, response.message
    matrix = response.matrix
    n1 = 9
    assert matrix.size == n1 and list(matrix.task_ids) == [t.id for t in scenario.tasks] + [-1]
    transit = np.asarray(matrix.transit).reshape(n1, n1)
    feasible = np.asarray(matrix.feasible).reshape(n1, n1)
    assert not feasible[2, :].any() and not feasible[:, 2].any(), 'a DONE task must be masked'
    assert not feasible[n1 - 1, n1 - 1] and not any(feasible[k, k] for k in range(n1 - 1))
    assert feasible.sum() > 10 and math.isfinite(matrix.return_home) and matrix.return_home_feasible

    # The same numbers as the model in-process (the service only translates).
    cell = Cell()
    model = PredictedCostModel.from_oracle(CostPredictor.load(shipped_model('cost_predictor.pt')),
                                           MotionOracle(cell, scenario), scenario)
    done = np.zeros(8, bool)
    done[2] = True
    expected = model.matrices(np.concatenate([cell.home(0), cell.home(1)]), done)
    cell.close()
    # IK accepts any solution within 1 mm, so the service's (from a pose round trip through
    # quaternions) may differ from ours in the last digits: compare where it matters, to 0.2 %.
    np.testing.assert_array_equal(feasible, expected.feasible)
    np.testing.assert_allclose(transit[feasible], expected.transit_s[feasible], rtol=2e-3)
    transfer = np.asarray(matrix.transfer).reshape(n1, n1)
    np.testing.assert_allclose(transfer[feasible], expected.transfer_s[feasible], rtol=2e-3)


@pytest.mark.parametrize('corrupt, message', [
    (lambda s: setattr(s.tasks[0].pick_pose.position, 'x', float('nan')), 'pick.x is not a finite number: nan'),
    (lambda s: setattr(s.tasks[1].place_pose.position, 'y', 5.0), 'outside the table'),
    (lambda s: setattr(s.tasks[1], 'id', s.tasks[0].id), 'appears twice'),
    (lambda s: s.arms.pop(), 'expected 2 arms'),
    (lambda s: s.tasks.extend(copy.deepcopy(s.tasks[:1]) * 10), '14 tasks is more than the 12 allowed (max_tasks)'),
    (lambda s: s.tasks.clear(), 'no tasks'),
])
def test_each_bad_state_gets_its_message_and_the_node_keeps_serving(predictor_client, corrupt, message):
    state, _ = scenario_state(4, seed=2)
    bad = copy.deepcopy(state)
    corrupt(bad)
    response = predictor_client(bad)
    assert not response.success and message in response.message
    assert predictor_client(state).success, 'the node must keep serving after a bad request'
