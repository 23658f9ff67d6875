"""The simulator's GUI viewer, run headless (DIRECT): it shows the arms and boxes it is given."""
from __future__ import annotations

import numpy as np
import pybullet

from dual_arm_sim.cell import load_cell_config
from dual_arm_sim.gui_viewer import CellViewer


def test_viewer_shows_joint_positions_and_boxes():
    viewer = CellViewer(load_cell_config(), mode=pybullet.DIRECT)
    try:
        q = np.linspace(-0.5, 0.5, 12)
        box = ((np.array([0.1, -0.2, 0.3]), np.array([0.0, 0.0, 0.0, 1.0])), (0.05, 0.05, 0.05), 2)
        viewer.update(q, [box, box])
        np.testing.assert_allclose(viewer.joint_positions(), q)
        np.testing.assert_allclose(viewer.box_position(1), [0.1, -0.2, 0.3])
        viewer.update(q, [box])                      # fewer boxes: the extra one is hidden
        assert viewer.box_position(1)[2] < -5
    finally:
        viewer.close()
