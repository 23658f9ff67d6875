"""Callback guards: a bad request never kills a node, and a stopping node ends its goals first.

Every service callback of the suite is wrapped by `CallbackGuards.service` and every action
execute callback by `CallbackGuards.execute`. Whatever a request makes a callback raise becomes a
failed response (`success = false`, `message` naming the error) and the node keeps serving. An
execute callback sees the goal through a handle whose `is_cancel_requested` is also true once the
node is stopping (SIGINT / SIGTERM, see `main.run_node`), so the node's own cancel path stops the
motion or the plan; the goal then ends ABORTED with a message saying the node stopped, because a
goal nobody asked to cancel cannot end CANCELED. A callback that returns without a final state
gets one too (ABORTED, or CANCELED when a cancel was asked), never rclpy's empty "assuming aborted".
"""
from __future__ import annotations

import threading
import time
import traceback
from typing import Any, Callable

from action_msgs.msg import GoalStatus


def _error_text(error: BaseException) -> str:
    """One line: the exception's type and its first line (never a traceback)."""
    text = str(error).strip().splitlines()[0] if str(error).strip() else ''
    return f'{type(error).__name__}: {text}' if text else type(error).__name__


class StoppableGoal:
    """A ServerGoalHandle seen through the node's stop flag (every other attribute passes through)."""

    def __init__(self, handle, stopping: threading.Event) -> None:
        self._handle = handle
        self._stopping = stopping

    def __getattr__(self, name: str) -> Any:
        return getattr(self._handle, name)

    @property
    def is_cancel_requested(self) -> bool:
        return self._handle.is_cancel_requested or self._stopping.is_set()

    def canceled(self) -> None:
        """CANCELED when a client asked; ABORTED when the node's stop did (EXECUTING -> CANCELED is
        not a transition of the action goal state machine)."""
        if self._handle.is_cancel_requested:
            self._handle.canceled()
        else:
            self._handle.abort()


class CallbackGuards:
    """One per node: wraps its service and execute callbacks and knows the goals in flight."""

    def __init__(self, node) -> None:
        self._node = node
        self.stopping = threading.Event()
        self.stop_reason = ''
        self._lock = threading.Lock()
        self._in_flight = 0

    def stop(self, reason: str) -> None:
        """Make every goal in flight stop (its cancel path runs) and report `reason`."""
        self.stop_reason = reason
        self.stopping.set()

    @property
    def goals_in_flight(self) -> int:
        with self._lock:
            return self._in_flight

    def wait_idle(self, timeout_s: float, spin_once: Callable[[], None] | None = None) -> bool:
        """True once no goal runs (spinning meanwhile, so their results reach the clients)."""
        deadline = time.monotonic() + timeout_s
        while self.goals_in_flight and time.monotonic() < deadline:
            if spin_once is not None:
                spin_once()
            else:
                time.sleep(0.02)
        return self.goals_in_flight == 0

    def service(self, callback: Callable, name: str) -> Callable:
        """A service callback that answers `success = false` and a message on any exception."""
        def guarded(request, response):
            try:
                return callback(request, response)
            except Exception as error:  # noqa: BLE001 - any input, any defect: answer, keep serving
                message = f'{name} failed: {_error_text(error)}'
                self._node.get_logger().error(f'{message}\n{traceback.format_exc()}')
                if hasattr(response, 'success'):
                    response.success = False
                if hasattr(response, 'message'):
                    response.message = message
                return response
        return guarded

    def execute(self, callback: Callable, result_type: type, name: str) -> Callable:
        """An action execute callback that always ends its goal with a final state and a message."""
        def guarded(goal_handle):
            with self._lock:
                self._in_flight += 1
            try:
                goal = StoppableGoal(goal_handle, self.stopping)
                try:
                    result = callback(goal)
                except Exception as error:  # noqa: BLE001
                    message = f'{name} failed: {_error_text(error)}'
                    self._node.get_logger().error(f'{message}\n{traceback.format_exc()}')
                    result = result_type()
                    result.message = message
                if result is None:
                    result = result_type()
                if goal_handle.is_active:
                    goal.canceled() if goal.is_cancel_requested else goal_handle.abort()
                if (self.stopping.is_set() and not goal_handle.is_cancel_requested
                        and goal_handle.status != GoalStatus.STATUS_SUCCEEDED):
                    detail = f': {result.message}' if result.message else ''
                    result.message = f'{self.stop_reason or "node stopping"} while the goal ran{detail}'
                elif not result.message:
                    result.message = f'{name} ended without a message'
                return result
            finally:
                with self._lock:
                    self._in_flight -= 1
        return guarded


def guards_of(node) -> CallbackGuards:
    """The node's guards, made on first use (so a node needs no base class for them)."""
    guards = getattr(node, '_callback_guards', None)
    if guards is None:
        guards = CallbackGuards(node)
        node._callback_guards = guards
    return guards
