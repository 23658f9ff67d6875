"""Helpers shared by the suite's node tests: workspace states from scenarios, node command lines."""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[2]


def node_command(module: str, *ros_args: str) -> list[str]:
    """`python -m module --ros-args ...`: how bringup starts a node, and how tests do."""
    return [sys.executable, '-m', module, '--ros-args', *ros_args]


def scenario_state(n_tasks: int, seed: int):
    """A WorkspaceState of a sampled scenario with both arms at home (the cell's own IK and FK)."""
    from dual_arm_msgs.msg import ArmState, WorkspaceState
    from dual_arm_scheduler.ros.conversions import task_to_msg
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.scenario import sample_scenario

    cell = Cell()
    try:
        scenario = sample_scenario(cell, n_tasks, seed)
        msg = WorkspaceState()
        msg.header.frame_id = 'world'
        msg.tasks = [task_to_msg(task) for task in scenario.tasks]
        for arm, name in enumerate(('left', 'right')):
            state = ArmState(name=name, joint_names=cell.joint_names(arm), holding=-1, location=-1)
            state.positions = np.asarray(cell.home(arm), dtype=np.float64)
            msg.arms.append(state)
        return msg, scenario
    finally:
        cell.close()
