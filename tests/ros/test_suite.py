"""The whole suite over real DDS, as a cell controller meets it: bringup starts simulator,
cost_predictor, executor, scheduler and recorder as separate processes; the test plans, rearranges,
cancels, sends bad goals, and reads the bag back with two independent readers.

One suite serves the whole module (starting it costs seconds); the tests run in file order.
"""
from __future__ import annotations

import os
import sys
import threading
import time

import numpy as np
import pytest
import yaml

from harness import start_child, stop_child, wait_for

pytestmark = pytest.mark.ros

N_TASKS, SEED, TIME_SCALE = 6, 4, 3.0
METHOD = 'greedy'
SUITE_TIMEOUT_S = 120.0
STOP_WITHIN_S = 3.0         # wall seconds from a cancel to arms at rest (braking / time_scale + margins)


def predictor_model() -> str:
    """The shipped model, unless DUAL_ARM_PREDICTOR_MODEL names another checkpoint."""
    from dual_arm_scheduler.paths import shipped_model
    return os.environ.get('DUAL_ARM_PREDICTOR_MODEL') or str(shipped_model('cost_predictor.pt'))


class Watcher:
    """The test's node: a cell controller plus subscriptions to what it checks."""

    def __init__(self, context):
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger
        from trajectory_msgs.msg import JointTrajectory
        from visualization_msgs.msg import MarkerArray

        from dual_arm_msgs.action import Rearrange
        from dual_arm_msgs.msg import Schedule, WorkspaceState
        from dual_arm_msgs.srv import PlanSchedule
        from dual_arm_scheduler.ros.action_client import RaceFreeActionClient

        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node = Node('suite_test_controller', context=context)
        self.joint_states: list = []
        self.states: list = []
        self.markers: list = []
        self.trajectories: list = []
        self.feedback: list = []
        self.schedules: list = []
        n = self.node
        n.create_subscription(JointState, 'joint_states', self._on_joint_state, qos_profile_sensor_data)
        n.create_subscription(WorkspaceState, 'workspace/state', self.states.append, latched)
        n.create_subscription(MarkerArray, 'workspace/markers', self.markers.append, latched)
        n.create_subscription(Schedule, 'scheduler/schedule', self.schedules.append, latched)
        n.create_subscription(JointTrajectory, 'arm_controller/joint_trajectory', self.trajectories.append,
                              QoSProfile(depth=50))
        self.rearrange = RaceFreeActionClient(n, Rearrange, 'dual_arm/rearrange')
        self.plan = n.create_client(PlanSchedule, 'dual_arm/plan')
        self.reset = n.create_client(Trigger, 'simulator/reset')
        self.executor = MultiThreadedExecutor(num_threads=3, context=context)
        self.executor.add_node(n)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_joint_state(self, msg) -> None:
        self.joint_states.append((time.monotonic(), np.asarray(msg.position), np.asarray(msg.velocity)))

    def call(self, future, timeout_s: float, what: str):
        assert wait_for(future.done, timeout_s), f'{what}: no answer within {timeout_s} s'
        return future.result()

    def send(self, method: str = METHOD, task_ids=()):
        from dual_arm_msgs.action import Rearrange
        goal = Rearrange.Goal(method=method, task_ids=list(task_ids))
        handle = self.call(self.rearrange.send_goal_async(goal, feedback_callback=self.feedback.append),
                           10.0, 'send rearrange goal')
        assert handle.accepted
        return handle

    def outcome(self, handle, timeout_s: float = 180.0):
        return self.call(handle.get_result_async(), timeout_s, 'rearrange result')

    def task(self, task_id: int):
        return next(t for t in self.states[-1].tasks if t.id == task_id)

    def box_xyz(self, task_id: int) -> np.ndarray:
        marker = next(m for m in self.markers[-1].markers if m.ns == 'boxes' and m.id == task_id)
        return np.array([marker.pose.position.x, marker.pose.position.y, marker.pose.position.z])

    def at_rest(self, tolerance_rad_s: float = 1e-2) -> bool:
        return bool(self.joint_states) and float(np.max(np.abs(self.joint_states[-1][2]))) < tolerance_rad_s

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()


