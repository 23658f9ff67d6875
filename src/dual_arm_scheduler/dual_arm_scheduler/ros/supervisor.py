"""Process supervision for bringup: start children, notice a crash, stop them all, leave no orphans.

ROS-free on purpose: what "ready" means for a child is the caller's business (bringup asks the ROS
graph); this module only owns the processes. Each child runs in its own process group so a stop
reaches whatever the child started too.
"""
from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path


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
    """Starts children in order, reports the first that exits, stops all (SIGINT, then SIGKILL)."""

    log_dir: Path | None = None
    stop_grace_s: float = 10.0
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
                                     if stdout else None, start_new_session=True)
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
        """Stop every child in reverse start order; returns each one's exit code."""
        for child in reversed(list(self._children.values())):
            _signal_group(child, signal.SIGINT)
        deadline = time.monotonic() + self.stop_grace_s
        for child in self._children.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.wait(timeout=max(0.0, deadline - time.monotonic()))
        for child in self._children.values():
            _signal_group(child, signal.SIGKILL)  # stragglers and grandchildren
            child.wait()
        return {name: child.returncode for name, child in self._children.items()}


def _signal_group(child: subprocess.Popen, sig: int) -> None:
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(child.pid, sig)
