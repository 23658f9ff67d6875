"""Benchmark of the RL allocator: cost against K, the generalization curve, the ablation, planning time.

    python bench/bench_allocator.py [--allocator PATH] [--predictor PATH] [--instances 20]
        [--sizes 6 10 20 30 40 60] [--ks 0 4 16 64] [--ablation NAME=PATH ...] [--oracle-instances 0]
        [--out out/allocator_bench]

Every method plans on the predicted costs (the learned cost predictor) of the benchmark scenarios
(``evaluation``'s sets for n = 6..40, the same recorded-seed rule for n = 60), inside the planning loop.
Sections of the generated ``report.md``:

- generalization: trained at n = 10, evaluated at every size: greedy decoding, the default search and
  the search + local search, against the greedy baseline (and the exact optimum where it finishes),
  all scored under the predicted costs (``ModelExecutor``), with planning times;
- cost against K: sampled rollouts per view K, with 1 and 4 views, on the n = 10 (and 20) sets;
- ablation: other checkpoints (e.g. the coop encoder replaced by an MLP) in the same settings;
- with ``--oracle-instances N``: the core benchmark (``evaluation.evaluate_instance``) on the first N
  instances of each set, every plan executed by the motion-planning oracle: success and
  oracle-measured cost, the numbers the targets are stated in.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
for sub in ("src/dual_arm_sim", "src/dual_arm_scheduler"):
    if str(REPO / sub) not in sys.path:
        sys.path.insert(0, str(REPO / sub))

from dual_arm_scheduler.tools import evaluation  # noqa: E402
from dual_arm_scheduler.methods.rl import PLAN_BUDGET_S, SearchConfig, rl_allocator  # noqa: E402
from dual_arm_scheduler.learning.allocator.policy import load_policy  # noqa: E402
from dual_arm_scheduler.methods import make_method  # noqa: E402
from dual_arm_scheduler.core.planning import PlanningConfig, run_planning  # noqa: E402
from dual_arm_scheduler.core.problem import RearrangementInstance  # noqa: E402

DEFAULT_ALLOCATOR = REPO / "src/dual_arm_scheduler/models/allocator.pt"


@dataclass(frozen=True)
class Setting:
    name: str
    samples: int
    views: int
    local_search: bool = False

    time_budget_s: float = SearchConfig().time_budget_s

    def allocator(self, policy, plan_budget_s: float):
        cfg = SearchConfig(samples=self.samples, views=self.views, time_budget_s=self.time_budget_s)
        return rl_allocator(policy, cfg, local_search=self.local_search, plan_budget_s=plan_budget_s)


def scenarios_for(n: int, count: int, cell) -> list:
    """The benchmark set's first ``count`` scenarios (n = 60: sampled by the same seed rule)."""
    from dual_arm_sim.scenario import sample_scenario, scenario_from_dict

    path = evaluation.set_path(evaluation.default_sets_dir(), n)
    if path.exists():
        return [scenario_from_dict(d) for d in evaluation.load_set(path)[:count]]
    return [sample_scenario(cell, n, evaluation.benchmark_seed(n, i)) for i in range(count)]


def build_problems(n: int, count: int, cell, predictor_path: str) -> list[tuple]:
    from dual_arm_sim.motion import MotionOracle, OracleConfig

    out = []
    for sc in scenarios_for(n, count, cell):
        oracle = MotionOracle(cell, sc, OracleConfig(build_trajectories=False))
        inst = RearrangementInstance.from_scenario(sc, cell, oracle)
        out.append((inst, evaluation.make_cost_model("predicted", oracle, cell, predictor_path, inst)))
    return out


def run(method, problems) -> dict:
    """Plan every problem on the predicted costs alone; mean cost (successes), success, time."""
    costs, times, ok = [], [], []
    for inst, model in problems:
        alloc = method() if callable(method) else method
        sched = run_planning(inst, model, alloc, config=PlanningConfig(time_limit_s=120.0))
        ok.append(sched.success)
        costs.append(sched.cost_s if sched.success else np.nan)
        times.append(sched.allocator_time_s)
    return {"cost_s": [float(c) for c in costs], "success": float(np.mean(ok)),
            "time_s": float(np.mean(times)), "time_max_s": float(np.max(times))}


