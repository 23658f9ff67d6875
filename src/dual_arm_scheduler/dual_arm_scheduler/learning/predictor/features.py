"""The predictor's raw input layout: one row per two-arm motion.

Labels, training and inference must agree on this layout byte for byte, so it lives in one place.
A row holds what the paper's predictor sees: the current and target joint configurations of both
arms, which arm holds a box and its size, and the motion kind. Derived features (joint deltas,
rest-to-rest time bounds) are computed inside the model from this row, so a checkpoint's input
contract stays this plain vector.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

TRANSIT, TRANSFER = 0, 1
KIND_NAMES = ("transit", "transfer")


@dataclass(frozen=True)
class MotionLayout:
    """Column slices of a raw motion row for arms with `n_joints` joints each."""

    n_joints: int = 6

    @property
    def dim(self) -> int:
        return 4 * self.n_joints + 2 + 6 + 1

    @property
    def q_start(self) -> slice:
        return slice(0, 2 * self.n_joints)

    @property
    def q_goal(self) -> slice:
        return slice(2 * self.n_joints, 4 * self.n_joints)

    @property
    def held(self) -> slice:
        start = 4 * self.n_joints
        return slice(start, start + 2)

    @property
    def box_size(self) -> slice:
        start = 4 * self.n_joints + 2
        return slice(start, start + 6)

    @property
    def kind(self) -> int:
        return 4 * self.n_joints + 8

    def names(self) -> list[str]:
        """Column names, stored in checkpoints and manifests so a reader can check the layout."""
        joints = [f"{side}_j{k + 1}" for side in ("left", "right") for k in range(self.n_joints)]
        return (
            [f"q_start_{j}" for j in joints]
            + [f"q_goal_{j}" for j in joints]
            + ["held_left", "held_right"]
            + [f"box_{side}_{axis}_m" for side in ("left", "right") for axis in "xyz"]
            + ["kind_transfer"]
        )


def encode_motions(
    layout: MotionLayout,
    q_start: np.ndarray,
    q_goal: np.ndarray,
    held: np.ndarray,
    box_size_m: np.ndarray,
    kind: np.ndarray,
) -> np.ndarray:
    """Stack motion descriptions into raw rows [B, layout.dim] (float32).

    q_start, q_goal: [B, 2*J] radians (left arm then right arm); held: bool [B, 2];
    box_size_m: [B, 2, 3] (ignored where not held: set to zero so idle arms look alike);
    kind: [B] TRANSIT or TRANSFER.
    """
    q_start = np.asarray(q_start, dtype=np.float64)
    batch = q_start.shape[0]
    joints = 2 * layout.n_joints
    _check_shape("q_start", q_start, (batch, joints))
    q_goal = np.asarray(q_goal, dtype=np.float64)
    _check_shape("q_goal", q_goal, (batch, joints))
    held = np.asarray(held, dtype=bool)
    _check_shape("held", held, (batch, 2))
    box_size_m = np.asarray(box_size_m, dtype=np.float64)
    _check_shape("box_size_m", box_size_m, (batch, 2, 3))
    kind = np.asarray(kind)
    _check_shape("kind", kind, (batch,))
    rows = np.zeros((batch, layout.dim), dtype=np.float32)
    rows[:, layout.q_start] = q_start
    rows[:, layout.q_goal] = q_goal
    rows[:, layout.held] = held
    rows[:, layout.box_size] = (box_size_m * held[:, :, None]).reshape(batch, 6)
    rows[:, layout.kind] = kind == TRANSFER
    return rows


def _check_shape(name: str, array: np.ndarray, shape: tuple[int, ...]) -> None:
    if array.shape != shape:
        raise ValueError(f"{name} has shape {array.shape}, expected {shape}")
