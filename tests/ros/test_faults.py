"""The fault matrix (issue 17): each process fault reproduced against real node processes.

Every test asserts what a cell controller sees (the goal's final state and message, a failed
response with one line), that the nodes keep serving where they should, that no process of the
suite outlives what stopped it, and a time bound. The four nodes run as separate processes
(not under bringup, which would stop the suite when one dies); bringup's own faults start a
small suite of their own.
"""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from harness import answers_parameter_requests, start_child, stop_child, stopped_at_s, wait_for
from suite_helpers import node_command, scenario_state

pytestmark = pytest.mark.ros

N_TASKS, SEED, TIME_SCALE = 4, 4, 2.0
START_TIMEOUT_S = 120.0
STOP_BOUND_S = 2.0          # every node: signal -> its "stopped" line (main.log_stopped)
EXIT_SEEN_S = 10.0          # signal -> the exit seen by this (maybe starved) test process
# how long the scheduler waits for a server (the product's default is 15 s): beside CPU hogs a
# just-restarted executor can take seconds to show its services
SERVER_WAIT_S = 8.0
GOAL_END_BOUND_S = SERVER_WAIT_S + 7.0   # a dead server mid-goal -> the goal's final state
MODULE_PREDICTOR_TIMEOUT_S = 3.0          # short, so that a goal without a predictor ends soon
NODES = {'simulator': 'dual_arm_sim.ros.simulator',
         'cost_predictor': 'dual_arm_scheduler.ros.cost_predictor',
         'executor': 'dual_arm_scheduler.ros.executor',
         'scheduler': 'dual_arm_scheduler.ros.scheduler'}


