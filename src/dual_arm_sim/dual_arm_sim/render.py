"""Headless pictures of the cell: PyBullet's TinyRenderer in its own DIRECT client (no display, no GPU).

Kept apart from `Cell` on purpose: rendering loads visual bodies (boxes, targets) that must never
take part in collision queries, and it runs after a run (from recorded joint states), in whatever
process makes the pictures.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pybullet

from dual_arm_sim.cell import CellConfig, _urdf_path, load_cell_config


@dataclass(frozen=True)
class Camera:
    """A look-at camera; the default sees both arms and the whole table from the front, above."""

    target_xyz: tuple[float, float, float] = (0.0, 0.0, 0.15)
    distance_m: float = 1.9
    yaw_deg: float = 0.0
    pitch_deg: float = -40.0
    width_px: int = 480
    height_px: int = 360
    fov_deg: float = 50.0


@dataclass(frozen=True)
class BoxView:
    """A box to draw: centre, yaw, size, and whether it is already at its place pose."""

    xyz: tuple[float, float, float]
    yaw_rad: float
    size_m: tuple[float, float, float]
    done: bool = False


_PENDING_RGBA = (0.85, 0.45, 0.1, 1.0)
_DONE_RGBA = (0.2, 0.7, 0.25, 1.0)
_TARGET_RGBA = (0.3, 0.3, 0.9, 0.35)


class CellRenderer:
    """Draws both arms at given joint positions, the table, boxes and their place targets."""

    def __init__(self, config: CellConfig | None = None, camera: Camera = Camera()) -> None:
        self.config = config or load_cell_config()
        self.camera = camera
        self._client = pybullet.connect(pybullet.DIRECT)
        self._arm_bodies = [self._load_arm(arm) for arm in self.config.arms]
        self._joint_indices = [self._indices(body, arm.joints)
                               for body, arm in zip(self._arm_bodies, self.config.arms)]
        self._ee_indices = [self._link_index(body, arm.ee_link)
                            for body, arm in zip(self._arm_bodies, self.config.arms)]
        self._add_table()
        self._boxes: list[int] = []
        self._targets: list[int] = []

    def _load_arm(self, arm) -> int:
        quat = pybullet.getQuaternionFromEuler([0.0, 0.0, arm.base_yaw_rad])
        return pybullet.loadURDF(_urdf_path(arm.urdf), arm.base_xyz, quat, useFixedBase=True,
                                 physicsClientId=self._client)

    def _indices(self, body: int, joint_names: Sequence[str]) -> list[int]:
        by_name = {pybullet.getJointInfo(body, i, physicsClientId=self._client)[1].decode(): i
                   for i in range(pybullet.getNumJoints(body, physicsClientId=self._client))}
        return [by_name[name] for name in joint_names]

    def _link_index(self, body: int, link_name: str) -> int:
        for i in range(pybullet.getNumJoints(body, physicsClientId=self._client)):
            if pybullet.getJointInfo(body, i, physicsClientId=self._client)[12].decode() == link_name:
                return i
        raise ValueError(f'link {link_name!r} not in the URDF')

    def set_joints(self, q: np.ndarray) -> None:
        """Pose both arms at q [12] (left then right)."""
        n = len(self._joint_indices[0])
        for arm, body in enumerate(self._arm_bodies):
            for k, joint in enumerate(self._joint_indices[arm]):
                pybullet.resetJointState(body, joint, float(q[arm * n + k]), physicsClientId=self._client)

    def fingertip_xyz(self, arm: int) -> np.ndarray:
        """The fingertip position of `arm` at the joints last set (where a held box hangs)."""
        state = pybullet.getLinkState(self._arm_bodies[arm], self._ee_indices[arm],
                                      computeForwardKinematics=True, physicsClientId=self._client)
        offset = self.config.arms[arm].tcp_offset_xyz
        position, _ = pybullet.multiplyTransforms(state[4], state[5], offset, (0, 0, 0, 1))
        return np.asarray(position)

    def _add_table(self) -> None:
        table = self.config.table
        half = [0.5 * table.size_xy[0], 0.5 * table.size_xy[1], 0.5 * table.thickness_m]
        shape = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=half,
                                           rgbaColor=(0.75, 0.7, 0.62, 1.0), physicsClientId=self._client)
        centre = [table.centre_xy[0], table.centre_xy[1], table.top_z_m - 0.5 * table.thickness_m]
        pybullet.createMultiBody(0.0, -1, shape, centre, physicsClientId=self._client)

    def _box_body(self, size_m, rgba) -> int:
        shape = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=[0.5 * s for s in size_m],
                                           rgbaColor=rgba, physicsClientId=self._client)
        return pybullet.createMultiBody(0.0, -1, shape, [0, 0, -10], physicsClientId=self._client)

    def set_targets(self, targets: Sequence[BoxView]) -> None:
        """Flat translucent markers at the place poses (drawn once per scenario)."""
        for view in targets:
            size = (view.size_m[0], view.size_m[1], 0.004)
            body = self._box_body(size, _TARGET_RGBA)
            xyz = (view.xyz[0], view.xyz[1], self.config.table.top_z_m + 0.002)
            self._pose(body, xyz, view.yaw_rad)
            self._targets.append(body)

    def _pose(self, body: int, xyz, yaw_rad: float) -> None:
        quat = pybullet.getQuaternionFromEuler([0.0, 0.0, yaw_rad])
        pybullet.resetBasePositionAndOrientation(body, xyz, quat, physicsClientId=self._client)

    def render(self, q: np.ndarray, boxes: Sequence[BoxView]) -> np.ndarray:
        """RGB image [height, width, 3] uint8 of the arms at q [12] (left then right) and the boxes."""
        self.set_joints(q)
        while len(self._boxes) < len(boxes):
            self._boxes.append(self._box_body(boxes[len(self._boxes)].size_m, _PENDING_RGBA))
        for body, view in zip(self._boxes, boxes):
            pybullet.changeVisualShape(body, -1, rgbaColor=_DONE_RGBA if view.done else _PENDING_RGBA,
                                       physicsClientId=self._client)
            self._pose(body, view.xyz, view.yaw_rad)
        for body in self._boxes[len(boxes):]:
            self._pose(body, (0.0, 0.0, -10.0), 0.0)
        return self._snapshot()

    def _snapshot(self) -> np.ndarray:
        cam = self.camera
        view = pybullet.computeViewMatrixFromYawPitchRoll(cam.target_xyz, cam.distance_m, cam.yaw_deg,
                                                          cam.pitch_deg, 0.0, 2, physicsClientId=self._client)
        projection = pybullet.computeProjectionMatrixFOV(cam.fov_deg, cam.width_px / cam.height_px,
                                                         0.05, 10.0, physicsClientId=self._client)
        _, _, rgba, _, _ = pybullet.getCameraImage(cam.width_px, cam.height_px, view, projection,
                                                   renderer=pybullet.ER_TINY_RENDERER,
                                                   physicsClientId=self._client)
        return np.asarray(rgba, dtype=np.uint8).reshape(cam.height_px, cam.width_px, 4)[:, :, :3]

    def close(self) -> None:
        if pybullet.isConnected(self._client):
            pybullet.disconnect(self._client)
