"""Tightness of the certified lower bound (methods/lower_bound.py) against the exact DP's optimum.

    python bench/bench_lower_bound.py [--quick] [--n 6 10 14] [--instances 20] [--cost-model predicted]
                                      [--out out/bench_lower_bound]

For each n, the benchmark-style scenarios of recorded seeds (`evaluation.benchmark_seed(n, k)`, the
same scenarios as the Table I sets for n = 6 and 10), on the cost model the methods plan on (the
shipped predictor; `--cost-model euclidean` for the ablation model): the DP's optimum and the bound
on the same tables. Prints per n the mean and worst bound / optimum (the bound must never exceed
it: the script fails if it does), the bound at zero multipliers / optimum, and the bound's time
against the DP's in the same run. Writes OUT/lower_bound.json. The bound's use beyond the DP's
reach (n = 20-40, the committed Table I): `dual-arm-eval bound`.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
for sub in ("src/dual_arm_sim", "src/dual_arm_scheduler"):
    if str(REPO / sub) not in sys.path:
        sys.path.insert(0, str(REPO / sub))

import numpy as np  # noqa: E402

from dual_arm_scheduler.core.problem import RearrangementInstance  # noqa: E402
from dual_arm_scheduler.core.state import initial_state  # noqa: E402
from dual_arm_scheduler.methods.exact import ExactValueTable, joint_cost_tables  # noqa: E402
from dual_arm_scheduler.methods.lower_bound import bound_from_tables  # noqa: E402
from dual_arm_scheduler.tools import evaluation  # noqa: E402


def measure(n: int, index: int, cost_model: str) -> dict:
    """DP optimum and bound of scenario `index` of the n-task benchmark-style set."""
    from dual_arm_sim.motion import MotionOracle, OracleConfig
    from dual_arm_sim.scenario import sample_scenario

    cell = evaluation._cell()
    scenario = sample_scenario(cell, n, evaluation.benchmark_seed(n, index))
    oracle = MotionOracle(cell, scenario, OracleConfig(build_trajectories=False))
    instance = RearrangementInstance.from_scenario(scenario, cell, oracle)
    model = evaluation.make_cost_model(cost_model, oracle, cell)
    t0 = time.perf_counter()
    optimum_s = ExactValueTable(instance, model).cost_to_go(initial_state(instance))
    dp_s = time.perf_counter() - t0
    cost, home_s = joint_cost_tables(instance, model)
    res = bound_from_tables(cost, home_s)
    return {"n": n, "index": index, "seed": scenario.seed, "optimum_s": optimum_s, "bound_s": res.bound_s,
            "root_bound_s": res.root_bound_s, "iterations": res.iterations, "bound_time_s": res.time_s,
            "dp_time_s": dp_s}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, nargs="+", default=[6, 10, 14])
    p.add_argument("--instances", type=int, default=20)
    p.add_argument("--cost-model", default="auto", help="auto (predicted if shipped), predicted, euclidean, oracle")
    p.add_argument("--out", default=str(REPO / "out" / "bench_lower_bound"))
    p.add_argument("--quick", action="store_true", help="what `make bench` runs: 3 instances per n")
    args = p.parse_args(argv)
    if args.quick:
        args.instances = min(args.instances, 3)
    cost_model = args.cost_model
    if cost_model == "auto":
        cost_model = "predicted" if (REPO / "src/dual_arm_scheduler/models/cost_predictor.pt").is_file() else "euclidean"
    rows = []
    print(f"cost model: {cost_model}; {args.instances} instances per n")
    print("  n | bound/opt mean | worst | at pi=0 | bound time / DP time")
    for n in args.n:
        recs = [measure(n, k, cost_model) for k in range(args.instances)]
        recs = [r for r in recs if np.isfinite(r["optimum_s"])]
        ratio = np.array([r["bound_s"] / r["optimum_s"] for r in recs])
        root = np.array([r["root_bound_s"] / r["optimum_s"] for r in recs])
        speed = sum(r["bound_time_s"] for r in recs) / sum(r["dp_time_s"] for r in recs)
        if (ratio > 1 + 1e-9).any():
            print(f"n={n}: the bound exceeds the optimum on {int((ratio > 1 + 1e-9).sum())} instances", file=sys.stderr)
            return 1
        print(f"{n:3d} | {ratio.mean():14.4f} | {ratio.min():.4f} | {root.mean():7.4f} | {speed:.3f}", flush=True)
        rows.append({"n": n, "instances": len(recs), "bound_over_optimum_mean": float(ratio.mean()),
                     "bound_over_optimum_min": float(ratio.min()), "root_over_optimum_mean": float(root.mean()),
                     "bound_time_over_dp_time": speed, "records": recs})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "lower_bound.json").write_text(json.dumps({"cost_model": cost_model, "sizes": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