def _ignore_sigint() -> None:
    """What a non-interactive shell does to a background job (`node &`): SIGINT ignored."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _pids_with(marker: str) -> list[int]:
    out = subprocess.run(['pgrep', '-f', marker], capture_output=True, text=True).stdout
    return [int(pid) for pid in out.split() if int(pid) != os.getpid()]


def _suite_parameter(node: str, name: str):
    """A node's value in the shipped suite.yaml (what a user's `ros2 launch` runs)."""
    from dual_arm_scheduler.paths import package_data_dir

    params = yaml.safe_load((package_data_dir('config') / 'suite.yaml').read_text())
    return params[f'/**/{node}']['ros__parameters'][name]


def _params_file(directory: Path, n_tasks: int = N_TASKS, time_scale: float = TIME_SCALE,
                 **overrides) -> Path:
    from dual_arm_scheduler.paths import package_data_dir, shipped_model

    params = yaml.safe_load((package_data_dir('config') / 'suite.yaml').read_text())
    params['/**/simulator']['ros__parameters'].update(n_tasks=n_tasks, seed=SEED, time_scale=time_scale)
    model = os.environ.get('DUAL_ARM_PREDICTOR_MODEL') or str(shipped_model('cost_predictor.pt'))
    params['/**/cost_predictor']['ros__parameters']['model_path'] = model
    params['/**/scheduler']['ros__parameters'].update(
        method='greedy', server_wait_s=SERVER_WAIT_S, predictor_timeout_s=MODULE_PREDICTOR_TIMEOUT_S)
    for node, values in overrides.items():
        params[f'/**/{node}']['ros__parameters'].update(values)
    path = directory / 'fault_params.yaml'       # the path marks this module's processes
    path.write_text(yaml.safe_dump(params))
    return path


class Cell:
    """The four nodes as separate processes, and the test's controller node talking to them."""

    def __init__(self, context, out: Path, params: Path | None = None):
        from rclpy.executors import MultiThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_srvs.srv import Trigger
        from trajectory_msgs.msg import JointTrajectory

        from dual_arm_msgs.action import Rearrange
        from dual_arm_msgs.msg import WorkspaceState
        from dual_arm_msgs.srv import LoadScenario, PlanSchedule, PredictCosts
        from dual_arm_scheduler.ros.action_client import RaceFreeActionClient

        self.out = out
        self.params = params or _params_file(out)
        self.processes: dict[str, subprocess.Popen] = {}
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node = Node('fault_matrix', context=context)
        self.states: list = []
        self.trajectories: list = []
        self.node.create_subscription(WorkspaceState, 'workspace/state', self.states.append, latched)
        self.node.create_subscription(JointTrajectory, 'arm_controller/joint_trajectory',
                                      self.trajectories.append, QoSProfile(depth=50))
        self.rearrange = RaceFreeActionClient(self.node, Rearrange, 'dual_arm/rearrange')
        self.plan = self.node.create_client(PlanSchedule, 'dual_arm/plan')
        self.predict = self.node.create_client(PredictCosts, 'cost_predictor/predict_costs')
        self.load = self.node.create_client(LoadScenario, 'simulator/load_scenario')
        self.reset = self.node.create_client(Trigger, 'simulator/reset')
        from rclpy.parameter_client import AsyncParameterClient
        self.executor_params = AsyncParameterClient(self.node, 'executor')
        self.executor = MultiThreadedExecutor(num_threads=3, context=context)
        self.executor.add_node(self.node)
        import threading
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def start(self, name: str) -> subprocess.Popen:
        """Start a node as a script's background job would (SIGINT ignored at start)."""
        args = node_command(NODES[name], '--params-file', str(self.params))
        child = start_child(args, self.out / f'{name}-{time.monotonic_ns()}.log',
                            preexec_fn=_ignore_sigint)
        self.processes[name] = child
        return child

    def wait_up(self) -> None:
        assert self.rearrange.wait_for_server(timeout_sec=START_TIMEOUT_S), 'the scheduler never came up'
        for client in (self.plan, self.predict, self.load, self.reset):
            assert client.wait_for_service(timeout_sec=START_TIMEOUT_S)
        assert wait_for(lambda: self.node.count_subscribers('arm_controller/joint_trajectory') > 0
                        and self._executor_up(), START_TIMEOUT_S), 'the executor never came up'
        assert wait_for(lambda: bool(self.states), 30.0)

    def _executor_up(self) -> bool:
        names = {name for name, _ in self.node.get_service_names_and_types()}
        return '/executor/execute_joint_action/_action/send_goal' in names

    def call(self, future, timeout_s: float, what: str):
        assert wait_for(future.done, timeout_s), f'{what}: no answer within {timeout_s} s'
        return future.result()

    def fresh_scenario(self) -> None:
        from std_srvs.srv import Trigger
        reply = self.call(self.reset.call_async(Trigger.Request()), 20.0, 'simulator/reset')
        assert reply.success, reply.message
        assert wait_for(lambda: all(t.status == t.PENDING for t in self.states[-1].tasks)
                        and all(a.holding == -1 for a in self.states[-1].arms), 10.0)
        # the scheduler plans from a subscription of its own, which can still hold the state before
        # the reset (a goal sent then ended "nothing to do" in a make test): wait until its plan of
        # the live state covers every task
        assert wait_for(self._scheduler_plans_every_task, 30.0), \
            'the scheduler never planned the reset scenario'

    def _scheduler_plans_every_task(self) -> bool:
        from dual_arm_msgs.srv import PlanSchedule
        reply = self.call(self.plan.call_async(PlanSchedule.Request(method='greedy')), 30.0, 'dual_arm/plan')
        tasks = {t for step in reply.schedule.steps for t in (step.left_task, step.right_task) if t >= 0}
        return reply.success and len(tasks) == N_TASKS

    def send_goal(self):
        from dual_arm_msgs.action import Rearrange
        handle = self.call(self.rearrange.send_goal_async(Rearrange.Goal(method='greedy')), 20.0,
                           'send rearrange goal')
        assert handle.accepted
        return handle

    def wait_moving(self, before: int, handle):
        """Wait for the goal's first trajectory (a goal that ends first fails with its message);
        returns the goal's result future. Asked for here, before any fault: a result request sent
        to a server that is stopping can arrive after it stopped serving (seen in CI, SIGINT)."""
        result = handle.get_result_async()
        assert wait_for(lambda: len(self.trajectories) > before or result.done(), 60.0), \
            'the arms never got a trajectory'
        assert len(self.trajectories) > before, f'the goal ended before moving: {result.result().result.message}'
        return result

    def executor_answers(self, timeout_s: float) -> bool:
        """Whether the executor node answers a parameter request within `timeout_s`."""
        return answers_parameter_requests(self.executor_params, timeout_s)

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=2.0)
        self.node.destroy_node()


