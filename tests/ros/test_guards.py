"""The callback guard every service and action callback runs through, on stand-in goal handles.

The DDS side (a real simulator refusing bad bytes, a stopping scheduler's goal) is in
test_faults.py; here each rule of the guard is pinned without processes.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass, field

from action_msgs.msg import GoalStatus

from dual_arm_msgs.action import Rearrange
from dual_arm_msgs.srv import LoadScenario
from dual_arm_sim.ros.guards import CallbackGuards


class _Logger:
    def __init__(self):
        self.errors: list[str] = []

    def error(self, text: str) -> None:
        self.errors.append(text)


class _Node:
    def __init__(self):
        self.logger = _Logger()

    def get_logger(self):
        return self.logger


@dataclass
class _Handle:
    """What the guard uses of rclpy's ServerGoalHandle, with its state machine's transitions."""

    cancel_requested: bool = False
    status: int = GoalStatus.STATUS_EXECUTING
    calls: list[str] = field(default_factory=list)

    @property
    def is_cancel_requested(self) -> bool:
        return self.cancel_requested

    @property
    def is_active(self) -> bool:
        return self.status == GoalStatus.STATUS_EXECUTING

    def abort(self) -> None:
        assert self.is_active
        self.status = GoalStatus.STATUS_ABORTED

    def succeed(self) -> None:
        assert self.is_active
        self.status = GoalStatus.STATUS_SUCCEEDED

    def canceled(self) -> None:
        assert self.is_active and self.cancel_requested, 'EXECUTING -> CANCELED needs a cancel request'
        self.status = GoalStatus.STATUS_CANCELED


def test_a_service_callback_that_raises_answers_failure_in_one_line_and_logs_the_traceback():
    node = _Node()
    guards = CallbackGuards(node)

    def load(request, response):
        b'\xff'.decode('utf-8')

    response = guards.service(load, 'simulator/load_scenario')(LoadScenario.Request(),
                                                               LoadScenario.Response())
    assert response.success is False
    assert response.message.startswith('simulator/load_scenario failed: UnicodeDecodeError: ')
    assert '\n' not in response.message
    assert 'Traceback' in node.logger.errors[0]


def test_an_execute_callback_that_raises_or_forgets_the_state_still_ends_the_goal_with_a_message():
    guards = CallbackGuards(_Node())
    handle = _Handle()
    result = guards.execute(lambda goal: 1 / 0, Rearrange.Result, 'dual_arm/rearrange')(handle)
    assert handle.status == GoalStatus.STATUS_ABORTED
    assert result.message == 'dual_arm/rearrange failed: ZeroDivisionError: division by zero'
    handle = _Handle(cancel_requested=True)
    result = guards.execute(lambda goal: Rearrange.Result(), Rearrange.Result, 'dual_arm/rearrange')(handle)
    assert handle.status == GoalStatus.STATUS_CANCELED
    assert result.message == 'dual_arm/rearrange ended without a message'
    assert guards.goals_in_flight == 0


def test_a_stopping_node_makes_its_goal_take_the_cancel_path_and_end_aborted_with_the_reason():
    guards = CallbackGuards(_Node())
    started, release = threading.Event(), threading.Event()

    def execute(goal):
        started.set()
        assert release.wait(5.0)
        assert goal.is_cancel_requested        # the node's own cancel path runs
        goal.canceled()                         # what the executor does on a cancel
        return Rearrange.Result(message='canceled during transit; arms held')

    handle = _Handle()
    results = []
    worker = threading.Thread(target=lambda: results.append(
        guards.execute(execute, Rearrange.Result, 'dual_arm/rearrange')(handle)))
    worker.start()
    assert started.wait(5.0) and guards.goals_in_flight == 1
    assert not handle.is_cancel_requested
    guards.stop('scheduler stopping (SIGTERM)')
    release.set()
    assert guards.wait_idle(5.0)
    worker.join(5.0)
    assert handle.status == GoalStatus.STATUS_ABORTED         # nobody asked to cancel
    assert results[0].message == ('scheduler stopping (SIGTERM) while the goal ran: '
                                  'canceled during transit; arms held')


def test_a_goal_that_succeeds_while_the_node_stops_keeps_its_own_message():
    guards = CallbackGuards(_Node())
    guards.stop('executor stopping (SIGINT)')
    handle = _Handle()

    def execute(goal):
        goal.succeed()
        return Rearrange.Result(success=True, message='done')

    result = guards.execute(execute, Rearrange.Result, 'dual_arm/rearrange')(handle)
    assert handle.status == GoalStatus.STATUS_SUCCEEDED and result.message == 'done'
