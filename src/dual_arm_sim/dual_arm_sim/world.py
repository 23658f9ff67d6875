"""Where the boxes are: grasp, carry and release bookkeeping of a scenario, without ROS or PyBullet.

The simulator node feeds it fingertip poses (from the cell's FK); it answers which box each
gripper holds, where every box is, and each task's status:
- close (grasp): the nearest PENDING box under the fingertip is attached — under = the fingertip
  lies above the box's top face (inside its footprint, in the box frame) and at most
  `grasp_reach_m` above it. The box then hangs under the fingertip (its top at the fingertip, the
  same relative yaw and footprint offset as when it was grasped) and moves rigidly with it; its
  task becomes ACTIVE.
- open (release): the box is set down vertically on the table below: DONE when its centre lands
  within `place_tolerance_m` of the place pose, else PENDING again with its pick pose moved to
  where it now lies. The arm's location becomes the task id when DONE.
A refusal raises `GripperRefused` with the reason and changes nothing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial.transform import Rotation

from dual_arm_sim.scenario import BoxPose, Scenario, footprints_overlap

PENDING, ACTIVE, DONE = 0, 1, 2     # the values of dual_arm_msgs/ObjectTask's constants
HOME_LOCATION = -1
_BELOW_TOLERANCE_M = 0.005          # the fingertip may touch the top face this deep


class GripperRefused(RuntimeError):
    """A gripper command cannot be carried out; the message says why."""


@dataclass(frozen=True)
class WorldConfig:
    """Grasp and place tolerances, and the table the boxes rest on."""

    table_top_z_m: float
    table_centre_xy: tuple[float, float]
    table_size_xy: tuple[float, float]
    grasp_reach_m: float = 0.07
    place_tolerance_m: float = 0.01

    def __post_init__(self) -> None:
        if not self.grasp_reach_m > 0 or not self.place_tolerance_m > 0:
            raise ValueError("WorldConfig: grasp_reach_m and place_tolerance_m must be > 0")


@dataclass
class _Grip:
    """A held box: its centre and orientation in the fingertip frame."""

    task: int
    offset_xyz: np.ndarray
    rotation: Rotation


def box_quat(pose: BoxPose) -> np.ndarray:
    """Orientation xyzw of a box resting flat with heading pose.yaw_rad."""
    return Rotation.from_euler("z", pose.yaw_rad).as_quat()


class World:
    """Box poses, task statuses, and what each arm holds; see the module docstring."""

    def __init__(self, scenario: Scenario, config: WorldConfig) -> None:
        self.scenario = scenario
        self.config = config
        self.reset()

    def reset(self) -> None:
        """Every box back at its pick pose, every task PENDING, both grippers empty, arms home."""
        n = len(self.scenario.tasks)
        self.poses: list[BoxPose] = [t.pick for t in self.scenario.tasks]
        self.picks: list[BoxPose] = list(self.poses)
        self.status: list[int] = [PENDING] * n
        self.location: list[int] = [HOME_LOCATION, HOME_LOCATION]
        self._grips: list[_Grip | None] = [None, None]

    # ------------------------------------------------------------------ queries
    def holding(self, arm: int) -> int | None:
        """Task index held by the arm, None when its gripper is empty."""
        grip = self._grips[arm]
        return None if grip is None else grip.task

    def held_box_pose(self, arm: int, tip_xyz, tip_quat) -> tuple[np.ndarray, np.ndarray]:
        """Centre [3] and orientation xyzw [4] of the box the arm holds, for its fingertip pose."""
        grip = self._grips[arm]
        if grip is None:
            raise ValueError(f"arm {arm} holds no box")
        tip = Rotation.from_quat(tip_quat)
        centre = np.asarray(tip_xyz, dtype=float) + tip.apply(grip.offset_xyz)
        return centre, (tip * grip.rotation).as_quat()

    def box_pose(self, task: int, tips) -> tuple[np.ndarray, np.ndarray]:
        """Centre and orientation of a box; tips = ((xyz, quat) left, (xyz, quat) right)."""
        for arm in (0, 1):
            if self.holding(arm) == task:
                return self.held_box_pose(arm, *tips[arm])
        pose = self.poses[task]
        return pose.xyz(), box_quat(pose)

    # ------------------------------------------------------------------ gripper
    def grasp(self, arm: int, tip_xyz, tip_quat) -> int:
        """Attach the nearest PENDING box under the fingertip; returns its task index."""
        if self._grips[arm] is not None:
            raise GripperRefused(f"already holding task id {self._task_id(self._grips[arm].task)}")
        tip_xyz = np.asarray(tip_xyz, dtype=float)
        best, best_gap = None, math.inf
        for k, status in enumerate(self.status):
            if status != PENDING or any(g is not None and g.task == k for g in self._grips):
                continue
            gap = self._gap_above_top(k, tip_xyz)
            if gap is not None and gap < best_gap:
                best, best_gap = k, gap
        if best is None:
            raise GripperRefused(self._nothing_in_reach(tip_xyz))
        pose = self.poses[best]
        size = self.scenario.tasks[best].size_m
        tip = Rotation.from_quat(tip_quat)
        box = Rotation.from_quat(box_quat(pose))
        offset = tip.inv().apply(pose.xyz() - tip_xyz)
        # the box hangs with its top at the fingertip: snap the offset along the fingertip's
        # axis (pointing down) to half the box height, keep the footprint offset
        offset[2] = 0.5 * float(size[2])
        self._grips[arm] = _Grip(best, offset, tip.inv() * box)
        self.status[best] = ACTIVE
        return best

    def release(self, arm: int, tip_xyz, tip_quat) -> int | None:
        """Set the held box down on the table below; returns its task index (None: held nothing)."""
        grip = self._grips[arm]
        if grip is None:
            return None
        k = grip.task
        landing = self._landing_pose(arm, tip_xyz, tip_quat)
        self._check_landing(k, landing)
        self._grips[arm] = None
        self.poses[k] = landing
        place = self.scenario.tasks[k].place
        if float(np.linalg.norm(landing.xyz() - place.xyz())) <= self.config.place_tolerance_m:
            self.status[k] = DONE
            self.location[arm] = self._task_id(k)
        else:
            self.status[k] = PENDING
            self.picks[k] = landing
        return k

    def placement_error_m(self, task: int) -> float:
        """Distance of the box's centre from its place pose (m)."""
        return float(np.linalg.norm(self.poses[task].xyz() - self.scenario.tasks[task].place.xyz()))

    def set_location_home(self, arm: int) -> None:
        """The arm came to rest at its home configuration."""
        self.location[arm] = HOME_LOCATION

    # ------------------------------------------------------------------ helpers
    def _task_id(self, k: int) -> int:
        return self.scenario.tasks[k].id

    def _gap_above_top(self, k: int, tip_xyz: np.ndarray) -> float | None:
        """Height of the fingertip above box k's top face, None when not over the face or too high."""
        pose = self.poses[k]
        size = self.scenario.tasks[k].size_m
        rel = Rotation.from_euler("z", -pose.yaw_rad).apply(tip_xyz - pose.xyz())
        if abs(rel[0]) > 0.5 * size[0] or abs(rel[1]) > 0.5 * size[1]:
            return None
        gap = float(rel[2] - 0.5 * size[2])
        if gap < -_BELOW_TOLERANCE_M or gap > self.config.grasp_reach_m:
            return None
        return gap

    def _nothing_in_reach(self, tip_xyz: np.ndarray) -> str:
        pending = [k for k, s in enumerate(self.status) if s == PENDING
                   and all(g is None or g.task != k for g in self._grips)]
        if not pending:
            return "no PENDING box left to grasp"
        nearest = min(pending, key=lambda k: float(np.linalg.norm(self.poses[k].xyz() - tip_xyz)))
        top = self.poses[nearest].xyz() + np.array([0, 0, 0.5 * self.scenario.tasks[nearest].size_m[2]])
        return (f"no PENDING box under the fingertip within {self.config.grasp_reach_m} m; nearest is "
                f"task id {self._task_id(nearest)}, its top centre {np.linalg.norm(top - tip_xyz):.3f} m "
                "away")

    def _landing_pose(self, arm: int, tip_xyz, tip_quat) -> BoxPose:
        centre, quat = self.held_box_pose(arm, tip_xyz, tip_quat)
        x_axis = Rotation.from_quat(quat).apply([1.0, 0.0, 0.0])
        size = self.scenario.tasks[self._grips[arm].task].size_m
        return BoxPose(float(centre[0]), float(centre[1]),
                       self.config.table_top_z_m + 0.5 * float(size[2]),
                       math.atan2(float(x_axis[1]), float(x_axis[0])))

    def _check_landing(self, k: int, landing: BoxPose) -> None:
        c = self.config
        half_x, half_y = 0.5 * c.table_size_xy[0], 0.5 * c.table_size_xy[1]
        if abs(landing.x - c.table_centre_xy[0]) > half_x or abs(landing.y - c.table_centre_xy[1]) > half_y:
            raise GripperRefused(f"no table below the box of task id {self._task_id(k)} at "
                                 f"({landing.x:.3f}, {landing.y:.3f})")
        size = self.scenario.tasks[k].size_m
        for other, pose in enumerate(self.poses):
            if other == k or any(g is not None and g.task == other for g in self._grips):
                continue
            if footprints_overlap(landing, size, pose, self.scenario.tasks[other].size_m):
                raise GripperRefused(f"the box of task id {self._task_id(k)} would land on the box of "
                                     f"task id {self._task_id(other)}")

    def with_config(self, **changes) -> None:
        """Change tolerances at run time (the node's parameters)."""
        self.config = replace(self.config, **changes)