@pytest.fixture(scope='module')
def suite(tmp_path_factory):
    """bringup of the whole suite (recording) and the test's controller node; stopped at the end."""
    import rclpy
    from rclpy.context import Context

    from dual_arm_scheduler.paths import package_data_dir

    out = tmp_path_factory.mktemp('suite')
    params = yaml.safe_load((package_data_dir('config') / 'suite.yaml').read_text())
    params['/**/simulator']['ros__parameters'].update(n_tasks=N_TASKS, seed=SEED, time_scale=TIME_SCALE)
    params['/**/cost_predictor']['ros__parameters']['model_path'] = predictor_model()
    # the scheduler discovers the predictor on its own schedule, which on a loaded machine can lag
    # the test node's view by seconds: the first plan waits for it (an absent server is test_faults')
    params['/**/scheduler']['ros__parameters'].update(method=METHOD, server_wait_s=SUITE_TIMEOUT_S / 4)
    params_file = out / 'params.yaml'
    params_file.write_text(yaml.safe_dump(params))

    context = Context()
    rclpy.init(context=context)
    watcher = Watcher(context)   # subscribed before anything is published: counts are complete
    bringup = start_child([sys.executable, '-m', 'dual_arm_scheduler.ros.bringup', '--ros-args',
                           '-p', f'params_file:={params_file}', '-p', 'record:=true',
                           '-p', f'output_dir:={out}'], out / 'bringup.log')
    try:
        assert watcher.rearrange.wait_for_server(timeout_sec=SUITE_TIMEOUT_S), 'the suite never came up'
        # the scheduler is up in a second; the cost predictor it plans with takes longer to load
        assert wait_for(lambda: ('/cost_predictor/predict_cost_tables', ['dual_arm_msgs/srv/PredictCostTables'])
                        in watcher.node.get_service_names_and_types(), SUITE_TIMEOUT_S), 'no cost predictor'
        assert wait_for(lambda: watcher.states and watcher.joint_states, 30.0)
        yield dict(watcher=watcher, bringup=bringup, out=out)
    finally:
        stop_child(bringup)
        watcher.close()
        rclpy.try_shutdown(context=context)


def _task_ids(watcher) -> list[int]:
    return [t.id for t in watcher.states[-1].tasks]


def test_plan_returns_a_valid_schedule_without_moving_the_arms(suite):
    from dual_arm_msgs.srv import PlanSchedule

    watcher = suite['watcher']
    q0 = watcher.joint_states[-1][1].copy()
    n_trajectories = len(watcher.trajectories)
    response = watcher.call(watcher.plan.call_async(PlanSchedule.Request(method=METHOD)), 60.0, 'plan')
    assert response.success, response.message
    schedule = response.schedule
    taken = [t for s in schedule.steps for t in (s.left_task, s.right_task) if t >= 0]
    assert sorted(taken) == sorted(_task_ids(watcher)), 'every task exactly once'
    suite['first_step'] = (schedule.steps[0].left_task, schedule.steps[0].right_task)
    assert schedule.method == METHOD and schedule.predicted_cost > 0 and schedule.planning_time > 0
    assert all(s.predicted_transit > 0 or s.predicted_transfer > 0 for s in schedule.steps)
    time.sleep(0.3)
    assert len(watcher.trajectories) == n_trajectories, 'planning must not move anything'
    np.testing.assert_allclose(watcher.joint_states[-1][1], q0, atol=1e-6)


def _all_methods() -> list[str]:
    from dual_arm_scheduler.methods import method_names
    return method_names()


@pytest.fixture(scope='module')
def in_process_plans():
    """Every method planned in this process on the suite's scenario with the same predictor and
    the same work budget (`methods/budget.py`: fixed amounts of search, so that a loaded machine
    gives the searching methods no less search in one process than in the other): what the node
    must reproduce. {method: (success, predicted cost)}."""
    from dual_arm_scheduler.core.planning import PlanningConfig, run_planning
    from dual_arm_scheduler.core.problem import RearrangementInstance
    from dual_arm_scheduler.learning.predictor.inference import CostPredictor, PredictedCostModel, table_cost_model
    from dual_arm_scheduler.methods import make_allocator
    from dual_arm_scheduler.methods.budget import WorkBudget
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.motion import MotionOracle
    from dual_arm_sim.scenario import sample_scenario

    cell = Cell()
    scenario = sample_scenario(cell, N_TASKS, SEED)
    oracle = MotionOracle(cell, scenario)
    instance = RearrangementInstance.from_scenario(scenario, cell, oracle)
    predictor = CostPredictor.load(predictor_model())
    plans = {}
    for method in _all_methods():
        model = table_cost_model(PredictedCostModel.from_oracle(predictor, oracle, scenario), instance)
        plan = run_planning(instance, model, make_allocator(method, '', WorkBudget()),
                            config=PlanningConfig(time_limit_s=60.0))
        plans[method] = (plan.success, plan.predicted_cost_s)
    cell.close()
    return plans


