"""Local search on the learned costs: cells priced in batches against whole matrices per location pair.

    python bench/bench_local_search.py [--quick] [--n 20 40] [--instances 4] [--budget-s 1.0]
                                       [--out out/bench_local_search]

For each benchmark instance the greedy plan (on the shipped cost predictor) is improved by
`baselines.local_search.improve` within the same wall-time budget, twice in the same process:

- `matrices`: the model without `step_cells`, so every location pair a move visits costs a whole
  (n+1)^2 predicted matrix, one move at a time (the local search before cell pricing);
- `cells16`: `LocationCosts.steps` asks the predictor for the visited cells only, 16 moves at once
  (the setting before the batch grew with the plan);
- `cells`: the same, steps^2 moves at once, 16 to 256 (`local_search.batch_moves`, the shipped
  setting).

Printed per n: moves evaluated per second and the mean cost improvement over the greedy plan of
each, and the ratios of moves per second cells / matrices and cells / cells16. Costs are the
predictor's (what the search optimizes).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
for sub in ("src/dual_arm_sim", "src/dual_arm_scheduler"):
    if str(REPO / sub) not in sys.path:
        sys.path.insert(0, str(REPO / sub))

from dual_arm_scheduler.methods import local_search  # noqa: E402
from dual_arm_scheduler.methods import make_method  # noqa: E402
from dual_arm_scheduler.methods.common import LocationCosts, sequence_costs  # noqa: E402
from dual_arm_scheduler.core.planning import PlanningConfig, run_planning  # noqa: E402
from dual_arm_scheduler.core.state import initial_state, task_to_cell  # noqa: E402


class MatricesOnly:
    """The model's matrix protocol without its single-cell pricing."""

    def __init__(self, model) -> None:
        self.model, self.n = model, model.n

    def transit(self, loc_left, loc_right):
        return self.model.transit(loc_left, loc_right)

    def transfer(self, loc_left, loc_right):
        return self.model.transfer(loc_left, loc_right)

    def return_home(self, loc_left, loc_right):
        return self.model.return_home(loc_left, loc_right)


def improve_counted(instance, model, seq, config) -> tuple[float, float, int]:
    """(initial cost, improved cost, moves evaluated) of one local search from `seq`."""
    costs = LocationCosts(instance, model)
    start = initial_state(instance)
    evaluated = [0]

    def counting(c, seqs, st):
        evaluated[0] += len(seqs)
        return sequence_costs(c, seqs, st)

    first = sequence_costs(costs, [seq], start)[0]
    local_search.sequence_costs, saved = counting, local_search.sequence_costs
    try:
        _, best = local_search.improve(costs, seq, start, config=config)
    finally:
        local_search.sequence_costs = saved
    return first, best, evaluated[0] - 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, nargs="+", default=[20, 40])
    p.add_argument("--instances", type=int, default=4)
    p.add_argument("--budget-s", type=float, default=1.0)
    p.add_argument("--out", default=str(REPO / "out" / "bench_local_search"))
    p.add_argument("--quick", action="store_true", help="what `make bench` runs: 2 instances at n = 40")
    args = p.parse_args(argv)
    if args.quick:
        args.n, args.instances = [40], 2
    sys.path.insert(0, str(REPO / "bench"))
    import torch
    from bench_allocator import build_problems

    from dual_arm_scheduler.tools import evaluation

    torch.set_num_threads(1)
    cell = evaluation._cell()
    settings = {"matrices": local_search.LocalSearchConfig(time_budget_s=args.budget_s, moves_per_batch=1,
                                                                max_moves_per_batch=1),
                "cells16": local_search.LocalSearchConfig(time_budget_s=args.budget_s, max_moves_per_batch=16),
                "cells": local_search.LocalSearchConfig(time_budget_s=args.budget_s)}
    summary = {}
    for n in args.n:
        rows = {name: {"moves_per_s": [], "gain": []} for name in settings}
        for inst, model in build_problems(n, args.instances, cell, ""):
            plan = run_planning(inst, model, make_method("greedy"), config=PlanningConfig(time_limit_s=120.0))
            if not plan.success:
                continue
            seq = [(task_to_cell(a, n), task_to_cell(b, n)) for a, b in plan.steps]
            for name, config in settings.items():
                fresh = type(model)(model.predictor, model.geometry, model.safety_distance_m)
                priced = MatricesOnly(fresh) if name == "matrices" else fresh
                t0 = time.perf_counter()
                first, best, moves = improve_counted(inst, priced, seq, config)
                rows[name]["moves_per_s"].append(moves / (time.perf_counter() - t0))
                rows[name]["gain"].append(1.0 - best / first)
        summary[n] = {name: {k: float(np.mean(v)) for k, v in r.items()} for name, r in rows.items()}
        m, c16, c = (summary[n][k] for k in ("matrices", "cells16", "cells"))
        print(f"n={n}: " + "; ".join(f"{k} {v['moves_per_s']:7.0f} moves/s, cost -{100 * v['gain']:.2f} %"
                                     for k, v in summary[n].items())
              + f"; moves/s ratio cells/matrices {c['moves_per_s'] / max(m['moves_per_s'], 1e-9):.1f}x, "
              f"cells/cells16 {c['moves_per_s'] / max(c16['moves_per_s'], 1e-9):.1f}x "
              f"(budget {args.budget_s} s, {len(rows['cells']['gain'])} greedy plans)", flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "local_search.json").write_text(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
