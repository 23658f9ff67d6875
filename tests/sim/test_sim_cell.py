"""The cell: configuration, FK/IK accuracy, collision queries on known configurations."""

import math

import numpy as np
import pytest

from dual_arm_sim.cell import LEFT, RIGHT, cell_config_from_dict, load_cell_config, quat_angle_rad, \
    top_down_quat

BOX = (0.04, 0.04, 0.04)     # the cell YAML's box size


def test_config_and_names(cell):
    cfg = load_cell_config()
    assert tuple(cfg.box_size_m) == BOX
    assert cfg.config_hash() == cell.config.config_hash()
    assert len(cfg.config_hash()) == 16
    assert cell.n_joints == 6
    assert cell.joint_names(LEFT)[0] == "left_joint1"
    assert cell.all_joint_names[6] == "right_joint1" and len(cell.all_joint_names) == 12
    for limits in (cell.lower_limits, cell.upper_limits, cell.velocity_limits, cell.acceleration_limits):
        assert limits.shape == (12,)
    assert np.all(cell.lower_limits < cell.upper_limits)
    assert np.allclose(cell.velocity_limits, 3.14)        # from the URDF
    assert np.all(cell.acceleration_limits > 0)           # from the YAML (the URDF has none)


def test_unknown_config_field_is_rejected():
    with pytest.raises(ValueError, match="unknown fields"):
        cell_config_from_dict({"arms": [], "table": {}, "box_region": {}, "colour": "red"})


def test_home_points_down_and_is_free(cell):
    for arm in (LEFT, RIGHT):
        pos, quat = cell.fk(arm, cell.home(arm))
        z_axis = 2 * np.array([quat[0] * quat[2] + quat[3] * quat[1],
                               quat[1] * quat[2] - quat[3] * quat[0],
                               0.5 - quat[0] ** 2 - quat[1] ** 2])
        assert z_axis[2] < -0.99, "the fingertip frame's z axis points down at home"
        assert pos[2] > 0.2
    assert not cell.in_collision(cell.home_q())


@pytest.mark.parametrize("arm", [LEFT, RIGHT])
def test_ik_round_trip_within_1mm_1deg(cell, arm):
    rng = np.random.default_rng(arm)
    region = cell.config.box_region
    solved = 0
    for _ in range(12):
        target = np.array([rng.uniform(region.x_min, region.x_max),
                           rng.uniform(region.y_min, region.y_max), rng.uniform(0.08, 0.25)])
        yaw = rng.uniform(-math.pi, math.pi)
        q = cell.ik_top_down(arm, target, yaw)
        if q is None:
            continue
        solved += 1
        assert cell.within_limits(arm, q)
        pos, quat = cell.fk(arm, q)
        assert np.linalg.norm(pos - target) <= 1e-3
        assert quat_angle_rad(quat, top_down_quat(yaw)) <= math.radians(1.0)
    assert solved >= 6, "most targets in the box region are reachable"


def test_ik_symmetric_prefers_home_branch(cell):
    target = np.array([0.0, 0.05, 0.15])
    q_sym = cell.ik_top_down_symmetric(LEFT, target, 2.5)
    for k in range(4):
        q = cell.ik_top_down(LEFT, target, 2.5 + k * math.pi / 2)
        if q is not None:
            assert np.linalg.norm(q_sym - cell.home(LEFT)) <= np.linalg.norm(q - cell.home(LEFT)) + 1e-6


def test_far_target_has_no_ik(cell):
    assert cell.ik_top_down(LEFT, [2.0, 0.0, 0.1], 0.0) is None
    q, reason = cell.approach_q(LEFT, [2.0, 0.0, 0.025], 0.0, BOX, False)
    assert q is None and reason == "unreachable"


