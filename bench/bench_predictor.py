"""Benchmark of the cost predictor: label throughput per core, and cost-matrix latency in-process.

    python bench/bench_predictor.py [--model PATH] [--label-motions 60] [--reps 50] [--sizes 10 20 40]

Label throughput: one worker process labels a shard of real motions with the oracle (the rate a
core gives, scenario sampling and IK included), split into straight-line and OMPL motions.
Matrix latency: `PredictedCostModel.matrices(q, done)` for a real scenario of n tasks, each call
with a new arm configuration (a new state), after the per-scenario transfer block is cached; and
`step_costs_batch` over all (n+1)^2 location pairs (what the exact search and the batched
environment ask for once per scenario). Prints a table; --json writes the numbers.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
for sub in ("src/dual_arm_sim", "src/dual_arm_scheduler"):
    if str(REPO / sub) not in sys.path:
        sys.path.insert(0, str(REPO / sub))

from dual_arm_scheduler.learning.predictor import labels  # noqa: E402
from dual_arm_scheduler.learning.predictor.dataset import read_shard  # noqa: E402
from dual_arm_scheduler.learning.predictor.inference import (  # noqa: E402
    CostPredictor, PredictedCostModel, available_precisions, resolve_precision,
)

DEFAULT_MODEL = REPO / "src/dual_arm_scheduler/models/cost_predictor.pt"


def bench_labels(motions: int, seed: int = 150) -> dict:
    """Labels per second of one core (this process), on one shard of `motions` motions."""
    settings = labels.LabelSettings(seed=seed, scenarios_per_shard=1, motions_per_scenario=motions)
    labels.worker_cell(None)  # the cell is built once per worker: not part of the rate
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        entry = labels.generate_shard(settings, 0, tmp, labels.run_digest(settings))
        elapsed = time.perf_counter() - t0
        data, _ = read_shard(Path(tmp) / entry["file"])
    planner = data.used_planner
    return {
        "motions": len(data),
        "seconds": elapsed,
        "labels_per_s": len(data) / elapsed,
        "planner_share": float(planner.mean()),
        "straight_ms": 1e3 * float(data.planning_time_s[~planner].mean()) if (~planner).any() else float("nan"),
        "planner_ms": 1e3 * float(data.planning_time_s[planner].mean()) if planner.any() else float("nan"),
        "feasible_share": float(data.feasible.mean()),
    }


def _scenario_model(predictor: CostPredictor, n: int, seed: int):
    from dual_arm_sim.motion import MotionOracle, OracleConfig
    from dual_arm_sim.scenario import sample_scenario

    cell = labels.worker_cell(None)
    scenario = sample_scenario(cell, n, seed)
    oracle = MotionOracle(cell, scenario, OracleConfig(build_trajectories=False))
    t0 = time.perf_counter()
    model = PredictedCostModel.from_oracle(predictor, oracle)
    return model, time.perf_counter() - t0


def bench_matrices(predictor: CostPredictor, n: int, reps: int, all_pairs_max_n: int, seed: int = 7) -> dict:
    model, ik_s = _scenario_model(predictor, n, seed)
    rng = np.random.default_rng(seed)
    locs = [(-1, -1)] + [
        (int(a), int(b))
        for a, b in rng.integers(-1, n, size=(4 * reps, 2))
        if a != b and model._loc_valid[0, a] and model._loc_valid[1, b]
    ]
    done = np.zeros(n, bool)
    t0 = time.perf_counter()
    model.matrices(model.location_q(*locs[0]), done)  # includes the cached transfer block
    first_s = time.perf_counter() - t0
    times = []
    for k in range(reps):
        q = model.location_q(*locs[1 + k % (len(locs) - 1)]) + rng.normal(0.0, 1e-3, 12)  # a new state
        t0 = time.perf_counter()
        model.matrices(q, done)
        times.append(time.perf_counter() - t0)
    ll, lr = [a.ravel() for a in np.meshgrid(np.arange(-1, n), np.arange(-1, n), indexing="ij")]
    batch_s = float("nan")
    if n <= all_pairs_max_n:  # (n+1)^4 cells: 2.8 million model rows at n = 40
        t0 = time.perf_counter()
        model.step_costs_batch(ll, lr)
        batch_s = time.perf_counter() - t0
    times_ms = 1e3 * np.array(times)
    return {
        "n": n,
        # transit cells + idle-arm transfers whose tasks the arms reach (task x task block cached)
        "rows": int(model._reach_mask().sum() + model.geometry.reachable.sum()),
        "geometry_s": ik_s,
        "first_ms": 1e3 * first_s,
        "p50_ms": float(np.percentile(times_ms, 50)),
        "p99_ms": float(np.percentile(times_ms, 99)),
        "all_pairs_s": batch_s,
        "pairs": int(ll.size),
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--model", default=str(DEFAULT_MODEL))
    parser.add_argument("--label-motions", type=int, default=60, help="motions labelled for the throughput (0: skip)")
    parser.add_argument("--reps", type=int, default=50, help="matrix calls per size")
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 40])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch thread counts to time")
    parser.add_argument("--all-pairs-max-n", type=int, default=20, help="time step_costs_batch over all pairs up to this n")
    parser.add_argument("--labels-manifest", nargs="*", default=[],
                        help="label datasets whose recorded rate to print too (motions per worker-second)")
    parser.add_argument("--json", default=None)
    parser.add_argument("--quick", action="store_true",
                        help="what `make bench` runs: 20 labelled motions, 20 calls per size, 1 thread")
    args = parser.parse_args(argv)
    if args.quick:
        args.label_motions, args.reps, args.threads, args.all_pairs_max_n = 20, 20, [1], 10
    import logging

    import torch

    # Each oracle here reseeds OMPL; only the first seed of a process counts, and that is fine here.
    logging.getLogger("dual_arm_sim.motion").setLevel(logging.ERROR)
    out: dict = {"model": args.model}
    if args.label_motions > 0:
        lab = bench_labels(args.label_motions)
        out["labels"] = lab
        print("Label throughput (one core, oracle defaults, scenario sampling and IK included)")
        print("| motions | labels/s/core | OMPL share | straight ms | OMPL ms | feasible |")
        print("| --- | --- | --- | --- | --- | --- |")
        print(f"| {lab['motions']} | {lab['labels_per_s']:.1f} | {100 * lab['planner_share']:.0f}% | "
              f"{lab['straight_ms']:.1f} | {lab['planner_ms']:.0f} | {100 * lab['feasible_share']:.0f}% |")
        print()
    for directory in args.labels_manifest:
        from dual_arm_scheduler.learning.predictor.dataset import read_manifest

        m = read_manifest(Path(directory))
        rate = m["total_motions"] / max(m["label_seconds"], 1e-9)
        out.setdefault("datasets", []).append({"dir": directory, "motions": m["total_motions"], "labels_per_worker_s": rate})
        print(f"Recorded in {directory}: {m['total_motions']} motions in {m['label_seconds']:.0f} worker-seconds = "
              f"{rate:.1f} labels/s per worker (on a machine shared with other jobs)")
    if args.labels_manifest:
        print()
    predictors = {precision: CostPredictor.load(args.model, precision=precision) for precision in available_precisions()}
    out["matrices"] = []
    print(f"Cost-matrix latency in-process ({args.model}, {args.reps} states per size; "
          f"'auto' precision = {resolve_precision('auto')} on this CPU)")
    print("| n | precision | torch threads | model rows/state (reachable cells) | first call ms | p50 ms | p99 ms | p50 vs float32 | "
          "all (n+1)^2 location pairs s | IK (geometry) s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for threads in args.threads:
        torch.set_num_threads(threads)
        for n in args.sizes:
            base_p50 = None
            for precision, predictor in predictors.items():
                r = bench_matrices(predictor, n, args.reps, args.all_pairs_max_n)
                r.update(threads=threads, precision=precision)
                base_p50 = base_p50 or r["p50_ms"]
                out["matrices"].append(r)
                print(f"| {n} | {precision} | {threads} | {r['rows']} | {r['first_ms']:.1f} | {r['p50_ms']:.2f} | "
                      f"{r['p99_ms']:.2f} | {r['p50_ms'] / base_p50:.2f} | "
                      f"{'skipped' if np.isnan(r['all_pairs_s']) else format(r['all_pairs_s'], '.2f')} | "
                      f"{r['geometry_s']:.2f} |")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