def ratio(a: dict, b: dict) -> float:
    """Mean of per-instance cost ratios a / b over instances both solved."""
    x, y = np.array(a["cost_s"]), np.array(b["cost_s"])
    keep = np.isfinite(x) & np.isfinite(y)
    return float(np.mean(x[keep] / y[keep])) if keep.any() else float("nan")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--allocator", default=str(DEFAULT_ALLOCATOR))
    p.add_argument("--predictor", default="", help="cost predictor checkpoint ('' = shipped)")
    p.add_argument("--instances", type=int, default=20, help="instances per size")
    p.add_argument("--sizes", type=int, nargs="*", default=[6, 10, 20, 30, 40, 50, 60])
    p.add_argument("--ks", type=int, nargs="+", default=[0, 4, 16, 64])
    p.add_argument("--k-sizes", type=int, nargs="*", default=[10, 20])
    p.add_argument("--exact-max-n", type=int, default=10)
    p.add_argument("--plan-budget-s", type=float, default=PLAN_BUDGET_S,
                   help="rl+ls: the first plan's search and local search together")
    p.add_argument("--ablation", nargs="*", default=[], help="NAME=CHECKPOINT, evaluated at n = 10")
    p.add_argument("--compare", nargs="*", default=[],
                   help="NAME=CHECKPOINT: other allocators (e.g. trained at another n) in the generalization section")
    p.add_argument("--oracle-instances", type=int, default=0)
    p.add_argument("--oracle-sizes", type=int, nargs="+", default=[6, 10, 20, 30, 40])
    p.add_argument("--curves", nargs="*", default=[],
                   help="NAME=RUN_DIR: plot the held-out greedy-decoding ratio of PPO runs (the ablation)")
    p.add_argument("--curve-axis", choices=CURVE_AXES, default="iteration",
                   help="x axis of --curves: PPO iterations, or training wall time (runs compared at equal wall time)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", default="out/allocator_bench")
    p.add_argument("--quick", action="store_true",
                   help="what `make bench` runs: 3 instances at n = 6, 10, 20, K in 0 and 16 at n = 10")
    args = p.parse_args(argv)
    if args.quick:
        args.instances, args.sizes, args.ks, args.k_sizes = 3, [6, 10, 20], [0, 16], [10]

    import torch
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.scenario import ScenarioError

    torch.set_num_threads(args.threads)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    policy, meta = load_policy(args.allocator)
    cell = Cell()
    default = SearchConfig()
    settings = [Setting("rl greedy decoding", 0, 1), Setting(f"rl K={default.samples} x{default.views} views",
                default.samples, default.views), Setting("rl K=16 x4 + local search", default.samples,
                default.views, True)]
    compared = [("", policy)] + [(name, load_policy(path)[0])
                                 for name, _, path in (spec.partition("=") for spec in args.compare)]
    results: dict = {"allocator": args.allocator, "allocator_meta": meta, "generalization": {},
                     "compare": dict(spec.partition("=")[::2] for spec in args.compare),
                     "k_sweep": {}, "ablation": {}, "search_default": asdict(default)}
    problems: dict[int, list] = {}
    t0 = time.time()
    for n in args.sizes:
        try:
            problems[n] = build_problems(n, args.instances, cell, args.predictor)
        except ScenarioError as exc:   # e.g. more tasks than the box region has room for
            results.setdefault("skipped", {})[n] = str(exc)
            print(f"n={n}: skipped: {exc}", flush=True)
            continue
        row = {"greedy": run(lambda: make_method("greedy"), problems[n])}
        if n <= args.exact_max_n:
            row["exact"] = run(lambda: make_method("exact"), problems[n])
        row["matching"] = run(lambda: make_method("matching"), problems[n])
        for name, pol in compared:
            for s in settings:
                row[f"{name}: {s.name}" if name else s.name] = run(
                    lambda s=s, pol=pol: s.allocator(pol, args.plan_budget_s), problems[n])
        results["generalization"][n] = row
        print(f"n={n}: " + ", ".join(f"{k} {ratio(v, row['greedy']):.3f} ({v['time_s']:.2f}s)"
                                      for k, v in row.items()), flush=True)
    for n in args.k_sizes:
        probs = problems.get(n) or build_problems(n, args.instances, cell, args.predictor)
        sweep = {}
        for views in (1, 4):
            for k in args.ks:
                # no time budget here: every one of the K samples runs
                sweep[f"K={k} views={views}"] = run(lambda k=k, v=views: Setting("", k, v, False, 0.0).allocator(
                    policy, args.plan_budget_s), probs)
        sweep["greedy"] = results["generalization"].get(n, {}).get("greedy") or run(
            lambda: make_method("greedy"), probs)
        results["k_sweep"][n] = sweep
        print(f"K sweep n={n}: " + ", ".join(f"{k} {ratio(v, sweep['greedy']):.3f}"
                                             for k, v in sweep.items()), flush=True)
    for spec in args.ablation:
        name, _, path = spec.partition("=")
        abl_policy, abl_meta = load_policy(path)
        probs = problems.get(10) or build_problems(10, args.instances, cell, args.predictor)
        row = {"greedy": results["generalization"].get(10, {}).get("greedy") or run(
            lambda: make_method("greedy"), probs)}
        for pol_name, pol in (("full", policy), (name, abl_policy)):
            for s in settings[:2]:
                row[f"{pol_name}: {s.name}"] = run(lambda s=s, pol=pol: s.allocator(pol, args.plan_budget_s), probs)
        results["ablation"][name] = {"path": path, "meta": abl_meta, "rows": row}
    if args.curves:
        results["curves"] = training_curves(args.curves, out, args.curve_axis)
    if args.oracle_instances:
        results["oracle_report"] = str(oracle_benchmark(args, out))
    results["wall_s"] = time.time() - t0
    (out / "results.json").write_text(json.dumps(results, indent=1, default=str))
    write_report(results, out)
    print(f"report: {out / 'report.md'}")
    return 0


