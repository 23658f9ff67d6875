"""scheduler: decides, step by step, which box each arm takes, and has the executor move them.

For a cell controller: service `dual_arm/plan` (a whole schedule, nothing moves) and action
`dual_arm/rearrange` (execute, with feedback and cancel). It follows `workspace/state`, asks
`cost_predictor/predict_cost_tables` for the scenario's cost tables (once, then the transit costs
of many location pairs per request) and plans on a local cache of them (`table_costs.TableCostModel`:
no round trip per search state, no kinematic model and no physics engine in this process; a plan on
a scenario whose tables are kept is made while the predictor validates the state, and answered once
it has), runs the
allocator of the chosen method, and sends each joint action to `executor/execute_joint_action`; a
joint action the executor could not plan is masked at the state where it failed and the method
re-decides there (`online.run_online`, the loop `dual-arm-eval` measures). The algorithms live in
the cores; this file translates and waits.
"""
from __future__ import annotations

import contextlib
import math
import sys
import threading
import time
import traceback
from concurrent.futures import Future

import numpy as np
from action_msgs.msg import GoalStatus
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.parameter_client import AsyncParameterClient
from rosgraph_msgs.msg import Clock


from dual_arm_sim.ros.guards import guards_of
from dual_arm_sim.ros.health import Health
from dual_arm_sim.ros.listener import CLOCK_QOS, TopicListener
from dual_arm_sim.ros.main import run_node
from dual_arm_sim.ros.params import ParamSpec, declare, purpose_of
from dual_arm_sim.ros.qos import latched_qos
from dual_arm_msgs.action import ExecuteJointAction, Rearrange
from dual_arm_msgs.msg import JointAction, ObjectTask, Schedule, WorkspaceState
from dual_arm_msgs.srv import PlanSchedule, PredictCostTables
from dual_arm_scheduler.methods import ALLOCATOR_METHODS, BUDGET_MODES, budget_of, check_method, make_allocator, method_names
from dual_arm_scheduler.paths import shipped_model
from dual_arm_scheduler.ros.action_client import RaceFreeActionClient
from dual_arm_scheduler.ros.cost_tables import ServiceTransitSource, TableRequestError
from dual_arm_scheduler.core.online import (ExecutionAborted, OnlineConfig, OnlineResult, OnlineStep,
                                            StopRequested, run_online)
from dual_arm_scheduler.core.planning import PlanningConfig, StepOutcome, run_planning
from dual_arm_scheduler.core.costs import HOME
from dual_arm_scheduler.core.clocks import MotionClock
from dual_arm_scheduler.core.state import IDLE, RearrangementState, cell_to_task, task_to_cell
from dual_arm_scheduler.core.table_costs import TableCostModel

STEP_BACK = ExecuteJointAction.Result.PLANNING_FAILED   # with cell_moved False: mask it, re-decide
STOP_WAIT_S = 10.0           # wall seconds a canceled joint action may take to hold and answer
STOPPING_CANCEL_S = 1.0      # a stopping scheduler's wait for its canceled joint action (its goals
                             # must end within main.StopConfig.goal_stop_s, 1.5 s, of the signal)
EXECUTOR_PARAMS_WAIT_S = 2.0  # how long confirm_executor looks for the executor's parameter services
CONFIRM_RESEND_S = 0.5        # confirm_executor sends its request again this often until one is answered
TABLES_RESEND_S = 1.0         # a cost-tables request is sent again this often until one is answered
SERVER_LOST_S = 1.0           # a server missing from the graph this long during a wait is gone
HEARTBEAT_PERIOD_S = 0.5      # how often a long wait pings the executor's parameter service
HEARTBEAT_LOST_S = 3.0        # no ping answered for this long = the executor process is gone
KEPT_SCENARIO_MODELS = 4      # cost models of the latest scenarios kept for later plans (table_model)


BUSY_STATUSES = ('running', 'step-back')   # scheduler/status messages while a goal runs
SPECS = (
    ParamSpec('method', 'greedy', f"default method: {', '.join(method_names())}, each optionally +ls"),
    ParamSpec('allocator_model', '', "RL allocator checkpoint ('' = the shipped one of the cell in use: "
              "models/allocator.pt, or the cell's in models/cells.json)"),
    ParamSpec('server_wait_s', 15.0, 'how long to wait for the predictor / executor to be available [s]',
              minimum=0.0, above_minimum=True),
    ParamSpec('predictor_timeout_s', 10.0, 'how long one cost-tables request may take [s]', minimum=0.0,
              above_minimum=True),
    ParamSpec('executor_timeout_s', 120.0, "how long one joint action may take [s]: on the cell's clock "
              '(/clock) under use_sim_time, so a paused cell does not run it out; at wall rate while '
              '/clock is silent',
              minimum=0.0, above_minimum=True),
    ParamSpec('max_step_backs', 20, 'failed joint actions tolerated in one rearrangement', minimum=0),
    ParamSpec('planning_time_limit_s', 60.0, 'time limit of one whole-schedule plan [s]', minimum=0.0,
              above_minimum=True),
    ParamSpec('planning_budget', 'time', "how the searching methods (+ls, rl, portfolio) stop: 'time' "
              "(their wall-clock budgets) or 'work' (fixed amounts of search: the same plan under any "
              "load, as `dual-arm-eval run --planning-budget work` makes it in-process)",
              choices=BUDGET_MODES),
)