@pytest.fixture(scope='module')
def cell(tmp_path_factory):
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    cell = Cell(context, tmp_path_factory.mktemp('faults'))
    try:
        for name in NODES:
            cell.start(name)
        cell.wait_up()
        yield cell
        slow = _stop_with(signal.SIGINT, cell.processes)   # started with SIGINT ignored
        assert not slow, f'nodes not stopped cleanly by SIGINT within {STOP_BOUND_S} s: {slow}'
    finally:
        for child in cell.processes.values():
            stop_child(child)
        cell.close()
        rclpy.try_shutdown(context=context)
        assert wait_for(lambda: not _pids_with(str(cell.params)), 10.0), 'a node process outlived the test'


def _stop_with(signum: int, children: dict[str, subprocess.Popen]) -> dict[str, str]:
    """Signal every running child at once; {name: what went wrong} for those that did not exit 0
    within STOP_BOUND_S of their signal, as their own "stopped" line's stamp tells
    (`harness.stopped_at_s`), and gone within EXIT_SEEN_S as this process sees it."""
    running = {name: child for name, child in children.items() if child.poll() is None}
    sent_s = {}
    for name, child in running.items():
        sent_s[name] = time.time()
        child.send_signal(signum)
    problems = {}
    for name, child in running.items():
        try:
            child.wait(timeout=EXIT_SEEN_S)
        except subprocess.TimeoutExpired:
            problems[name] = f'still running after {EXIT_SEEN_S} s'
            continue
        problem = _slow_stop(child, sent_s[name])
        if problem:
            problems[name] = problem
    return problems


def _slow_stop(child: subprocess.Popen, sent_s: float) -> str:
    """What is wrong with the stop of `child` (exited, signalled at wall time `sent_s`); '' if
    nothing."""
    stopped_s = stopped_at_s(child.log_path)
    if stopped_s is None or stopped_s < sent_s:
        return f'exit {child.returncode} without a "stopped" line after the signal'
    if child.returncode != 0 or stopped_s - sent_s >= STOP_BOUND_S:
        return f'exit {child.returncode}, stopped {stopped_s - sent_s:.2f} s after the signal'
    return ''


READY_WORDS = ('ready', 'joint_states at')   # each node's start-up line


def _restart(cell: Cell, name: str) -> subprocess.Popen:
    """Start `name` again; wait for its start-up line (the dead one may linger on the graph until
    its DDS lease expires, so the graph alone does not tell). Returns the new process."""
    child = cell.start(name)
    assert wait_for(lambda: any(w in child.log_path.read_text() for w in READY_WORDS), START_TIMEOUT_S)
    if name == 'cost_predictor':   # back = serving: IK and tables of the live scenario are ready
        assert wait_for(lambda: 'prepared the scenario' in child.log_path.read_text(), START_TIMEOUT_S)
    if name == 'executor':         # back = answering requests
        assert cell.executor_answers(START_TIMEOUT_S), 'the restarted executor answers no request'
    cell.wait_up()
    return child


def _one_line(message: str) -> bool:
    return bool(message) and '\n' not in message and 'Traceback' not in message


