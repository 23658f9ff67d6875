"""`make demo`'s program end to end on a small scenario: every output written and consistent, in a
run folder of its own; a suite that dies while starting fails the demo within seconds, with the cause."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.ros


def test_demo_writes_bag_summary_gantt_and_gif(tmp_path):
    parent = tmp_path / 'demo'
    args = [sys.executable, '-m', 'dual_arm_scheduler.ros.demo', '--n-tasks', '4', '--seed', '1',
            '--time-scale', '3', '--out', str(parent)]
    if os.environ.get('DUAL_ARM_PREDICTOR_MODEL'):
        args += ['--predictor-model', os.environ['DUAL_ARM_PREDICTOR_MODEL']]
    run = subprocess.run(args, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    out = (parent / 'latest').resolve()
    assert out.parent == parent and out.name != 'latest'
    assert 'executed schedule' in run.stdout and f'outputs in {out}' in run.stdout
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['success'] and summary['n_tasks'] == 4 and summary['total_cost_s'] > 0
    taken = sorted(t for s in summary['steps'] for t in (s['left_task'], s['right_task']) if t >= 0)
    assert taken == [0, 1, 2, 3]
    assert summary['bag_message_counts']['/joint_states'] > 50
    assert (out / 'bag' / 'metadata.yaml').is_file()
    assert (out / 'gantt.png').stat().st_size > 5000 and (out / 'run.gif').stat().st_size > 5000
    times = [line for line in run.stdout.splitlines() if 'wall time' in line]
    assert len(times) == 1 and f"{summary['demo_wall_time_s']:.1f} s" in times[0]
    assert_gif_rate(out / 'run.gif', fps=10.0)


def assert_gif_rate(path, fps: float) -> None:
    """Every frame lasts 1/fps, or a whole number of those where the encoder merged identical
    frames (imageio's `duration` is in ms for GIF; a value in seconds gave 0 ms delays)."""
    from PIL import Image

    with Image.open(path) as gif:
        delays_ms = []
        for k in range(gif.n_frames):
            gif.seek(k)
            delays_ms.append(gif.info['duration'])
    frame_ms = round(1000.0 / fps)
    assert gif.n_frames > 5 and min(delays_ms) == frame_ms, delays_ms
    assert all(delay % frame_ms == 0 for delay in delays_ms), delays_ms


def test_demo_fails_fast_with_the_cause_and_keeps_earlier_runs(tmp_path):
    parent = tmp_path / 'demo'
    earlier = parent / '20000101-000000'
    earlier.mkdir(parents=True)
    (earlier / 'summary.json').write_text('{"earlier": true}')
    t0 = time.monotonic()
    run = subprocess.run([sys.executable, '-m', 'dual_arm_scheduler.ros.demo', '--method', 'nosuch',
                          '--n-tasks', '2', '--out', str(parent)], capture_output=True, text=True,
                         timeout=120)
    took_s = time.monotonic() - t0
    assert run.returncode == 1, run.stdout + run.stderr
    assert 'scheduler exited with code 2' in run.stderr and "unknown method 'nosuch'" in run.stderr
    assert took_s < 60.0, f'the demo took {took_s:.0f} s to notice that the scheduler exited'
    assert (earlier / 'summary.json').read_text() == '{"earlier": true}'
    latest = (parent / 'latest').resolve()
    assert latest != earlier and latest.parent == parent and (latest / 'logs' / 'scheduler.log').is_file()