class GoalRejected(ValueError):
    """A plan request or rearrange goal that cannot be served; the message says why."""


class ServerLost(GoalRejected):
    """The server a wait depends on left the ROS graph (its process died)."""


def wait_future(future, timeout_s: float, what: str, should_stop=None, server_ready=None,
                clock_s=time.monotonic, clock_name: str = 's'):
    """Block this (worker) thread until `future` is done; GoalRejected naming `what` on timeout,
    ServerLost when `server_ready()` stays false for SERVER_LOST_S (a dead server never answers)."""
    return call_resending(lambda: future, timeout_s, what, math.inf, should_stop, server_ready,
                          clock_s=clock_s, clock_name=clock_name)


def call_resending(send, timeout_s: float, what: str, resend_s: float, should_stop=None,
                   server_ready=None, forget=None, clock_s=time.monotonic, clock_name: str = 's'):
    """Block this (worker) thread until one of the requests `send()` makes is answered, sending
    again every `resend_s`; for idempotent requests only.

    A request sent while discovery with a (re)started server is under way can be lost without a
    trace: the dead predecessor still matches until its DDS lease expires, and the new server has
    not matched this client yet. The first answer wins; `forget(future)` drops the others. Raises
    GoalRejected naming `what` on timeout, ServerLost when `server_ready()` stays false for
    SERVER_LOST_S, StopRequested when `should_stop()`. The timeout runs on `clock_s` (seconds; the
    cell's clock for a joint action, `clock_name` says which in the message); resends and the
    server's absence on wall time.
    """
    done = threading.Event()
    futures = []

    def send_one() -> None:
        future = send()
        future.add_done_callback(lambda _: done.set())
        futures.append(future)

    send_one()
    last_seen = last_sent_s = time.monotonic()
    started_s = clock_s()
    while not done.wait(timeout=0.05):
        now = time.monotonic()
        if should_stop is not None and should_stop():
            raise StopRequested()
        if clock_s() - started_s > timeout_s:
            raise GoalRejected(f'{what} did not answer within {timeout_s:.1f} {clock_name}')
        if server_ready is None or server_ready():
            last_seen = now
        elif now - last_seen > SERVER_LOST_S:
            raise ServerLost(f'{what} went away before answering (left the ROS graph or stopped '
                             'answering pings)')
        if now - last_sent_s >= resend_s:
            send_one()
            last_sent_s = now
    answered = next(future for future in futures if future.done())
    for future in futures:
        if future is not answered and forget is not None:
            forget(future)
    return answered.result()


class Heartbeat:
    """Whether a server process still answers, for waits longer than a ping.

    DDS drops a SIGKILLed participant from the graph only when its lease expires (20 s by
    default), so `server_is_ready()` stays true that long after the executor died; a ping (one
    parameter request, any answer) every HEARTBEAT_PERIOD_S tells within HEARTBEAT_LOST_S.
    """

    def __init__(self, ping, period_s: float = HEARTBEAT_PERIOD_S, lost_s: float = HEARTBEAT_LOST_S):
        self._ping, self._period_s, self._lost_s = ping, period_s, lost_s
        self._pending = None
        self._sent_s = -math.inf
        self._answered_s = time.monotonic()

    def alive(self) -> bool:
        now = time.monotonic()
        if self._pending is not None and self._pending.done():
            self._answered_s, self._pending = now, None
        if self._pending is None and now - self._sent_s >= self._period_s:
            self._pending, self._sent_s = self._ping(), now
        return now - self._answered_s < self._lost_s


def scenario_tasks(state: WorkspaceState) -> tuple:
    """The state's tasks as sent: id, pick and place poses, size. States with equal ones are one
    scenario to the cost predictor, which keys its scenarios by the same fields (`PredictedCostCache`;
    `ros/conversions` is not imported here: it loads the simulator's motion module)."""
    def pose(p) -> tuple:
        return (p.position.x, p.position.y, p.position.z, p.orientation.x, p.orientation.y,
                p.orientation.z, p.orientation.w)
    return tuple((int(t.id), *pose(t.pick_pose), *pose(t.place_pose), t.size.x, t.size.y, t.size.z)
                 for t in state.tasks)


def in_background(fn, *args) -> Future:
    """fn(*args) on a daemon thread of its own; its result or exception in the future."""
    future: Future = Future()

    def run() -> None:
        try:
            future.set_result(fn(*args))
        except BaseException as error:   # handed to whoever waits on the future
            future.set_exception(error)
    threading.Thread(target=run, daemon=True, name=getattr(fn, '__name__', 'background')).start()
    return future