def test_arms_reaching_the_same_point_collide(cell):
    target = [0.0, 0.0, 0.12]
    q_left = cell.ik_top_down(LEFT, target, 0.0)
    q_right = cell.ik_top_down(RIGHT, target, 0.0)
    assert q_left is not None and q_right is not None
    q = np.concatenate([q_left, q_right])
    assert cell.in_collision(q)
    assert any(a.startswith("left_") and b.startswith("right_") or a.startswith("right_")
               and b.startswith("left_") for a, b in cell.colliding_pairs(q))
    # each arm alone at that configuration is free
    assert not cell.arm_in_collision(LEFT, q_left)
    assert not cell.arm_in_collision(RIGHT, q_right)


def test_arm_into_table_collides(cell):
    q_left = cell.ik_top_down(LEFT, [-0.1, 0.0, -0.02], 0.0)     # fingertip below the table top
    assert q_left is not None
    q = np.concatenate([q_left, cell.home(RIGHT)])
    assert cell.in_collision(q)
    assert any("table" in a or "table" in b for a, b in cell.colliding_pairs(q))


def test_held_box_collides_with_table_only_when_held(cell):
    # fingertip 3 cm above the table: the arm is free, a 4 cm box hanging under it is not
    q_left = cell.ik_top_down(LEFT, [-0.1, 0.0, 0.03], 0.0)
    q = np.concatenate([q_left, cell.home(RIGHT)])
    assert not cell.in_collision(q)
    assert cell.in_collision(q, held=(BOX, None))
    assert not cell.in_collision(q, held=(None, BOX))


def test_held_box_hits_other_arm(cell):
    # the right arm reaches low near the centre; the left fingertip hovers above the right wrist:
    # the arms are clear of each other, the box hanging under the left fingertip is not
    q_right = cell.ik_top_down(RIGHT, [0.05, 0.0, 0.10], 0.0)
    q_left = cell.ik_top_down(LEFT, [0.0, 0.0, 0.35], 0.0)
    assert q_right is not None and q_left is not None
    q = np.concatenate([q_left, q_right])
    assert not cell.in_collision(q)
    pairs = cell.colliding_pairs(q, (BOX, None))
    assert pairs and all("left_box" in a + b and "right_" in (a + b).replace("left_box", "")
                         for a, b in pairs)


def test_bad_q_shape(cell):
    with pytest.raises(ValueError, match="expected q of 12"):
        cell.in_collision(np.zeros(6))


def test_box_region_mostly_reachable_by_both_arms(cell):
    """The tuned geometry: about half the region reachable by both arms, all of it by one."""
    r = cell.config.box_region
    z = cell.config.table.top_z_m + 0.5 * BOX[2]
    both = anyone = 0
    grid = [(x, y) for x in np.linspace(r.x_min, r.x_max, 5) for y in np.linspace(r.y_min, r.y_max, 5)]
    for x, y in grid:
        ok = [cell.approach_q(arm, (x, y, z), 0.3, BOX, True)[0] is not None for arm in (LEFT, RIGHT)]
        both += all(ok)
        anyone += any(ok)
    assert both / len(grid) >= 0.4
    assert anyone / len(grid) >= 0.9


def test_a_pickled_cell_checks_collisions_in_another_process(cell, tmp_path):
    """A cost model saved with its cell (a training pool, an imitation shard) is loaded by another
    process, where the PyBullet world it was pickled with does not exist."""
    import pickle
    import subprocess
    import sys

    free = np.concatenate([cell.home(LEFT), cell.home(RIGHT)])
    clash = np.concatenate([cell.ik_top_down(LEFT, [0.0, 0.0, 0.12], 0.0),
                            cell.ik_top_down(RIGHT, [0.0, 0.0, 0.12], 0.0)])   # both arms at one point
    (tmp_path / "cell.pkl").write_bytes(pickle.dumps((cell, free, clash)))
    script = ("import pickle, sys; cell, free, clash = pickle.loads(open(sys.argv[1], 'rb').read()); "
              "print(cell.check_collision(free), cell.check_collision(clash))")
    done = subprocess.run([sys.executable, "-c", script, str(tmp_path / "cell.pkl")],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split()[-2:] == ["False", "True"]
