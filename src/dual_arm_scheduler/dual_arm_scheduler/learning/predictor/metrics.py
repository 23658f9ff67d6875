"""Accuracy measures of a cost predictor, the ones the paper reports (shared by training and report)."""

from __future__ import annotations

import numpy as np
from scipy.stats import spearmanr


def prediction_metrics(
    feasible_true: np.ndarray,
    p_feasible: np.ndarray,
    duration_true_s: np.ndarray,
    duration_pred_s: np.ndarray,
    threshold: float = 0.5,
) -> dict[str, float]:
    """Feasibility accuracy and duration accuracy on truly feasible motions.

    - feasibility_accuracy: share of motions whose thresholded prediction matches the oracle;
    - false_feasible_rate: share of truly infeasible motions predicted feasible (these cost a
      step-back at execution time, the expensive kind of error);
    - rel_duration_error: mean |pred - true| / true over truly feasible motions (and its median);
    - spearman: rank correlation of predicted and true durations over truly feasible motions
      (what an allocator comparing cells needs, independent of scale).
    """
    feasible_true = np.asarray(feasible_true, dtype=bool)
    predicted = np.asarray(p_feasible) >= threshold
    ok = feasible_true & np.isfinite(duration_true_s) & (np.asarray(duration_true_s) > 0)
    infeasible = ~feasible_true
    out = {
        "count": float(feasible_true.size),
        "feasible_share": float(feasible_true.mean()) if feasible_true.size else float("nan"),
        "feasibility_accuracy": float((predicted == feasible_true).mean()) if feasible_true.size else float("nan"),
        "false_feasible_rate": float(predicted[infeasible].mean()) if infeasible.any() else float("nan"),
        "false_infeasible_rate": float((~predicted[feasible_true]).mean()) if feasible_true.any() else float("nan"),
    }
    if ok.sum() >= 2:
        true = np.asarray(duration_true_s, dtype=np.float64)[ok]
        pred = np.asarray(duration_pred_s, dtype=np.float64)[ok]
        rel = np.abs(pred - true) / true
        out["rel_duration_error"] = float(rel.mean())
        out["rel_duration_error_median"] = float(np.median(rel))
        out["rel_duration_error_p95"] = float(np.quantile(rel, 0.95))
        out["spearman"] = float(spearmanr(pred, true).statistic)
    else:
        for key in ("rel_duration_error", "rel_duration_error_median", "rel_duration_error_p95", "spearman"):
            out[key] = float("nan")
    return out