class RearrangementContext:
    """What one planning run needs of a workspace state: the cost model on the predictor's
    tables, its instance, the start state, and task id <-> index. The cost predictor validates
    the state (the one validator, `core/validation.py`) before it answers the tables."""

    def __init__(self, node: 'SchedulerNode', state: WorkspaceState, task_ids: list[int],
                 allow_held: bool = False, should_stop=None, model: TableCostModel | None = None):
        """allow_held: an arm may hold a box (rearrange places it first); else the state must
        have empty grippers for its start state to mean anything. model: a kept model to plan on
        before the predictor has confirmed the state (`SchedulerNode.plan_confirmed`); None = ask
        the predictor now (`table_model`)."""
        self.state_msg = state
        self.task_ids = [int(t.id) for t in state.tasks]
        self.model = model if model is not None else node.table_model(state, should_stop)
        tables = self.model.tables
        if list(tables.instance.task_ids) != self.task_ids:
            raise GoalRejected(f'cost predictor answered tasks {list(tables.instance.task_ids)}, '
                               f'asked for {self.task_ids}')
        self.cell_hash = self.model.source.cell_hash
        self.instance = tables.instance
        if allow_held and self.held() != (IDLE, IDLE):
            self.start = None
            return
        refuse_if_holding(self)
        self.start = self._start_state(task_ids)

    def _start_state(self, task_ids: list[int]) -> RearrangementState:
        known = self.task_ids
        unknown = sorted(set(task_ids) - set(known))
        if unknown:
            raise GoalRejected(f'unknown task ids {unknown} (known: {known})')
        status = {int(t.id): int(t.status) for t in self.state_msg.tasks}
        done_already = sorted(t for t in task_ids if status[t] == ObjectTask.DONE)
        if done_already:
            raise GoalRejected(f'task ids {done_already} are already DONE')
        wanted = set(task_ids) if task_ids else set(known)
        todo = [t for t in known if t in wanted and status[t] == ObjectTask.PENDING]
        if not todo:
            raise GoalRejected('nothing to do: no PENDING task among those asked for')
        unreachable = [t for t in todo if not self.instance.reachable[:, known.index(t)].any()]
        if unreachable:
            raise GoalRejected(f'task ids {unreachable} are out of reach of both arms')
        done = np.array([t not in todo for t in known], bool)
        return RearrangementState(done, tuple(self._location(arm) for arm in self.state_msg.arms), 0.0)

    def _location(self, arm) -> int:
        """An arm's resting location as a task index (-1 = home), from its task id."""
        return HOME if int(arm.location) == HOME else self.index_of(int(arm.location))

    def index_of(self, task_id: int) -> int:
        """The task index of a task id; GoalRejected when the state has no such task."""
        if task_id not in self.task_ids:
            raise GoalRejected(f'task id {task_id} is not in the workspace state')
        return self.task_ids.index(task_id)

    def held(self) -> tuple[int, int]:
        """Task ids the arms hold in this workspace state (-1 = none)."""
        return tuple(int(arm.holding) for arm in self.state_msg.arms)

    def task_id(self, index: int) -> int:
        return IDLE if index == IDLE else int(self.task_ids[index])


def refuse_if_holding(context: 'RearrangementContext') -> None:
    """GoalRejected when an arm holds a box: a schedule from empty grippers would not be the cell's."""
    held = context.held()
    if held != (IDLE, IDLE):
        which = ', '.join(f'the {arm} arm holds task id {h}' for arm, h in zip(('left', 'right'), held)
                          if h != IDLE)
        raise GoalRejected(f'{which}: a dual_arm/rearrange goal places it first; plan again after')


class RosJointActionExecutor:
    """`planning.Executor` over the executor action: every joint action really moves the cell."""

    def __init__(self, node: 'SchedulerNode', context: RearrangementContext, should_stop):
        self.node, self.context, self.should_stop = node, context, should_stop
        self.calls = 0

    def execute(self, state: RearrangementState, action: tuple[int, int]) -> StepOutcome:
        n = self.context.instance.n
        left, right = (cell_to_task(c, n) for c in action)
        return self._run(JointAction(left_task=self.context.task_id(left),
                                     right_task=self.context.task_id(right)))

    def return_home(self, state: RearrangementState) -> StepOutcome:
        return self._run(JointAction(left_task=IDLE, right_task=IDLE))

    def place_held(self, holding: tuple[int, int]) -> StepOutcome:
        """The joint action that finishes placing the boxes the arms hold (task ids, -1 = none)."""
        return self._run(JointAction(left_task=int(holding[0]), right_task=int(holding[1])))

    def _run(self, action: JointAction) -> StepOutcome:
        """One goal to the executor. Only PLANNING_FAILED with nothing moved is a step-back; a
        refused goal or a failure that moved the cell raises ExecutionAborted with the truth."""
        self.calls += 1
        node = self.node
        goal = ExecuteJointAction.Goal(action=action)
        handle = wait_future(node.execute_client.send_goal_async(goal), node.server_wait_s,
                             'the executor', self.should_stop)
        if not handle.accepted:
            raise ExecutionAborted('the executor rejected the joint action (busy with another goal)',
                                   cell_moved=False)
        what = f'({action.left_task}, {action.right_task})'
        timeout_s = float(node.get_parameter('executor_timeout_s').value)   # a change applies at once
        heartbeat = Heartbeat(lambda: node.executor_params.get_parameters(['use_sim_time']))
        ready = lambda: node.execute_client.server_is_ready() and heartbeat.alive()  # noqa: E731
        try:
            outcome = wait_future(handle.get_result_async(), timeout_s, 'the executor', self.should_stop, ready,
                                  clock_s=node.motion_now_s, clock_name=node.motion_clock_name())
        except ServerLost as lost:
            raise ExecutionAborted(f'{lost}; the cell may have moved', cell_moved=True) from None
        except StopRequested:
            # a client's cancel waits for the executor to stop the arms (the next goal finds it
            # idle); a node that is stopping (a signal) must end its goal within its stop budget
            node_stopping = guards_of(node).stopping.is_set()
            self._cancel(handle, ready, within_s=STOPPING_CANCEL_S if node_stopping else None)
            raise
        except GoalRejected:          # executor_timeout_s ran out: stop it, report where the cell is
            result = self._cancel(handle)
            raise ExecutionAborted(f'joint action {what} did not finish within {timeout_s:.1f} '
                                   f'{node.motion_clock_name()}; '
                                   f'canceled: {result.message if result else "no answer to the cancel"}',
                                   cell_moved=True if result is None else bool(result.cell_moved)) from None
        result = outcome.result
        if outcome.status == GoalStatus.STATUS_SUCCEEDED and result.success:
            return StepOutcome(True, float(result.duration))
        if result.error_code == STEP_BACK and not result.cell_moved:
            node.get_logger().warning(f'joint action {what} failed, stepping back: {result.message}')
            return StepOutcome(False, float('nan'), result.message or 'planning failed')
        if result.error_code == ExecuteJointAction.Result.INVALID_GOAL and not result.cell_moved:
            raise ExecutionAborted(f'the executor refused {what}: {result.message}', cell_moved=False)
        raise ExecutionAborted(f'executor error {result.error_code}: {result.message}',
                               cell_moved=bool(result.cell_moved))

    def _cancel(self, handle, server_ready=None, within_s: float | None = None):
        """Cancel a running goal and wait for its result (None when the executor does not answer or
        has gone: a dead executor has stopped already). `within_s` bounds the whole wait: a
        stopping scheduler sends the cancel but must end its own goal inside its stop budget."""
        node = self.node
        cancel_s, result_s = node.server_wait_s, node.server_wait_s + STOP_WAIT_S
        if within_s is not None:
            cancel_s = result_s = within_s
        deadline = time.monotonic() + result_s
        try:
            wait_future(handle.cancel_goal_async(), cancel_s, 'the executor (cancel)',
                        server_ready=server_ready)
            return wait_future(handle.get_result_async(), max(0.0, deadline - time.monotonic()),
                               'the executor (cancel)', server_ready=server_ready).result
        except GoalRejected:
            return None


