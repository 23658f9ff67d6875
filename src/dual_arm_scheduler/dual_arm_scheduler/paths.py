"""Where the package's data lives (shipped models, benchmark sets, configs), without ROS.

The same files are found from the source tree, a colcon --symlink-install, and a plain colcon
install (`share/dual_arm_scheduler/...`), so the cores never need ament_index.
"""
from __future__ import annotations

import json
from pathlib import Path

PACKAGE = 'dual_arm_scheduler'
_PACKAGE_DIR = Path(__file__).resolve().parent


def package_data_dir(name: str) -> Path:
    """The directory `name` (models, benchmarks, config) of this package; FileNotFoundError if absent."""
    candidates = [
        _PACKAGE_DIR.parent / name,  # source tree and symlink-install (the module resolves to src/)
        *(parent / 'share' / PACKAGE / name for parent in _PACKAGE_DIR.parents),  # plain install
    ]
    for candidate in candidates:
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f'{PACKAGE}: no {name}/ directory near {_PACKAGE_DIR}')


#: models/cells.json: {cell config hash: subdirectory of models/} for the cells other than the
#: default one whose calibrated models ship with the package (`dual-arm-calibrate`'s output).
CELL_MODELS_INDEX = 'cells.json'


def shipped_model(filename: str, cell_hash: str | None = None) -> Path:
    """Path of a shipped model file, e.g. shipped_model('cost_predictor.pt').

    With `cell_hash`, the model calibrated for that cell where one ships (models/cells.json names
    its directory and the directory holds `filename`), so that choosing a cell chooses its models;
    else the default cell's (whose cell binding then refuses it for another cell, naming the
    calibrate command)."""
    models = package_data_dir('models')
    if cell_hash:
        index = models / CELL_MODELS_INDEX
        subdirectory = json.loads(index.read_text()).get(cell_hash) if index.is_file() else None
        if subdirectory and (models / subdirectory / filename).is_file():
            return models / subdirectory / filename
    path = models / filename
    if not path.is_file():
        raise FileNotFoundError(f'{PACKAGE}: shipped model {filename} not found in {path.parent}')
    return path
