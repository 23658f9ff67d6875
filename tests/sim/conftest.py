"""Shared fixtures of the simulator-core tests: one Cell per test session (one PyBullet client)."""

import pytest

from dual_arm_sim.cell import Cell
from dual_arm_sim.scenario import sample_scenario


@pytest.fixture(scope="session")
def cell() -> Cell:
    c = Cell()
    yield c
    c.close()


@pytest.fixture(scope="session")
def scenario(cell):
    return sample_scenario(cell, 8, seed=11)
