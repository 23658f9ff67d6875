"""The cell-controller program against a namespaced suite: --namespace finds it, --plan-only plans
without moving anything, --reset puts the cell back, and a wrong namespace is one line, exit 2."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest
import yaml

from harness import start_child, stop_child, wait_for

pytestmark = pytest.mark.ros
NAMESPACE = '/cell_e'


def _controller(*args: str, timeout_s: float = 180.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'dual_arm_scheduler.ros.cell_controller', *args],
                          capture_output=True, text=True, timeout=timeout_s)


def test_plan_only_reset_and_namespace(ros_context, spin_node, tmp_path):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from dual_arm_scheduler.paths import package_data_dir

    params = yaml.safe_load((package_data_dir('config') / 'suite.yaml').read_text())
    params['/**/simulator']['ros__parameters']['n_tasks'] = 2
    if os.environ.get('DUAL_ARM_PREDICTOR_MODEL'):
        params['/**/cost_predictor']['ros__parameters']['model_path'] = os.environ['DUAL_ARM_PREDICTOR_MODEL']
    params_file = tmp_path / 'params.yaml'
    params_file.write_text(yaml.safe_dump(params))
    bringup = start_child([sys.executable, '-m', 'dual_arm_scheduler.ros.bringup', '--ros-args',
                           '-r', f'__ns:={NAMESPACE}', '-p', f'params_file:={params_file}',
                           '-p', f'output_dir:={tmp_path}'], tmp_path / 'bringup.log')
    try:
        node = spin_node(Node('cell_controller_test', context=ros_context))
        assert wait_for(lambda: any(name == f'{NAMESPACE}/dual_arm/plan'
                                    for name, _ in node.get_service_names_and_types()), 120.0)
        joint_states = []
        node.create_subscription(JointState,
                                 f'{NAMESPACE}/joint_states', joint_states.append, 10)
        assert wait_for(lambda: len(joint_states) > 0, 30.0)

        plan = _controller('--namespace', NAMESPACE, '--plan-only', '--reset', '--method', 'greedy')
        assert plan.returncode == 0, plan.stdout + plan.stderr
        assert 'reset: success=True' in plan.stdout
        assert 'method greedy: predicted cost' in plan.stdout
        steps = [line for line in plan.stdout.splitlines() if 'left' in line and 'right' in line]
        taken = sorted(int(t) for line in steps for t in line.split()[2:5:2] if int(t) >= 0)
        assert taken == [0, 1], plan.stdout
        start, end = joint_states[0].position, joint_states[-1].position
        assert max(abs(a - b) for a, b in zip(start, end)) < 1e-6, 'plan-only moved the arms'

        missing = _controller('--namespace', '/no_such_cell', '--timeout-s', '2', timeout_s=60.0)
        lines = [line for line in missing.stderr.splitlines() if line.strip()]
        assert missing.returncode == 2 and len(lines) == 1, missing.stderr
        assert '/no_such_cell/dual_arm/rearrange' in lines[0]
        usage = _controller('--namespace', 'cell_e', timeout_s=60.0)
        assert usage.returncode == 2 and '--namespace must be absolute' in usage.stderr
    finally:
        stop_child(bringup)
