"""Reduced Table I benchmark (what `make bench` runs), plus the exact search's scaling in n.

    python bench/bench_table1.py [--quick] [--instances 3] [--n 6 10 20 30 40] [--cost-model auto]
                                 [--out out/bench_table1] [--dp-n 8 9 10 11 12 13] [--skip-dp]

Full version: `dual-arm-eval run` (all 100 instances per set; see src/dual_arm_scheduler/benchmarks).

1. Exact-search scaling: the DP (methods/exact.py) on random instances with Euclidean costs for
   growing n, until one build takes longer than a minute; prints the time per n and the largest n
   within a minute, and writes them to OUT/exact_scaling.json.
2. Table I, reduced: `dual-arm-eval run --instances K` on the first K instances of each benchmark
   set; the generated report (OUT/report.md) says in its header that it is a reduced run.
   `--cost-model auto` plans on the shipped cost predictor when there is one, else on the
   Euclidean model.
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

from dual_arm_scheduler.tools import evaluation  # noqa: E402
from dual_arm_scheduler.methods.exact import ExactConfig, ExactValueTable  # noqa: E402
from dual_arm_scheduler.core.costs import EuclideanCostModel  # noqa: E402
from dual_arm_scheduler.core.problem import sample_geometric_instance  # noqa: E402

MINUTE_S = 60.0


def exact_scaling(sizes: list[int], seed: int = 0) -> dict:
    """DP build time per n (Euclidean costs, geometric instances); stops after the first n over a minute."""
    times: dict[int, float] = {}
    for n in sizes:
        inst = sample_geometric_instance(n, seed + n)
        model = EuclideanCostModel.from_instance(inst)
        t0 = time.perf_counter()
        ExactValueTable(inst, model, ExactConfig(max_n=max(sizes)))
        times[n] = time.perf_counter() - t0
        print(f"exact search n={n:2d}: {times[n]:8.2f} s", flush=True)
        if times[n] > MINUTE_S:
            break
    within = [n for n, t in times.items() if t <= MINUTE_S]
    return {"time_s": times, "largest_n_within_a_minute": max(within) if within else None}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--instances", type=int, default=3)
    p.add_argument("--n", type=int, nargs="+", default=list(evaluation.SET_SIZES))
    p.add_argument("--methods", nargs="+", default=list(evaluation.DEFAULT_METHODS))
    p.add_argument("--cost-model", default="auto", help="auto, predicted, euclidean or oracle")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--out", default=str(REPO / "out" / "bench_table1"))
    p.add_argument("--dp-n", type=int, nargs="+", default=[8, 9, 10, 11, 12, 13])
    p.add_argument("--skip-dp", action="store_true")
    p.add_argument("--quick", action="store_true",
                   help="what `make bench` runs: 2 instances per set, DP scaling up to n = 12")
    args = p.parse_args(argv)
    if args.quick:
        args.instances, args.dp_n = min(args.instances, 2), [n for n in args.dp_n if n <= 12]
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if not args.skip_dp:
        scaling = exact_scaling(args.dp_n)
        (out / "exact_scaling.json").write_text(json.dumps(scaling, indent=2))
        print(f"largest n within a minute: {scaling['largest_n_within_a_minute']}")
    cost_model = args.cost_model
    if cost_model == "auto":
        shipped = REPO / "src/dual_arm_scheduler/models/cost_predictor.pt"
        cost_model = "predicted" if shipped.is_file() else "euclidean"
        print(f"cost model: {cost_model}" + ("" if shipped.is_file() else " (no shipped predictor)"))
    # figures of the code as it is now: the run does not resume an earlier one's records
    for stale in ("results.jsonl", "config.json"):
        (out / stale).unlink(missing_ok=True)
    run_argv = ["run", "--instances", str(args.instances), "--n", *map(str, args.n), "--methods", *args.methods,
                "--cost-model", cost_model, "--workers", str(args.workers), "--out", str(out)]
    return evaluation.main(run_argv)


if __name__ == "__main__":
    sys.exit(main())
