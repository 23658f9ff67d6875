"""An rclpy ActionClient without the lost-response race of rclpy's (ros2/rclpy#1123).

rclpy's ActionClient sends a goal (cancel, result) request and only then records its sequence
number. When another executor thread takes the response in between, the response is dropped with
"Ignoring unexpected goal response. There may be more than one action server..." and the future
never completes: the goal runs, but the caller waits for an answer until its timeout. It happened
here when a test sent a goal from its own thread while a MultiThreadedExecutor spun the client,
and the scheduler's executor client is spun by a MultiThreadedExecutor too. The fix merged
upstream (ros2/rclpy#1308, backported in #1517/#1519) serializes the requests and the taking of
responses with one lock; the Jazzy wheels here predate it, so this subclass does the same.
"""

from __future__ import annotations

import threading

from rclpy.action import ActionClient


class RaceFreeActionClient(ActionClient):
    """`rclpy.action.ActionClient`, with each request recorded before its response can be taken."""

    def __init__(self, *args, **kwargs) -> None:
        self._request_lock = threading.Lock()   # first: a spinning executor may take data at once
        super().__init__(*args, **kwargs)

    def send_goal_async(self, goal, feedback_callback=None, goal_uuid=None):
        with self._request_lock:
            return super().send_goal_async(goal, feedback_callback, goal_uuid)

    def _cancel_goal_async(self, goal_handle):
        with self._request_lock:
            return super()._cancel_goal_async(goal_handle)

    def _get_result_async(self, goal_handle):
        with self._request_lock:
            return super()._get_result_async(goal_handle)

    def take_data(self):
        # a response taken under the lock belongs to a request whose sequence number is recorded
        with self._request_lock:
            return super().take_data()
