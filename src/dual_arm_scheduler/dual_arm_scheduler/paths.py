"""Where the package's data lives (shipped models, benchmark sets, configs), without ROS.

The same files are found from the source tree, a colcon --symlink-install, and a plain colcon
install (`share/dual_arm_scheduler/...`), so the cores never need ament_index.
"""
from __future__ import annotations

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


def shipped_model(filename: str) -> Path:
    """Path of a shipped model file, e.g. shipped_model('cost_predictor.pt')."""
    path = package_data_dir('models') / filename
    if not path.is_file():
        raise FileNotFoundError(f'{PACKAGE}: shipped model {filename} not found in {path.parent}')
    return path
