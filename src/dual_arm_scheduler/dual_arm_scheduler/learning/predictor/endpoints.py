"""Exact collision checks of a motion's start and goal, beside the learned feasibility.

The oracle refuses a motion before planning when its start or its goal configuration is in collision
(`MotionOracle.plan_motion`: 'start_in_collision', 'goal_in_collision', decided by
`Cell.check_collision` with the held boxes). In both shipped cells these are nearly all the
infeasible motions (held-out labels: default cell 993 of 993, two Pandas 1,289 of 1,290), and they
are where the learned feasibility errs: arm-arm contact of two configurations is a sharp boundary
that an MLP over joint angles draws only approximately (Panda: 86-91 % accuracy on those motions). A
collision check costs about 0.1 ms, the price of a few network rows, so the predictor does it
exactly and learns what is expensive: whether a planner finds a path between two free
configurations, and how long the motion takes.

Where the network is sure it stands: a probability above `confidence` (0.999) is feasible and one
below 1 - `confidence` infeasible without a check. On the held-out labels of both cells not one
motion above 0.999 collided and not one below 0.001 was feasible, and those are two thirds of the
rows: checking only the rest (28-37 % of the rows) kept the accuracy of checking all of them within
0.0-0.07 points on the validation labels, at a third of the checks. Between the two, a motion is
feasible when neither endpoint collides and the network's probability reaches `path_threshold`. That
threshold is lower than the network's own 0.5, because the network's probability also carries the
collision risk the check has already excluded: among endpoint-free held-out motions a planner failed
on 1 of 4,711 (Panda) and 0 of 5,007 (default cell), and the network's probability of those feasible
motions fell below 0.5 for 2.9 % of them (Panda). The default is chosen on a validation label set
(models/cost_predictor.md, "Exact endpoint checks").

Rows repeat configurations (the goals of a transit matrix are the same pre-grasp pairs from every
start pair, a transfer's start is a transit's goal with the boxes held), so each distinct
(configuration, held boxes) is checked once and its answer kept for the checker's lifetime (one
scenario in `PredictedCostModel`). The cost (README, "Exact endpoint checks"): checking every row
took about 6,000 checks for a first plan at n = 40 (0.3-0.5 s in-process). Deciding pairs of arm
poses whose bounding boxes are apart from each arm alone took 70 % fewer two-arm checks and no less
time: the checks of overlapping pairs, which remain, are where the time goes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dual_arm_scheduler.learning.predictor.features import MotionLayout


@dataclass(frozen=True)
class EndpointChecks:
    """How a predicted cost model decides feasibility. enabled: the checks below, else the network
    alone at its own threshold; path_threshold: the network's cut between collision-free
    endpoints; confidence: network probabilities above it (or below 1 - it) stand unchecked
    (1 = check every motion). The defaults are the values best on validation labels of both
    shipped cells (models/cost_predictor.md)."""

    enabled: bool = True
    path_threshold: float = 0.01
    confidence: float = 0.999

    def checker(self, cell, layout: MotionLayout) -> "EndpointChecker | None":
        """A checker on `cell` (None when disabled)."""
        return EndpointChecker(cell, layout, self.path_threshold, self.confidence) if self.enabled else None


class EndpointChecker:
    """`collides(rows)`: whether each raw motion row's start or goal configuration is in collision,
    by the cell's own check (the oracle's), cached per distinct endpoint.

    `cell`: a `dual_arm_sim.cell.Cell` with the arms of the rows (not thread-safe: PyBullet's
    client is not; the cost_predictor serves one request at a time).
    """

    def __init__(self, cell, layout: MotionLayout, path_threshold: float = EndpointChecks.path_threshold,
                 confidence: float = EndpointChecks.confidence) -> None:
        if not 0.0 <= path_threshold < 1.0:
            raise ValueError(f"path_threshold must be in [0, 1), got {path_threshold}")
        if not 0.5 <= confidence <= 1.0:
            raise ValueError(f"confidence must be in [0.5, 1] (1: check every motion), got {confidence}")
        if cell.n_joints != layout.n_joints:
            raise ValueError(f"the cell's arms have {cell.n_joints} joints, the rows {layout.n_joints}")
        self.cell, self.layout = cell, layout
        self.path_threshold = float(path_threshold)
        self.confidence = float(confidence)
        self._known: dict[bytes, bool] = {}
        self.checks = 0   # collision checks run (cache misses)

    @property
    def decided(self) -> int:
        """Distinct endpoints decided so far (each once)."""
        return len(self._known)

    def _endpoints(self, rows: np.ndarray) -> np.ndarray:
        """[2B, 2J + 8] float32: each row's start then goal configuration with its held boxes
        (columns: left q, right q, held left, held right, left box xyz, right box xyz)."""
        lay = self.layout
        boxes = np.concatenate([rows[:, lay.held], rows[:, lay.box_size]], axis=1)
        return np.ascontiguousarray(np.concatenate([np.concatenate([rows[:, lay.q_start], boxes], axis=1),
                                                    np.concatenate([rows[:, lay.q_goal], boxes], axis=1)]))

    def _collides(self, endpoint: np.ndarray) -> bool:
        key = endpoint.tobytes()
        known = self._known.get(key)
        if known is None:
            j2 = 2 * self.layout.n_joints
            held = endpoint[j2:j2 + 2] > 0.5
            sizes = endpoint[j2 + 2:].reshape(2, 3).astype(float)
            boxes = tuple(tuple(sizes[arm]) if held[arm] else None for arm in (0, 1))
            known = self._known[key] = bool(self.cell.check_collision(endpoint[:j2].astype(float), boxes))
            self.checks += 1
        return known

    def collides(self, rows: np.ndarray) -> np.ndarray:
        """bool [B]: the start or the goal of each row [B, D] is in collision."""
        rows = np.asarray(rows, np.float32)
        b = rows.shape[0]
        if b == 0:
            return np.zeros(0, bool)
        endpoints = self._endpoints(rows)
        as_bytes = endpoints.view(np.dtype((np.void, endpoints.dtype.itemsize * endpoints.shape[1]))).ravel()
        _, first, inverse = np.unique(as_bytes, return_index=True, return_inverse=True)
        unique = endpoints[first]
        hit = np.fromiter((self._collides(e) for e in unique), bool, len(unique))[inverse.ravel()]
        return hit[:b] | hit[b:]

    def feasible(self, rows: np.ndarray, p_feasible: np.ndarray) -> np.ndarray:
        """bool [B]: the network's answer where it is sure (p above `confidence` or below
        1 - `confidence`), else both endpoints free and p >= `path_threshold`."""
        p = np.asarray(p_feasible)
        unsure = (p >= 1.0 - self.confidence) & (p <= self.confidence)
        out = p > self.confidence
        if unsure.any():
            out[unsure] = ~self.collides(np.asarray(rows)[unsure]) & (p[unsure] >= self.path_threshold)
        return out