CURVE_AXIS_LABELS = {"iteration": "PPO iteration (128 episodes each)", "wall": "training wall time (min)"}
CURVE_AXES = tuple(CURVE_AXIS_LABELS)


def curve_x(curve: dict, axis: str) -> list:
    """The x values of a ``training_curves`` curve: its iterations, or its wall time in minutes."""
    return curve["iterations"] if axis == "iteration" else [w / 60.0 for w in curve["wall_s"]]


def training_curves(specs: list[str], out: Path, axis: str = "iteration") -> dict:
    """Held-out greedy-decoding cost / greedy rule of each PPO run (its progress.csv) against its
    iterations, or against its training wall time (``axis='wall'``, minutes): networks of other sizes
    do different numbers of iterations in the same time, and equal time is the fair comparison."""
    import csv

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    curves = {}
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for spec in specs:
        name, _, run_dir = spec.partition("=")
        rows = list(csv.DictReader((Path(run_dir) / "progress.csv").open()))
        evals = sorted((int(r["iteration"]), float(r["wall_s"]), float(r["eval/ratio_to_greedy"]))
                       for r in rows if r.get("eval/ratio_to_greedy"))
        its, wall_s, ratio = ([e[k] for e in evals] for k in range(3))
        curves[name] = {"run_dir": run_dir, "iterations": its, "wall_s": wall_s, "ratio": ratio}
        ax.plot(curve_x(curves[name], axis), ratio, marker=".", label=name)
    ax.axhline(1.0, color="grey", ls="--", lw=0.8)
    ax.set_xlabel(CURVE_AXIS_LABELS[axis])
    ax.set_ylabel("held-out cost / greedy rule (the run's n)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "training_curves.png", dpi=110)
    plt.close(fig)
    return curves


def oracle_benchmark(args, out: Path) -> Path:
    """The core benchmark on the first N instances of each set, plans executed by the oracle."""
    cfg = evaluation.EvalConfig(methods=("exact", "matching", "greedy", "greedy+ls", "rl", "rl+ls",
                                         "portfolio+ls"),
                                predictor_path=args.predictor, allocator_path=args.allocator,
                                exact_max_n=args.exact_max_n,
                                loss_n=-1)   # the predicted-vs-oracle-cost section is the core report's
    jobs = []
    for n in args.oracle_sizes:
        scen = evaluation.load_set(evaluation.set_path(evaluation.default_sets_dir(), n))
        jobs += [evaluation.InstanceJob(n, i, scen[i], cfg) for i in range(min(args.oracle_instances, len(scen)))]
    odir = out / "oracle"
    odir.mkdir(parents=True, exist_ok=True)
    (odir / "results.jsonl").unlink(missing_ok=True)   # records keyed by instance: no stale methods
    evaluation.run_jobs(jobs, odir / "results.jsonl", workers=1)
    records = sorted(evaluation.load_records(odir / "results.jsonl"), key=lambda r: (r["n"], r["index"]))
    meta = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "command": "python bench/bench_allocator.py " + " ".join(sys.argv[1:]),
            "machine": "this machine, 1 worker", "cost_model": "predicted", "cell_hash": None}
    return evaluation.write_report(records, odir, meta)