@pytest.fixture
def work_budget(suite):
    """The scheduler on the work budget (`planning_budget:=work`) during a test that compares its
    plans with in-process ones; back to wall-clock budgets after it."""
    _set_parameter(suite['watcher'], 'scheduler', 'planning_budget', 'work')
    yield
    _set_parameter(suite['watcher'], 'scheduler', 'planning_budget', 'time')


@pytest.mark.parametrize('method', _all_methods())
def test_every_method_plans_through_the_node_as_in_process(suite, work_budget, in_process_plans, method):
    """Each method of the registry through dual_arm/plan on the live state (n = 6) succeeds
    exactly when it succeeds in-process on the same scenario, with the same predicted cost (both
    on the same work budget: under load a wall-clock budget buys the two processes different
    amounts of search), and answers with a message; exact and mtsp enumerate location pairs no
    arm can rest at, which the node answers as infeasible without asking the predictor."""
    from dual_arm_msgs.srv import PlanSchedule

    watcher = suite['watcher']
    response = watcher.call(watcher.plan.call_async(PlanSchedule.Request(method=method)), 120.0, method)
    success, cost_s = in_process_plans[method]
    assert response.message, f'{method}: empty message'
    assert response.success == success, f'{method}: node {response.message!r}, in-process success {success}'
    if success:
        assert response.schedule.predicted_cost == pytest.approx(cost_s, rel=1e-6), method
        taken = [t for s in response.schedule.steps for t in (s.left_task, s.right_task) if t >= 0]
        assert sorted(taken) == sorted(_task_ids(watcher)), f'{method}: every task exactly once'
        assert response.schedule.method == method


@pytest.mark.parametrize('method, task_ids, message', [
    ('greedy', [999], 'unknown task ids [999]'),
    ('bogus', [], "unknown method 'bogus'"),
])
def test_bad_goals_get_their_message(suite, method, task_ids, message):
    from action_msgs.msg import GoalStatus

    watcher = suite['watcher']
    outcome = watcher.outcome(watcher.send(method, task_ids), 30.0)
    assert outcome.status == GoalStatus.STATUS_ABORTED and not outcome.result.success
    assert message in outcome.result.message


def inject_failure(watcher, left_id: int, right_id: int) -> None:
    """Tell the executor (fail_actions parameter) to fail this joint action once."""
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(watcher.node, 'executor')
    assert client.wait_for_services(timeout_sec=10.0)
    parameter = Parameter('fail_actions', Parameter.Type.STRING_ARRAY, [f'{left_id},{right_id}'])
    results = watcher.call(client.set_parameters([parameter]), 10.0, 'set fail_actions').results
    assert results[0].successful, results[0].reason


def test_whole_rearrangement_recovers_from_a_failure_by_step_back(suite):
    """The plan's first joint action (what the scheduler tries first) fails once in the executor."""
    from action_msgs.msg import GoalStatus

    watcher = suite['watcher']
    inject_failure(watcher, *suite['first_step'])
    handle = watcher.send()
    second = watcher.outcome(watcher.send(), 30.0)      # while the first one runs
    assert second.status == GoalStatus.STATUS_ABORTED
    assert 'another rearrangement is running' in second.result.message
    outcome = watcher.outcome(handle)
    result = outcome.result
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED and result.success, result.message
    assert result.step_backs >= 1, 'the injected failure must have been stepped back from'
    first = result.executed.steps[0]
    assert (first.left_task, first.right_task) != suite['first_step']
    taken = [t for s in result.executed.steps for t in (s.left_task, s.right_task) if t >= 0]
    assert sorted(taken) == sorted(_task_ids(watcher))
    assert result.total_cost > 0 and result.executed.planning_time > 0
    assert wait_for(lambda: all(t.status == t.DONE for t in watcher.states[-1].tasks), 5.0)
    for task in watcher.states[-1].tasks:
        place = task.place_pose.position

        def error_m() -> float:   # markers and state are two topics: the release's markers may come later
            return float(np.linalg.norm(watcher.box_xyz(task.id) - np.array([place.x, place.y, place.z])))
        assert wait_for(lambda: error_m() < 0.01, 5.0), f'task {task.id} box {error_m() * 1e3:.1f} mm from its place pose'
    assert watcher.feedback and watcher.feedback[-1].feedback.tasks_done == N_TASKS


