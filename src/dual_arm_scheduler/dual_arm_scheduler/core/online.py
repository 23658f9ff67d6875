"""Online execution of a rearrangement in a real (or simulated) cell, step by step, with step-back.

`planning.run_planning` can revert a step because its executor only plans; a cell that has moved a
box cannot. Here every step is executed for real, so a failed joint action is masked at the state
where it failed and the method re-decides *from that real state*: the run resumes from where the
failure happened, never from scratch. The method plans the whole remainder on the cost model
(`run_planning` with the model executor, known failures banned), so the cell is never led into a
state the model already sees as a dead end; that plan is followed while its steps succeed (the
state is then the one the plan expected, and the model has not changed), and made again from the
real state after each failure. When the real cell reaches a dead end anyway (an arm resting where
it blocks every task left), both arms retreat home and the method re-decides from there.

The executor is anything with the `planning.Executor` interface: the motion-planning oracle in
tests and benchmarks, the ROS executor action in the scheduler node. Only an outcome that left the
cell as it was (infeasible, nothing moved) is a step-back; a failure after motion started, or a
goal the executor refused, raises `ExecutionAborted` and ends the run with the message: the run
never steps back into a state the cell is not in.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.planning import Allocator, Executor, PlanningConfig, Schedule, StepOutcome, run_planning
from dual_arm_scheduler.core.problem import RearrangementInstance, cost_matrix
from dual_arm_scheduler.core.state import HOME, IDLE, RearrangementState, cell_to_task, initial_state, task_to_cell


@dataclass(frozen=True)
class OnlineConfig:
    """Bounds of one online run.

    max_step_backs: failed joint actions tolerated before the run gives up.
    lookahead: planning bounds of each remainder plan (the first, and one after each failure).
    """

    max_step_backs: int = 20
    lookahead: PlanningConfig = PlanningConfig(max_step_backs=200, time_limit_s=30.0)

    def __post_init__(self) -> None:
        if self.max_step_backs < 0:
            raise ValueError(f'max_step_backs must be >= 0, got {self.max_step_backs}')

    @classmethod
    def from_limits(cls, max_step_backs: int, planning_time_limit_s: float) -> 'OnlineConfig':
        """The bounds the scheduler node runs with (its parameters), and `dual-arm-eval` too."""
        return cls(max_step_backs=int(max_step_backs), lookahead=PlanningConfig(time_limit_s=float(planning_time_limit_s)))


@dataclass
class OnlineStep:
    """One executed joint action (task indices, IDLE = -1) with predicted and measured costs."""

    left_task: int
    right_task: int
    predicted_transit_s: float
    predicted_transfer_s: float
    cost_s: float


@dataclass
class OnlineResult:
    success: bool
    reason: str
    steps: list[OnlineStep] = field(default_factory=list)
    return_home_s: float = 0.0
    step_backs: int = 0
    planning_time_s: float = 0.0       # allocator + lookahead, not execution
    predicted_cost_s: float = 0.0      # the first full plan's predicted cost
    state: RearrangementState | None = None
    cell_moved_on_abort: bool = False  # the run ended on a failure that moved the cell: re-sync

    @property
    def total_cost_s(self) -> float:
        return sum(s.cost_s for s in self.steps) + self.return_home_s


class StopRequested(Exception):
    """Raised by an executor when the run was canceled while a joint action was under way."""


class ExecutionAborted(Exception):
    """Raised by an executor when a joint action failed in a way a step-back cannot answer: it
    moved the cell (`cell_moved`: a controller, gripper or tolerance fault, a time out, a box
    possibly still held), or the executor refused the goal (its view of the cell differs from the
    plan's). The run stops there and says why, rather than guess the state; its `state` is then
    the last state the cell was known in, and the caller re-syncs from the real one."""

    def __init__(self, message: str, cell_moved: bool = True) -> None:
        super().__init__(message)
        self.cell_moved = cell_moved


def run_online(
    instance: RearrangementInstance,
    model: CostModel,
    allocator: Allocator,
    executor: Executor,
    config: OnlineConfig = OnlineConfig(),
    start: RearrangementState | None = None,
    on_step: Callable[[OnlineResult], None] | None = None,
    should_stop: Callable[[], bool] | None = None,
    started_s: float | None = None,
) -> OnlineResult:
    """Execute the whole rearrangement from `start`; see the module docstring. `started_s`: when
    the request arrived, for the first plan's budgets (`planning.run_planning`)."""
    state = initial_state(instance) if start is None else start
    result = OnlineResult(success=False, reason='', state=state)
    banned: dict[tuple, set[tuple[int, int]]] = {}
    retreated_from: set[bytes] = set()   # done sets at which the arms already went home
    first_plan = True
    remainder: list[tuple[int, int]] = []   # the last lookahead's plan, valid while steps go as planned
    while not state.complete:
        if should_stop is not None and should_stop():
            result.reason = 'canceled'
            return result
        if not remainder:
            t0 = time.perf_counter()
            plan = _plan_remainder(instance, model, allocator, state, banned, config, first_plan,
                                   started_s if first_plan else None)
            result.planning_time_s += time.perf_counter() - t0
            if first_plan:
                result.predicted_cost_s = plan.predicted_cost_s
                first_plan = False
            if not plan.success or not plan.steps:
                retreated = _attempt(lambda: _retreat_home(executor, state, result, retreated_from), result,
                                     'aborted on the retreat home')
                if retreated is None:
                    result.reason = result.reason or f'no feasible plan from the current state: {plan.reason}'
                    return result
                state = retreated
                continue
            remainder = list(plan.steps)
        action = _cells(remainder[0], instance.n)
        matrix = cost_matrix(instance, model, state)
        outcome = _attempt(lambda: executor.execute(state, action), result,
                           f'aborted at {_describe(action, instance)}')
        if outcome is None:
            return result
        if not outcome.feasible:
            banned.setdefault(state.key(), set()).add(action)
            remainder = []   # the method re-decides from here, the failed action masked
            result.step_backs += 1
            if result.step_backs > config.max_step_backs:
                result.reason = (f'step-back limit ({config.max_step_backs}) reached; last failure: '
                                 f'{_describe(action, instance)} {outcome.reason}')
                return result
            continue
        result.steps.append(OnlineStep(*remainder.pop(0), float(matrix.transit_s[action]),
                                       float(matrix.transfer_s[action]), float(outcome.cost_s)))
        state = state.update(action, outcome.cost_s)
        result.state = state
        if on_step is not None:
            on_step(result)
    return _return_home(executor, state, result)


def _plan_remainder(instance, model, allocator, state, banned, config, reset, started_s) -> Schedule:
    return run_planning(instance, model, allocator, config=config.lookahead, start=state,
                        banned=banned, reset_allocator=reset, started_s=started_s)


def _attempt(call, result: OnlineResult, aborted: str) -> StepOutcome | None:
    """Run an executor call; None (with result.reason set) when it was canceled or aborted."""
    try:
        return call()
    except StopRequested:
        result.reason = 'canceled'
    except ExecutionAborted as error:
        result.reason = f'{aborted}: {error}'
        result.cell_moved_on_abort = error.cell_moved
    return None


def _retreat_home(executor: Executor, state: RearrangementState, result: OnlineResult,
                  retreated_from: set[bytes]) -> RearrangementState | None:
    """A dead end in the real cell: an arm resting where it blocks every remaining task. A real
    step cannot be undone, but both arms can go home (a step (IDLE, IDLE) in the schedule) and the
    method re-decide from there; once per done set. None when that is not possible."""
    done_key = state.key()[0]
    if state.loc == (HOME, HOME) or done_key in retreated_from:
        return None
    retreated_from.add(done_key)
    outcome = executor.return_home(state)
    if not outcome.feasible:
        return None
    result.step_backs += 1
    result.steps.append(OnlineStep(IDLE, IDLE, 0.0, 0.0, float(outcome.cost_s)))
    state = state.at_locations((HOME, HOME), outcome.cost_s)
    result.state = state
    return state


def _return_home(executor: Executor, state: RearrangementState, result: OnlineResult) -> OnlineResult:
    home = _attempt(lambda: executor.return_home(state), result, 'aborted on the way home')
    if home is None:
        return result
    if not home.feasible:
        result.reason = f'return home failed ({home.reason})'
        return result
    result.return_home_s = float(home.cost_s)
    result.success = True
    return result


def _cells(step: tuple[int, int], n: int) -> tuple[int, int]:
    """Task indices (IDLE = -1) -> matrix cells (n = idle)."""
    return task_to_cell(step[0], n), task_to_cell(step[1], n)


def _describe(action: tuple[int, int], instance: RearrangementInstance) -> str:
    names = []
    for cell in action:
        task = cell_to_task(cell, instance.n)
        names.append('idle' if task == IDLE else f'task {instance.task_ids[task]}')
    return f'({names[0]}, {names[1]})'