# ---------------------------------------------------------------------- item 4: stops, item 7: start-up
# (first in the file: they start nodes of their own, before the module's cell is up)
def test_every_node_started_as_a_background_job_stops_on_sigterm_within_2_s(tmp_path):
    """SIGINT ignored at start (a background job of a script) must not matter; SIGINT itself is
    checked on the module's cell, whose nodes start the same way, when the module ends."""
    params = _params_file(tmp_path)
    children = {name: start_child(node_command(module, '--params-file', str(params), '-r', '__ns:=/bg'),
                                  tmp_path / f'{name}.log', preexec_fn=_ignore_sigint)
                for name, module in NODES.items()}
    try:
        for name, child in children.items():
            assert wait_for(lambda c=child: any(word in c.log_path.read_text() for word in READY_WORDS),
                            START_TIMEOUT_S), \
                f'{name} never became ready'
        slow = _stop_with(signal.SIGTERM, children)
        assert not slow, f'nodes not stopped cleanly by SIGTERM within {STOP_BOUND_S} s: {slow}'
    finally:
        for child in children.values():
            stop_child(child)


def test_bringup_dies_with_its_children_on_kill_9_and_stops_them_on_sigint_as_a_background_job(tmp_path):
    """Two suites side by side (their start-ups overlap): one bringup is SIGKILLed, the other, a
    background job (SIGINT ignored at start), gets SIGINT."""
    bringups = {}
    for name in ('killed', 'interrupted'):
        directory = tmp_path / name
        directory.mkdir()
        params = _params_file(directory)
        child = start_child([sys.executable, '-m', 'dual_arm_scheduler.ros.bringup', '--ros-args',
                             '-r', f'__ns:=/{name}', '-p', f'params_file:={params}',
                             '-p', f'output_dir:={directory}'], directory / 'bringup.log',
                            preexec_fn=_ignore_sigint)
        bringups[name] = (child, params, directory / 'bringup.log')
    try:
        for name, (child, params, log) in bringups.items():
            assert wait_for(lambda log=log: 'suite ready' in log.read_text(), START_TIMEOUT_S), name
            children = [pid for pid in _pids_with(str(params)) if pid != child.pid]
            assert len(children) == 4, (name, children)
        killed, killed_params, _ = bringups['killed']
        killed.kill()
        killed.wait(timeout=10.0)
        assert wait_for(lambda: not _pids_with(str(killed_params)), 5.0), \
            f'children outlived bringup: {_pids_with(str(killed_params))}'
        interrupted, interrupted_params, log = bringups['interrupted']
        assert not _stop_with(signal.SIGINT, {'bringup': interrupted}), log.read_text()[-2000:]
        assert not _pids_with(str(interrupted_params)), 'bringup exited before its children'
        assert 'bringup: stopped simulator=0, cost_predictor=0, executor=0, scheduler=0' in log.read_text()
    finally:
        for child, _, _ in bringups.values():
            stop_child(child)


# ---------------------------------------------------------------------- item 7: start-up contracts
def _run(args: list[str], timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout_s)


@pytest.mark.parametrize('content', [b'not a checkpoint\n', random.Random(2).randbytes(4096)],
                         ids=['text', 'random bytes (IndexError in torch.load)'])
def test_a_garbage_model_path_is_one_line_and_exit_2(tmp_path, content):
    garbage = tmp_path / 'garbage.pt'
    garbage.write_bytes(content)
    done = _run(node_command(NODES['cost_predictor'], '-p', f'model_path:={garbage}'))
    assert done.returncode == 2, done.stderr[-2000:]
    assert 'Traceback' not in done.stderr
    assert f'cost_predictor: model_path {garbage}: not a cost predictor checkpoint' in done.stderr


def test_bringup_bad_parameters_exit_2_in_one_line(tmp_path):
    bringup = [sys.executable, '-m', 'dual_arm_scheduler.ros.bringup', '--ros-args']
    done = _run(bringup + ['-p', 'record:=abc', '-p', f'output_dir:={tmp_path}'])
    assert done.returncode == 2 and 'Traceback' not in done.stderr, done.stderr[-2000:]
    assert 'record' in done.stderr
    params = _params_file(tmp_path, cost_predictor={'max_tasks': -5})
    done = _run(bringup + ['-r', '__ns:=/badchild', '-p', f'params_file:={params}',
                           '-p', f'output_dir:={tmp_path}'])
    assert done.returncode == 2, done.stderr[-2000:]
    assert 'cost_predictor: bad configuration: cost_predictor: max_tasks must be in [1, 200], got -5' \
        in done.stderr
    assert wait_for(lambda: not _pids_with(str(params)), 5.0)


