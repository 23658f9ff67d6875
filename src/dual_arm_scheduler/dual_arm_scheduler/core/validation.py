"""The one validator of an incoming workspace state (ROS-free): what a request may claim.

A `WorkspaceSnapshot` (built by the nodes' conversion layer from a WorkspaceState message) is
checked before any core sees it, so a bad request is answered with one line naming the culprit
instead of an internal error of whichever algorithm meets it first. The boxes must make a valid
scenario of this cell (`dual_arm_sim.scenario`'s rules: finite poses, positive sizes, no overlap,
resting on the table top), the joints must be the cell's, finite and within their limits, and what
the arms hold must agree with the task statuses (a held task is ACTIVE, an ACTIVE task is held).
Reachability (IK) is left to the planners, which answer it per task.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from dual_arm_scheduler.core.execution import ACTIVE, ARM_NAMES, STATUS_NAMES, WorkspaceSnapshot
from dual_arm_sim.motion import IDLE
from dual_arm_sim.scenario import Scenario, ScenarioError, Task, check_on_table, validate_scenario
from dual_arm_sim.trajectory import JointLimits

JOINT_LIMIT_SLACK_RAD = 0.01   # a measured position may sit this far beyond a limit (sensor noise)


class InvalidWorkspaceState(ValueError):
    """A workspace state no core should see; the message is one line naming what is wrong."""


@dataclass(frozen=True)
class WorkspaceRules:
    """What the cell allows: its table and its joints with their position limits."""

    table: object                 # dual_arm_sim.cell.TableConfig
    limits: JointLimits
    max_tasks: int = 200

    @classmethod
    def from_cell(cls, cell, max_tasks: int = 200) -> 'WorkspaceRules':
        return cls(cell.config.table, JointLimits.from_cell(cell), max_tasks)


def validate_workspace_state(snapshot: WorkspaceSnapshot, rules: WorkspaceRules) -> None:
    """InvalidWorkspaceState naming the first problem; None when the state is fit to plan from."""
    check_task_count(len(snapshot.tasks), rules)
    problem = _tasks_problem(snapshot.tasks, rules.table)
    if problem:
        raise InvalidWorkspaceState(f'workspace state: {problem}')
    _check_joints(snapshot, rules.limits)
    _check_held(snapshot)


def check_task_count(n: int, rules: WorkspaceRules) -> None:
    """InvalidWorkspaceState unless 1 <= n <= rules.max_tasks."""
    if n == 0:
        raise InvalidWorkspaceState('workspace state: it has no tasks')
    if n > rules.max_tasks:
        raise InvalidWorkspaceState(f'workspace state: {n} tasks is more than the {rules.max_tasks} '
                                    'allowed (max_tasks)')


@functools.lru_cache(maxsize=16)
def _tasks_problem(tasks: tuple[Task, ...], table) -> str:
    """The first problem of the boxes ('' = none); cached, since a scenario's requests repeat it."""
    try:
        validate_scenario(Scenario(tasks=tasks, seed=None, cell_hash=''))
        check_on_table(tasks, table)
    except ScenarioError as error:
        return str(error)
    return ''


def _check_joints(snapshot: WorkspaceSnapshot, limits: JointLimits) -> None:
    names = set(snapshot.joint_names)
    missing = [name for name in limits.joint_names if name not in names]
    if missing:
        raise InvalidWorkspaceState(f'workspace state: joint {missing[0]} missing')
    unknown = sorted(names - set(limits.joint_names))
    if unknown:
        raise InvalidWorkspaceState(f'workspace state: joint {unknown[0]} is not a joint of this cell')
    q = snapshot.configuration(limits.joint_names)
    for k, name in enumerate(limits.joint_names):
        if not np.isfinite(q[k]):
            raise InvalidWorkspaceState(f'workspace state: joint {name} position is {q[k]}')
        if not limits.lower[k] - JOINT_LIMIT_SLACK_RAD <= q[k] <= limits.upper[k] + JOINT_LIMIT_SLACK_RAD:
            raise InvalidWorkspaceState(
                f'workspace state: joint {name} at {q[k]:.3f} rad is beyond its limits '
                f'[{limits.lower[k]:.3f}, {limits.upper[k]:.3f}] rad')


def _check_held(snapshot: WorkspaceSnapshot) -> None:
    status = dict(zip(snapshot.task_ids, snapshot.status))
    held = [h for h in snapshot.holding if h != IDLE]
    if len(held) == 2 and held[0] == held[1]:
        raise InvalidWorkspaceState(f'workspace state: both arms hold task id {held[0]}')
    for arm, task_id in enumerate(snapshot.holding):
        if task_id != IDLE and status[task_id] != ACTIVE:
            raise InvalidWorkspaceState(
                f'workspace state: the {ARM_NAMES[arm]} arm holds task id {task_id}, which is '
                f'{STATUS_NAMES[status[task_id]]} (a held task is ACTIVE)')
    for task_id, value in status.items():
        if value == ACTIVE and task_id not in held:
            raise InvalidWorkspaceState(f'workspace state: task id {task_id} is ACTIVE but no arm holds it')
