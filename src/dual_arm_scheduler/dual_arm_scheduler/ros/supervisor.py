"""Process supervision for bringup: start children, notice a crash, stop them all, leave no orphans.

ROS-free on purpose: what "ready" means for a child is the caller's business (bringup asks the ROS
graph); this module only owns the processes. Each child runs in its own process group so a stop
reaches whatever the child started too, and dies with the supervisor: the kernel sends it SIGTERM
when the supervising process ends, even by SIGKILL (Linux PR_SET_PDEATHSIG, set between fork and
exec). Children start with SIGINT and SIGTERM at their default disposition, whatever the supervisor
inherited (a background job of a script starts with SIGINT ignored).
"""
from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable


PR_SET_PDEATHSIG = 1   # linux/prctl.h
_LIBC = ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)


def _child_preexec(parent_pid: int) -> Callable[[], None]:
    """Runs in the child between fork and exec: die with the parent, default stop signals."""
    def preexec() -> None:
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, signal.SIG_DFL)
        _LIBC.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0)
        if os.getppid() != parent_pid:   # the parent died before prctl took effect
            os._exit(1)
    return preexec


@dataclass(frozen=True)
class ChildSpec:
    """One child process: a name for messages and the command line."""

    name: str
    argv: tuple[str, ...]


@dataclass
class ChildExit:
    name: str
    returncode: int


@dataclass
class Supervisor:
    """Starts children in order, reports the first that exits, and stops all in three waves (SIGINT,
    then SIGKILL after stop_grace_s a wave): the last started (the scheduler, the client) alone
    first, so it ends its goals while the servers it waits on still answer; then every child
    between at once; the first started (the recorder, or the simulator that owns the clock) last,
    so it records the last results. Waves keep that order and stop the suite in about three
    node stop times instead of one per child."""

    log_dir: Path | None = None
    stop_grace_s: float = 3.0
    _children: dict[str, subprocess.Popen] = field(default_factory=dict)

    def start(self, spec: ChildSpec) -> subprocess.Popen:
        if spec.name in self._children:
            raise ValueError(f'child {spec.name!r} already started')
        stdout = None
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            stdout = open(self.log_dir / f'{spec.name}.log', 'wb')
        try:
            child = subprocess.Popen(list(spec.argv), stdout=stdout, stderr=subprocess.STDOUT
                                     if stdout else None, start_new_session=True,
                                     preexec_fn=_child_preexec(os.getpid()))
        finally:
            if stdout is not None:
                stdout.close()
        self._children[spec.name] = child
        return child

    @property
    def names(self) -> list[str]:
        return list(self._children)

    def first_exit(self) -> ChildExit | None:
        """The first child (in start order) that has exited, or None while all run."""
        for name, child in self._children.items():
            returncode = child.poll()
            if returncode is not None:
                return ChildExit(name, returncode)
        return None

    def wait_any(self, timeout_s: float | None = None, period_s: float = 0.1) -> ChildExit | None:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while deadline is None or time.monotonic() < deadline:
            exited = self.first_exit()
            if exited is not None:
                return exited
            time.sleep(period_s)
        return self.first_exit()

    def stop_all(self) -> dict[str, int]:
        """Stop every child in waves (see the class); returns each one's exit code."""
        children = list(self._children.values())
        waves = [children[-1:], children[1:-1], children[:1]] if len(children) > 2 else [children[::-1]]
        for wave in waves:
            self._interrupt(wave)
        for child in self._children.values():
            _signal_group(child, signal.SIGKILL)  # stragglers and grandchildren
            child.wait()
        return {name: child.returncode for name, child in self._children.items()}

    def _interrupt(self, wave: list[subprocess.Popen]) -> None:
        """SIGINT to each running child of the wave at once, then wait up to stop_grace_s for all."""
        running = [child for child in wave if child.poll() is None]
        for child in running:
            _signal_group(child, signal.SIGINT)
        deadline = time.monotonic() + self.stop_grace_s
        for child in running:
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.wait(timeout=max(0.0, deadline - time.monotonic()))


def _signal_group(child: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(child.pid, sig)