# ---------------------------------------------------------------------- item 2: bad requests
def test_a_non_utf8_scenario_file_is_refused_and_the_simulator_keeps_serving(cell, tmp_path):
    from dual_arm_msgs.srv import LoadScenario

    bad = tmp_path / 'latin1.json'
    bad.write_bytes('{"tasks": "caf\u00e9"}'.encode('latin-1') + b'\xff\xfe')
    reply = cell.call(cell.load.call_async(LoadScenario.Request(scenario_file=str(bad))), 20.0,
                      'load_scenario')
    assert not reply.success and _one_line(reply.message)
    assert 'not UTF-8' in reply.message, reply.message
    assert cell.processes['simulator'].poll() is None, 'the simulator died of a bad file'
    cell.fresh_scenario()       # and it still serves


# ---------------------------------------------------------------------- item 7: bad states
def _bad_states():
    """(what, edit of a valid WorkspaceState, expected words of the one-line message)."""
    def lifted(msg):
        msg.tasks[0].pick_pose.position.z += 3.0
    def negative_size(msg):
        msg.tasks[1].size.y = -0.05
    def beyond_limit(msg):
        positions = np.asarray(msg.arms[0].positions).copy()
        positions[1] = 12.0
        msg.arms[0].positions = positions
    def nan_arm(msg):
        positions = np.asarray(msg.arms[1].positions).copy()
        positions[0] = np.nan
        msg.arms[1].positions = positions
    def holds_pending(msg):
        msg.arms[0].holding = int(msg.tasks[2].id)
    def no_tasks(msg):
        msg.tasks = []
    return [('pose 3 m above the table', lifted, 'pick does not rest on the table'),
            ('negative box size', negative_size, 'size_m must be 3 positive finite numbers'),
            ('joint beyond its limit', beyond_limit, 'rad is beyond its limits'),
            ('NaN arm position', nan_arm, 'position is nan'),
            ('arm holding a PENDING task', holds_pending, 'which is PENDING (a held task is ACTIVE)'),
            ('no tasks', no_tasks, 'it has no tasks')]


@pytest.mark.parametrize('what, edit, expected', _bad_states(), ids=[b[0] for b in _bad_states()])
def test_bad_states_get_one_clear_line_from_predict_costs_and_plan(cell, what, edit, expected):
    from dual_arm_msgs.srv import PlanSchedule, PredictCosts

    state, _ = scenario_state(N_TASKS, SEED)
    edit(state)
    costs = cell.call(cell.predict.call_async(PredictCosts.Request(state=state)), 30.0, 'predict_costs')
    plan = cell.call(cell.plan.call_async(PlanSchedule.Request(state=state, method='greedy')), 30.0,
                     'dual_arm/plan')
    for reply in (costs, plan):
        assert not reply.success, f'{what} was accepted'
        assert _one_line(reply.message) and expected in reply.message, reply.message
        assert 'RearrangementInstance' not in reply.message


# ---------------------------------------------------------------------- item 8: a dead server
def _set_parameter(cell: Cell, node: str, name: str, value) -> None:
    from rclpy.parameter import Parameter
    from rclpy.parameter_client import AsyncParameterClient

    client = AsyncParameterClient(cell.node, node)
    assert client.wait_for_services(timeout_sec=30.0), f'no parameter services of {node}'
    answer = cell.call(client.set_parameters([Parameter(name, value=value)]), 10.0, f'set {node} {name}')
    assert answer.results[0].successful, answer.results[0].reason


