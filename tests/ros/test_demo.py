"""`make demo`'s program end to end on a small scenario: every output written and consistent."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.ros


def test_demo_writes_bag_summary_gantt_and_gif(tmp_path):
    out = tmp_path / 'demo'
    args = [sys.executable, '-m', 'dual_arm_scheduler.ros.demo', '--n-tasks', '4', '--seed', '1',
            '--time-scale', '3', '--out', str(out)]
    if os.environ.get('DUAL_ARM_PREDICTOR_MODEL'):
        args += ['--predictor-model', os.environ['DUAL_ARM_PREDICTOR_MODEL']]
    run = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    assert 'executed schedule' in run.stdout and f'outputs in {out}' in run.stdout
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['success'] and summary['n_tasks'] == 4 and summary['total_cost_s'] > 0
    taken = sorted(t for s in summary['steps'] for t in (s['left_task'], s['right_task']) if t >= 0)
    assert taken == [0, 1, 2, 3]
    assert summary['bag_message_counts']['/joint_states'] > 50
    assert (out / 'bag' / 'metadata.yaml').is_file()
    assert (out / 'gantt.png').stat().st_size > 5000 and (out / 'run.gif').stat().st_size > 5000