class SchedulerNode(Node):
    def __init__(self, **node_options):
        super().__init__('scheduler', **node_options)  # node_options: rclpy Node's (context=...)
        self.add_on_set_parameters_callback(self.on_set_parameters)
        declare(self, SPECS)
        self.method = check_method(self.get_parameter('method').value)
        self.work_budget = budget_of(self.get_parameter('planning_budget').value)   # None: time budgets
        self.read_limits()
        self._cell_checked: set[str] = set()  # allocator checkpoints whose cell was checked
        self._state_lock = threading.Lock()
        self._latest_state: WorkspaceState | None = None
        self._busy = threading.Lock()
        self._models: dict[str, TableCostModel] = {}   # by the predictor's scenario key (table_model)
        self._key_by_tasks: dict[tuple, str] = {}      # the key each kept model's tasks last had
        self._fetches: dict[tuple, Future] = {}        # tables on their way for a new scenario (prefetch)
        self._prefetched_tasks: tuple | None = None    # the scenario last seen on workspace/state
        self._models_lock = threading.Lock()

        clients = ReentrantCallbackGroup()
        servers = ReentrantCallbackGroup()
        self.create_subscription(WorkspaceState, 'workspace/state', self.on_workspace_state, latched_qos(),
                                 callback_group=clients)
        # when /clock last came (wall s): the cell's clock is followed while it does (MotionClock)
        self._clock_received_s = -math.inf
        self._motion_clock = MotionClock()
        # /clock (and the node's clock under use_sim_time, from the same subscription): on a thread
        # of its own (ros/listener.py), not through this node's thread pool; best effort, as rclpy's
        # time source takes it, so that any /clock publisher drives both
        self._listener = TopicListener(self, [(Clock, '/clock', self.on_clock, CLOCK_QOS)], sim_clock=True)
        self.tables_client = self.create_client(PredictCostTables, 'cost_predictor/predict_cost_tables',
                                                callback_group=clients)
        self.execute_client = RaceFreeActionClient(self, ExecuteJointAction, 'executor/execute_joint_action',
                                                   callback_group=clients)
        # created after the action client, for confirm_executor
        self.executor_params = AsyncParameterClient(self, 'executor', callback_group=clients)
        self.schedule_pub = self.create_publisher(Schedule, 'scheduler/schedule', latched_qos())
        self.status_pub = self.create_publisher(DiagnosticStatus, 'scheduler/status', 10)
        self.health = Health(self)
        guards = guards_of(self)
        self.plan_service = self.create_service(PlanSchedule, 'dual_arm/plan',
                                                guards.service(self.on_plan, 'dual_arm/plan'),
                                                callback_group=servers)
        self.rearrange_server = ActionServer(
            self, Rearrange, 'dual_arm/rearrange',
            execute_callback=guards.execute(self.execute_rearrange, Rearrange.Result, 'dual_arm/rearrange'),
            goal_callback=lambda goal: GoalResponse.ACCEPT,
            cancel_callback=lambda goal_handle: CancelResponse.ACCEPT, callback_group=servers)
        self.publish_status(DiagnosticStatus.OK, 'idle')
        self.health.ready()
        self.get_logger().info(f'ready (method {self.method})')

    def destroy_node(self) -> None:
        self._listener.close()
        super().destroy_node()

    def confirm_executor(self) -> None:
        """One service round trip with the executor node before the first joint action.

        wait_for_server shows that this node sees the executor's request readers, not that the
        executor has matched this node's response readers yet: a goal sent in between is executed,
        but its acceptance can be dropped ("failed to send response (timeout)"), and the scheduler
        would give up on a goal that moves the cell. A reply from the executor's parameter services,
        whose client this node created after the action client, shows that discovery has come back
        this way. A request can itself be lost while discovery is under way (a restarted executor,
        whose dead predecessor lingers on the graph until its lease expires), so it is resent every
        CONFIRM_RESEND_S until one is answered or server_wait_s has passed. An executor without
        them (another implementation of the action, a remapped name: no node "executor" here) is
        not refused: the check is skipped with a warning after EXECUTOR_PARAMS_WAIT_S.
        """
        # the executor node on the graph has parameter services (every rclpy node does): a
        # restarted one can take seconds to show them, and a goal sent before can be lost
        executor_node_seen = ('executor', self.get_namespace()) in self.get_node_names_and_namespaces()
        wait_s = self.server_wait_s if executor_node_seen else min(self.server_wait_s, EXECUTOR_PARAMS_WAIT_S)
        if not self.executor_params.wait_for_services(timeout_sec=wait_s):
            self.get_logger().warning('no parameter services of node "executor": sending goals without '
                                      'the discovery round trip', once=True)
            return
        call_resending(lambda: self.executor_params.get_parameters(['use_sim_time']), self.server_wait_s,
                       'the executor (parameter round trip)', CONFIRM_RESEND_S)

    # ------------------------------------------------------------------ the cell's clock
    def on_clock(self, _msg) -> None:
        self._clock_received_s = time.monotonic()

    def motion_now_s(self) -> float:
        """What a joint action's time limit runs on: under use_sim_time the cell's clock, which a
        paused cell stops, at wall rate while /clock is silent (core.clocks.MotionClock); else
        wall seconds."""
        if not self.get_clock().ros_time_is_active:
            return time.monotonic()
        alive = time.monotonic() - self._clock_received_s <= self._motion_clock.silent_s
        return self._motion_clock.now_s(self.get_clock().now().nanoseconds * 1e-9, alive)

    def motion_clock_name(self) -> str:
        return "s on the cell's clock" if self.get_clock().ros_time_is_active else 's wall clock'

    # ------------------------------------------------------------------ parameters and state
    LIMITS = {'server_wait_s': float, 'predictor_timeout_s': float, 'executor_timeout_s': float,
              'max_step_backs': int, 'planning_time_limit_s': float}

    def read_limits(self) -> None:
        for name, kind in self.LIMITS.items():
            setattr(self, name, kind(self.get_parameter(name).value))

    def on_set_parameters(self, params) -> SetParametersResult:
        """Validate every change first, then apply them all: a new limit holds from the next
        request or goal on (a running rearrangement keeps the limits it started with)."""
        updates = {}
        for param in params:
            if param.name == 'method':
                try:
                    updates['method'] = check_method(param.value)
                except ValueError as error:
                    return SetParametersResult(successful=False, reason=str(error))
            elif param.name == 'planning_budget':
                try:
                    updates['work_budget'] = budget_of(param.value)
                except ValueError as error:
                    return SetParametersResult(successful=False, reason=str(error))
            elif param.name in self.LIMITS:
                value = self.LIMITS[param.name](param.value)
                if param.name.endswith('_s') and value <= 0:
                    return SetParametersResult(successful=False, reason=f'{param.name} must be > 0')
                if param.name == 'max_step_backs' and value < 0:
                    return SetParametersResult(successful=False, reason='max_step_backs must be >= 0')
                updates[param.name] = value
        for name, value in updates.items():
            setattr(self, name, value)
        return SetParametersResult(successful=True)

    def on_workspace_state(self, msg: WorkspaceState) -> None:
        with self._state_lock:
            self._latest_state = msg
        self.prefetch(msg)

    def prefetch(self, state: WorkspaceState) -> None:
        """Fetch a scenario's tables when it first appears on workspace/state, in the background,
        as the cost predictor prepares it then: the first plan or goal on it finds them kept (and
        one sent meanwhile waits for them instead of asking twice). A state the predictor refuses
        is left for the requests to refuse with their message."""
        tasks = scenario_tasks(state)
        with self._models_lock:
            if not tasks or tasks == self._prefetched_tasks or tasks in self._key_by_tasks:
                return
            self._prefetched_tasks = tasks
            self._fetches[tasks] = in_background(self._prefetch, state, tasks)

    def _prefetch(self, state: WorkspaceState, tasks: tuple) -> None:
        try:
            self._fetch_model(state)
            self.health.count('tables_prefetched')
        except (GoalRejected, TableRequestError, ValueError, KeyError) as error:
            self.get_logger().debug(f'tables of workspace/state not prefetched: {error}')
        finally:
            with self._models_lock:
                self._fetches.pop(tasks, None)

    def wait_for_prefetch(self, state: WorkspaceState, should_stop=None) -> None:
        """Wait while the state's scenario tables are on their way (`prefetch`); StopRequested when
        should_stop() turns true meanwhile."""
        with self._models_lock:
            fetch = self._fetches.get(scenario_tasks(state))
        while fetch is not None and not fetch.done():
            if should_stop is not None and should_stop():
                raise StopRequested('canceled while the cost tables were on their way')
            with contextlib.suppress(TimeoutError):
                fetch.result(timeout=0.1)

    def live_state(self) -> WorkspaceState:
        deadline = time.monotonic() + self.server_wait_s
        while time.monotonic() < deadline:
            with self._state_lock:
                if self._latest_state is not None:
                    return self._latest_state
            time.sleep(0.05)
        raise GoalRejected('no workspace state received on workspace/state (is the simulator or '
                           'the cell driver running?)')

    def publish_status(self, level: bytes, message: str, **values) -> None:
        status = DiagnosticStatus(level=level, name='scheduler', message=message,
                                  hardware_id=self.get_fully_qualified_name())
        status.values = [KeyValue(key=k, value=str(v)) for k, v in values.items()]
        self.status_pub.publish(status)
        self.health.set_busy(message in BUSY_STATUSES)
        if level == DiagnosticStatus.ERROR:
            self.health.error(message)

    # ------------------------------------------------------------------ the cost tables
    def call_tables(self, request: PredictCostTables.Request, should_stop=None) -> PredictCostTables.Response:
        """One PredictCostTables answer (from a worker thread); GoalRejected when the predictor
        is not there, goes away or does not answer in time. The request is sent again every
        TABLES_RESEND_S until answered (see call_resending): the predictor serves its requests one
        at a time from a cache of prepared scenarios, so a repeat is answered cheaply."""
        if not self.tables_client.service_is_ready() and \
                not self.tables_client.wait_for_service(timeout_sec=self.server_wait_s):
            raise GoalRejected(f'cost predictor unavailable: no cost_predictor/predict_cost_tables '
                               f'service within {self.server_wait_s:.1f} s')
        return call_resending(lambda: self.tables_client.call_async(request), self.predictor_timeout_s,
                              'the cost predictor', TABLES_RESEND_S, should_stop,
                              self.tables_client.service_is_ready, self.tables_client.remove_pending_request)

    def table_model(self, state: WorkspaceState, should_stop=None) -> TableCostModel:
        """`_fetch_model`, after the scenario's prefetched tables are in (`prefetch`)."""
        self.wait_for_prefetch(state, should_stop)
        return self._fetch_model(state, should_stop)

    def _fetch_model(self, state: WorkspaceState, should_stop=None) -> TableCostModel:
        """The cost model of the state's scenario: the one an earlier plan or goal built, with every
        table and transit answer it fetched, while the predictor names the scenario by the same key
        (same predictor process, same tasks); else a new one, kept for the next. The key is asked
        for with the whole state on every plan and goal: the predictor's validator (the one
        validator, on the cell this process does not load) checks each request's state, joint
        limits, NaNs and held boxes included, before anything is planned on it."""
        call = lambda request: self.call_tables(request, should_stop)  # noqa: E731
        source = ServiceTransitSource(call, state, len(state.tasks))
        key = source.key()
        with self._models_lock:
            model = self._models.pop(key, None)
        if model is None:
            model = TableCostModel(source.scenario_tables(), source)
        else:
            source.cell_hash = model.source.cell_hash
            model.source = source      # asks with this request's state and stop
        tasks = scenario_tasks(state)
        with self._models_lock:
            self._models[key] = model  # most recently used last
            self._key_by_tasks[tasks] = key
            while len(self._models) > KEPT_SCENARIO_MODELS:
                self._models.pop(next(iter(self._models)))
            self._key_by_tasks = {t: k for t, k in self._key_by_tasks.items() if k in self._models}
        return model

    def kept_model(self, state: WorkspaceState) -> TableCostModel | None:
        """The kept model whose scenario had this state's tasks when the predictor last named it:
        a guess, until the predictor confirms the state (`plan_confirmed`)."""
        tasks = scenario_tasks(state)
        with self._models_lock:
            return self._models.get(self._key_by_tasks.get(tasks))

    def plan_confirmed(self, state: WorkspaceState, plan_on):
        """``plan_on(context)`` for the state, answered only once the cost predictor has validated
        the state and named its scenario (`table_model`). On a scenario whose model is kept the
        plan is made while that round trip is on its way, and kept when the predictor names the
        same model; its refusal of the state is the answer whatever the plan did, and another model
        (a restarted predictor) is planned on again. Returns (context, plan)."""
        self.wait_for_prefetch(state)
        guess = self.kept_model(state)
        if guess is None:
            context = RearrangementContext(self, state, [])
            return context, plan_on(context)
        confirmed = in_background(self.table_model, state)
        try:
            context = RearrangementContext(self, state, [], model=guess)
            plan, refused = plan_on(context), None
        except (GoalRejected, TableRequestError, ValueError, KeyError) as error:
            plan, refused = None, error
        model = confirmed.result()   # raises the predictor's refusal of the state
        if model is not guess:
            context = RearrangementContext(self, state, [], model=model)
            return context, plan_on(context)
        if refused is not None:
            raise refused
        self.health.count('plans_before_confirmation')
        return context, plan

    # ------------------------------------------------------------------ dual_arm/plan
    def on_plan(self, request: PlanSchedule.Request, response: PlanSchedule.Response):
        self.health.count('plan_requests')
        arrived_s = time.perf_counter()   # a wait for the scenario's tables comes out of the budgets
        try:
            method = check_method(request.method or self.method)
            state = request.state if (request.state.tasks or request.state.arms) else self.live_state()
            context, plan = self.plan_confirmed(state, lambda context: run_planning(   # refuses a box held
                context.instance, context.model, self.make_allocator(method, context.cell_hash),
                config=PlanningConfig(time_limit_s=self.planning_time_limit_s), start=context.start,
                started_s=arrived_s))
            model = context.model
        except (GoalRejected, TableRequestError, ValueError, KeyError) as error:
            response.success, response.message = False, str(error)
            return response
        response.success = plan.success
        response.message = plan.reason or (f'{len(plan.steps)} joint actions, predicted '
                                           f'{plan.predicted_cost_s:.3f} s')
        response.schedule = self.schedule_msg(context, method, plan.planning_time_s, plan.predicted_cost_s,
                                              [(l, r, None) for l, r in plan.steps], model)
        return response

    @property
    def allocator_model(self) -> str:
        return self.get_parameter('allocator_model').value

    def make_allocator(self, method: str, cell_hash: str):
        """`methods.make_allocator`, warning once per checkpoint when an RL allocator was trained
        on another cell's costs (allowed: `learning.cell_binding`); the cell's hash comes with the
        cost predictor's tables (this node loads no cell). `allocator_model` '' = the shipped
        allocator of that cell where one ships (models/cells.json), else the default cell's. The
        budget is `planning_budget`'s at this moment."""
        budget = self.work_budget
        if method.partition('+')[0] not in ALLOCATOR_METHODS:
            return make_allocator(method, budget=budget)
        model = self.allocator_model or str(shipped_model('allocator.pt', cell_hash))
        if model not in self._cell_checked:
            from dual_arm_scheduler.methods.rl import allocator_cell_warning

            warning = allocator_cell_warning(model, cell_hash)
            if warning:
                self.get_logger().warning(warning)
            self._cell_checked.add(model)
        return make_allocator(method, model, budget)

    def schedule_msg(self, context, method, planning_time_s, predicted_cost_s, steps, model) -> Schedule:
        """steps: (left index, right index, (transit_s, transfer_s) or None = look up in the model)."""
        msg = Schedule(method=method, planning_time=float(planning_time_s),
                       predicted_cost=float(predicted_cost_s))
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = context.state_msg.header.frame_id
        state = context.start
        n = context.instance.n
        for left, right, predicted in steps:
            if predicted is None:
                cells = (task_to_cell(left, n), task_to_cell(right, n))
                transit, _ = model.transit(*state.loc)
                transfer, _ = model.transfer(*state.loc)
                predicted = (transit[cells], transfer[cells])
                state = state.update(cells)
            msg.steps.append(JointAction(left_task=context.task_id(left), right_task=context.task_id(right),
                                         predicted_transit=float(predicted[0]),
                                         predicted_transfer=float(predicted[1])))
        return msg

    # ------------------------------------------------------------------ dual_arm/rearrange
    def execute_rearrange(self, goal_handle):
        self.health.count('rearrange_goals')
        if not self._busy.acquire(blocking=False):
            return self.abort(goal_handle, 'another rearrangement is running: wait for it or cancel it')
        try:
            return self.rearrange(goal_handle)
        finally:
            self._busy.release()

    def rearrange(self, goal_handle):
        try:
            return self._rearrange(goal_handle)
        except Exception as error:   # a defect: the goal still ends, with a message
            self.get_logger().error(f'rearrange failed: {error!r}\n{traceback.format_exc()}')
            return self.abort(goal_handle, f'scheduler error: {error!r}')

    def _rearrange(self, goal_handle):
        goal = goal_handle.request
        should_stop = lambda: goal_handle.is_cancel_requested  # noqa: E731
        arrived_s = time.perf_counter()   # as in on_plan: the first plan's budgets count from here
        try:
            method = check_method(goal.method or self.method)
            task_ids = [int(t) for t in goal.task_ids]
            context = RearrangementContext(self, self.live_state(), task_ids, allow_held=True,
                                           should_stop=should_stop)
        except StopRequested:   # canceled while the tables were on their way: nothing moved
            return self.abort(goal_handle, 'canceled while waiting for the cost predictor', canceled=True)
        except (GoalRejected, TableRequestError, ValueError, KeyError) as error:
            return self.abort(goal_handle, str(error))
        model = context.model
        try:
            if not self.execute_client.wait_for_server(timeout_sec=self.server_wait_s):
                raise GoalRejected(f'executor unavailable: no executor/execute_joint_action action '
                                   f'server within {self.server_wait_s:.1f} s')
            self.confirm_executor()
            allocator = self.make_allocator(method, context.cell_hash)
            placed = None
            if context.held() != (IDLE, IDLE):
                placed, context = self.place_held(context, task_ids, should_stop)
                model, arrived_s = context.model, None   # the placing's motion is no planning wait
        except (GoalRejected, TableRequestError, ValueError, KeyError) as error:
            return self.abort(goal_handle, str(error))
        except (ExecutionAborted, StopRequested) as error:
            canceled = isinstance(error, StopRequested)
            return self.abort(goal_handle, 'canceled while placing the held box(es)' if canceled else
                              f'placing the held box(es) failed: {error}', canceled=canceled)
        self.publish_status(DiagnosticStatus.OK, 'running', method=method)
        executor = RosJointActionExecutor(self, context, should_stop)
        t0 = time.perf_counter()
        try:
            result = run_online(context.instance, model, allocator, executor,
                                OnlineConfig.from_limits(self.max_step_backs, self.planning_time_limit_s),
                                start=context.start,
                                on_step=lambda r: self.publish_feedback(goal_handle, r),
                                should_stop=should_stop, started_s=arrived_s)
        except StopRequested:  # canceled while waiting for the cost predictor (no motion under way)
            return self.abort(goal_handle, 'canceled while waiting for the cost predictor', canceled=True)
        except (GoalRejected, TableRequestError) as error:  # the predictor vanished mid-run
            return self.abort(goal_handle, str(error))
        if placed is not None:
            result.steps.insert(0, placed)
        self.get_logger().info(f'rearrangement {"done" if result.success else "ended"} in '
                               f'{time.perf_counter() - t0:.1f} s: {result.reason or "ok"}')
        return self.finish(goal_handle, context, method, result, model)

    def place_held(self, context: 'RearrangementContext', task_ids: list[int], should_stop):
        """A box left in a gripper (a canceled or failed transfer): its placing is the first joint
        action; then the context is rebuilt from the workspace state that shows it placed.
        Returns (the executed step, the new context); ExecutionAborted when placing failed."""
        held = context.held()
        self.get_logger().info(f'placing the held box(es) first: left {held[0]}, right {held[1]}')
        outcome = RosJointActionExecutor(self, context, should_stop).place_held(held)
        if not outcome.feasible:
            raise ExecutionAborted(f'the held box(es) {held} cannot be placed: {outcome.reason}',
                                   cell_moved=False)
        state = self.wait_state(lambda msg: all(arm.holding == IDLE for arm in msg.arms),
                                'workspace/state showing the held box(es) placed')
        wanted = [t for t in task_ids if t not in held]
        if task_ids and not wanted:
            raise GoalRejected('nothing left to do: the held box(es) were the tasks asked for, and are placed')
        new_context = RearrangementContext(self, state, wanted, should_stop=should_stop)
        indices = tuple(IDLE if h == IDLE else new_context.index_of(h) for h in held)
        return OnlineStep(indices[0], indices[1], float('nan'), float('nan'), float(outcome.cost_s)), new_context

    def wait_state(self, predicate, what: str) -> WorkspaceState:
        """The first workspace state (the latest, then newer ones) satisfying predicate, bounded."""
        deadline = time.monotonic() + self.server_wait_s
        while time.monotonic() < deadline:
            with self._state_lock:
                msg = self._latest_state
            if msg is not None and predicate(msg):
                return msg
            time.sleep(0.02)
        raise GoalRejected(f'no {what} within {self.server_wait_s:.1f} s')

    def publish_feedback(self, goal_handle, result: OnlineResult) -> None:
        feedback = Rearrange.Feedback(step=len(result.steps), step_backs=result.step_backs,
                                      cost_so_far=float(sum(s.cost_s for s in result.steps)))
        feedback.tasks_done = sum((s.left_task >= 0) + (s.right_task >= 0) for s in result.steps)
        goal_handle.publish_feedback(feedback)

    def finish(self, goal_handle, context, method: str, result: OnlineResult, model):
        steps = [(s.left_task, s.right_task, (s.predicted_transit_s, s.predicted_transfer_s))
                 for s in result.steps]
        schedule = self.schedule_msg(context, method, result.planning_time_s, result.predicted_cost_s,
                                     steps, model)
        self.schedule_pub.publish(schedule)
        message = result.reason or (f'done: {len(result.steps)} joint actions, total cost '
                                    f'{result.total_cost_s:.3f} s, {result.step_backs} step-backs')
        if not result.success and result.cell_moved_on_abort:
            message = f'{message} (the cell moved: the next goal starts from workspace/state)'
        out = Rearrange.Result(success=result.success, message=message, executed=schedule,
                               total_cost=float(result.total_cost_s), step_backs=result.step_backs)
        if result.success:
            goal_handle.succeed()
            self.publish_status(DiagnosticStatus.OK, 'done', total_cost_s=f'{result.total_cost_s:.2f}',
                                step_backs=result.step_backs)
        elif result.reason == 'canceled':
            goal_handle.canceled()
            self.publish_status(DiagnosticStatus.WARN, 'canceled')
        else:
            goal_handle.abort()
            self.publish_status(DiagnosticStatus.ERROR, f'failed: {message}')
        return out

    def abort(self, goal_handle, message: str, canceled: bool = False):
        self.get_logger().warning(f'rearrange goal {"canceled" if canceled else "aborted"}: {message}')
        self.publish_status(DiagnosticStatus.WARN if canceled else DiagnosticStatus.ERROR, message)
        if canceled:
            goal_handle.canceled()
        else:
            goal_handle.abort()
        return Rearrange.Result(success=False, message=message)


def main(args=None) -> int:
    return run_node(SchedulerNode, 'scheduler', args, threads=4, specs=SPECS, purpose=purpose_of(__doc__))


if __name__ == '__main__':
    sys.exit(main())
