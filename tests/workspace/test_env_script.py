"""scripts/env.sh: what the README promises a shell gets after `source scripts/env.sh`."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TOOLS = ['dual-arm-labels', 'dual-arm-train-predictor', 'dual-arm-predictor-report', 'dual-arm-eval',
         'dual-arm-train-allocator', 'dual-arm-imitate-allocator', 'dual-arm-demo', 'dual-arm-cell-controller']


def _in_sourced_shell(command: str) -> subprocess.CompletedProcess:
    return subprocess.run(['bash', '-c', f'source scripts/env.sh >/dev/null && {command}'], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize('tool', TOOLS)
def test_every_command_line_tool_is_on_path(tool):
    done = _in_sourced_shell(f'command -v {tool}')
    assert done.returncode == 0 and done.stdout.strip().endswith(tool), done.stderr


def test_a_tool_runs_and_bad_arguments_get_one_line_and_exit_code_2():
    assert _in_sourced_shell('dual-arm-eval --help').returncode == 0
    done = _in_sourced_shell('dual-arm-eval run --cost-model nonsense')
    errors = [line for line in done.stderr.splitlines() if line.startswith('dual-arm-eval:')]
    assert done.returncode == 2 and len(errors) == 1 and "got 'nonsense'" in errors[0], done.stderr


def test_sourcing_twice_adds_the_tools_directory_once():
    done = _in_sourced_shell('source scripts/env.sh >/dev/null && echo "$PATH"')
    assert done.stdout.strip().split(':').count(str(ROOT / 'install' / 'dual_arm_bin')) == 1
