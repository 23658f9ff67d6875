"""A node whose stop hangs below Python still exits: the C-level watchdog of `run_node`.

Fast DDS 2.14 can deadlock in an entity's destructor while the main thread holds the GIL
(eProsima/Fast-DDS#6502, seen here once at a test process's context shutdown): no Python signal
handler runs after that, so neither the stop flag nor the second signal's immediate exit helps.
The node here blocks the same way in its destroy_node (a C call that keeps the GIL), and must be
gone within the watchdog's bound with exit code 1 and its threads' stacks in the log.
"""
from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from dual_arm_sim.ros.main import StopConfig
from harness import start_child, stop_child, wait_for

pytestmark = pytest.mark.ros

HANGING_NODE = '''
import ctypes
import sys

from rclpy.node import Node

from dual_arm_sim.ros.main import run_node


class HangingNode(Node):
    def __init__(self):
        super().__init__('hanging_node')
        print('hanging_node ready', flush=True)

    def destroy_node(self):
        ctypes.PyDLL(None).sleep(120)   # blocks in C with the GIL held, as the deadlock does
        super().destroy_node()


sys.exit(run_node(HangingNode, 'hanging_node'))
'''
LOAD_MARGIN_S = 5.0   # a loaded machine's delay in starting the watchdog and reaping the child


def test_a_stop_that_hangs_below_python_ends_with_exit_code_1_and_the_stacks(tmp_path):
    script = tmp_path / 'hanging_node.py'
    script.write_text(HANGING_NODE)
    child = start_child([sys.executable, str(script)], tmp_path / 'hanging_node.log')
    try:
        assert wait_for(lambda: 'hanging_node ready' in child.log_path.read_text(), 60.0), 'the node never started'
        sent_s = time.monotonic()
        child.send_signal(signal.SIGINT)
        try:
            child.wait(timeout=StopConfig().stop_watchdog_s + LOAD_MARGIN_S)
        except subprocess.TimeoutExpired:
            pytest.fail('the node still runs: nothing ended its hung stop')
        took_s = time.monotonic() - sent_s
        log = child.log_path.read_text()
        assert child.returncode == 1, (child.returncode, log[-2000:])
        assert StopConfig().stop_watchdog_s - 0.5 < took_s < StopConfig().stop_watchdog_s + LOAD_MARGIN_S, took_s
        assert 'most recent call first' in log and 'in destroy_node' in log, log[-2000:]
    finally:
        stop_child(child)
