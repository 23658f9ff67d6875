"""Test harness shared by every test: DDS isolation per session, rclpy fixtures, child processes.

Each pytest session reserves its own ROS_DOMAIN_ID (domain_coordinator holds a socket for it, so
parallel sessions on one machine never pick the same one) and restricts discovery to localhost.
Child processes inherit the environment and are always stopped, even when a test fails.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Callable, Iterator

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
for package_dir in ('src/dual_arm_sim', 'src/dual_arm_scheduler'):
    # The cores import without a colcon build (symlink-install points at the same files).
    path = str(REPO_ROOT / package_dir)
    if path not in sys.path:
        sys.path.insert(0, path)

_domain_reservation: contextlib.ExitStack | None = None
_children: list[subprocess.Popen] = []


def pytest_configure(config: pytest.Config) -> None:
    global _domain_reservation
    from domain_coordinator import domain_id

    _domain_reservation = contextlib.ExitStack()
    os.environ['ROS_DOMAIN_ID'] = str(_domain_reservation.enter_context(domain_id()))
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ.setdefault('FASTDDS_BUILTIN_TRANSPORTS', 'UDPv4')
    os.environ.setdefault('PYTHONUNBUFFERED', '1')


def pytest_unconfigure(config: pytest.Config) -> None:
    for child in list(_children):
        _stop_process(child)
    if _domain_reservation is not None:
        _domain_reservation.close()


def pytest_report_header(config: pytest.Config) -> str:
    return f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} discovery=LOCALHOST"


def wait_for(predicate: Callable[[], bool], timeout_s: float, period_s: float = 0.02) -> bool:
    """Poll until predicate() holds; False on timeout (tests assert on it with their own message)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return predicate()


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
    started: list[tuple[subprocess.Popen, Path]] = []

    def start(args: list[str], name: str = 'child', env: dict | None = None) -> subprocess.Popen:
        log_path = tmp_path / f'{name}.log'
        log = open(log_path, 'wb')
        child = subprocess.Popen(
            args, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, **(env or {})},
            start_new_session=True, cwd=REPO_ROOT)
        log.close()
        child.log_path = log_path  # type: ignore[attr-defined]
        _children.append(child)
        started.append((child, log_path))
        return child

    yield start
    for child, log_path in started:
        _stop_process(child)
        if log_path.exists():
            tail = log_path.read_text(errors='replace')[-3000:]
            sys.stdout.write(f'\n--- {log_path.name} (exit {child.returncode}) ---\n{tail}\n')


def _stop_process(child: subprocess.Popen, grace_s: float = 5.0) -> None:
    if child.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(child.pid, signal.SIGINT)
        try:
            child.wait(timeout=grace_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.pid, signal.SIGKILL)
            child.wait(timeout=grace_s)
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(child.pid, signal.SIGKILL)  # grandchildren left in the group
    if child in _children:
        _children.remove(child)
