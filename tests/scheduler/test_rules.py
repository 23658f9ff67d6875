"""The hard rules (`dual_arm_sim.rules`) as a specification: each rule on a hand-made table.

Every consumer (the instance's static mask, the state's mask, the batched environment, the
predictor's matrices, the oracle and its cost model) is tested against these functions elsewhere;
here each rule is pinned once.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from dual_arm_sim import rules
from dual_arm_sim.cell import CellConfig, load_cell_config

# Three tasks: picks of 0 and 1 are 0.05 m apart, places of 1 and 2 are 0.05 m apart, 0 and 2 are
# far apart in both; the right arm cannot reach task 2.
PICK_XY = np.array([[0.0, 0.0], [0.05, 0.0], [0.3, 0.0]])
PLACE_XY = np.array([[0.0, 0.2], [0.3, 0.2], [0.35, 0.2]])
REACH = np.array([[True, True, True], [True, True, False]])
IDLE_CELL = 3


def test_safety_mask_forbids_close_picks_and_close_places_only():
    m = rules.safety_mask(PICK_XY, PLACE_XY, 0.1)
    assert not m[0, 1] and not m[1, 0]      # picks 0.05 m apart
    assert not m[1, 2] and not m[2, 1]      # places 0.05 m apart
    assert m[0, 2] and m[2, 0]              # both far apart
    assert np.array_equal(m, m.T)


def test_safety_distance_boundary_and_plane():
    pick = np.array([[0.0, 0.0], [0.0999, 0.0], [0.0, 0.1001]])
    place = np.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    m = rules.safety_mask(pick, place, 0.1)
    assert not m[0, 1] and m[0, 2]          # 9.99 cm forbidden, 10.01 cm allowed
    assert rules.safety_mask(pick, place, 0.05)[0, 1]  # the distance is a parameter


def test_scalar_safety_ok_is_the_mask_and_idle_pairs_with_anything():
    m = rules.safety_mask(PICK_XY, PLACE_XY, 0.1)
    for a in range(3):
        for b in range(3):
            assert rules.safety_ok(PICK_XY, PLACE_XY, a, b, 0.1) == bool(m[a, b])
        assert rules.safety_ok(PICK_XY, PLACE_XY, a, rules.IDLE, 0.1)
        assert rules.safety_ok(PICK_XY, PLACE_XY, rules.IDLE, a, 0.1)


def test_static_mask_applies_each_state_independent_rule():
    m = rules.static_mask(PICK_XY, PLACE_XY, REACH, 0.1)
    assert m.shape == (4, 4)
    assert not m[np.arange(3), np.arange(3)].any()      # the same task twice
    assert not m[IDLE_CELL, IDLE_CELL]                  # both idle
    assert not m[0, 1] and not m[2, 1]                  # safety rule (picks, places)
    assert not m[:, 2].any()                            # right cannot reach task 2
    assert m[2, 0] and m[2, IDLE_CELL]                  # left can
    assert m[IDLE_CELL, :2].all() and m[:2, IDLE_CELL].all()  # one arm idle
    assert not m[1, 0]
    legal = {tuple(int(x) for x in c) for c in np.argwhere(m)}
    assert legal == {(2, 0), (0, 3), (1, 3), (2, 3), (3, 0), (3, 1)}


def test_static_mask_rejects_bad_shapes():
    with pytest.raises(ValueError, match="reachable must be bool"):
        rules.static_mask(PICK_XY, PLACE_XY, REACH[:, :2], 0.1)
    with pytest.raises(ValueError, match="pick_xy and place_xy"):
        rules.static_mask(PICK_XY, PLACE_XY[:2], REACH, 0.1)


def test_done_tasks_lose_their_row_and_column_and_idle_stays():
    static = rules.static_mask(PICK_XY, PLACE_XY, REACH, 0.1)
    done = np.array([False, False, True])
    m = rules.global_mask(static, done)
    assert not m[2].any() and not m[:, 2].any()
    assert m[IDLE_CELL, 0] and m[0, IDLE_CELL]
    expected = static.copy()
    expected[2, :] = False
    expected[:, 2] = False
    assert np.array_equal(m, expected)
    assert static[2, 0], "the input is not modified"


def test_global_mask_ands_every_feasibility_given_and_skips_none():
    static = rules.static_mask(PICK_XY, PLACE_XY, REACH, 0.1)
    transit_ok = np.ones((4, 4), bool)
    transit_ok[2, 0] = False
    transfer_ok = np.ones((4, 4), bool)
    transfer_ok[0, IDLE_CELL] = False
    m = rules.global_mask(static, np.zeros(3, bool), transit_ok, None, transfer_ok)
    assert np.array_equal(m, static & transit_ok & transfer_ok)
    with pytest.raises(ValueError, match=r"done must be bool \[3\]"):
        rules.global_mask(static, np.zeros(2, bool))


def test_mask_done_is_the_same_rule_on_batched_tensors():
    static = rules.static_mask(PICK_XY, PLACE_XY, REACH, 0.1)
    done = np.array([[False, False, False], [True, False, False], [False, True, True]])
    batched = rules.mask_done(torch.as_tensor(np.stack([static] * 3)), torch.as_tensor(done))
    for b in range(3):
        assert np.array_equal(batched[b].numpy(), rules.global_mask(static, done[b]))


def test_the_safety_distance_is_the_cells():
    config = load_cell_config()
    assert config.safety_distance_m == pytest.approx(0.1)
    assert {f.name: f.default for f in CellConfig.__dataclass_fields__.values()}["safety_distance_m"] \
        == rules.SAFETY_DISTANCE_M


def test_locations_possible_needs_reach_and_distinct_tasks():
    n = IDLE_CELL  # table index n = home
    assert rules.locations_possible(REACH, n, n)
    assert rules.locations_possible(REACH, 2, n)             # left reaches task 2
    assert not rules.locations_possible(REACH, n, 2)         # right cannot rest where it cannot reach
    assert not rules.locations_possible(REACH, 1, 1)         # one task placed by both arms
    assert rules.locations_possible(REACH, 0, 1)
