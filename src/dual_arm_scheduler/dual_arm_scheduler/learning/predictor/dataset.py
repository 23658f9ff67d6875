"""Labelled-motion shards, the dataset manifest, and loading them for training and evaluation.

A dataset is a directory of `shard_NNNNN.npz` files plus `manifest.json`. Each shard is written
atomically and carries its own metadata, so the manifest can always be rebuilt from the shards and an
interrupted generation resumes by skipping the shards that exist.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

DATASET_FORMAT = "dual_arm_motion_labels"
DATASET_VERSION = 1
MANIFEST_NAME = "manifest.json"
# Failure reasons of dual_arm_sim.motion.MotionResult, as small integers in the shards.
REASONS = (
    "",
    "same_task",
    "ik_failed",
    "unreachable",
    "safety_rule",
    "start_in_collision",
    "goal_in_collision",
    "no_path",
    "timeout",
    "other",
)
SAMPLE_TYPES = ("transit", "transfer", "return_home")
SHARD_ARRAYS = (
    "x",
    "feasible",
    "duration_s",
    "reason",
    "sample_type",
    "used_planner",
    "planning_time_s",
    "scenario_seed",
    "ee_start",
    "ee_goal",
)


def reason_code(reason: str) -> int:
    """Index of an oracle failure reason in REASONS ('other' for one this code does not know)."""
    return REASONS.index(reason) if reason in REASONS else REASONS.index("other")


def shard_name(index: int) -> str:
    return f"shard_{index:05d}.npz"


@dataclass
class MotionDataset:
    """Labelled motions as numpy arrays (one row per motion)."""

    x: np.ndarray  # float32 [N, D] raw rows (features.MotionLayout)
    feasible: np.ndarray  # bool [N]
    duration_s: np.ndarray  # float32 [N], nan where infeasible
    reason: np.ndarray  # int8 [N], index into REASONS
    sample_type: np.ndarray  # int8 [N], index into SAMPLE_TYPES
    used_planner: np.ndarray  # bool [N]
    planning_time_s: np.ndarray  # float32 [N]
    scenario_seed: np.ndarray  # int64 [N]
    ee_start: np.ndarray  # float32 [N, 2, 3] fingertip positions at the start
    ee_goal: np.ndarray  # float32 [N, 2, 3] fingertip positions at the goal

    def __len__(self) -> int:
        return int(self.x.shape[0])

    def subset(self, index: np.ndarray) -> "MotionDataset":
        return MotionDataset(**{name: getattr(self, name)[index] for name in SHARD_ARRAYS})

    @staticmethod
    def concatenate(parts: list["MotionDataset"]) -> "MotionDataset":
        if not parts:
            raise ValueError("no shards to concatenate")
        return MotionDataset(
            **{name: np.concatenate([getattr(p, name) for p in parts]) for name in SHARD_ARRAYS}
        )

    def validate(self) -> None:
        """Catch a broken shard early: equal lengths, finite inputs, durations only where feasible."""
        n = len(self)
        for name in SHARD_ARRAYS:
            if getattr(self, name).shape[0] != n:
                raise ValueError(f"array {name} has {getattr(self, name).shape[0]} rows, x has {n}")
        if not np.all(np.isfinite(self.x)):
            raise ValueError("motion inputs contain NaN or inf")
        if not np.all(np.isfinite(self.duration_s[self.feasible])):
            raise ValueError("a feasible motion has no finite duration")


def write_shard(path: Path, data: MotionDataset, meta: dict) -> None:
    """Write one shard atomically: a tmp file renamed into place, so a crash leaves no half shard."""
    data.validate()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".tmp.npz")
    arrays = {name: getattr(data, name) for name in SHARD_ARRAYS}
    np.savez(tmp, meta=np.array(json.dumps(meta, sort_keys=True)), **arrays)
    os.replace(tmp, path)


def read_shard(path: Path) -> tuple[MotionDataset, dict]:
    with np.load(path, allow_pickle=False) as npz:
        missing = [name for name in SHARD_ARRAYS + ("meta",) if name not in npz.files]
        if missing:
            raise ValueError(f"shard {path} lacks arrays {missing}")
        data = MotionDataset(**{name: npz[name] for name in SHARD_ARRAYS})
        meta = json.loads(str(npz["meta"]))
    data.validate()
    return data, meta


def read_shard_meta(path: Path) -> dict:
    """A shard's metadata without loading its arrays (resume checks every shard)."""
    with np.load(path, allow_pickle=False) as npz:
        return json.loads(str(npz["meta"]))


def write_manifest(directory: Path, manifest: dict) -> None:
    directory.mkdir(parents=True, exist_ok=True)
    tmp = directory / (MANIFEST_NAME + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
    os.replace(tmp, directory / MANIFEST_NAME)


def read_manifest(directory: Path) -> dict:
    path = Path(directory) / MANIFEST_NAME
    if not path.is_file():
        raise FileNotFoundError(f"{directory} has no {MANIFEST_NAME}: not a label dataset")
    manifest = json.loads(path.read_text())
    if manifest.get("format") != DATASET_FORMAT:
        raise ValueError(f"{path} is not a {DATASET_FORMAT} manifest")
    return manifest


def load_dataset(directories: list[str | Path], max_motions: int | None = None) -> tuple[MotionDataset, list[dict]]:
    """Load every shard listed in the manifests of `directories` (in shard order).

    All directories must share one cell and one input layout: mixing cells would teach the model
    two different kinematics at once.
    """
    if not directories:
        raise ValueError("no dataset directories given")
    parts: list[MotionDataset] = []
    manifests = []
    total = 0
    for directory in directories:
        directory = Path(directory)
        manifest = read_manifest(directory)
        if manifests:
            _check_compatible(manifests[0], manifest, directory)
        manifests.append(manifest)
        manifest["loaded_shards"] = 0  # how many of its shards this load used (the rest came later)
        for entry in sorted(manifest["shards"], key=lambda e: e["index"]):
            data, _ = read_shard(directory / entry["file"])
            parts.append(data)
            manifest["loaded_shards"] += 1
            total += len(data)
            if max_motions is not None and total >= max_motions:
                break
        if max_motions is not None and total >= max_motions:
            break
    data = MotionDataset.concatenate(parts)
    if max_motions is not None:
        data = data.subset(np.arange(min(max_motions, len(data))))
    return data, manifests


def _check_compatible(first: dict, other: dict, directory: Path) -> None:
    for key in ("cell_hash", "input_names"):
        if first.get(key) != other.get(key):
            raise ValueError(f"dataset {directory} has a different {key} than the first dataset")
