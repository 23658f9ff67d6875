"""Greedy allocation: the cheapest legal cell of the cost matrix at every step, with step-back.

"Cheapest" is per task done by default: the raw lowest cell is almost always a single task with
the other arm idle (one arm's move is shorter than the slower of two), which would serialize the
whole rearrangement and throw away the second arm. Dividing by the number of tasks the action
does compares a pair with two singles on an equal footing. `per_task=False` gives the raw rule.
Step-back comes from the planning loop: a dead end masks the action that led there.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dual_arm_scheduler.core.costs import CostModel
from dual_arm_scheduler.core.problem import CostMatrix, RearrangementInstance
from dual_arm_scheduler.core.state import RearrangementState


@dataclass(frozen=True)
class GreedyConfig:
    per_task: bool = True


class GreedyAllocator:
    """`planning.Allocator`: argmin of the (per-task) step cost over the global mask."""

    name = "greedy"

    def __init__(self, config: GreedyConfig = GreedyConfig()) -> None:
        self.config = config

    def reset(self, instance: RearrangementInstance, model: CostModel) -> None:
        n = instance.n
        tasks = np.full((n + 1, n + 1), 2.0)
        tasks[n, :] -= 1
        tasks[:, n] -= 1
        tasks[n, n] = 1.0  # never legal; avoids a division by zero
        self._tasks = tasks

    def propose(self, instance: RearrangementInstance, state: RearrangementState,
                matrix: CostMatrix) -> tuple[int, int] | None:
        if not matrix.mask.any():
            return None
        cost = matrix.cost_s
        if self.config.per_task:
            cost = cost / self._tasks
        i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
        return int(i), int(j)
