"""A minimal cell controller: how a work cell's supervisor calls the suite from rclpy.

    import rclpy
    from dual_arm_scheduler.ros.cell_controller import CellController

    rclpy.init()
    controller = CellController()
    plan = controller.plan(method='greedy')             # a schedule, nothing moves
    outcome = controller.rearrange(method='greedy')     # executes; blocks until done
    print(outcome.result.success, outcome.result.total_cost, outcome.result.step_backs)
    controller.destroy_node(); rclpy.shutdown()

Run as a program it rearranges every pending task and prints the result:
`python -m dual_arm_scheduler.ros.cell_controller --method greedy [--ros-args -r __ns:=/cell1]`.
"""
from __future__ import annotations

import argparse
import sys
from typing import Callable, Sequence

import rclpy
from rclpy.node import Node

from dual_arm_msgs.action import Rearrange
from dual_arm_msgs.srv import PlanSchedule
from dual_arm_scheduler.ros.action_client import RaceFreeActionClient


class CellControllerError(RuntimeError):
    """The suite did not answer (not running, wrong namespace, timed out)."""


class CellController(Node):
    """Client of `dual_arm/plan` and `dual_arm/rearrange`; spins itself while it waits."""

    def __init__(self, node_name: str = 'cell_controller', **kwargs):
        super().__init__(node_name, **kwargs)
        self.plan_client = self.create_client(PlanSchedule, 'dual_arm/plan')
        self.rearrange_client = RaceFreeActionClient(self, Rearrange, 'dual_arm/rearrange')

    def wait_for_suite(self, timeout_s: float = 60.0) -> None:
        if not self.rearrange_client.wait_for_server(timeout_sec=timeout_s):
            raise CellControllerError(f'no dual_arm/rearrange action server within {timeout_s:.0f} s')
        if not self.plan_client.wait_for_service(timeout_sec=timeout_s):
            raise CellControllerError(f'no dual_arm/plan service within {timeout_s:.0f} s')

    def _wait(self, future, timeout_s: float, what: str):
        rclpy.spin_until_future_complete(self, future, timeout_sec=timeout_s)
        if not future.done():
            raise CellControllerError(f'{what} did not answer within {timeout_s:.0f} s')
        return future.result()

    def plan(self, method: str = '', timeout_s: float = 120.0) -> PlanSchedule.Response:
        """A schedule for the live workspace state (PlanSchedule with an empty state)."""
        self.wait_for_suite(timeout_s)
        return self._wait(self.plan_client.call_async(PlanSchedule.Request(method=method)), timeout_s,
                          'dual_arm/plan')

    def send_rearrange(self, method: str = '', task_ids: Sequence[int] = (),
                       on_feedback: Callable[[Rearrange.Feedback], None] | None = None,
                       timeout_s: float = 60.0):
        """Send a Rearrange goal; returns the goal handle (for cancel) once accepted."""
        self.wait_for_suite(timeout_s)
        goal = Rearrange.Goal(method=method, task_ids=[int(t) for t in task_ids])
        feedback = (lambda msg: on_feedback(msg.feedback)) if on_feedback else None
        handle = self._wait(self.rearrange_client.send_goal_async(goal, feedback_callback=feedback),
                            timeout_s, 'dual_arm/rearrange')
        if not handle.accepted:
            raise CellControllerError('the scheduler rejected the rearrange goal')
        return handle

    def result(self, handle, timeout_s: float = 900.0):
        """Wait for a goal's outcome: `.status` (action_msgs/GoalStatus) and `.result`."""
        return self._wait(handle.get_result_async(), timeout_s, 'dual_arm/rearrange result')

    def cancel(self, handle, timeout_s: float = 30.0):
        return self._wait(handle.cancel_goal_async(), timeout_s, 'dual_arm/rearrange cancel')

    def rearrange(self, method: str = '', task_ids: Sequence[int] = (),
                  on_feedback: Callable[[Rearrange.Feedback], None] | None = None,
                  timeout_s: float = 900.0):
        """Execute a whole rearrangement and wait for its outcome."""
        return self.result(self.send_rearrange(method, task_ids, on_feedback), timeout_s)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--method', default='', help="method ('' = the scheduler's parameter)")
    parser.add_argument('--tasks', type=int, nargs='*', default=[], help='task ids (default: all pending)')
    args = parser.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    controller = CellController()
    try:
        outcome = controller.rearrange(args.method, args.tasks, on_feedback=lambda f: print(
            f'step {f.step}: {f.tasks_done} tasks done, {f.cost_so_far:.2f} s, {f.step_backs} step-backs',
            flush=True))
    except CellControllerError as error:
        print(f'cell_controller: {error}', file=sys.stderr)
        return 2
    finally:
        controller.destroy_node()
        rclpy.try_shutdown()
    result = outcome.result
    print(f'success={result.success} total_cost={result.total_cost:.2f} s '
          f'step_backs={result.step_backs} {result.message}')
    return 0 if result.success else 1


if __name__ == '__main__':
    sys.exit(main())