def test_a_paused_cell_does_not_run_out_the_scheduler_s_joint_action_timeout(cell):
    """The scheduler's executor_timeout_s runs on the cell's clock: the simulator paused mid-motion
    for longer in wall time than the timeout (10 s) ends nothing; resumed, the rearrangement
    succeeds. (On wall time the joint action in flight would be canceled during the pause.)"""
    from action_msgs.msg import GoalStatus

    timeout_s = 10.0
    cell.fresh_scenario()
    _set_parameter(cell, 'scheduler', 'executor_timeout_s', timeout_s)
    try:
        before = len(cell.trajectories)
        handle = cell.send_goal()
        result = cell.wait_moving(before, handle)
        _set_parameter(cell, 'simulator', 'paused', True)
        try:
            # the stimulus is the pause itself, held past the timeout; the goal must still run then
            assert not wait_for(result.done, timeout_s + 2.0), \
                f'the goal ended during the pause: {result.result().result.message}'
        finally:
            _set_parameter(cell, 'simulator', 'paused', False)
        outcome = cell.call(result, 180.0, 'the goal after the pause')
        assert outcome.status == GoalStatus.STATUS_SUCCEEDED, outcome.result.message
    finally:
        _set_parameter(cell, 'scheduler', 'executor_timeout_s', 120.0)


def test_a_killed_executor_ends_the_goal_and_the_next_goal_works_once_it_is_back(cell):
    from action_msgs.msg import GoalStatus

    cell.fresh_scenario()
    before = len(cell.trajectories)
    handle = cell.send_goal()
    result = cell.wait_moving(before, handle)
    cell.processes['executor'].kill()
    killed_s = time.monotonic()
    outcome = cell.call(result, GOAL_END_BOUND_S, 'the goal after the executor died')
    assert time.monotonic() - killed_s < GOAL_END_BOUND_S
    assert outcome.status == GoalStatus.STATUS_ABORTED
    assert 'the executor went away' in outcome.result.message, outcome.result.message
    assert cell.processes['scheduler'].poll() is None, 'the scheduler died with the executor'
    _restart(cell, 'executor')
    cell.fresh_scenario()
    outcome = cell.call(cell.send_goal().get_result_async(), 180.0, 'the next goal')
    assert outcome.status == GoalStatus.STATUS_SUCCEEDED, outcome.result.message


def test_a_killed_cost_predictor_ends_the_goal_and_the_next_goal_works_once_it_is_back(cell):
    from action_msgs.msg import GoalStatus
    from dual_arm_msgs.msg import WorkspaceState

    cell.fresh_scenario()
    cell.processes['cost_predictor'].kill()
    cell.processes['cost_predictor'].wait(timeout=10.0)
    started_s = time.monotonic()
    outcome = cell.call(cell.send_goal().get_result_async(), GOAL_END_BOUND_S, 'the goal without a predictor')
    assert time.monotonic() - started_s < GOAL_END_BOUND_S
    assert outcome.status == GoalStatus.STATUS_ABORTED
    message = outcome.result.message      # seen gone from the graph, or not answering in time
    assert 'cost predictor' in message and ('unavailable' in message or 'did not answer' in message
                                            or 'went away' in message), message
    assert cell.processes['scheduler'].poll() is None
    assert isinstance(cell.states[-1], WorkspaceState)
    restarted = _restart(cell, 'cost_predictor')
    # the module's 3 s predictor_timeout_s is there to end the goal above soon; the next goal runs
    # on the suite's default, which covers the scheduler's discovery of the new process (its
    # requests are resent each second until one is answered; seen once in a make test: three
    # resends in 3 s unanswered)
    _set_parameter(cell, 'scheduler', 'predictor_timeout_s', _suite_parameter('scheduler', 'predictor_timeout_s'))
    try:
        outcome = cell.call(cell.send_goal().get_result_async(), 180.0, 'the next goal')
        assert outcome.status == GoalStatus.STATUS_SUCCEEDED, \
            f'{outcome.result.message}; the restarted predictor logged: {restarted.log_path.read_text()[-2000:]}'
    finally:
        _set_parameter(cell, 'scheduler', 'predictor_timeout_s', MODULE_PREDICTOR_TIMEOUT_S)


