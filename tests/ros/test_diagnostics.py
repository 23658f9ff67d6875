"""Every node's health on /diagnostics: ready, busy, the last error and rates, from real nodes."""
from __future__ import annotations

import pytest

from harness import wait_for
from suite_helpers import node_command

pytestmark = pytest.mark.ros


def _values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_health_counts_rates_and_keeps_the_last_error(ros_context):
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.node import Node

    from dual_arm_sim.ros.health import Health

    node = Node('health_probe', namespace='/cell_h', context=ros_context)
    health = Health(node, period_s=60.0)
    assert health.status().level == DiagnosticStatus.WARN and health.status().message == 'starting'
    health.ready()
    health.count('requests', 5)
    status = health.status()
    assert status.level == DiagnosticStatus.OK and status.name == '/cell_h/health_probe'
    values = _values(status)
    assert values['ready'] == 'true' and values['busy'] == 'false' and values['last_error'] == ''
    assert float(values['requests_rate_hz']) > 5.0 and values['requests_total'] == '5'
    health.set_busy(True)
    health.error('predict_costs rejected: 3 tasks\nsecond line')
    status = health.status()
    assert status.level == DiagnosticStatus.WARN and 'predict_costs rejected: 3 tasks' in status.message
    values = _values(status)
    assert values['busy'] == 'true' and values['last_error'] == 'predict_costs rejected: 3 tasks'
    assert values['requests_rate_hz'] == '0.00' and values['requests_total'] == '5'
    kept = [2.0]
    health.gauge('cell_time_scale', lambda: f'{kept[0]:.1f}')
    kept[0] = 3.0
    assert _values(health.status())['cell_time_scale'] == '3.0'     # read when the status is made
    node.destroy_node()


def test_nodes_publish_their_health(ros_context, spin_node, ros_process):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.node import Node

    from dual_arm_msgs.msg import WorkspaceState
    from dual_arm_msgs.srv import PredictCosts

    ros_process(node_command('dual_arm_sim.ros.simulator', '-p', 'n_tasks:=2', '-p', 'time_scale:=3.0'),
                name='simulator')
    ros_process(node_command('dual_arm_scheduler.ros.cost_predictor'), name='cost_predictor')
    ros_process(node_command('dual_arm_scheduler.ros.executor'), name='executor')
    node = spin_node(Node('diagnostics_test', context=ros_context))
    latest: dict[str, DiagnosticStatus] = {}
    node.create_subscription(DiagnosticArray, '/diagnostics',
                             lambda msg: latest.update({s.name: s for s in msg.status}), 50)
    names = {'/simulator', '/cost_predictor', '/executor'}

    def all_ready() -> bool:
        return names <= set(latest) and all(_values(latest[n]).get('ready') == 'true' for n in names)
    assert wait_for(all_ready, 90.0), {n: latest[n].message for n in latest}
    assert wait_for(lambda: float(_values(latest['/simulator']).get('joint_states_rate_hz', 0)) > 50.0, 10.0)
    assert latest['/executor'].level == DiagnosticStatus.OK and _values(latest['/executor'])['busy'] == 'false'
    # the executor is told no time_scale: it measures the simulator's from the joint_states stamps
    assert wait_for(lambda: abs(float(_values(latest['/executor'])['cell_time_scale']) - 3.0) < 0.3, 20.0), \
        _values(latest['/executor'])

    client = node.create_client(PredictCosts, 'cost_predictor/predict_costs')
    assert client.wait_for_service(timeout_sec=30.0)
    future = client.call_async(PredictCosts.Request(state=WorkspaceState()))   # no tasks, no arms
    assert wait_for(future.done, 30.0) and not future.result().success

    def error_reported() -> bool:
        status = latest['/cost_predictor']
        return status.level == DiagnosticStatus.WARN and 'rejected' in _values(status)['last_error']
    assert wait_for(error_reported, 10.0), latest['/cost_predictor']
    assert _values(latest['/cost_predictor'])['requests_total'] == '1'
