"""The deployed planning path over DDS: the scheduler plans on the cost_predictor's tables.

Both nodes run as their own processes, as bringup starts them. The plan `dual_arm/plan` returns
must be the plan the same method makes in-process on the same scenario (the benchmark's path:
`inference.table_cost_model` + `run_planning`), step for step and to the last bit of its predicted
cost, for the deterministic methods; the scheduler process must never load PyBullet; bad table
requests get a message; the scheduler's run-time parameters take effect or are refused.
"""
from __future__ import annotations

import copy
import sys

import pytest

from harness import answer_resending, start_child, stop_child, wait_for
from suite_helpers import node_command, scenario_state

pytestmark = pytest.mark.ros

N_TASKS, SEED = 7, 5
# The scheduler as `python -m dual_arm_scheduler.ros.scheduler` runs it, saying at exit whether
# anything it imported or did loaded PyBullet.
SCHEDULER = ("import atexit, sys\n"
             "atexit.register(lambda: print('pybullet loaded:', 'pybullet' in sys.modules, flush=True))\n"
             "from dual_arm_scheduler.ros.scheduler import main\n"
             "sys.exit(main(sys.argv))\n")


@pytest.fixture(scope='module')
def nodes(tmp_path_factory):
    import rclpy
    from rclpy.context import Context
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.node import Node
    import threading

    from dual_arm_msgs.srv import PlanSchedule, PredictCostTables

    out = tmp_path_factory.mktemp('tables')
    predictor = start_child(node_command('dual_arm_scheduler.ros.cost_predictor'), out / 'cost_predictor.log')
    scheduler = start_child([sys.executable, '-c', SCHEDULER, '--ros-args', '-p', 'server_wait_s:=30.0'],
                            out / 'scheduler.log')
    context = Context()
    rclpy.init(context=context)
    node = Node('tables_test', context=context)
    executor = MultiThreadedExecutor(num_threads=2, context=context)
    executor.add_node(node)
    thread = threading.Thread(target=executor.spin, daemon=True)
    thread.start()
    plan = node.create_client(PlanSchedule, 'dual_arm/plan')
    tables = node.create_client(PredictCostTables, 'cost_predictor/predict_cost_tables')
    try:
        assert tables.wait_for_service(timeout_sec=60.0), 'cost_predictor never came up'
        assert plan.wait_for_service(timeout_sec=60.0), 'scheduler never came up'
        yield dict(node=node, plan=plan, tables=tables, scheduler=scheduler, predictor=predictor)
    finally:
        executor.shutdown(timeout_sec=2.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        stop_child(scheduler)
        stop_child(predictor)


def _call(client, request, timeout_s: float = 60.0):
    future = client.call_async(request)
    assert wait_for(future.done, timeout_s), 'no answer'
    return future.result()


def _parameter_setter(node, target: str):
    """set(name, value) -> SetParametersResult of one parameter of node `target`, over DDS."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    params = AsyncParameterClient(node, target)
    assert params.wait_for_services(timeout_sec=30.0)

    def set_param(name, value):
        answer = answer_resending(lambda: params.set_parameters([Parameter(name, value=value)]), 30.0)
        assert answer is not None, f'no answer setting {name}'
        return answer.results[0]
    return set_param


def _scenario(n_tasks: int, seed: int):
    from dual_arm_scheduler.learning.predictor.inference import CostPredictor, PredictedCostModel
    from dual_arm_scheduler.core.problem import RearrangementInstance
    from dual_arm_scheduler.paths import shipped_model
    from dual_arm_scheduler.ros.conversions import snapshot_from_workspace_state
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.motion import MotionOracle

    state, _ = scenario_state(n_tasks, seed)
    cell = Cell()
    scenario = snapshot_from_workspace_state(state).scenario(cell.config.config_hash())
    oracle = MotionOracle(cell, scenario)
    predictor = CostPredictor.load(shipped_model('cost_predictor.pt'), threads=1)  # as the node loads it
    model = PredictedCostModel.from_oracle(predictor, oracle, scenario)
    instance = RearrangementInstance.from_scenario(scenario, cell, oracle)
    return dict(state=state, model=model, instance=instance), cell


@pytest.fixture(scope='module')
def scenario():
    """The WorkspaceState the nodes get, and the in-process model built from that same message."""
    made, cell = _scenario(N_TASKS, SEED)
    yield made
    cell.close()


@pytest.fixture(scope='module')
def larger_scenario():
    """n = 20: large enough that the searches' wall-clock budgets end them before a work budget
    would (so a plan made on one is not the plan made on the other)."""
    made, cell = _scenario(20, SEED)
    yield made
    cell.close()


@pytest.mark.parametrize('method', ['matching', 'greedy', 'exact'])
def test_node_plan_equals_the_in_process_plan(nodes, scenario, method):
    from dual_arm_msgs.srv import PlanSchedule
    from dual_arm_scheduler.core.planning import PlanningConfig, run_planning
    from dual_arm_scheduler.learning.predictor.inference import table_cost_model
    from dual_arm_scheduler.methods import make_allocator

    instance = scenario['instance']
    local = run_planning(instance, table_cost_model(scenario['model'], instance), make_allocator(method, ''),
                         config=PlanningConfig(time_limit_s=60.0))
    assert local.success, local.reason
    response = _call(nodes['plan'], PlanSchedule.Request(state=scenario['state'], method=method))
    assert response.success, response.message
    ids = instance.task_ids
    expected = [(ids[l] if l >= 0 else -1, ids[r] if r >= 0 else -1) for l, r in local.steps]
    assert [(s.left_task, s.right_task) for s in response.schedule.steps] == expected
    assert response.schedule.predicted_cost == local.predicted_cost_s
    assert response.schedule.method == method


def test_tables_survive_the_message_round_trip(scenario):
    """fill_scenario / scenario_tables_from: every table and the instance, bit for bit."""
    import numpy as np

    from dual_arm_msgs.srv import PredictCostTables
    from dual_arm_scheduler.ros.cost_tables import fill_scenario, scenario_tables_from

    sent = scenario['model'].scenario_tables(scenario['instance'])
    response = PredictCostTables.Response()
    fill_scenario(response, sent)
    got = scenario_tables_from(response)
    for name in ('reachable', 'location_q', 'transfer_s', 'transfer_ok', 'idle_transfer_s', 'idle_transfer_ok',
                 'home_s', 'home_ok'):
        np.testing.assert_array_equal(getattr(got, name), getattr(sent, name), err_msg=name)
    for name in ('pick', 'place', 'size_m', 'reachable', 'ee_pos', 'ee_euler', 'static_mask'):
        np.testing.assert_array_equal(getattr(got.instance, name), getattr(sent.instance, name), err_msg=name)
    assert got.instance.task_ids == sent.instance.task_ids
    assert got.instance.safety_distance_m == sent.instance.safety_distance_m
    response.transfer = response.transfer[:-1]
    with pytest.raises(ValueError, match='transfer has'):
        scenario_tables_from(response)


def test_bad_table_requests_get_a_message_and_the_predictor_keeps_serving(nodes, scenario):
    from dual_arm_msgs.srv import PredictCostTables

    state = scenario['state']
    bad = _call(nodes['tables'], PredictCostTables.Request(state=state, pair_left=[N_TASKS], pair_right=[-1]))
    assert not bad.success and 'out of range' in bad.message
    bad = _call(nodes['tables'], PredictCostTables.Request(state=state, cell_left_loc=[-1], cell_right_loc=[-1],
                                                           cell_left=[0], cell_right=[]))
    assert not bad.success and 'unequal lengths' in bad.message
    good = _call(nodes['tables'], PredictCostTables.Request(state=state, include_scenario=True,
                                                            pair_left=[-1], pair_right=[-1]))
    assert good.success, good.message
    n1 = N_TASKS + 1
    assert good.n == N_TASKS and len(good.transit) == n1 * n1 and len(good.return_home) == n1 * n1
    assert list(good.task_ids) == [t.id for t in state.tasks]


@pytest.mark.parametrize('method', ['matching+ls', 'rl', 'portfolio+ls'])
def test_on_a_work_budget_the_searching_methods_plan_through_the_node_as_in_process(nodes, larger_scenario, method):
    """planning_budget:=work: the searches stop on fixed amounts of search, not on the clock, so the
    node's plan is the in-process plan step for step (on wall-clock budgets it can differ)."""
    scenario = larger_scenario
    from dual_arm_msgs.srv import PlanSchedule
    from dual_arm_scheduler.core.planning import PlanningConfig, run_planning
    from dual_arm_scheduler.learning.predictor.inference import table_cost_model
    from dual_arm_scheduler.methods import WorkBudget, make_allocator

    instance = scenario['instance']
    local = run_planning(instance, table_cost_model(scenario['model'], instance),
                         make_allocator(method, '', WorkBudget()), config=PlanningConfig(time_limit_s=60.0))
    assert local.success, local.reason
    set_param = _parameter_setter(nodes['node'], 'scheduler')
    assert set_param('planning_budget', 'work').successful
    try:
        response = _call(nodes['plan'], PlanSchedule.Request(state=scenario['state'], method=method), 120.0)
    finally:
        assert set_param('planning_budget', 'time').successful
    assert response.success, response.message
    ids = instance.task_ids
    expected = [(ids[l] if l >= 0 else -1, ids[r] if r >= 0 else -1) for l, r in local.steps]
    assert [(s.left_task, s.right_task) for s in response.schedule.steps] == expected
    assert response.schedule.predicted_cost == local.predicted_cost_s


def test_scheduler_parameters_take_effect_or_are_refused(nodes, scenario):
    from dual_arm_msgs.srv import PlanSchedule

    set_param = _parameter_setter(nodes['node'], 'scheduler')

    refused = set_param('planning_time_limit_s', 0.0)
    assert not refused.successful and 'must be in (0, inf)' in refused.reason
    assert not set_param('method', 'no-such-method').successful
    assert not set_param('planning_budget', 'cycles').successful
    assert set_param('planning_time_limit_s', 1e-9).successful
    try:
        response = _call(nodes['plan'], PlanSchedule.Request(state=scenario['state'], method='greedy'))
        assert not response.success and 'time limit' in response.message
    finally:
        assert set_param('planning_time_limit_s', 60.0).successful
    assert set_param('method', 'matching').successful
    response = _call(nodes['plan'], PlanSchedule.Request(state=scenario['state']))
    assert response.success and response.schedule.method == 'matching'


def test_predictor_parameters_take_effect_or_are_refused(nodes, scenario):
    from dual_arm_msgs.srv import PredictCostTables

    set_param = _parameter_setter(nodes['node'], 'cost_predictor')

    assert not set_param('precision', 'float32').successful, 'read-only: fixed when the model loads'
    assert not set_param('max_tasks', 0).successful
    assert set_param('max_tasks', N_TASKS - 1).successful
    try:
        refused = _call(nodes['tables'], PredictCostTables.Request(state=scenario['state'], include_scenario=True))
        assert not refused.success and 'allowed (max_tasks)' in refused.message
    finally:
        assert set_param('max_tasks', 40).successful
    assert _call(nodes['tables'], PredictCostTables.Request(state=scenario['state'], include_scenario=True)).success


def _count_samples(node, node_name: str, key: str):
    """(samples, subscription): each /diagnostics value of counter `key` of the node `node_name`."""
    from diagnostic_msgs.msg import DiagnosticArray

    samples: list[int] = []

    def on_diagnostics(msg) -> None:
        for status in msg.status:
            if status.name.endswith(node_name):
                samples.append(int({kv.key: kv.value for kv in status.values}.get(key, 0)))
    return samples, node.create_subscription(DiagnosticArray, '/diagnostics', on_diagnostics, 10)


def _settled_total(node, samples: list) -> int:
    """A node's counter from /diagnostics (the samples the test collects) once two messages in a
    row agree (the count is taken before each answer goes out, and nothing else asks meanwhile)."""
    def settled() -> bool:
        return len(samples) >= 2 and samples[-1] == samples[-2]
    count = len(samples)
    assert wait_for(lambda: len(samples) >= count + 2 and settled(), 30.0), f'diagnostics: {samples[-5:]}'
    return samples[-1]


def test_a_later_plan_on_the_same_scenario_reuses_the_fetched_tables(nodes, scenario):
    """The scheduler keeps the model of a scenario, named by the predictor's key: a second plan
    asks only for the key, and plans the same."""
    from dual_arm_msgs.srv import PlanSchedule

    samples, subscription = _count_samples(nodes['node'], 'cost_predictor', 'table_requests_total')
    try:
        request = PlanSchedule.Request(state=scenario['state'], method='greedy')
        first = _call(nodes['plan'], request)
        assert first.success, first.message
        before = _settled_total(nodes['node'], samples)
        second = _call(nodes['plan'], request)
        assert second.success, second.message
        assert _settled_total(nodes['node'], samples) == before + 1, 'more than the key was asked for'
        assert [(s.left_task, s.right_task) for s in second.schedule.steps] == \
            [(s.left_task, s.right_task) for s in first.schedule.steps]
        assert second.schedule.predicted_cost == first.schedule.predicted_cost
    finally:
        nodes['node'].destroy_subscription(subscription)


def test_a_plan_on_kept_tables_is_answered_only_for_a_state_the_predictor_accepts(nodes, scenario):
    """On a kept scenario the scheduler plans while the predictor validates the state: a state it
    refuses (same tasks, so the kept model is the guess) still gets the validator's one line, and
    a valid one the same plan as before, counted as planned before its confirmation."""
    import numpy as np
    from dual_arm_msgs.srv import PlanSchedule

    samples, subscription = _count_samples(nodes['node'], 'scheduler', 'plans_before_confirmation_total')
    try:
        first = _call(nodes['plan'], PlanSchedule.Request(state=scenario['state'], method='matching'))
        assert first.success, first.message
        before = _settled_total(nodes['node'], samples)
        beyond, holding = copy.deepcopy(scenario['state']), copy.deepcopy(scenario['state'])
        positions = np.asarray(beyond.arms[0].positions).copy()
        positions[1] = 12.0
        beyond.arms[0].positions = positions
        holding.arms[0].holding = int(holding.tasks[2].id)
        for state, expected in ((beyond, 'rad is beyond its limits'),
                                (holding, 'which is PENDING (a held task is ACTIVE)')):
            reply = _call(nodes['plan'], PlanSchedule.Request(state=state, method='matching'))
            assert not reply.success and expected in reply.message, reply.message
        again = _call(nodes['plan'], PlanSchedule.Request(state=scenario['state'], method='matching'))
        assert again.success, again.message
        assert [(s.left_task, s.right_task) for s in again.schedule.steps] == \
            [(s.left_task, s.right_task) for s in first.schedule.steps]
        assert _settled_total(nodes['node'], samples) == before + 1
    finally:
        nodes['node'].destroy_subscription(subscription)


def test_a_forgotten_scenario_key_is_answered_with_the_state_again(scenario):
    """A predictor that does not know the key (it restarted) gets the state, and a new key."""
    from dual_arm_msgs.srv import PredictCostTables
    from dual_arm_scheduler.ros.cost_tables import UNKNOWN_SCENARIO_KEY, ServiceTransitSource

    sent = []
    known = {'key': 'first'}

    def call(request):
        sent.append(request)
        if request.scenario_key and request.scenario_key != known['key']:
            return PredictCostTables.Response(success=False, message=f'{UNKNOWN_SCENARIO_KEY} {request.scenario_key!r}')
        return PredictCostTables.Response(success=True, scenario_key=known['key'], n=N_TASKS)
    source = ServiceTransitSource(call, scenario['state'], N_TASKS)
    assert source.key() == 'first' and sent[-1].state.tasks and not sent[-1].scenario_key
    assert source.key() == 'first' and sent[-1].scenario_key == 'first' and not sent[-1].state.tasks
    known['key'] = 'second'                         # the predictor restarted
    assert source.key() == 'second'
    assert [bool(r.scenario_key) for r in sent[-2:]] == [True, False]
    other = PredictCostTables.Response(success=False, message='n = 3 is out of range')
    source = ServiceTransitSource(lambda request: other, scenario['state'], N_TASKS)
    with pytest.raises(ValueError, match='out of range'):
        source.key()


def test_the_predictor_prepares_a_scenario_it_sees_on_workspace_state(nodes):
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from dual_arm_msgs.msg import WorkspaceState

    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    prefetched, subscription = _count_samples(nodes['node'], 'scheduler', 'tables_prefetched_total')
    publisher = nodes['node'].create_publisher(WorkspaceState, 'workspace/state', latched)
    try:
        before = _settled_total(nodes['node'], prefetched)
        state, _ = scenario_state(4, 11)
        publisher.publish(state)
        log = nodes['predictor'].log_path
        assert wait_for(lambda: 'prepared the scenario of 4 tasks' in log.read_text(errors='replace'), 60.0), \
            log.read_text(errors='replace')[-2000:]
        # the scheduler fetches its tables too: waited for, so that no later test counts its requests
        assert wait_for(lambda: prefetched and prefetched[-1] == before + 1, 60.0), prefetched[-5:]
    finally:
        nodes['node'].destroy_publisher(publisher)
        nodes['node'].destroy_subscription(subscription)


def test_the_scheduler_fetches_a_new_scenarios_tables_when_it_appears_on_workspace_state(nodes):
    """A scenario seen on workspace/state has its tables fetched before anyone plans: the first
    plan on it finds them kept, and plans while the predictor validates its state."""
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from dual_arm_msgs.msg import WorkspaceState
    from dual_arm_msgs.srv import PlanSchedule

    prefetched, prefetch_sub = _count_samples(nodes['node'], 'scheduler', 'tables_prefetched_total')
    early, early_sub = _count_samples(nodes['node'], 'scheduler', 'plans_before_confirmation_total')
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    publisher = nodes['node'].create_publisher(WorkspaceState, 'workspace/state', latched)
    try:
        before, early_before = _settled_total(nodes['node'], prefetched), _settled_total(nodes['node'], early)
        state, _ = scenario_state(5, 13)
        publisher.publish(state)
        assert wait_for(lambda: prefetched and prefetched[-1] == before + 1, 60.0), prefetched[-5:]
        reply = _call(nodes['plan'], PlanSchedule.Request(state=state, method='matching'))
        assert reply.success, reply.message
        assert _settled_total(nodes['node'], early) == early_before + 1, 'the first plan found no kept tables'
    finally:
        nodes['node'].destroy_publisher(publisher)
        for subscription in (prefetch_sub, early_sub):
            nodes['node'].destroy_subscription(subscription)


def test_the_scheduler_process_never_loads_pybullet(nodes):
    """Last in this module: it stops the scheduler to read what it printed at exit."""
    scheduler = nodes['scheduler']
    stop_child(scheduler)
    log = scheduler.log_path.read_text(errors='replace')
    assert 'pybullet loaded: False' in log, log[-2000:]