def test_done_tasks_are_rejected_with_a_message(suite):
    watcher = suite['watcher']
    done_id = _task_ids(watcher)[0]
    outcome = watcher.outcome(watcher.send(METHOD, [done_id]), 30.0)
    assert not outcome.result.success and f'task ids [{done_id}] are already DONE' in outcome.result.message
    outcome = watcher.outcome(watcher.send(METHOD, []), 30.0)
    assert not outcome.result.success and 'nothing to do' in outcome.result.message


def test_cancel_stops_the_arms(suite):
    from action_msgs.msg import GoalStatus

    watcher = suite['watcher']
    reset = watcher.call(watcher.reset.call_async(__import__('std_srvs.srv', fromlist=['Trigger']).Trigger.Request()),
                         10.0, 'simulator/reset')
    assert reset.success, reset.message
    assert wait_for(lambda: all(t.status == t.PENDING for t in watcher.states[-1].tasks), 5.0)
    before = len(watcher.trajectories)
    handle = watcher.send()
    assert wait_for(lambda: len(watcher.trajectories) > before and not watcher.at_rest(), 60.0), \
        'the arms never started moving'
    t_cancel = time.monotonic()
    watcher.call(handle.cancel_goal_async(), 10.0, 'cancel')
    outcome = watcher.outcome(handle, 60.0)
    assert outcome.status == GoalStatus.STATUS_CANCELED and outcome.result.message == 'canceled'
    assert wait_for(watcher.at_rest, STOP_WITHIN_S), f'arms still moving {STOP_WITHIN_S} s after the cancel'
    stopped_s = time.monotonic() - t_cancel
    assert stopped_s < STOP_WITHIN_S + 1.0


def _set_parameter(watcher, node: str, name: str, value) -> None:
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(watcher.node, node)
    assert client.wait_for_services(timeout_sec=10.0)
    results = watcher.call(client.set_parameters([Parameter(name, value=value)]), 10.0,
                           f'set {node} {name}').results
    assert results[0].successful, results[0].reason


def _set_time_scale(watcher, time_scale: float) -> None:
    """The simulator's time_scale, at run time (the executor measures the rate its clock runs at)."""
    _set_parameter(watcher, 'simulator', 'time_scale', time_scale)


def _reset(watcher) -> None:
    from std_srvs.srv import Trigger

    assert wait_for(watcher.at_rest, 10.0)
    reset = watcher.call(watcher.reset.call_async(Trigger.Request()), 10.0, 'simulator/reset')
    assert reset.success, reset.message
    assert wait_for(lambda: all(t.status == t.PENDING for t in watcher.states[-1].tasks), 5.0)


def test_after_a_cancel_mid_transfer_the_next_goal_places_the_held_box_and_succeeds(suite):
    """A cancel while boxes are in the grippers leaves them held (ACTIVE); the next rearrangement
    (exact, which once aborted with an empty message through the node) places them as its first
    joint action and finishes every task."""
    from action_msgs.msg import GoalStatus

    watcher = suite['watcher']
    _reset(watcher)
    _set_time_scale(watcher, 0.5)          # a transfer of ~2 s wall: the cancel lands inside it
    try:
        handle = watcher.send()
        def holding() -> bool:
            return any(arm.holding >= 0 for arm in watcher.states[-1].arms)
        assert wait_for(holding, 120.0), 'no box was ever grasped'
        watcher.call(handle.cancel_goal_async(), 10.0, 'cancel')
        outcome = watcher.outcome(handle, 60.0)
        assert outcome.status == GoalStatus.STATUS_CANCELED, outcome.result.message
        assert wait_for(watcher.at_rest, 10.0)
        held = [arm.holding for arm in watcher.states[-1].arms]
        assert any(h >= 0 for h in held), f'the cancel landed after the release: {held}'
        from dual_arm_msgs.srv import PlanSchedule
        refused = watcher.call(watcher.plan.call_async(PlanSchedule.Request(method=METHOD)), 30.0, 'plan')
        assert not refused.success and 'holds task id' in refused.message, refused.message
        outcome = watcher.outcome(watcher.send('exact'), 240.0)   # exact aborted empty-handed once
    finally:
        _set_time_scale(watcher, TIME_SCALE)
    result = outcome.result
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED and result.success, result.message
    assert result.step_backs <= 2 and result.message       # the stuck cell spent 21 on refused goals
    first = result.executed.steps[0]
    assert [first.left_task, first.right_task] == held, 'placing the held boxes comes first'
    assert wait_for(lambda: all(t.status == t.DONE for t in watcher.states[-1].tasks), 5.0)
    assert all(arm.holding == -1 for arm in watcher.states[-1].arms)


