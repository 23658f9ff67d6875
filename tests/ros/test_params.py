"""Node parameters: the table in dual_arm_sim.ros.params gives ranges that hold at start and at run
time, read-only flags, refusal of undeclared overrides, and every executable's --help."""
from __future__ import annotations

import math
import subprocess
import sys

import pytest

from suite_helpers import node_command

pytestmark = pytest.mark.ros

HELP_EXECUTABLES = {
    'simulator': 'dual_arm_sim.ros.simulator',
    'executor': 'dual_arm_scheduler.ros.executor',
    'cost_predictor': 'dual_arm_scheduler.ros.cost_predictor',
    'scheduler': 'dual_arm_scheduler.ros.scheduler',
    'recorder': 'dual_arm_scheduler.ros.recorder',
    'bringup': 'dual_arm_scheduler.ros.bringup',
    'dual-arm-demo': 'dual_arm_scheduler.ros.demo',
    'dual-arm-cell-controller': 'dual_arm_scheduler.ros.cell_controller',
}
BANNER = 'pybullet build time'   # printed by pybullet itself when it is imported


def _error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.strip() and not line.startswith(BANNER)]


# ---------------------------------------------------------------------- the table, ROS-free parts
def test_spec_checks_ranges_types_and_choices():
    from dual_arm_sim.ros.params import ParamSpec

    rate = ParamSpec('rate_hz', 100.0, 'a rate', minimum=0.0, above_minimum=True, maximum=1000.0)
    assert rate.range_text() == '(0, 1000]'
    assert rate.check(5) == '' and rate.check(1000.0) == ''
    assert 'must be in (0, 1000]' in rate.check(0.0) and 'got 1000.5' in rate.check(1000.5)
    assert 'must be a number' in rate.check('fast') and 'must be a number' in rate.check(True)
    assert 'finite' in rate.check(math.nan)
    count = ParamSpec('count', 3, 'a count', minimum=0)
    assert count.range_text() == '[0, inf)' and count.check(0) == ''
    assert 'must be in [0, inf)' in count.check(-4) and 'must be an integer' in count.check(2.5)
    mode = ParamSpec('mode', 'auto', 'a mode', choices=('auto', 'float32'))
    assert mode.check('float32') == '' and 'must be one of auto, float32' in mode.check('f16')


def test_descriptor_carries_the_range_and_read_only_flag():
    from dual_arm_sim.ros.params import ParamSpec

    descriptor = ParamSpec('t_s', 1.0, 'a time', minimum=0.0, maximum=5.0, read_only=True).descriptor()
    assert descriptor.read_only and descriptor.dynamic_typing
    (fp_range,) = descriptor.floating_point_range
    assert (fp_range.from_value, fp_range.to_value) == (0.0, 5.0)
    (int_range,) = ParamSpec('n', 2, 'a count', minimum=1, maximum=9).descriptor().integer_range
    assert (int_range.from_value, int_range.to_value) == (1, 9)
    assert '(range [1, 9])' in ParamSpec('n', 2, 'a count', minimum=1, maximum=9).descriptor().description


def test_overrides_aimed_at_a_node_and_help_flags(tmp_path):
    from dual_arm_sim.ros.params import help_requested, targeted_overrides

    params = tmp_path / 'p.yaml'
    params.write_text('/**:\n  ros__parameters:\n    time_scale: 2.0\n'
                      '/**/simulator:\n  ros__parameters:\n    n_taskz: 5\n    nested:\n      a: 1\n'
                      '/**/executor:\n  ros__parameters:\n    state_wait_s: 3.0\n')
    argv = ['simulator', '--ros-args', '-p', 'seed:=3', '--params-file', str(params), '-r', '__ns:=/c']
    assert targeted_overrides(argv, 'simulator') == [('seed', '-p seed:=3'), ('n_taskz', str(params)),
                                                     ('nested.a', str(params))]
    assert targeted_overrides(argv, 'executor') == [('seed', '-p seed:=3'), ('state_wait_s', str(params))]
    assert help_requested(['x', '--help']) and help_requested(['x', '-h', '--ros-args', '-p', 'a:=1'])
    assert not help_requested(['x', '--ros-args', '--help']) and not help_requested(['x'])


# ---------------------------------------------------------------------- on a live node
def test_ranges_hold_at_start_and_at_run_time_and_read_only_refuses(ros_context):
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from dual_arm_sim.ros.params import ParamSpec, declare

    specs = (ParamSpec('wait_s', 5.0, 'a wait', minimum=0.0, above_minimum=True),
             ParamSpec('steps', 20, 'a count', minimum=0),
             ParamSpec('model', '', 'a file', read_only=True),
             ParamSpec('topics', [], 'names'))
    bad = Node('params_bad', context=ros_context, parameter_overrides=[Parameter('wait_s', value=-1.0)])
    with pytest.raises(ValueError, match=r'wait_s must be in \(0, inf\), got -1'):
        declare(bad, specs, argv=[])
    bad.destroy_node()

    node = Node('params_ok', context=ros_context, parameter_overrides=[Parameter('wait_s', value=2)])
    values = declare(node, specs, argv=[])
    assert values == {'wait_s': 2, 'steps': 20, 'model': '', 'topics': []}
    refused = node.set_parameters([Parameter('steps', value=-4)])[0]
    assert not refused.successful and 'steps' in refused.reason and '-4' in refused.reason
    assert not node.set_parameters([Parameter('wait_s', value=0.0)])[0].successful
    assert not node.set_parameters([Parameter('model', value='x.pt')])[0].successful
    assert node.set_parameters([Parameter('wait_s', value=7.5)])[0].successful
    assert node.get_parameter('wait_s').value == 7.5 and node.get_parameter('steps').value == 20
    node.destroy_node()


