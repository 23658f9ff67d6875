"""The scheduler without its servers: a goal aborts with a message after a bounded wait, the node
stays up, and the next goal works once the predictor and executor are back. The last goal is sent by
the README's cell-controller example (`python -m dual_arm_scheduler.ros.cell_controller`)."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from harness import wait_for
from suite_helpers import node_command

pytestmark = pytest.mark.ros

N_TASKS, SEED, TIME_SCALE = 3, 1, 2.0
WAIT_S = 4.0


def _model() -> str:
    from dual_arm_scheduler.paths import shipped_model
    return os.environ.get('DUAL_ARM_PREDICTOR_MODEL') or str(shipped_model('cost_predictor.pt'))


def test_missing_servers_abort_with_a_message_then_the_next_goal_works(ros_context, spin_node, ros_process):
    from action_msgs.msg import GoalStatus
    from dual_arm_scheduler.ros.action_client import RaceFreeActionClient
    from rclpy.node import Node

    from dual_arm_msgs.action import Rearrange

    scale = f'time_scale:={TIME_SCALE}'
    ros_process(node_command('dual_arm_sim.ros.simulator', '-p', f'n_tasks:={N_TASKS}', '-p', f'seed:={SEED}',
                             '-p', scale), name='simulator')
    scheduler = ros_process(node_command('dual_arm_scheduler.ros.scheduler', '-p', f'server_wait_s:={WAIT_S}'),
                            name='scheduler')
    node = spin_node(Node('availability_test', context=ros_context))
    client = RaceFreeActionClient(node, Rearrange, 'dual_arm/rearrange')
    assert client.wait_for_server(timeout_sec=60.0), 'the scheduler never came up'

    def rearrange():
        t0 = time.monotonic()
        future = client.send_goal_async(Rearrange.Goal(method='greedy'))
        assert wait_for(future.done, 10.0)
        result = future.result().get_result_async()
        assert wait_for(result.done, 60.0), 'no result'
        return result.result(), time.monotonic() - t0

    outcome, waited_s = rearrange()
    assert outcome.status == GoalStatus.STATUS_ABORTED
    assert 'cost predictor unavailable' in outcome.result.message
    assert waited_s < WAIT_S + 10.0, f'the abort took {waited_s:.1f} s: the wait must be bounded'

    ros_process(node_command('dual_arm_scheduler.ros.cost_predictor', '-p', f'model_path:={_model()}'),
                name='cost_predictor')
    assert wait_for(lambda: node.count_publishers('workspace/state') > 0, 30.0)
    assert wait_for(lambda: any(name == '/cost_predictor/predict_costs'
                                for name, _ in node.get_service_names_and_types()), 60.0)
    for _ in range(5):   # the scheduler discovers the new server on its own schedule
        outcome, _ = rearrange()
        if 'cost predictor unavailable' not in outcome.result.message:
            break
    assert outcome.status == GoalStatus.STATUS_ABORTED and 'executor unavailable' in outcome.result.message
    assert scheduler.poll() is None, 'the scheduler must stay up'

    ros_process(node_command('dual_arm_scheduler.ros.executor', '-p', 'path_tolerance_rad:=0.0',
                             '-p', 'time_limit_margin_s:=3.0'),
                name='executor')
    assert wait_for(lambda: any(name == '/executor/execute_joint_action/_action/send_goal'
                                for name, _ in node.get_service_names_and_types()), 60.0)
    for _ in range(3):   # as above: the scheduler may see the executor a moment after we do
        example = subprocess.run([sys.executable, '-m', 'dual_arm_scheduler.ros.cell_controller',
                                  '--method', 'greedy'], capture_output=True, text=True, timeout=180)
        if 'executor unavailable' not in example.stdout:
            break
    assert example.returncode == 0, example.stdout + example.stderr
    assert 'success=True' in example.stdout and f'step ' in example.stdout
