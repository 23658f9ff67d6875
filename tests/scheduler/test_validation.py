"""The one workspace-state validator: each bad claim of a request gets its own one-line message."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dual_arm_scheduler.core.execution import ACTIVE, DONE, PENDING, WorkspaceSnapshot
from dual_arm_scheduler.core.validation import (InvalidWorkspaceState, WorkspaceRules,
                                                validate_workspace_state)
from dual_arm_sim.cell import Cell
from dual_arm_sim.scenario import sample_scenario


@pytest.fixture(scope='module')
def cell():
    cell = Cell()
    yield cell
    cell.close()


@pytest.fixture(scope='module')
def rules(cell):
    return WorkspaceRules.from_cell(cell, max_tasks=40)


@pytest.fixture(scope='module')
def good(cell) -> WorkspaceSnapshot:
    scenario = sample_scenario(cell, 4, 3)
    return WorkspaceSnapshot(tasks=scenario.tasks, status=(PENDING,) * 4,
                             joint_names=tuple(cell.all_joint_names), positions=cell.home_q())


def _moved(task, which: str, **changes):
    return dataclasses.replace(task, **{which: dataclasses.replace(getattr(task, which), **changes)})


def _check(snapshot, rules) -> str:
    with pytest.raises(InvalidWorkspaceState) as caught:
        validate_workspace_state(snapshot, rules)
    message = str(caught.value)
    assert '\n' not in message and message.startswith('workspace state: ')
    return message


def test_a_sampled_state_and_a_consistent_held_box_pass(good, rules):
    validate_workspace_state(good, rules)
    holding = dataclasses.replace(good, status=(ACTIVE, DONE, PENDING, PENDING),
                                  holding=(good.tasks[0].id, -1))
    validate_workspace_state(holding, rules)


def test_boxes_off_the_table_or_not_resting_on_it(good, rules):
    lifted = _moved(good.tasks[1], 'pick', z=good.tasks[1].pick.z + 3.0)
    message = _check(dataclasses.replace(good, tasks=(good.tasks[0], lifted) + good.tasks[2:]), rules)
    assert f'id {lifted.id}) pick does not rest on the table' in message
    away = _moved(good.tasks[0], 'place', x=5.0)
    assert 'place (5.000' in _check(dataclasses.replace(good, tasks=(away,) + good.tasks[1:]), rules)
    assert 'outside the table' in _check(dataclasses.replace(good, tasks=(away,) + good.tasks[1:]), rules)


def test_box_sizes_must_be_positive_and_poses_finite(good, rules):
    negative = dataclasses.replace(good.tasks[2], size_m=(0.05, -0.05, 0.05))
    message = _check(dataclasses.replace(good, tasks=good.tasks[:2] + (negative,) + good.tasks[3:]), rules)
    assert 'size_m must be 3 positive finite numbers' in message
    nan = _moved(good.tasks[0], 'pick', yaw_rad=math.nan)
    assert 'yaw_rad is not a finite number' in _check(
        dataclasses.replace(good, tasks=(nan,) + good.tasks[1:]), rules)


def test_no_tasks_and_too_many_tasks(good, rules):
    assert _check(dataclasses.replace(good, tasks=(), status=()), rules) == \
        'workspace state: it has no tasks'
    small = dataclasses.replace(rules, max_tasks=3)
    assert 'more than the 3 allowed' in _check(good, small)


def test_joints_nan_beyond_limits_or_unknown(good, rules):
    q = good.positions.copy()
    q[3] = math.nan
    assert f'joint {good.joint_names[3]} position is nan' in _check(
        dataclasses.replace(good, positions=q), rules)
    q = good.positions.copy()
    q[7] = rules.limits.upper[7] + 0.5
    assert f'joint {good.joint_names[7]} at {q[7]:.3f} rad is beyond its limits' in _check(
        dataclasses.replace(good, positions=q), rules)
    renamed = ('elbow',) + good.joint_names[1:]
    assert f'joint {good.joint_names[0]} missing' in _check(
        dataclasses.replace(good, joint_names=renamed), rules)


def test_holding_must_agree_with_the_task_statuses(good, rules):
    held_pending = dataclasses.replace(good, holding=(-1, good.tasks[1].id))
    assert (f'the right arm holds task id {good.tasks[1].id}, which is PENDING'
            in _check(held_pending, rules))
    active_unheld = dataclasses.replace(good, status=(PENDING, ACTIVE, PENDING, PENDING))
    assert f'task id {good.tasks[1].id} is ACTIVE but no arm holds it' in _check(active_unheld, rules)
    both = dataclasses.replace(good, status=(ACTIVE,) + (PENDING,) * 3,
                               holding=(good.tasks[0].id, good.tasks[0].id))
    assert 'both arms hold task id' in _check(both, rules)
    assert np.all(np.isfinite(good.positions))
