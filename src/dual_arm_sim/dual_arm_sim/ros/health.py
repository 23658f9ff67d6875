"""Each node's health on `/diagnostics` (diagnostic_msgs/DiagnosticArray), the standard
aggregator's input: whether the node is ready, whether it is busy, its last error, and the rates
of what it does (messages, requests, goals per second).

The node tells its `Health` what happens (`ready()`, `busy`, `error()`, `count()`) and what it
keeps (`gauge()`); a wall-clock
timer publishes one status a second, so health keeps coming while the cell's clock (/clock) is
paused or not yet running. The status is named after the node's fully qualified name, so two
namespaced cells stay apart in one aggregator.
"""
from __future__ import annotations

import threading
import time
from collections import Counter
from typing import Callable

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

DIAGNOSTICS_TOPIC = '/diagnostics'
PERIOD_S = 1.0
ERROR_WARN_S = 60.0   # an error keeps the level at WARN this long (it stays listed as last_error)


class Health:
    """The health of one node, published on /diagnostics every `period_s` of wall time."""

    def __init__(self, node: Node, hardware_id: str = 'dual_arm', period_s: float = PERIOD_S) -> None:
        self._node = node
        self._hardware_id = hardware_id
        self._lock = threading.Lock()
        self._ready = False
        self._busy = False
        self._last_error = ''
        self._last_error_wall_s = float('nan')
        self._counts: Counter = Counter()
        self._totals: Counter = Counter()
        self._gauges: dict[str, Callable[[], str]] = {}
        self._since_s = time.monotonic()
        self._publisher = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
        self._timer = node.create_timer(period_s, self.publish, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def ready(self) -> None:
        with self._lock:
            self._ready = True

    def set_busy(self, busy: bool) -> None:
        with self._lock:
            self._busy = bool(busy)

    def error(self, message: str) -> None:
        """Remember the latest error (listed until the next one; WARN for ERROR_WARN_S)."""
        with self._lock:
            self._last_error = message.splitlines()[0] if message else ''
            self._last_error_wall_s = time.monotonic()

    def count(self, what: str, n: int = 1) -> None:
        """One more `what` (a message, a request, a goal): reported as a rate and a total."""
        with self._lock:
            self._counts[what] += n
            self._totals[what] += n

    def gauge(self, key: str, read: Callable[[], str]) -> None:
        """A value the node keeps (e.g. the cell's measured time_scale), read at each status."""
        with self._lock:
            self._gauges[key] = read

    def status(self) -> DiagnosticStatus:
        """The status now; the rates cover the time since the previous call."""
        with self._lock:
            now_s = time.monotonic()
            elapsed_s = max(now_s - self._since_s, 1e-9)
            rates = {what: n / elapsed_s for what, n in self._counts.items()}
            self._counts.clear()
            self._since_s = now_s
            ready, busy, error, error_s = self._ready, self._busy, self._last_error, self._last_error_wall_s
            totals = dict(self._totals)
            gauges = dict(self._gauges)
        level, message = _level(ready, busy, error if now_s - error_s < ERROR_WARN_S else '')
        values = [KeyValue(key='ready', value=str(ready).lower()), KeyValue(key='busy', value=str(busy).lower()),
                  KeyValue(key='last_error', value=error)]
        if error:
            values.append(KeyValue(key='last_error_age_s', value=f'{now_s - error_s:.1f}'))
        for what in sorted(totals):
            values.append(KeyValue(key=f'{what}_rate_hz', value=f'{rates.get(what, 0.0):.2f}'))
            values.append(KeyValue(key=f'{what}_total', value=str(totals[what])))
        values += [KeyValue(key=key, value=read()) for key, read in gauges.items()]
        return DiagnosticStatus(level=level, name=self._node.get_fully_qualified_name(), message=message,
                                hardware_id=self._hardware_id, values=values)

    def publish(self) -> None:
        array = DiagnosticArray(status=[self.status()])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(array)


def _level(ready: bool, busy: bool, error: str) -> tuple[bytes, str]:
    if not ready:
        return DiagnosticStatus.WARN, 'starting'
    if error:
        return DiagnosticStatus.WARN, f'last error: {error}'
    return DiagnosticStatus.OK, 'busy' if busy else 'ready'