def test_an_undeclared_override_is_refused_by_name(ros_context):
    from rclpy.node import Node

    from dual_arm_sim.ros.params import ParamSpec, declare

    node = Node('simulator', context=ros_context)
    with pytest.raises(ValueError, match=r"undeclared parameter 'n_taskz' \(-p n_taskz:=5\); "
                                         r'simulator declares: n_tasks'):
        declare(node, (ParamSpec('n_tasks', 10, 'boxes', minimum=1),),
                argv=['simulator', '--ros-args', '-p', 'n_taskz:=5'])
    node.destroy_node()


def test_a_runtime_change_takes_effect_in_the_scheduler(ros_context):
    """A change the node accepts is applied (not accepted and ignored)."""
    from rclpy.parameter import Parameter

    from dual_arm_scheduler.ros.scheduler import SchedulerNode

    node = SchedulerNode(context=ros_context)
    try:
        assert node.set_parameters([Parameter('server_wait_s', value=2.5),
                                    Parameter('method', value='matching')])[0].successful
        assert node.server_wait_s == 2.5 and node.method == 'matching'
        refused = node.set_parameters([Parameter('max_step_backs', value=-1)])[0]
        assert not refused.successful and node.max_step_backs == 20
        assert not node.set_parameters([Parameter('method', value='nosuch')])[0].successful
        assert node.method == 'matching'
    finally:
        node.destroy_node()


# ---------------------------------------------------------------------- the executables
@pytest.mark.parametrize('executable', sorted(HELP_EXECUTABLES))
def test_help_prints_purpose_and_parameters_and_starts_nothing(executable, tmp_path):
    run = subprocess.run([sys.executable, '-m', HELP_EXECUTABLES[executable], '--help'], cwd=tmp_path,
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith('usage:') and executable in run.stdout.splitlines()[0]
    assert '[INFO]' not in run.stdout + run.stderr, 'a node started'
    assert list(tmp_path.iterdir()) == [], 'it wrote files (a bag, logs): it started something'
    if not executable.startswith('dual-arm-'):
        module = __import__(HELP_EXECUTABLES[executable], fromlist=['SPECS'])
        for spec in module.SPECS:
            assert spec.name in run.stdout and repr(spec.default) in run.stdout
            assert spec.range_text() in run.stdout
    else:
        assert '(default:' in run.stdout


REFUSED = [
    ('dual_arm_sim.ros.simulator', 'n_taskz:=5', "undeclared parameter 'n_taskz'"),
    ('dual_arm_sim.ros.simulator', 'grasp_reach_m:=0.03', 'grasp_reach_m must exceed the approach height'),
    ('dual_arm_sim.ros.simulator', 'n_tasks:=abc', "parameter 'n_tasks' to 'abc'"),
    ('dual_arm_scheduler.ros.scheduler', 'server_wait_s:=-1', 'server_wait_s must be in (0, inf), got -1'),
    ('dual_arm_scheduler.ros.scheduler', 'max_step_backs:=-4', 'max_step_backs must be in [0, inf), got -4'),
    ('dual_arm_scheduler.ros.scheduler', 'method:=nosuch', "unknown method 'nosuch'"),
    ('dual_arm_scheduler.ros.executor', 'state_wait_s:=0', 'state_wait_s must be in (0, inf), got 0'),
    ('dual_arm_scheduler.ros.cost_predictor', 'precision:=f16', 'precision must be one of auto'),
    ('dual_arm_scheduler.ros.recorder', 'discovery_period_s:=-1', 'discovery_period_s must be in (0, inf)'),
    ('dual_arm_scheduler.ros.bringup', 'ready_timeout_s:=-5', 'ready_timeout_s must be in (0, inf), got -5'),
    ('dual_arm_scheduler.ros.bringup', 'ready_timeout_s:=abc', 'ready_timeout_s must be a number'),
    ('dual_arm_scheduler.ros.bringup', 'n_taskz:=5', "no node of the suite declares parameter 'n_taskz'"),
]


@pytest.mark.parametrize('module,override,expected', REFUSED, ids=[f'{m.split(".")[-1]}-{o}' for m, o, _ in REFUSED])
def test_a_bad_parameter_is_one_line_and_exit_code_2(module, override, expected, tmp_path):
    run = subprocess.run(node_command(module, '-p', override), cwd=tmp_path, capture_output=True,
                         text=True, timeout=120)
    lines = _error_lines(run.stderr)
    assert run.returncode == 2, run.stdout + run.stderr
    assert len(lines) == 1 and expected in lines[0], run.stderr
    assert list(tmp_path.iterdir()) == [], 'a refused start left files behind'