def write_report(results: dict, out: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lines = ["# RL allocator benchmark", "",
             "Generated by `python bench/bench_allocator.py " + " ".join(sys.argv[1:]) + "`.",
             f"Allocator: `{results['allocator']}`. Costs: the learned cost predictor; plans scored "
             "under the predicted costs (model-executed) unless stated. Ratio = mean per-instance cost "
             "ratio to the greedy baseline (lower is better).", ""]
    gen = results["generalization"]
    if gen:
        names = list(next(iter(gen.values())).keys())
        trained_n = results.get("allocator_meta", {}).get("n_tasks", "?")
        others = "".join(f"; `{k}`: `{v}`" for k, v in results.get("compare", {}).items())
        lines += [f"## Generalization (the allocator trained at n = {trained_n}{others})", "",
                  "| n | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
        for n, row in gen.items():
            cells = [f"{ratio(row[k], row['greedy']):.3f} / {row[k]['success']:.0%} / {row[k]['time_s']:.2f}s"
                     if k in row else "-" for k in names]
            lines.append(f"| {n} | " + " | ".join(cells) + " |")
        lines += ["", "Cell: cost ratio to greedy / success / mean planning time.", ""]
        if any("exact" in row for row in gen.values()):
            lines += ["Ratio to the exact optimum (predicted costs):", ""]
            for n, row in gen.items():
                if "exact" in row:
                    lines.append(f"- n = {n}: " + ", ".join(f"{k} {ratio(row[k], row['exact']):.3f}"
                                                            for k in row if k != "exact"))
            lines.append("")
        fig, ax = plt.subplots(figsize=(6, 3.8))
        sizes = list(gen)
        for k in names:
            if k == "greedy":
                continue
            ax.plot(sizes, [ratio(gen[n][k], gen[n]["greedy"]) if k in gen[n] else np.nan for n in sizes],
                    marker="o", label=k)
        ax.axhline(1.0, color="grey", ls="--", lw=0.8)
        ax.set_xlabel("n tasks")
        ax.set_ylabel("cost / greedy (predicted costs)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "generalization.png", dpi=110)
        plt.close(fig)
        lines += ["![generalization](generalization.png)", ""]
    for n, why in results.get("skipped", {}).items():
        lines += [f"n = {n} not evaluated: {why}", ""]
    for n, sweep in results["k_sweep"].items():
        lines += [f"## Cost against K (n = {n})", "", "Every sampled rollout runs (no time budget).", "",
                  "| setting | ratio to greedy | success | time (s) |",
                  "|---|---|---|---|"]
        for k, v in sweep.items():
            lines.append(f"| {k} | {ratio(v, sweep['greedy']):.3f} | {v['success']:.0%} | {v['time_s']:.2f} |")
        lines.append("")
    if results["k_sweep"]:
        fig, ax = plt.subplots(figsize=(6, 3.8))
        for n, sweep in results["k_sweep"].items():
            for views in (1, 4):
                ks = [int(k.split()[0][2:]) for k in sweep if k.endswith(f"views={views}")]
                rs = [ratio(sweep[f"K={k} views={views}"], sweep["greedy"]) for k in ks]
                ax.plot([max(k, 0.5) for k in ks], rs, marker="o", label=f"n={n}, {views} view(s)")
        ax.set_xscale("log")
        ax.set_xlabel("K sampled rollouts per view (0 plotted at 0.5: greedy decoding only)")
        ax.set_ylabel("cost / greedy")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / "cost_vs_k.png", dpi=110)
        plt.close(fig)
        lines += ["![cost against K](cost_vs_k.png)", ""]
    for name, abl in results["ablation"].items():
        rows = abl["rows"]
        lines += [f"## Ablation: {name} (`{abl['path']}`, n = 10)", "", "| policy: setting | ratio to greedy |",
                  "|---|---|"]
        lines += [f"| {k} | {ratio(v, rows['greedy']):.3f} |" for k, v in rows.items() if k != "greedy"]
        lines.append("")
    if results.get("curves"):
        lines += ["## Training curves", "", "Held-out greedy decoding (no search) against the greedy rule "
                  "without step-back, on each run's fixed held-out set at its n, every 5 iterations:", "",
                  "| run | iterations | last ratio | best ratio |", "|---|---|---|---|"]
        for name, c in results["curves"].items():
            if c["ratio"]:
                lines.append(f"| {name} | {c['iterations'][-1]} | {c['ratio'][-1]:.3f} | {min(c['ratio']):.3f} |")
        lines += ["", "![training curves](training_curves.png)", ""]
    if "oracle_report" in results:
        lines += ["## Oracle-measured (the core benchmark)", "", f"See `{results['oracle_report']}`.", ""]
    (out / "report.md").write_text("\n".join(lines))


if __name__ == "__main__":
    raise SystemExit(main())
