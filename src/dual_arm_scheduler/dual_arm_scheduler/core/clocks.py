"""The cell's clock as the executor and the scheduler see it, without ROS (and without the physics
engine: the scheduler process imports this).

- `MotionClock`: seconds for motion time limits on the cell's own clock, which a paused cell stops
  and a silent one (dead, SIGSTOPped) no longer drives (then wall rate);
- `CellRate`: the rate the cell's clock runs at (its time_scale), measured from the stamps of its
  reports against their arrival, so that only the simulator is told a time_scale.
"""
from __future__ import annotations

import collections
import threading
import time
from typing import Callable


class MotionClock:
    """Seconds for motion time limits on a cell's own clock (the executor under use_sim_time).

    While the cell reports (`alive`: its joint_states, or /clock, arriving) this is the cell's
    clock plus an offset, so a paused cell (its clock stopped, its reports still coming) pauses
    every limit; once the cell has been silent for `silent_s` (simulator dead or stopped) it runs on
    at wall rate, so that a limit still ends the wait. It never jumps: when the cell reports again
    (or for the first time) it goes on from where it stands, and a clock that restarts (a new
    simulator) or lags what was extrapolated is followed from there. A `cell_s` of 0 is no reading
    (a ROS clock under use_sim_time reads 0 until its first /clock): before it, this runs at wall
    rate too. Stamps on the cell's clock (when the controller started a trajectory) are taken onto
    this one by `of_cell_s` while it follows the cell.
    """

    def __init__(self, silent_s: float = 0.5, wall_s: Callable[[], float] = time.monotonic) -> None:
        self.silent_s = silent_s          # wall seconds without reports: the cell is silent
        self._wall_s = wall_s
        self._lock = threading.Lock()
        self._offset_s = 0.0
        self._following = False           # whether the last reading followed the cell's clock
        self._last_s, self._last_wall_s = 0.0, wall_s()

    def now_s(self, cell_s: float, alive: bool) -> float:
        with self._lock:
            wall_s = self._wall_s()
            following = alive and cell_s > 0.0
            extrapolated_s = self._last_s + (wall_s - self._last_wall_s)
            if not following:
                value = extrapolated_s
            elif not self._following:           # back (or first): on from where this one stands
                self._offset_s = extrapolated_s - cell_s
                value = extrapolated_s
            else:
                value = cell_s + self._offset_s
                if value < self._last_s:
                    self._offset_s += self._last_s - value
                    value = self._last_s
            self._following = following
            self._last_s, self._last_wall_s = value, wall_s
            return value

    def of_cell_s(self, cell_s: float) -> float | None:
        """A time on the cell's clock as a time on this one, at the offset of the last reading;
        None unless that reading followed the cell's clock (no offset relates them then)."""
        with self._lock:
            return cell_s + self._offset_s if self._following else None


class CellRate:
    """Cell seconds per wall second, measured: how far the stamps of the cell's reports (its
    joint_states, on the cell's clock) advance against the wall time they arrive in. The executor
    reads its time_scale from the cell this way, so the simulator's `time_scale` is the only one.

    The sum of the cell-clock steps over the sum of their wall intervals, for the steps of the
    last `window_s` wall seconds in which the cell's clock advanced, once they span `min_span_s`
    (a burst of late reports on a loaded machine evens out in the sums). Steps in which it stood
    still (paused) are left out, so that a paused cell keeps the rate it runs at and limits computed
    then are those of the running cell; `default` before any is measured. A clock that goes back
    (a restarted cell) starts again.
    """

    def __init__(self, window_s: float = 2.0, min_span_s: float = 0.3, default: float = 1.0) -> None:
        self.window_s, self.min_span_s = window_s, min_span_s
        self._lock = threading.Lock()
        self._last: tuple[float, float] | None = None              # (wall s, cell s) of the last report
        self._steps: collections.deque[tuple[float, float, float]] = collections.deque()  # wall s, dwall, dcell
        self._rate = default
        self._measured = False

    def observe(self, wall_s: float, cell_s: float) -> None:
        with self._lock:
            last, self._last = self._last, (wall_s, cell_s)
            if last is None:
                return
            if cell_s < last[1]:
                self._steps.clear()
                return
            if cell_s > last[1] and wall_s > last[0]:
                self._steps.append((wall_s, wall_s - last[0], cell_s - last[1]))
            while self._steps and wall_s - self._steps[0][0] > self.window_s:
                self._steps.popleft()
            wall_span_s = sum(step[1] for step in self._steps)
            if wall_span_s >= self.min_span_s:
                self._rate = sum(step[2] for step in self._steps) / wall_span_s
                self._measured = True

    def rate(self) -> float:
        with self._lock:
            return self._rate

    def measured(self) -> bool:
        """Whether `rate` is a measurement yet (else it is `default`)."""
        with self._lock:
            return self._measured