# ---------------------------------------------------------------------- item 4: shutdown
def test_sigterm_of_the_executor_mid_motion_ends_both_goals_with_its_reason(cell):
    from action_msgs.msg import GoalStatus

    cell.fresh_scenario()
    before = len(cell.trajectories)
    handle = cell.send_goal()
    result = cell.wait_moving(before, handle)
    executor = cell.processes['executor']
    sent_s = time.time()
    executor.send_signal(signal.SIGTERM)
    try:
        executor.wait(timeout=EXIT_SEEN_S)
        assert not _slow_stop(executor, sent_s), _slow_stop(executor, sent_s)
        outcome = cell.call(result, GOAL_END_BOUND_S, 'the goal of a stopped executor')
        assert outcome.status == GoalStatus.STATUS_ABORTED
        # the executor's result carries its reason, or its exit outran the result's delivery and the
        # scheduler reports the executor gone: both are a final state with the truth. The result is
        # lost with rmw_fastrtps saying "Failed to send result response", or (seen once in a fresh
        # clone's make test) with nothing logged: sent, then gone with the process before the
        # scheduler took it
        message = outcome.result.message
        delivered = 'executor stopping (SIGTERM) while the goal ran' in message
        lost = 'the executor went away before answering' in message and 'the cell may have moved' in message
        assert delivered or lost, message
        assert cell.processes['scheduler'].poll() is None
    finally:
        _restart(cell, 'executor')       # the next test needs one, whatever this one found


def test_sigint_while_a_goal_runs_aborts_it_with_a_message_and_stops_the_scheduler(cell):
    from action_msgs.msg import GoalStatus

    cell.fresh_scenario()
    before = len(cell.trajectories)
    handle = cell.send_goal()
    result = cell.wait_moving(before, handle)
    scheduler = cell.processes['scheduler']
    sent_s = time.time()
    scheduler.send_signal(signal.SIGINT)
    try:
        outcome = cell.call(result, 5.0, 'the goal of a stopping scheduler')
        assert outcome.status == GoalStatus.STATUS_ABORTED
        assert 'scheduler stopping (SIGINT) while the goal ran' in outcome.result.message, outcome.result.message
        scheduler.wait(timeout=EXIT_SEEN_S)
        assert not _slow_stop(scheduler, sent_s), _slow_stop(scheduler, sent_s)
    finally:
        _restart(cell, 'scheduler')


# ---------------------------------------------------------------------- item 5: recorder crash
def test_kill_9_of_the_recorder_keeps_the_bag_up_to_its_last_flush(cell, tmp_path):
    from rosbags.rosbag2 import Reader

    from dual_arm_scheduler.tools.bag import mcap_file, readable_records

    bag = tmp_path / 'bag'
    recorder = start_child(node_command('dual_arm_scheduler.ros.recorder', '-p', f'output_dir:={bag}',
                                        '-p', 'flush_period_s:=0.5', '-p', 'topics:=[joint_states]'),
                           tmp_path / 'recorder.log')
    try:
        def flushed() -> int:
            if not bag.is_dir() or not list(bag.glob('*.mcap')):
                return 0
            return len(readable_records(mcap_file(bag))[2])
        assert wait_for(lambda: flushed() >= 200, 60.0), 'no joint_states flushed to the bag'
        on_disk = flushed()
        recorder.kill()
        recorder.wait(timeout=10.0)
    finally:
        stop_child(recorder)
    assert not (bag / 'metadata.yaml').exists()
    done = _run([sys.executable, '-m', 'dual_arm_scheduler.tools.bag', 'recover', str(bag)])
    assert done.returncode == 0, done.stderr
    with Reader(bag) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        read = sum(1 for _ in reader.messages())
    assert counts == {'/joint_states': read} and read >= on_disk
