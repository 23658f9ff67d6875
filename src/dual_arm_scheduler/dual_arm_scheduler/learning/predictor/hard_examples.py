"""The hard-example step of label generation: label the motions the current predictor is least sure of.

Random motions are mostly far from the feasibility boundary: the predictor gets them right, and
their labels teach it little. Its errors (a false feasible is a plan that fails on the arms and
costs a step-back) sit where it is unsure. So a hard-example run samples `candidates` motions per
label the usual way (`labels._ScenarioSampler`), scores them with a trained predictor, and labels
the ones whose feasibility probability is nearest 0.5 (uncertainty sampling). The labels come from
the same oracle, so they are as true as the random ones; only the choice of motions differs.
Training on random and hard labels together keeps the random distribution covered.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np


def file_digest(path: str | Path) -> str:
    """A model's identity for the labels' settings hash: its bytes, not its path (a retrained model
    at the same path is other labels; the same model copied elsewhere is the same)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]


def most_uncertain(p_feasible: np.ndarray, keep: int) -> np.ndarray:
    """Indices of the `keep` probabilities nearest 0.5, in ascending index order (ties: the earlier
    candidate, so the choice is deterministic)."""
    p_feasible = np.asarray(p_feasible, dtype=np.float64)
    if p_feasible.ndim != 1:
        raise ValueError(f"p_feasible must be one-dimensional, got shape {p_feasible.shape}")
    if not 0 < keep <= p_feasible.size:
        raise ValueError(f"keep must be in 1..{p_feasible.size}, got {keep}")
    order = np.argsort(np.abs(p_feasible - 0.5), kind="stable")
    return np.sort(order[:keep])


def load_scorer(model_path: str | Path, cell_hash: str, n_joints: int):
    """The predictor that scores candidates, checked against the cell the labels are made in (a
    predictor of another cell would pick the wrong motions)."""
    from dual_arm_scheduler.learning.cell_binding import check_predictor_cell
    from dual_arm_scheduler.learning.predictor.inference import CostPredictor

    predictor = CostPredictor.load(model_path, threads=1, precision="float32")
    check_predictor_cell(model_path, predictor.info.cell_hash, cell_hash,
                         joints=(predictor.n_joints, n_joints))
    return predictor
