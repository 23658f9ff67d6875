"""A `costs.CostModel` over a scenario's cost tables, fetched from wherever the predictor runs.

The scheduler node plans in a process without the predictor (and without PyBullet): what it knows
of a scenario comes from the cost_predictor in a few batched requests. Everything but the transit
motions is state-independent and arrives once, as `ScenarioTables`: the instance (what the hard
rules and the task state graph need), every location's joint configuration, the transfer of every
task pair, each idle arm's transfer row at every location, and the return home from every location
pair. Transit costs depend on both arms' locations jointly ((n+1)^4 cells, too many to predict
ahead), so `TableCostModel` asks its `TransitSource` for the matrices of the location pairs a
search visits, or for single cells (local search), in one request per call, and keeps every answer.

The in-process benchmark plans on the same model with the predictor itself as the source, so the
node and the benchmark send the same requests in the same order and get the same numbers: a
deterministic method gives the same plan in both.

Location indices in the tables: 0..n-1 = the arm rests at that task's place pose, n = home (the
model's API takes locations as -1 = home, as every `CostModel`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from dual_arm_scheduler.core.costs import HOME, BatchedCostViews, assemble_step_costs
from dual_arm_scheduler.core.problem import RearrangementInstance
from dual_arm_sim import rules


@dataclass(frozen=True)
class ScenarioTables:
    """The state-independent cost tables of one scenario (all durations in s, float32)."""

    instance: RearrangementInstance
    reachable: np.ndarray         # bool [2, n]: the predictor's IK reaches both poses of the task
    location_q: np.ndarray        # [2, n+1, J] each arm's configuration at each location index [rad]
    transfer_s: np.ndarray        # [n, n] both arms carrying (row left task, column right task)
    transfer_ok: np.ndarray       # bool [n, n]
    idle_transfer_s: np.ndarray   # [2, n+1, n]: arm a idle at location l, the other arm carrying task t
    idle_transfer_ok: np.ndarray  # bool [2, n+1, n]
    home_s: np.ndarray            # [n+1, n+1] both arms home from location indices (row left, column right)
    home_ok: np.ndarray           # bool [n+1, n+1]

    @property
    def n(self) -> int:
        return self.instance.n

    def __post_init__(self) -> None:
        n = self.instance.n
        j = np.shape(self.location_q)[-1] if np.ndim(self.location_q) == 3 else -1
        shapes = {'reachable': (2, n), 'location_q': (2, n + 1, j), 'transfer_s': (n, n),
                  'transfer_ok': (n, n), 'idle_transfer_s': (2, n + 1, n), 'idle_transfer_ok': (2, n + 1, n),
                  'home_s': (n + 1, n + 1), 'home_ok': (n + 1, n + 1)}
        for name, shape in shapes.items():
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f'cost tables: {name} has shape {np.shape(getattr(self, name))}, '
                                 f'expected {shape} (n = {n})')
        for name in ('location_q', 'transfer_s', 'idle_transfer_s'):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f'cost tables: {name} contains NaN or inf')


class TransitSource(Protocol):
    """Where transit costs come from (the predictor in-process, or the cost_predictor service)."""

    def transit_tables(self, loc_left: np.ndarray, loc_right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[k] locations (-1 = home) -> (duration_s [k, n+1, n+1] float32, ok bool [k, n+1, n+1])."""
        ...

    def transit_cells(self, loc_left: np.ndarray, loc_right: np.ndarray, left_cell: np.ndarray,
                      right_cell: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """[m] locations and matrix cells (n = idle) -> (duration_s [m] float32, ok bool [m])."""
        ...


class TableCostModel(BatchedCostViews):
    """The `CostModel` protocol (and `step_cells`) over `ScenarioTables` and a `TransitSource`.

    Every transit matrix or cell the source answered is kept, so a search pays for each location
    pair once; `requests` counts the calls made to the source (round trips, over DDS).
    """

    def __init__(self, tables: ScenarioTables, source: TransitSource) -> None:
        self.tables, self.source = tables, source
        self.n = tables.n
        self.instance = tables.instance
        self._reach_ext = np.concatenate([tables.reachable, np.ones((2, 1), bool)], axis=1)  # [2, n+1]
        self._transit: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        self._cells: dict[tuple[int, int, int, int], tuple[float, bool]] = {}
        self.requests = 0

    # --- indices ----------------------------------------------------------------------------------
    def _loc_index(self, loc, arm: int) -> np.ndarray:
        loc = np.asarray(loc)
        if loc.dtype.kind not in 'iu':
            raise ValueError(f"{('left', 'right')[arm]} locations must be integers, got dtype {loc.dtype}")
        loc = loc.astype(np.int64)
        if loc.size and (loc.min() < HOME or loc.max() >= self.n):
            raise ValueError(f"{('left', 'right')[arm]} location out of range: expected -1 (home) or "
                             f"0..{self.n - 1}, got {sorted(set(loc.ravel().tolist()))}")
        return np.where(loc == HOME, self.n, loc)

    def _loc(self, index: int) -> int:
        return HOME if index == self.n else int(index)

    def _possible(self, il: int, ir: int) -> bool:
        """Whether both arms can rest at these location indices (`rules.locations_possible`)."""
        return rules.locations_possible(self.tables.reachable, il, ir)

    def location_q(self, loc_left: int, loc_right: int) -> np.ndarray:
        """Both arms' configurations [2J] at these locations (-1 = home)."""
        il = int(self._loc_index(np.array([loc_left]), 0)[0])
        ir = int(self._loc_index(np.array([loc_right]), 1)[0])
        return np.concatenate([self.tables.location_q[0, il], self.tables.location_q[1, ir]])

    # --- transit, from the source -------------------------------------------------------------------
    def _fetch_pairs(self, il: np.ndarray, ir: np.ndarray) -> None:
        pairs = sorted({(int(a), int(b)) for a, b in zip(il, ir) if self._possible(int(a), int(b))}
                       - self._transit.keys())
        if not pairs:
            return
        self.requests += 1
        dur, ok = self.source.transit_tables(np.array([self._loc(a) for a, _ in pairs], np.int64),
                                             np.array([self._loc(b) for _, b in pairs], np.int64))
        shape = (len(pairs), self.n + 1, self.n + 1)
        if np.shape(dur) != shape or np.shape(ok) != shape:
            raise ValueError(f'transit source answered shapes {np.shape(dur)} / {np.shape(ok)}, expected {shape}')
        for k, pair in enumerate(pairs):
            self._transit[pair] = (np.asarray(dur[k], np.float32), np.asarray(ok[k], bool))

    def _transfer_at(self, il: int, ir: int) -> tuple[np.ndarray, np.ndarray]:
        t, n = self.tables, self.n
        dur = np.zeros((n + 1, n + 1), np.float32)
        ok = np.zeros((n + 1, n + 1), bool)
        dur[:n, :n], ok[:n, :n] = t.transfer_s, t.transfer_ok
        dur[n, :n], ok[n, :n] = t.idle_transfer_s[0, il], t.idle_transfer_ok[0, il]
        dur[:n, n], ok[:n, n] = t.idle_transfer_s[1, ir], t.idle_transfer_ok[1, ir]
        ok[n, n] = True  # both idle: nothing moves (a hard rule forbids it anyway)
        return dur, ok

    def step_costs_batch(self, loc_left, loc_right):
        """See `costs.CostModel.step_costs_batch`; pairs the arms cannot be in get zeros and False."""
        il, ir = self._loc_index(loc_left, 0), self._loc_index(loc_right, 1)
        if il.ndim != 1 or il.shape != ir.shape:
            raise ValueError(f'loc_left and loc_right must be [B] of equal length, got {il.shape} and {ir.shape}')
        self._fetch_pairs(il, ir)
        return assemble_step_costs(zip(il.tolist(), ir.tolist()), self.n, self._pair_costs)

    def _pair_costs(self, il: int, ir: int):
        """One possible pair's (transit_s, transit_ok, transfer_s, transfer_ok); None otherwise."""
        if not self._possible(il, ir):
            return None
        return (*self._transit[(il, ir)], *self._transfer_at(il, ir))

    def step_cells(self, loc_left, loc_right, left_cell, right_cell) -> tuple[np.ndarray, np.ndarray]:
        """Single joint actions: [B] locations and cells (n = idle) -> (transit_s + transfer_s [B],
        transit_ok & transfer_ok [B]), the entries `step_costs_batch` would give. Cells of known
        transit matrices are read from them, the rest asked of the source in one request."""
        il, ir = self._loc_index(loc_left, 0), self._loc_index(loc_right, 1)
        i, j = np.asarray(left_cell, np.int64), np.asarray(right_cell, np.int64)
        if not (il.ndim == 1 and il.shape == ir.shape == i.shape == j.shape):
            raise ValueError('step_cells needs four [B] arrays of equal length')
        n, b = self.n, il.shape[0]
        if i.size and (min(i.min(), j.min()) < 0 or max(i.max(), j.max()) > n):
            raise ValueError(f'cells must be 0..{n} (n = idle)')
        possible = np.array([self._possible(a, c) for a, c in zip(il.tolist(), ir.tolist())], bool)
        possible &= self._reach_ext[0][i] & self._reach_ext[1][j]
        keys = list(zip(il.tolist(), ir.tolist(), i.tolist(), j.tolist()))
        todo = [k for k in np.flatnonzero(possible)
                if keys[k][:2] not in self._transit and keys[k] not in self._cells]
        if todo:
            new = list(dict.fromkeys(keys[k] for k in todo))
            cols = np.array(new, np.int64).T
            self.requests += 1
            dur, ok = self.source.transit_cells(np.where(cols[0] == n, HOME, cols[0]),
                                                np.where(cols[1] == n, HOME, cols[1]), cols[2], cols[3])
            if np.shape(dur) != (len(new),) or np.shape(ok) != (len(new),):
                raise ValueError(f'transit source answered {np.shape(dur)} cells, expected {len(new)}')
            self._cells.update(zip(new, zip(np.asarray(dur, np.float32).tolist(), np.asarray(ok, bool).tolist())))
        transit_d = np.zeros(b, np.float32)
        transit_ok = np.zeros(b, bool)
        transfer_d = np.zeros(b, np.float32)
        transfer_ok = np.zeros(b, bool)
        for k in np.flatnonzero(possible):
            key = keys[k]
            if key[:2] in self._transit:
                dur, ok = self._transit[key[:2]]
                transit_d[k], transit_ok[k] = dur[key[2], key[3]], ok[key[2], key[3]]
            else:
                transit_d[k], transit_ok[k] = self._cells[key]
            f_dur, f_ok = self._transfer_cell(*key)
            transfer_d[k], transfer_ok[k] = f_dur, f_ok
        return (transit_d + transfer_d).astype(np.float64), possible & transit_ok & transfer_ok

    def _transfer_cell(self, il: int, ir: int, i: int, j: int) -> tuple[float, bool]:
        t, n = self.tables, self.n
        if i < n and j < n:
            return t.transfer_s[i, j], t.transfer_ok[i, j]
        if i == n and j < n:
            return t.idle_transfer_s[0, il, j], t.idle_transfer_ok[0, il, j]
        if j == n and i < n:
            return t.idle_transfer_s[1, ir, i], t.idle_transfer_ok[1, ir, i]
        return 0.0, True

    # --- return home, from the tables -------------------------------------------------------------
    def return_home(self, loc_left: int, loc_right: int) -> tuple[float, bool]:
        """See `costs.CostModel.return_home`."""
        il = int(self._loc_index(np.array([loc_left]), 0)[0])
        ir = int(self._loc_index(np.array([loc_right]), 1)[0])
        if not self._possible(il, ir):
            return float('nan'), False
        return float(self.tables.home_s[il, ir]), bool(self.tables.home_ok[il, ir])
