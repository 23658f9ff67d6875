"""A cost you can rebuild: the demo's run at time_scale 1 and 4; from its bag alone, the executor's
ExecutedJointAction records add up to the reported total (0.5 %), their measured durations match the
executed trajectories' planned durations (1 %), and the Gantt chart spans exactly the total."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros


@pytest.mark.parametrize('time_scale', [1.0, 4.0])
def test_total_cost_is_rebuilt_from_the_bag(time_scale, tmp_path):
    from ament_index_python.packages import get_package_share_directory

    from dual_arm_scheduler.tools.bag import make_typestore
    from dual_arm_scheduler.tools.run_report import cost_timeline, read_recording

    args = [sys.executable, '-m', 'dual_arm_scheduler.ros.demo', '--n-tasks', '3', '--seed', '1',
            '--method', 'greedy', '--time-scale', str(time_scale), '--no-gif', '--out', str(tmp_path)]
    if os.environ.get('DUAL_ARM_PREDICTOR_MODEL'):
        args += ['--predictor-model', os.environ['DUAL_ARM_PREDICTOR_MODEL']]
    run = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    out = (tmp_path / 'latest').resolve()
    summary = json.loads((out / 'summary.json').read_text())
    total_s = summary['total_cost_s']

    typestore = make_typestore([(get_package_share_directory('dual_arm_msgs'), 'dual_arm_msgs')])
    recording = read_recording(out / 'bag', typestore)
    records = [r for r in recording.executed if r.success]
    # one record per executed step plus the return home, in the schedule's order
    steps = [(s['left_task'], s['right_task']) for s in summary['steps']] + [(-1, -1)]
    assert [(r.action.left_task, r.action.right_task) for r in records] == steps
    rebuilt_s = recording.rebuilt_cost_s()
    assert abs(rebuilt_s - total_s) <= 0.005 * total_s, (rebuilt_s, total_s)
    planned_s = sum(r.planned_duration for r in records)
    assert abs(planned_s - total_s) <= 0.01 * total_s, (planned_s, total_s)
    for record in records:
        spans = [(n, s.sec + 1e-9 * s.nanosec, e.sec + 1e-9 * e.nanosec)
                 for n, s, e in zip(record.phase_names, record.phase_starts, record.phase_ends)]
        motion_s = sum(e - s for n, s, e in spans if n in ('transit', 'transfer'))
        assert motion_s == pytest.approx(record.duration, abs=1e-6)
        assert all(e >= s for _, s, e in spans)
        # gripper stamps come from the executor's copy of /clock, which lags the simulator by a tick or
        # two (10 ms wall each) on a loaded machine
        lag_s = 0.03 + 0.015 * time_scale
        assert all(b[1] >= a[2] - lag_s for a, b in zip(spans, spans[1:])), f'phases overlap: {spans}'
        if record.action.left_task >= 0 or record.action.right_task >= 0:
            assert [n for n, _, _ in spans] == ['transit', 'grasp', 'transfer', 'release']
    bars = cost_timeline(recording.executed)
    assert bars[0][3] == 0.0 and abs(bars[-1][4] - total_s) <= 0.005 * total_s
    assert summary['cost_rebuilt_from_bag_s'] == pytest.approx(rebuilt_s)
    assert (out / 'gantt.png').stat().st_size > 5000
    assert summary['bag_message_counts']['/clock'] > 50
