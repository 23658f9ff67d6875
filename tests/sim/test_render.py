"""The headless renderer draws the arms and the boxes (colours where the boxes stand)."""
import numpy as np

from dual_arm_sim.cell import load_cell_config
from dual_arm_sim.render import BoxView, Camera, CellRenderer


def test_render_shows_boxes_in_their_state_colours():
    config = load_cell_config()
    renderer = CellRenderer(config, Camera(width_px=160, height_px=120))
    try:
        q = np.array(list(config.arms[0].home_q) + list(config.arms[1].home_q))
        empty = renderer.render(q, [])
        boxes = [BoxView((0.0, 0.0, 0.05), 0.0, (0.1, 0.1, 0.1), done=False),
                 BoxView((0.0, -0.3, 0.05), 0.0, (0.1, 0.1, 0.1), done=True)]
        image = renderer.render(q, boxes).astype(int)
    finally:
        renderer.close()
    assert image.shape == (120, 160, 3) and empty.std() > 10  # the table and arms are drawn
    orange = (image[..., 0] > 150) & (image[..., 1] < 140) & (image[..., 2] < 80)
    green = (image[..., 1] > 120) & (image[..., 0] < 100) & (image[..., 2] < 100)
    assert orange.sum() > 20 and green.sum() > 20
    assert not ((empty[..., 0] > 150) & (empty[..., 1] < 140) & (empty[..., 2] < 80)).any()
