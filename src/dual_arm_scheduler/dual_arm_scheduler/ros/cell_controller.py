"""A minimal cell controller: how a work cell's supervisor calls the suite from rclpy.

    import rclpy
    from dual_arm_scheduler.ros.cell_controller import CellController

    rclpy.init()
    controller = CellController()
    plan = controller.plan(method='greedy')             # a schedule, nothing moves
    outcome = controller.rearrange(method='greedy')     # executes; blocks until done
    print(outcome.result.success, outcome.result.total_cost, outcome.result.step_backs)
    controller.destroy_node(); rclpy.shutdown()

Run as a program (`dual-arm-cell-controller --help`) it rearranges every pending task (or the
`--tasks` given) and prints the result; `--plan-only` prints the schedule and moves nothing;
`--reset` first puts the cell back to its scenario's start (`simulator/reset`); `--namespace /cell1`
talks to the suite of that cell. Exit codes: 0 success, 1 the suite answered with a failure,
2 a usage error or the suite did not answer.
"""
from __future__ import annotations

import argparse
import sys
import time
from typing import Callable, Sequence

import rclpy
from rclpy.node import Node
from std_srvs.srv import Trigger

from dual_arm_msgs.action import Rearrange
from dual_arm_msgs.srv import PlanSchedule
from dual_arm_scheduler.ros.action_client import RaceFreeActionClient


class CellControllerError(RuntimeError):
    """The suite did not answer (not running, wrong namespace, timed out)."""


WAIT_SLICE_S = 0.25     # how often a wait looks at the watchdog


class CellController(Node):
    """Client of `dual_arm/plan` and `dual_arm/rearrange`; spins itself while it waits.

    `watchdog`, when given, is asked during every wait: a non-empty answer (why the suite cannot
    answer any more, e.g. its process exited) ends the wait at once with CellControllerError.
    """

    def __init__(self, node_name: str = 'cell_controller', watchdog: Callable[[], str] | None = None,
                 **kwargs):
        super().__init__(node_name, **kwargs)
        self.watchdog = watchdog or (lambda: '')
        self.plan_client = self.create_client(PlanSchedule, 'dual_arm/plan')
        self.reset_client = self.create_client(Trigger, 'simulator/reset')
        self.rearrange_client = RaceFreeActionClient(self, Rearrange, 'dual_arm/rearrange')

    def wait_for_suite(self, timeout_s: float = 60.0) -> None:
        self._wait_until(self.rearrange_client.server_is_ready, timeout_s,
                         f'no {self._name("dual_arm/rearrange")} action server')
        self._wait_until(self.plan_client.service_is_ready, timeout_s,
                         f'no {self._name("dual_arm/plan")} service')

    def _name(self, relative: str) -> str:
        return f"{self.get_namespace().rstrip('/')}/{relative}"

    def _check_watchdog(self) -> None:
        reason = self.watchdog()
        if reason:
            raise CellControllerError(reason)

    def _wait_until(self, ready: Callable[[], bool], timeout_s: float, what: str) -> None:
        """Spin in slices until `ready()`; CellControllerError on timeout or a watchdog's reason."""
        deadline = time.monotonic() + timeout_s    # how long the suite takes to answer: wall time
        while not ready():
            self._check_watchdog()
            if time.monotonic() > deadline:
                raise CellControllerError(f'{what} within {timeout_s:.0f} s')
            rclpy.spin_once(self, timeout_sec=WAIT_SLICE_S)

    def _wait(self, future, timeout_s: float, what: str):
        self._wait_until(future.done, timeout_s, f'{what} did not answer')
        return future.result()

    def reset(self, timeout_s: float = 30.0) -> Trigger.Response:
        """Put the cell back to its scenario's start (the simulator's `simulator/reset`)."""
        self._wait_until(self.reset_client.service_is_ready, timeout_s,
                         f'no {self._name("simulator/reset")} service')
        return self._wait(self.reset_client.call_async(Trigger.Request()), timeout_s, 'simulator/reset')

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


def parse_args(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='dual-arm-cell-controller', description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter,
                                     epilog='ROS arguments go after --ros-args (e.g. -r __ns:=/cell1).')
    parser.add_argument('--method', default='', help="method ('' = the scheduler's parameter)")
    parser.add_argument('--tasks', type=int, nargs='*', default=[], help='task ids (none = all pending)')
    parser.add_argument('--plan-only', action='store_true',
                        help='print the schedule dual_arm/plan gives; nothing moves')
    parser.add_argument('--reset', action='store_true',
                        help="first put the cell back to its scenario's start (simulator/reset)")
    parser.add_argument('--namespace', default='', help="the cell's namespace, e.g. /cell1 ('' = none)")
    parser.add_argument('--timeout-s', type=float, default=60.0,
                        help='how long to wait for the suite to appear [s]')
    args = parser.parse_args(argv)
    if args.namespace and not args.namespace.startswith('/'):
        parser.error(f'--namespace must be absolute (start with /), got {args.namespace!r}')
    if args.plan_only and args.tasks:
        parser.error('--plan-only plans every pending task: --tasks does not apply')
    if not args.timeout_s > 0:
        parser.error(f'--timeout-s must be > 0, got {args.timeout_s}')
    return args


def print_schedule(schedule, prefix: str = '') -> None:
    """One line per joint action (task ids, -1 = idle) and the predicted cost."""
    for k, step in enumerate(schedule.steps, start=1):
        print(f'{prefix}{k:2d}. left {step.left_task:3d}  right {step.right_task:3d}  predicted '
              f'{step.predicted_transit:5.2f} + {step.predicted_transfer:5.2f} s')
    print(f'{prefix}method {schedule.method}: predicted cost {schedule.predicted_cost:.2f} s, '
          f'planning time {schedule.planning_time:.2f} s')


def run(controller: CellController, args: argparse.Namespace) -> int:
    controller.wait_for_suite(args.timeout_s)
    if args.reset:
        answer = controller.reset(args.timeout_s)
        print(f'reset: success={answer.success} {answer.message}')
        if not answer.success:
            return 1
    if args.plan_only:
        plan = controller.plan(args.method, timeout_s=max(args.timeout_s, 120.0))
        if not plan.success:
            print(f'plan failed: {plan.message}')
            return 1
        print_schedule(plan.schedule)
        return 0
    outcome = controller.rearrange(args.method, args.tasks, on_feedback=lambda f: print(
        f'step {f.step}: {f.tasks_done} tasks done, {f.cost_so_far:.2f} s, {f.step_backs} step-backs',
        flush=True))
    result = outcome.result
    print(f'success={result.success} total_cost={result.total_cost:.2f} s '
          f'step_backs={result.step_backs} {result.message}')
    return 0 if result.success else 1


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv if argv is None else argv
    args = parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    rclpy.init(args=argv)
    controller = CellController(namespace=args.namespace or None)
    try:
        return run(controller, args)
    except CellControllerError as error:
        print(f'cell_controller: {error}', file=sys.stderr)
        return 2
    finally:
        controller.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
