"""bringup in a namespace: every node comes up under it, and a crashed child takes the suite down
with exit code 3 and no process left behind."""
from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest
import yaml

from harness import start_child, stop_child, wait_for

pytestmark = pytest.mark.ros


def _processes_with(marker: str) -> list[int]:
    out = subprocess.run(['pgrep', '-f', marker], capture_output=True, text=True).stdout
    return [int(pid) for pid in out.split() if int(pid) != os.getpid()]


def test_namespaced_suite_and_a_crashed_child_stop_everything(ros_context, spin_node, tmp_path):
    from rclpy.node import Node

    from dual_arm_scheduler.paths import package_data_dir

    params = yaml.safe_load((package_data_dir('config') / 'suite.yaml').read_text())
    params['/**/simulator']['ros__parameters']['n_tasks'] = 3
    if os.environ.get('DUAL_ARM_PREDICTOR_MODEL'):
        params['/**/cost_predictor']['ros__parameters']['model_path'] = os.environ['DUAL_ARM_PREDICTOR_MODEL']
    params_file = tmp_path / 'cell2_params.yaml'    # the path marks this suite's processes
    params_file.write_text(yaml.safe_dump(params))
    bringup = start_child([sys.executable, '-m', 'dual_arm_scheduler.ros.bringup', '--ros-args',
                           '-r', '__ns:=/cell2', '-p', f'params_file:={params_file}',
                           '-p', f'output_dir:={tmp_path}'], tmp_path / 'bringup.log')
    try:
        node = spin_node(Node('bringup_test', context=ros_context))
        def services() -> set[str]:
            return {name for name, _ in node.get_service_names_and_types()}
        assert wait_for(lambda: '/cell2/dual_arm/rearrange/_action/send_goal' in services(), 120.0), \
            'the namespaced suite never came up'
        assert '/dual_arm/rearrange/_action/send_goal' not in services(), 'a node ignored the namespace'
        # the scheduler (no physics engine) comes up before the cost predictor has loaded its model
        assert wait_for(lambda: {'/cell2/cost_predictor/predict_costs', '/cell2/simulator/reset'} <= services(),
                        120.0), 'the namespaced predictor or simulator never came up'
        children = [pid for pid in _processes_with(str(params_file)) if pid != bringup.pid]
        assert len(children) == 4, f'expected 4 children, found {children}'
        (executor,) = [pid for pid in children
                       if 'ros.executor' in open(f'/proc/{pid}/cmdline').read().replace('\0', ' ')]
        os.kill(executor, signal.SIGKILL)
        bringup.wait(timeout=60)
        assert bringup.returncode == 3, f'bringup exited {bringup.returncode}, expected 3 (a child died)'
        assert wait_for(lambda: not _processes_with(str(params_file)), 15.0), 'children outlived bringup'
        assert 'executor exited with code -9' in (tmp_path / 'bringup.log').read_text()
    finally:
        stop_child(bringup)


def test_a_wait_on_a_context_shut_down_by_sigint_counts_as_a_clean_stop():
    """SIGINT shuts the context down; if that lands between an executor's check of the context and
    its wait, rclpy raises RCLError, not ExternalShutdownException. Bringup once exited 1 on it."""
    import rclpy
    from rclpy._rclpy_pybind11 import RCLError
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

    from dual_arm_sim.ros.main import shut_down_during_wait

    context = rclpy.Context()
    rclpy.init(context=context)
    assert not shut_down_during_wait(RCLError('live context'), context)
    rclpy.shutdown(context=context)
    with pytest.raises(RCLError) as caught:          # what the executor's wait does then
        _rclpy.WaitSet(0, 0, 0, 0, 0, 0, context.handle)
    assert 'context is not valid' in str(caught.value)
    assert shut_down_during_wait(caught.value, context)
    assert not shut_down_during_wait(ValueError('other'), context)
