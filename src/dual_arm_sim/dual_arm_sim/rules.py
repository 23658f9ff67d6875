"""The hard rules of dual-arm rearrangement: which joint actions are legal whatever they cost.

This is the one definition every consumer applies: the motion-planning oracle (`motion.py`, which
must not import the scheduler), the scheduler's problem and state (`dual_arm_scheduler.core`), the
cost models, the learned predictor's matrices and every method. A joint action is illegal when

- both arms take the same task;
- an arm takes a task that is already done;
- two simultaneous picks, or two simultaneous places, are closer than the safety distance
  (box centres in the table plane);
- an arm takes a task it cannot reach;
- both arms idle (no progress).

Masks are (n+1) x (n+1) over matrix *cells* (row = left arm's choice, column = right arm's choice,
0..n-1 = task index, n = idle), as in docs/core_api.md. The state-independent rules form the
*static* mask (`static_mask`); `global_mask` adds the done tasks and any cost model's feasibility.
`mask_done` works on numpy arrays and torch tensors alike (batched leading dimensions allowed), so
the scalar state and the batched torch state apply the same rule code.

The safety distance is a property of the cell: `dual_arm_sim.cell.CellConfig.safety_distance_m`
(set in config/cell.yaml); `SAFETY_DISTANCE_M` is that field's default and the only literal.
"""

from __future__ import annotations

from typing import Any

import numpy as np

IDLE = -1  # an arm that takes no task this step (task-index form)
HOME = -1  # an arm's location before it placed anything (location form)
SAFETY_DISTANCE_M = 0.1  # default of CellConfig.safety_distance_m


def _check_xy(pick_xy: np.ndarray, place_xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pick = np.asarray(pick_xy, float)
    place = np.asarray(place_xy, float)
    if pick.ndim != 2 or pick.shape[1] != 2 or place.shape != pick.shape:
        raise ValueError(f"pick_xy and place_xy must both be [n, 2], got {pick.shape} and {place.shape}")
    return pick, place


def _distance_m(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Euclidean distance of points in the table plane (last axis x, y), broadcasting."""
    d = a - b
    return np.sqrt((d * d).sum(axis=-1))


def safety_mask(pick_xy: np.ndarray, place_xy: np.ndarray, safety_distance_m: float) -> np.ndarray:
    """bool [n, n]: True where tasks (row, column) may be picked together and placed together,
    i.e. both their pick centres and their place centres are at least `safety_distance_m` apart."""
    pick, place = _check_xy(pick_xy, place_xy)
    d_pick = _distance_m(pick[:, None, :], pick[None, :, :])
    d_place = _distance_m(place[:, None, :], place[None, :, :])
    return (d_pick >= safety_distance_m) & (d_place >= safety_distance_m)


def safety_ok(pick_xy: np.ndarray, place_xy: np.ndarray, left_task: int, right_task: int,
              safety_distance_m: float) -> bool:
    """The safety rule for one pair of task indices (`IDLE` pairs with anything): the same
    arithmetic as `safety_mask`, for callers that check a single action (the oracle)."""
    if int(left_task) == IDLE or int(right_task) == IDLE:
        return True
    a, b = int(left_task), int(right_task)
    pick, place = np.asarray(pick_xy, float), np.asarray(place_xy, float)
    d_pick = _distance_m(pick[a], pick[b])
    d_place = _distance_m(place[a], place[b])
    return bool(d_pick >= safety_distance_m and d_place >= safety_distance_m)


def static_mask(pick_xy: np.ndarray, place_xy: np.ndarray, reachable: np.ndarray,
                safety_distance_m: float) -> np.ndarray:
    """bool [n+1, n+1]: the hard rules that do not depend on the state (same task twice, the
    safety rule, a task an arm cannot reach, both idle). `reachable`: bool [2, n] per arm."""
    pick, place = _check_xy(pick_xy, place_xy)
    n = pick.shape[0]
    reach = np.asarray(reachable, bool)
    if reach.shape != (2, n):
        raise ValueError(f"reachable must be bool [2, {n}], got shape {reach.shape}")
    mask = np.ones((n + 1, n + 1), bool)
    mask[:n, :n] = safety_mask(pick, place, safety_distance_m)
    mask[np.arange(n), np.arange(n)] = False   # the same task twice
    mask[:n, :] &= reach[0][:, None]           # left cannot reach the row's task
    mask[:, :n] &= reach[1][None, :]           # right cannot reach the column's task
    mask[n, n] = False                         # both idle
    return mask


def locations_possible(reachable: np.ndarray, index_left: int, index_right: int) -> bool:
    """Whether both arms can rest at these locations (table indices, n = home): each at home or at
    a task it can reach, and not both at one task (each task is placed by one arm). Exhaustive
    callers (the exact search, the batched environment's tables) ask about every pair; cost models
    answer the impossible ones with all-False masks instead of computing them."""
    n = reachable.shape[1]
    ok = [index == n or bool(reachable[arm, index]) for arm, index in ((0, index_left), (1, index_right))]
    return ok[0] and ok[1] and (index_left != index_right or index_left == n)


def mask_done(mask: Any, done: Any) -> Any:
    """`mask` [..., n+1, n+1] with every done task's row and column cleared (a new array).

    numpy arrays or torch tensors, with any leading batch dimensions shared by `done` [..., n];
    the idle row and column are never touched by this rule."""
    n = done.shape[-1]
    if tuple(mask.shape[-2:]) != (n + 1, n + 1):
        raise ValueError(f"mask must be [..., {n + 1}, {n + 1}] for {n} done flags, got {tuple(mask.shape)}")
    out = mask.copy() if isinstance(mask, np.ndarray) else mask.clone()
    free = ~done
    out[..., :n, :] &= free[..., :, None]
    out[..., :, :n] &= free[..., None, :]
    return out


def global_mask(static: np.ndarray, done: np.ndarray, *feasible: np.ndarray | None) -> np.ndarray:
    """bool [n+1, n+1]: every hard rule at a state with tasks `done` (bool [n]) AND each given
    feasibility mask (a cost model's transit and transfer feasibility; None entries are skipped).
    `static` is `static_mask` of the instance."""
    done = np.asarray(done)
    n = static.shape[0] - 1
    if done.shape != (n,) or (done.dtype != bool and not np.isin(done, (0, 1)).all()):
        raise ValueError(f"done must be bool [{n}], got {done.dtype} shape {done.shape}")
    mask = mask_done(np.asarray(static, bool), done.astype(bool))
    for ok in feasible:
        if ok is not None:
            mask &= np.asarray(ok, bool)
    return mask
