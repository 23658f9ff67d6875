"""The straight head's decision threshold, fitted on validation labels.

The straight head says how likely the straight joint-space segment is free. Where it is, the
oracle's duration is the rest-to-rest lower bound exactly; elsewhere the residual head times the
planner's path. Deciding at the classifier's own p >= 0.5 treats both mistakes alike, but they do
not cost the same duration error: a straight motion timed by the residual head is off by the
residual (tens of percent), a planned one timed as straight is off by the detour the planner
needed, often a few percent. So the threshold that makes the duration least wrong is fitted, as the
one with the least mean relative duration error over the truly feasible validation motions (the
measure of the predictor's duration target), and written into the checkpoint. It costs nothing at
inference. Training fits it on its validation split (`train.py`); `dual-arm-predictor-threshold`
fits it on a label set for an existing checkpoint.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.special import expit

from dual_arm_scheduler.learning.predictor.dataset import MotionDataset, load_dataset
from dual_arm_scheduler.learning.predictor.metrics import prediction_metrics
from dual_arm_scheduler.learning.predictor.model import (
    CheckpointInfo,
    CostPredictorNet,
    DEFAULT_STRAIGHT_PROBABILITY,
    load_checkpoint,
    save_checkpoint,
)

#: Candidate thresholds: 0.05 .. 0.95 in steps of 0.05.
PROBABILITY_GRID = tuple(round(0.05 * k, 2) for k in range(1, 20))
#: Thresholds whose error is within this of the least count as equally good (a twentieth of a
#: percentage point: a few thousand validation motions do not resolve less); of those the one
#: nearest the classifier's 0.5 is taken, since it moves the fewest motions off the classifier's
#: decision and so changes the summed seconds least.
TOLERANCE = 5e-4


@dataclass
class ThresholdFit:
    """The fitted threshold and the validation figures behind it."""

    probability: float
    motions: int  # truly feasible validation motions the error is measured on
    errors: dict[float, float] = field(default_factory=dict)  # threshold -> mean relative duration error

    def record(self, source: str) -> dict:
        """Plain metadata for the checkpoint (what the threshold was fitted on, and how well)."""
        return {
            "probability": self.probability,
            "fitted_on": source,
            "feasible_motions": self.motions,
            "rel_duration_error": {f"{p:.2f}": e for p, e in self.errors.items()},
        }


@torch.inference_mode()
def _outputs(net: CostPredictorNet, data: MotionDataset, batch_size: int = 8192) -> tuple[np.ndarray, ...]:
    """(straight logit, residual-head duration_s, lower bound_s) of every motion, computed once."""
    net.eval()
    x_all = torch.from_numpy(data.x)
    logits, residual_s, bound_s = [], [], []
    for start in range(0, len(data), batch_size):
        x = x_all[start:start + batch_size]
        _, straight, residual = net.head(net.features(x))
        logits.append(straight.numpy())
        residual_s.append(net.duration_from_output(x, residual).numpy())
        bound_s.append(net.lower_bound_s(x).numpy())
    return np.concatenate(logits), np.concatenate(residual_s), np.concatenate(bound_s)


def fit_straight_probability(net: CostPredictorNet, data: MotionDataset,
                             grid: tuple[float, ...] = PROBABILITY_GRID) -> ThresholdFit:
    """The grid threshold with the least mean relative duration error on `data`'s feasible
    motions (within TOLERANCE: the one nearest the classifier's 0.5). Does not change `net`."""
    feasible = data.feasible & np.isfinite(data.duration_s)
    if int(feasible.sum()) < 2:
        raise ValueError(f"fitting the straight threshold needs feasible motions; the labels have {int(feasible.sum())}")
    logit, residual_s, bound_s = _outputs(net, data)
    probability = expit(logit.astype(np.float64))
    ones = np.ones(len(data))
    errors = {}
    for p in grid:
        duration_s = np.where(probability >= p, bound_s, residual_s)
        errors[float(p)] = prediction_metrics(data.feasible, ones, data.duration_s, duration_s)["rel_duration_error"]
    least = min(errors.values())
    good = [p for p, error in errors.items() if error <= least + TOLERANCE]
    best = min(good, key=lambda p: abs(p - DEFAULT_STRAIGHT_PROBABILITY))
    return ThresholdFit(probability=best, motions=int(feasible.sum()), errors=errors)


def apply_fit(net: CostPredictorNet, info: CheckpointInfo, fit: ThresholdFit, source: str) -> None:
    """Set the fitted threshold on `net` and record the fit in the checkpoint metadata."""
    net.straight_probability = fit.probability
    info.metadata["straight_probability_fit"] = fit.record(source)


def fit_checkpoint(path: str | Path, data: MotionDataset, source: str, out: str | Path | None = None) -> ThresholdFit:
    """Fit the threshold of the checkpoint at `path` on `data` and write it (to `out`, else in place)."""
    net, info = load_checkpoint(path)
    fit = fit_straight_probability(net, data)
    apply_fit(net, info, fit, source)
    save_checkpoint(path if out is None else out, net, info)
    return fit


def _labels_source(directories: list[str], manifests: list[dict], data: MotionDataset) -> str:
    seeds = sorted({m["settings"]["seed"] for m in manifests})
    names = ", ".join(Path(d).name for d in directories)
    return f"labels {names} (dataset seed(s) {seeds}, {len(data)} motions, cell {manifests[0].get('cell_hash', '?')})"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="dual-arm-predictor-threshold", description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", required=True, help="the predictor checkpoint")
    parser.add_argument("--val", nargs="+", required=True,
                        help="validation label directories (not the held-out test set: the report measures on that)")
    parser.add_argument("--write", default=None, metavar="PATH",
                        help="write the checkpoint with the fitted threshold here (may be --model itself); "
                             "without it the fit is only printed")
    parser.add_argument("--threads", type=int, default=2)
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(args.threads)
    try:
        net, info = load_checkpoint(args.model)
        data, manifests = load_dataset(args.val)
    except (FileNotFoundError, ValueError) as exc:
        print(f"dual-arm-predictor-threshold: {exc}", file=sys.stderr)
        return 2
    label_cell = str(manifests[0].get("cell_hash", ""))
    if label_cell != info.cell_hash:
        print(f"dual-arm-predictor-threshold: the labels were made in cell {label_cell}, the predictor "
              f"{args.model} was trained for cell {info.cell_hash or 'an unrecorded cell'}", file=sys.stderr)
        return 2
    fit = fit_straight_probability(net, data)
    print(f"mean relative duration error on {fit.motions} feasible validation motions, by threshold "
          f"(the checkpoint's now {net.straight_probability:.2f}):")
    for p, error in fit.errors.items():
        print(f"  {p:.2f}  {100 * error:.3f} %{'  <- fitted' if p == fit.probability else ''}")
    if args.write:
        apply_fit(net, info, fit, _labels_source(args.val, manifests, data))
        save_checkpoint(args.write, net, info)
        print(f"wrote {args.write} with straight_probability {fit.probability:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
