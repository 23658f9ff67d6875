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


# A second stop signal delivered at every point of the first one's handler (Python runs a handler
# between two bytecodes of the main thread, so inside a running handler too): each forked child
# must then exit, at once (the second signal) or after the first one's flag; none may hang.
REENTRANT_SIGNALS = '''
import os, select, signal, sys, time
from dual_arm_sim.ros.main import StopSignals

def child(k):
    stop = StopSignals()
    events = [0]
    def hook(frame, event, arg):
        f = frame
        while f is not None and f.f_code is not StopSignals._on_signal.__code__:
            f = f.f_back
        if f is None:
            return
        events[0] += 1
        if events[0] == k:
            sys.setprofile(None)
            stop._on_signal(signal.SIGTERM, None)
    sys.setprofile(hook)
    os.kill(os.getpid(), signal.SIGTERM)
    deadline = time.monotonic() + 2.0
    while not stop.is_set() and time.monotonic() < deadline:
        pass
    sys.setprofile(None)
    os._exit(0 if stop.is_set() else 3)

hung, outcomes = [], set()
for k in range(1, 30):
    pid = os.fork()
    if pid == 0:
        child(k)
    exited = os.pidfd_open(pid)            # readable once the child has exited
    if not select.select([exited], [], [], 3.0)[0]:
        os.kill(pid, signal.SIGKILL)
        hung.append(k)
    os.close(exited)
    status = os.waitpid(pid, 0)[1]
    if k not in hung:
        outcomes.add(os.waitstatus_to_exitcode(status))
print('hung', hung, 'outcomes', sorted(outcomes), flush=True)
'''


def test_a_signal_inside_the_stop_signal_handler_never_hangs():
    """A cost_predictor orphaned by a SIGKILLed bringup was found stuck for good in three nested
    stop handlers, each waiting on the lock of the threading.Event the outer one was setting."""
    done = subprocess.run([sys.executable, '-c', REENTRANT_SIGNALS], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert 'hung [] ' in done.stdout, done.stdout
    assert 'outcomes [0, 143]' in done.stdout, done.stdout   # nested: exits at once; else: the flag


FROZEN_NODE = '''
import gc

import rclpy
from rclpy.node import Node

from dual_arm_sim.ros.main import run_node


class Probe(Node):
    """Looks at the collector from its first timer callback, then ends the spin."""

    def __init__(self):
        super().__init__('frozen_probe')
        self.big = [[k] for k in range(50_000)]   # what the node holds from its start (tracked)
        self.create_timer(0.01, self.look)

    def look(self):
        print('spinning freeze count', gc.get_freeze_count(), flush=True)
        rclpy.shutdown()


code = run_node(Probe, 'frozen_probe', args=[])
print('after the stop freeze count', gc.get_freeze_count(), 'exit', code, flush=True)
'''


def test_a_node_spins_with_its_startup_objects_frozen_out_of_the_collector():
    """A full collection traversed the scheduler's 200,000 startup objects (126 ms): a node spins
    with them frozen, and an in-process run leaves them collectable again after the stop."""
    done = subprocess.run([sys.executable, '-c', FROZEN_NODE], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    spinning = [line for line in done.stdout.splitlines() if line.startswith('spinning freeze count')]
    assert spinning and int(spinning[0].split()[-1]) >= 50_000, done.stdout
    assert 'after the stop freeze count 0 exit 0' in done.stdout, done.stdout