def test_an_executor_timeout_is_reported_truthfully_and_the_next_goal_succeeds(suite):
    """executor_timeout_s runs out while a joint action moves: the scheduler cancels it and ends
    the goal with a message saying the cell moved (not a step-back); the next goal starts from the
    real state (placing a box left held, if any) and finishes every task."""
    from action_msgs.msg import GoalStatus

    watcher = suite['watcher']
    _reset(watcher)
    _set_time_scale(watcher, 0.5)
    # on the cell's clock: 1.2 cell s = 2.4 s wall at time_scale 0.5, inside the first motion, past planning
    _set_parameter(watcher, 'scheduler', 'executor_timeout_s', 1.2)
    try:
        outcome = watcher.outcome(watcher.send(), 120.0)
    finally:
        _set_parameter(watcher, 'scheduler', 'executor_timeout_s', 120.0)
        _set_time_scale(watcher, TIME_SCALE)
    result = outcome.result
    assert outcome.status == GoalStatus.STATUS_ABORTED and not result.success
    assert "did not finish within 1.2 s on the cell's clock" in result.message, result.message
    assert 'the cell moved' in result.message, result.message
    assert result.step_backs == 0
    assert wait_for(watcher.at_rest, 10.0)
    outcome = watcher.outcome(watcher.send(), 240.0)
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED, outcome.result.message
    assert wait_for(lambda: all(t.status == t.DONE for t in watcher.states[-1].tasks), 5.0)


def test_the_bag_reads_back_with_the_published_counts(suite):
    """Stop the suite (the recorder closes the bag), then read it with rosbags and with mcap."""
    from ament_index_python.packages import get_package_share_directory
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.rosbag2 import Reader

    from dual_arm_scheduler.tools.bag import make_typestore

    watcher, out = suite['watcher'], suite['out']
    stop_child(suite['bringup'])
    assert suite['bringup'].returncode == 0, 'bringup must stop cleanly on SIGINT'
    bag = out / 'bag'
    assert (bag / 'metadata.yaml').is_file(), 'the recorder did not close the bag'
    typestore = make_typestore([(get_package_share_directory('dual_arm_msgs'), 'dual_arm_msgs')])
    counts: dict[str, int] = {}
    with Reader(bag) as reader:
        for connection, _, raw in reader.messages():
            typestore.deserialize_cdr(raw, connection.msgtype)
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
    # what the watcher received, counted once the suite is gone: beside CPU hogs the watcher's
    # callbacks ran behind the recorder's by a message, so a count taken before the stop was short
    def received() -> tuple[int, int]:
        return len(watcher.trajectories), len(watcher.feedback)
    recorded = (counts['/arm_controller/joint_trajectory'], counts['/dual_arm/rearrange/_action/feedback'])
    assert wait_for(lambda: received() == recorded, 10.0), f'recorded {recorded}, received {received()}'
    assert counts['/joint_states'] > 100 and counts['/workspace/state'] >= 2
    assert counts.get('/scheduler/schedule', 0) >= 1
    # mcap's own reader: every record counted; the ROS 2 decoder (whose vendored parser rejects the
    # '_FeedbackMessage' style names rosidl derives for actions) decodes every plain-message topic.
    (mcap_file,) = bag.glob('*.mcap')
    mcap_counts: dict[str, int] = {}
    with open(mcap_file, 'rb') as stream:
        for _, channel, _ in make_reader(stream).iter_messages():
            mcap_counts[channel.topic] = mcap_counts.get(channel.topic, 0) + 1
    assert mcap_counts == counts
    plain = [topic for topic in counts if '/_action/' not in topic]
    decoded_counts: dict[str, int] = {}
    recorded_methods: list[str] = []
    with open(mcap_file, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages(topics=plain):
            decoded_counts[channel.topic] = decoded_counts.get(channel.topic, 0) + 1
            if channel.topic == '/scheduler/schedule':
                recorded_methods.append(decoded.method)
    assert decoded_counts == {topic: counts[topic] for topic in plain}
    # the methods of the schedules published during the run (the cancel test plans with exact)
    assert recorded_methods and set(recorded_methods) == {s.method for s in watcher.schedules}
