"""Helpers shared by the test files (imported as `harness`; conftest.py holds the fixtures).

Kept out of conftest.py because tests/sim has a conftest.py too: `from conftest import ...` would
then depend on which of the two Python imported first.
"""
from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import importlib.util
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

REPO_ROOT = Path(__file__).resolve().parents[1]
_children: list[subprocess.Popen] = []
PR_SET_PDEATHSIG = 1   # linux/prctl.h
_LIBC = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)


def wait_for(predicate: Callable[[], bool], timeout_s: float, period_s: float = 0.02) -> bool:
    """Poll until predicate() holds; False on timeout (tests assert on it with their own message)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return predicate()


_STOPPED_LINE = re.compile(r'^\[INFO\] \[(\d+\.\d+)\] \[[^\]]+\]: stopped \(', re.MULTILINE)


def load_bench(name: str):
    """The module of `bench/<name>.py` (the bench scripts are files, not a package)."""
    spec = importlib.util.spec_from_file_location(name, REPO_ROOT / "bench" / f"{name}.py")
    bench = importlib.util.module_from_spec(spec)
    sys.modules[name] = bench          # dataclasses look their module up there
    spec.loader.exec_module(bench)
    return bench


def stopped_at_s(log_path: Path) -> float | None:
    """When a suite process said it had stopped (main.log_stopped: its last log line's stamp, wall
    seconds as time.time()), or None. The process's own stamp, not when the test saw it exit: a test
    process starved on a loaded machine reaps a child seconds after it is gone."""
    stamps = _STOPPED_LINE.findall(log_path.read_text(errors='replace'))
    return float(stamps[-1]) if stamps else None


def answer_resending(send: Callable[[], object], timeout_s: float, resend_s: float = 0.5):
    """The result of an idempotent request, sent again every `resend_s` until one answer comes
    (None after `timeout_s`): one sent while discovery is under way can be lost (rmw_fastrtps drops
    a response whose client it has not matched yet), as the scheduler's own round trip knows
    (`call_resending`). `send()` sends it and returns the rclpy Future."""
    deadline_s = time.monotonic() + timeout_s
    sent = []
    while time.monotonic() < deadline_s:
        sent.append(send())
        if wait_for(lambda: any(f.done() for f in sent), resend_s):
            return next(f for f in sent if f.done()).result()
    return None


def answers_parameter_requests(parameter_client, timeout_s: float, resend_s: float = 0.5) -> bool:
    """Whether a node answers a parameter request (an rclpy AsyncParameterClient to it) within
    `timeout_s` (`answer_resending`)."""
    return answer_resending(lambda: parameter_client.get_parameters(['use_sim_time']), timeout_s,
                            resend_s) is not None


def start_child(args: list[str], log_path: Path, env: dict | None = None,
                preexec_fn: Callable[[], None] | None = None) -> subprocess.Popen:
    """A child process in its own process group, output to log_path; always stopped at session end,
    and killed by the kernel if the test process dies first (PR_SET_PDEATHSIG: a session ended by
    its hang watchdog, pytest.ini's faulthandler_timeout, runs no teardown). Start children from
    the main thread: the signal comes when the thread that started the child ends.

    preexec_fn runs in the child before exec (e.g. to start it with a signal ignored)."""
    parent_pid = os.getpid()

    def preexec() -> None:
        _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        if os.getppid() != parent_pid:   # the test process died before prctl took effect
            os._exit(1)
        if preexec_fn is not None:
            preexec_fn()
    log = open(log_path, 'wb')
    child = subprocess.Popen(
        args, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, **(env or {})},
        start_new_session=True, cwd=REPO_ROOT, preexec_fn=preexec)
    log.close()
    child.log_path = log_path  # type: ignore[attr-defined]
    _children.append(child)
    return child


def stop_child(child: subprocess.Popen) -> None:
    """Stop a child from start_child (SIGINT, then SIGKILL) and print the tail of its log."""
    _stop_process(child)
    log_path = getattr(child, 'log_path', None)
    if log_path is not None and log_path.exists():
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


def stop_all_children() -> None:
    """Stop every child still running: the session's last line of defence against orphans."""
    for child in list(_children):
        _stop_process(child)


class SlowSearchClock:
    """The `time` module as the planning searches see it on a slow machine: each read of
    `perf_counter` is `step_s` later than the one before, on top of the real clock (or of 0 with
    `real=False`), so their wall-clock budgets run out early (or at their first look)."""

    def __init__(self, step_s: float, real: bool = True) -> None:
        self.step_s, self.real = step_s, real
        self._extra_s = 0.0

    def perf_counter(self) -> float:
        self._extra_s += self.step_s
        return (time.perf_counter() if self.real else 0.0) + self._extra_s

    def __getattr__(self, name: str):
        return getattr(time, name)


def slow_the_searches(monkeypatch, step_s: float, real: bool = True) -> None:
    """Give the searching methods (local search, portfolio, RL search) a `SlowSearchClock`; the
    planning loop's own clock, which only bounds a run, is left alone."""
    from dual_arm_scheduler.methods import local_search, portfolio, rl

    for module in (local_search, portfolio, rl):
        monkeypatch.setattr(module, "time", SlowSearchClock(step_s, real))
