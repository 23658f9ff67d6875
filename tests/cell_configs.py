"""Cell YAMLs for tests: variants of the default cell written into a test's directory."""
from __future__ import annotations

from pathlib import Path

import yaml


def write_closer_cell(directory: Path, closer_m: float = 0.1) -> Path:
    """The default cell with the arm bases `closer_m` closer together (everything else the same)."""
    from dual_arm_sim.cell import DEFAULT_CONFIG_PATH

    data = yaml.safe_load(Path(DEFAULT_CONFIG_PATH).read_text(encoding="utf-8"))
    for arm in data["arms"]:
        x = arm["base_xyz"][0]
        arm["base_xyz"] = [x - closer_m / 2 if x > 0 else x + closer_m / 2, *arm["base_xyz"][1:]]
    path = Path(directory) / "closer.yaml"
    path.write_text(yaml.safe_dump(data))
    return path
