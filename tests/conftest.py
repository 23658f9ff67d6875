"""Test harness shared by every test: DDS isolation per session, rclpy fixtures, child processes.

Each pytest session reserves its own ROS_DOMAIN_ID (domain_coordinator holds a socket for it, so
parallel sessions on one machine never pick the same one) and restricts discovery to localhost;
each test module then runs on a domain of its own, reserved the same way.
Child processes inherit the environment and are always stopped, even when a test fails.
"""
from __future__ import annotations

import contextlib
import itertools
import os
import subprocess
import sys
import threading
import time
from typing import Callable, Iterator

import pytest

from harness import REPO_ROOT, start_child, stop_all_children, stop_child, wait_for  # noqa: F401

for package_dir in ('src/dual_arm_sim', 'src/dual_arm_scheduler'):
    # The cores import without a colcon build (symlink-install points at the same files).
    path = str(REPO_ROOT / package_dir)
    if path not in sys.path:
        sys.path.insert(0, path)

_domain_reservation: contextlib.ExitStack | None = None


def pytest_configure(config: pytest.Config) -> None:
    global _domain_reservation
    from domain_coordinator import domain_id

    _domain_reservation = contextlib.ExitStack()
    os.environ['ROS_DOMAIN_ID'] = str(_domain_reservation.enter_context(domain_id()))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
    os.environ.setdefault('PYTHONUNBUFFERED', '1')


def pytest_unconfigure(config: pytest.Config) -> None:
    stop_all_children()
    if _domain_reservation is not None:
        _domain_reservation.close()


def pytest_report_header(config: pytest.Config) -> str:
    return f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} discovery=LOCALHOST"


_domain_counter = itertools.count(int(time.time()) % 100)


def _next_domain() -> int:
    """Domain ids 1..100 in turn, never the same one twice in a row within a session."""
    return next(_domain_counter) % 100 + 1


@pytest.fixture(scope='module', autouse=True)
def ros_domain_per_module() -> Iterator[int]:
    """Each test module on its own ROS_DOMAIN_ID too: a node or goal an earlier module left behind
    in DDS (a canceled goal announcing its end late, a server still being torn down) can never
    reach a later module's nodes or child processes."""
    from domain_coordinator import domain_id

    previous = os.environ['ROS_DOMAIN_ID']
    with domain_id(_next_domain) as module_domain:
        os.environ['ROS_DOMAIN_ID'] = str(module_domain)
        try:
            yield module_domain
        finally:
            os.environ['ROS_DOMAIN_ID'] = previous


@pytest.fixture
def ros_context() -> Iterator[object]:
    """A fresh rclpy Context per test, as rclpy's own tests do; shut down afterwards."""
    import rclpy
    from rclpy.context import Context

    context = Context()
    rclpy.init(context=context)
    try:
        yield context
    finally:
        rclpy.try_shutdown(context=context)


@pytest.fixture
def spin_node(ros_context) -> Iterator[Callable]:
    """Factory: spin_node(node) spins it on a multi-threaded executor in a background thread."""
    from rclpy.executors import MultiThreadedExecutor

    executor = MultiThreadedExecutor(num_threads=4, context=ros_context)
    nodes = []
    thread = threading.Thread(target=_spin_until_shutdown, args=(executor,), daemon=True)
    started = False

    def add(node):
        nonlocal started
        executor.add_node(node)
        nodes.append(node)
        if not started:
            thread.start()
            started = True
        return node

    try:
        yield add
    finally:
        executor.shutdown(timeout_sec=2.0)
        for node in nodes:
            node.destroy_node()
        if started:
            thread.join(timeout=5.0)


def _spin_until_shutdown(executor) -> None:
    with contextlib.suppress(Exception):
        executor.spin()


@pytest.fixture
def ros_process(tmp_path) -> Iterator[Callable[..., subprocess.Popen]]:
    """Factory: start a child process in its own process group; stopped (SIGINT, then SIGKILL) after.

    Output goes to a log file under tmp_path whose tail is printed if the test fails.
    """
    started: list[subprocess.Popen] = []

    def start(args: list[str], name: str = 'child', env: dict | None = None) -> subprocess.Popen:
        child = start_child(args, tmp_path / f'{name}.log', env)
        started.append(child)
        return child

    yield start
    for child in started:
        stop_child(child)
