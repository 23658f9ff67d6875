"""A live PyBullet window of the cell for the simulator's `gui` mode (visual bodies only).

Kept apart from `Cell`: the viewer's boxes and targets are drawn, never collision-checked, and the
window is a second PyBullet client, so the collision world stays exactly what the oracle uses.
The connection mode is a parameter so the same code runs headless (DIRECT) in tests.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np
import pybullet

from dual_arm_sim.cell import CellConfig, _urdf_path

_STATUS_RGBA = {0: (0.85, 0.45, 0.1, 1.0), 1: (0.95, 0.85, 0.1, 1.0), 2: (0.2, 0.7, 0.25, 1.0)}

BoxView = tuple[tuple[np.ndarray, np.ndarray], Sequence[float], int]   # ((xyz, quat xyzw), size, status)


class CellViewer:
    """Both arms, the table and the boxes of a scenario, updated from joint positions."""

    def __init__(self, config: CellConfig, mode: int = pybullet.GUI) -> None:
        self.config = config
        self._client = pybullet.connect(mode)
        if self._client < 0:
            raise ValueError('could not open a PyBullet window (no display?)')
        c = self._client
        if mode == pybullet.GUI:
            pybullet.configureDebugVisualizer(pybullet.COV_ENABLE_GUI, 0, physicsClientId=c)
        self._arms = []
        for arm in config.arms:
            quat = pybullet.getQuaternionFromEuler([0.0, 0.0, arm.base_yaw_rad])
            body = pybullet.loadURDF(_urdf_path(arm.urdf), arm.base_xyz, quat, useFixedBase=True,
                                     physicsClientId=c)
            names = {pybullet.getJointInfo(body, i, physicsClientId=c)[1].decode(): i
                     for i in range(pybullet.getNumJoints(body, physicsClientId=c))}
            self._arms.append((body, [names[j] for j in arm.joints]))
        t = config.table
        shape = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=[0.5 * t.size_xy[0],
                                           0.5 * t.size_xy[1], 0.5 * t.thickness_m],
                                           rgbaColor=(0.75, 0.7, 0.62, 1.0), physicsClientId=c)
        pybullet.createMultiBody(0.0, -1, shape, [t.centre_xy[0], t.centre_xy[1],
                                                  t.top_z_m - 0.5 * t.thickness_m], physicsClientId=c)
        self._boxes: list[int] = []

    def update(self, q: np.ndarray, boxes: Sequence[BoxView]) -> None:
        """Show the arms at q [12] (left then right) and the boxes where they are."""
        c = self._client
        for arm, (body, joints) in enumerate(self._arms):
            for k, joint in enumerate(joints):
                pybullet.resetJointState(body, joint, float(q[arm * len(joints) + k]), physicsClientId=c)
        while len(self._boxes) < len(boxes):
            size = boxes[len(self._boxes)][1]
            shape = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=[0.5 * s for s in size],
                                               rgbaColor=_STATUS_RGBA[0], physicsClientId=c)
            self._boxes.append(pybullet.createMultiBody(0.0, -1, shape, [0, 0, -10], physicsClientId=c))
        for body, ((xyz, quat), _, status) in zip(self._boxes, boxes):
            pybullet.resetBasePositionAndOrientation(body, list(xyz), list(quat), physicsClientId=c)
            pybullet.changeVisualShape(body, -1, rgbaColor=_STATUS_RGBA[status], physicsClientId=c)
        for body in self._boxes[len(boxes):]:
            pybullet.resetBasePositionAndOrientation(body, [0, 0, -10], [0, 0, 0, 1], physicsClientId=c)

    def joint_positions(self) -> np.ndarray:
        """What the window shows now [12] (for tests)."""
        return np.array([pybullet.getJointState(body, j, physicsClientId=self._client)[0]
                         for body, joints in self._arms for j in joints])

    def box_position(self, k: int) -> np.ndarray:
        return np.asarray(pybullet.getBasePositionAndOrientation(self._boxes[k],
                                                                 physicsClientId=self._client)[0])

    def close(self) -> None:
        if pybullet.isConnected(self._client):
            pybullet.disconnect(self._client)
