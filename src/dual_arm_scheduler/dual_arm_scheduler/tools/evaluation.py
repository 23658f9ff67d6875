"""The benchmark (the paper's Table I on our cell): fixed instance sets, every method, a generated report.

Protocol (docs: DESIGN.md section 6):

- Benchmark sets: 100 scenarios for each n in 6, 10, 20, 30, 40, sampled by `dual_arm_sim.scenario`
  from recorded seeds (`benchmark_seed`) and saved as JSON in the package (`benchmarks/`). A set
  records the cell's config hash; a set made for another cell is refused. `--cell-config` selects
  the cell (it reaches every worker, pool or Ray); sets for a cell of your own are made with
  `dual-arm-eval make-sets --cell-config my_cell.yaml --sets-dir DIR` and run with the same two
  options. The cost predictor must have been trained for the cell (`learning/cell_binding.py`).
- Each method plans on a cost model (`--cost-model`: the learned predictor's tables through
  `table_costs.TableCostModel`, what the scheduler node plans on; the Euclidean ablation; or the
  oracle itself) and runs through the loop the scheduler node runs (`online.run_online`): every
  joint action is executed by the motion-planning oracle (`planning.OracleExecutor`) and never
  reverted; a failed one is masked and the method re-decides from the real state. Success = the
  whole rearrangement completed. Cost = the oracle's cumulative duration (eq. 1). Planning time =
  the method's own compute in the loop (first plan and the remainder plans before each step); the
  time spent in the oracle is reported separately.
- The report: success rate, mean oracle cost, mean ratio to the best method on the same instance,
  mean planning time, per method and n; the cost lost by planning on the model instead of on oracle
  costs (same method, n = 10 set); a PNG of cost and planning time against n. Generated, never
  hand-written: `dual-arm-eval run --out DIR` writes `DIR/report.md`, `DIR/table1.png` and the raw
  per-instance records `DIR/results.jsonl` (resumable: finished instances are not re-run).
  `dual-arm-eval compare --base EARLIER --out DIR` adds how the numbers moved from an earlier run
  of the same sets (per instance, same seeds).

Parallel over instances: a process pool (`--workers`, default 2) or a Ray cluster (`--ray-address`),
the same worker function either way.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Sequence

from dual_arm_scheduler.learning.cell_binding import CellMismatchError

SET_SIZES = (6, 10, 20, 30, 40)
SET_COUNT = 100
SEED_BASE = 90_000_000  # disjoint from training (allocator) and label-generation seeds
SET_SCHEMA_VERSION = 1
SET_NAME = "table1"
DEFAULT_METHODS = ("exact", "matching", "mtsp", "greedy", "greedy+ls", "matching+ls", "rl", "rl+ls", "portfolio+ls")
COST_MODELS = ("predicted", "euclidean", "oracle")


class BenchmarkError(ValueError):
    """A bad benchmark set or argument; the message names what is wrong."""


def benchmark_seed(n: int, index: int) -> int:
    """The recorded seed of scenario `index` of the n-task set."""
    return SEED_BASE + 1000 * int(n) + int(index)


def default_sets_dir() -> Path:
    """The package's `benchmarks/` directory (source tree or install)."""
    from dual_arm_scheduler.paths import package_data_dir

    return package_data_dir("benchmarks")


def set_path(sets_dir: Path, n: int) -> Path:
    return Path(sets_dir) / f"{SET_NAME}_n{n:02d}.json"


# ---------------------------------------------------------------------------------------------
# Benchmark sets
# ---------------------------------------------------------------------------------------------
def make_set(n: int, count: int = SET_COUNT, cell=None, progress: bool = True) -> dict:
    """Sample the n-task set from its recorded seeds (as a JSON-ready dict)."""
    from dual_arm_sim.cell import Cell
    from dual_arm_sim.scenario import sample_scenario, scenario_to_dict

    from dual_arm_sim.scenario import ScenarioError

    cell = cell or Cell()

    def sample(k: int) -> dict:
        try:
            return scenario_to_dict(sample_scenario(cell, n, benchmark_seed(n, k)))
        except ScenarioError as exc:
            raise BenchmarkError(f"no n = {n} set for this cell: {exc}") from None

    scenarios = [sample(0)]  # an impossible n fails here, before a progress bar is drawn
    iterator: Iterable[int] = range(1, count)
    if progress:
        from tqdm import tqdm

        iterator = tqdm(iterator, desc=f"set n={n}", unit="scenario", initial=1, total=count)
    scenarios += [sample(k) for k in iterator]
    return {
        "schema_version": SET_SCHEMA_VERSION, "name": SET_NAME, "n": n,
        "cell_hash": cell.config.config_hash(),
        "seeds": [benchmark_seed(n, k) for k in range(count)],
        "scenarios": scenarios,
    }


def save_set(data: dict, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, separators=(",", ":")))
    os.replace(tmp, path)


def load_set(path: Path, cell_hash: str | None = None, cell_config: str = "") -> list[dict]:
    """The scenario dicts of a saved set; BenchmarkError when it is malformed or made for another
    cell (`cell_hash` given: the hash of the YAML `cell_config`, '' = the package's)."""
    path = Path(path)
    if not path.is_file():
        raise BenchmarkError(f"benchmark set {path} does not exist (run `dual-arm-eval make-sets`)")
    data = json.loads(path.read_text())
    if data.get("schema_version") != SET_SCHEMA_VERSION or "scenarios" not in data:
        raise BenchmarkError(f"benchmark set {path}: unknown schema {data.get('schema_version')!r}")
    if cell_hash is not None and data.get("cell_hash") != cell_hash:
        cell_option = f"--cell-config {cell_config} " if cell_config else ""
        raise BenchmarkError(
            f"benchmark set {path} was made for cell {data.get('cell_hash')}, this cell is {cell_hash}: "
            f"make sets for this cell in a directory of their own (`dual-arm-eval make-sets {cell_option}"
            f"--sets-dir DIR`, then `run {cell_option}--sets-dir DIR`), or run with the --cell-config "
            "the sets were made for")
    if len(data["seeds"]) != len(data["scenarios"]):
        raise BenchmarkError(f"benchmark set {path}: {len(data['seeds'])} seeds for {len(data['scenarios'])} scenarios")
    return data["scenarios"]


def load_cell(cell_config: str = ""):
    """The cell of the YAML `cell_config` ('' = the package's); BenchmarkError with the reason when
    it does not load (a missing file, a bad field, a URDF PyBullet cannot read)."""
    import pybullet

    from dual_arm_sim.cell import Cell, load_cell_config

    try:
        return Cell(load_cell_config(cell_config or None))
    except (OSError, ValueError, KeyError, TypeError, pybullet.error) as exc:
        raise BenchmarkError(f"cell {cell_config or '(default)'} does not load: {type(exc).__name__}: {exc}") from None


def cmd_make_sets(args: argparse.Namespace) -> int:
    if args.count < 1:
        raise BenchmarkError(f"--count must be at least 1, got {args.count}")
    cell = load_cell(args.cell_config)
    for n in args.n:
        path = set_path(Path(args.sets_dir), n)
        if path.exists() and not args.force:
            try:
                kept = load_set(path, cell.config.config_hash(), args.cell_config)
                if len(kept) == args.count:
                    print(f"{path}: up to date, kept (use --force to rebuild)")
                    continue
                print(f"{path}: {len(kept)} scenarios, {args.count} wanted; rebuilding")
            except BenchmarkError as exc:
                print(f"{path}: {exc}; rebuilding")
        save_set(make_set(n, args.count, cell), path)
        print(f"{path}: {args.count} scenarios written")
    return 0


# ---------------------------------------------------------------------------------------------
# Running one instance (the worker function: module-level so it pickles for pools and Ray)
# ---------------------------------------------------------------------------------------------
# Settings added to EvalConfig since runs were first recorded, with the value those runs had (a
# record's config without the key was made so).
LEGACY_SETTINGS = {"endpoint_checks": False}
#: The settings of a run that make the cost model its methods planned on: two runs merged into one
#: table must agree on them, and the merged run keeps them (`bound` prices its plans with them).
MODEL_SETTINGS = ("predictor_path", "endpoint_checks", "cell_config")


@dataclass(frozen=True)
class EvalConfig:
    """What one evaluation run does on every instance."""

    methods: tuple[str, ...] = DEFAULT_METHODS
    cost_model: str = "predicted"
    predictor_path: str = ""          # '' = the shipped model
    endpoint_checks: bool = True      # the predictor's exact start/goal collision checks (endpoints.py)
    cell_config: str = ""             # cell YAML ('' = dual_arm_sim's config/cell.yaml), absolute
    allow_cell_mismatch: bool = False  # plan on a predictor trained for another cell (experts)
    allocator_path: str = ""          # '' = the shipped RL allocator
    loss_n: int = 10                  # set on which planning on oracle costs is compared
    loss_method: str = "greedy"
    loss_instances: int = 100         # only the first K instances of that set (it is expensive)
    exact_max_n: int = 16             # exact search only up to this n (exponential; < 1 min at 16)
    time_limit_s: float = 120.0       # per planning run
    max_step_backs: int = 200
    oracle_planning_time_s: float = 1.0
    planning_budget: str = "time"     # 'work': the searches' fixed amounts (methods/budget.py)


@dataclass
class InstanceJob:
    n: int
    index: int
    scenario: dict
    config: EvalConfig


_WORKER_CACHE: dict[str, Any] = {}


def _cell(cell_config: str = ""):
    """The worker's cell (one PyBullet client per process and cell YAML)."""
    key = f"cell:{cell_config}"
    if key not in _WORKER_CACHE:
        _WORKER_CACHE[key] = load_cell(cell_config)
    return _WORKER_CACHE[key]


def _predictor(path: str):
    key = f"predictor:{path}"
    if key not in _WORKER_CACHE:
        from dual_arm_scheduler.paths import shipped_model
        from dual_arm_scheduler.learning.predictor.inference import CostPredictor

        _WORKER_CACHE[key] = CostPredictor.load(path or shipped_model("cost_predictor.pt"), threads=1)
    return _WORKER_CACHE[key]


def make_cost_model(kind: str, oracle, cell, predictor_path: str = "", instance=None,
                    endpoint_checks: bool = True):
    """The cost model a method plans on: 'predicted' (the learned predictor's tables through
    `table_costs.TableCostModel`, what the scheduler node plans on; needs `instance`; with the
    predictor's exact endpoint checks unless `endpoint_checks` is False), 'euclidean' (joint space,
    URDF limits) or 'oracle' (motion-planning every cell, cached)."""
    from dual_arm_scheduler.core.costs import EuclideanCostModel, OracleCostModel

    if kind == "predicted":
        from dual_arm_scheduler.learning.predictor.endpoints import EndpointChecks
        from dual_arm_scheduler.learning.predictor.inference import PredictedCostModel, table_cost_model

        if instance is None:
            raise ValueError("the predicted cost model is the scheduler's tables of one instance: pass it")
        checks = EndpointChecks(enabled=endpoint_checks)
        model = PredictedCostModel.from_oracle(_predictor(predictor_path), oracle, checks=checks)
        return table_cost_model(model, instance)
    if kind == "euclidean":
        return EuclideanCostModel.from_oracle(oracle, cell)
    if kind == "oracle":
        return OracleCostModel(oracle)
    raise BenchmarkError(f"unknown cost model {kind!r}: expected one of {COST_MODELS}")


def _make_allocator(method: str, config: EvalConfig):
    from dual_arm_scheduler.methods import budget_of, make_allocator

    return make_allocator(method, config.allocator_path, budget_of(config.planning_budget))


def _run_method(method: str, instance, model, oracle, config: EvalConfig) -> dict:
    from dual_arm_scheduler.core.planning import OracleExecutor

    rec: dict[str, Any] = {"method": method}
    base = method.partition("+")[0]
    if base == "exact" and instance.n > config.exact_max_n:
        rec.update(status="skipped", reason=f"n > {config.exact_max_n}")
        return rec
    try:
        alloc = _make_allocator(method, config)
    except Exception as exc:  # e.g. no trained RL allocator shipped yet: say so in the report
        rec.update(status="unavailable", reason=f"{type(exc).__name__}: {exc}")
        return rec
    from dual_arm_scheduler.core.costs import OracleCostModel
    from dual_arm_scheduler.core.online import OnlineConfig, run_online

    # planning on oracle costs: execute exactly the motions those costs came from
    executor = OracleExecutor(instance, oracle, model if isinstance(model, OracleCostModel) else None)
    t0 = time.perf_counter()
    try:
        result = run_online(instance, model, alloc, executor,
                            OnlineConfig.from_limits(config.max_step_backs, config.time_limit_s))
    except Exception as exc:  # a method's bug must not take the other methods' results with it
        rec.update(status="error", reason=f"{type(exc).__name__}: {exc}")
        return rec
    rec.update(
        status="ok", success=bool(result.success), reason=result.reason,
        cost_s=float(result.total_cost_s) if result.success else None,
        predicted_cost_s=float(result.predicted_cost_s), planning_time_s=float(result.planning_time_s),
        total_time_s=float(time.perf_counter() - t0), step_backs=int(result.step_backs),
        planner_calls=int(executor.calls),
        steps=[[s.left_task, s.right_task] for s in result.steps],
    )
    return rec


def evaluate_instance(job: InstanceJob) -> dict:
    """Every method on one scenario, executed by the oracle. Returns a JSON-ready record."""
    from dual_arm_sim.motion import MotionOracle, OracleConfig
    from dual_arm_sim.scenario import scenario_from_dict

    from dual_arm_scheduler.core.problem import RearrangementInstance

    t0 = time.perf_counter()
    cell = _cell(job.config.cell_config)
    scenario = scenario_from_dict(job.scenario)
    oracle = MotionOracle(cell, scenario, OracleConfig(build_trajectories=False,
                                                       planning_time_s=job.config.oracle_planning_time_s))
    instance = RearrangementInstance.from_scenario(scenario, cell, oracle)
    # A fresh cost model per method: a model caches the matrices it has predicted, and a method
    # must not be timed on matrices an earlier method paid for (IK stays cached in the oracle).
    results = [
        _run_method(m, instance, make_cost_model(job.config.cost_model, oracle, cell, job.config.predictor_path,
                                                 instance, job.config.endpoint_checks), oracle, job.config)
        for m in job.config.methods
    ]
    record: dict[str, Any] = {"n": job.n, "index": job.index, "seed": scenario.seed,
                              "cell_hash": cell.config.config_hash(), "results": results}
    if job.n == job.config.loss_n and job.index < job.config.loss_instances and job.config.cost_model != "oracle":
        oracle_model = make_cost_model("oracle", oracle, cell)
        loss = _run_method(job.config.loss_method, instance, oracle_model, oracle, job.config)
        loss["method"] = f"{job.config.loss_method}@oracle-costs"
        record["oracle_costs"] = loss
    record["wall_s"] = time.perf_counter() - t0
    return record


# ---------------------------------------------------------------------------------------------
# Running many (process pool or Ray), resumable
# ---------------------------------------------------------------------------------------------
def _done_keys(path: Path) -> set[tuple[int, int]]:
    if not path.exists():
        return set()
    keys = set()
    for line in path.read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            keys.add((r["n"], r["index"]))
    return keys


def run_jobs(jobs: list[InstanceJob], out_jsonl: Path, workers: int = 2, ray_address: str = "",
             progress: bool = True) -> None:
    """Evaluate `jobs`, appending one JSON line per finished instance to `out_jsonl`."""
    from tqdm import tqdm

    done = _done_keys(out_jsonl)
    todo = [j for j in jobs if (j.n, j.index) not in done]
    bar = tqdm(total=len(todo), desc="instances", unit="inst", disable=not progress)
    out_jsonl.parent.mkdir(parents=True, exist_ok=True)
    with open(out_jsonl, "a") as fh:
        def write(rec: dict) -> None:
            fh.write(json.dumps(rec) + "\n")
            fh.flush()
            bar.update(1)

        if ray_address:
            import ray

            ray.init(address=ray_address, ignore_reinit_error=True)
            remote = ray.remote(evaluate_instance)
            pending = [remote.remote(j) for j in todo]
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                write(ray.get(ready[0]))
        elif workers <= 1:
            for j in todo:
                write(evaluate_instance(j))
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
                futures = [pool.submit(evaluate_instance, j) for j in todo]
                for f in as_completed(futures):
                    write(f.result())
    bar.close()


def load_records(path: Path) -> list[dict]:
    return [json.loads(l) for l in Path(path).read_text().splitlines() if l.strip()]


# ---------------------------------------------------------------------------------------------
# Lower bound per instance (the yardstick where exact search does not reach)
# ---------------------------------------------------------------------------------------------
BOUND_SIZES = (20, 30, 40)
BOUNDS_FILE = "bounds.jsonl"


@dataclass
class BoundJob:
    """One recorded instance to bound: its scenario, its record (the methods' executed steps) and
    the cost model the methods planned on."""

    scenario: dict
    record: dict
    cost_model: str
    predictor_path: str
    iterations: int
    time_budget_s: float
    known_bound: dict | None = None   # an earlier run's bound of the same instance and cost model
    endpoint_checks: bool = False     # as the run's records were made (runs before the checks: False)


def bound_instance(job: BoundJob) -> dict:
    """The certified lower bound (`methods.lower_bound`) of one instance on the cost model its
    methods planned on, and each method's executed joint actions priced on that same model (the
    numerator of a ratio that is >= 1 by construction). Returns a JSON-ready record.

    With `job.known_bound` (an earlier run's record of the same instance on the same cost model)
    the bound is taken from it: a bound holds for every schedule of that instance and model, so
    only this run's executed plans are priced (the model's cells those plans visit, not the whole
    (n+1)^4 table the bound needs)."""
    from dual_arm_sim.motion import MotionOracle, OracleConfig
    from dual_arm_sim.scenario import scenario_from_dict

    from dual_arm_scheduler.core.problem import RearrangementInstance
    from dual_arm_scheduler.core.state import initial_state, task_to_cell
    from dual_arm_scheduler.methods.common import LocationCosts, sequence_cost
    from dual_arm_scheduler.methods.exact import joint_cost_tables
    from dual_arm_scheduler.methods.lower_bound import LowerBoundConfig, bound_from_tables

    t0 = time.perf_counter()
    cell = _cell()
    scenario = scenario_from_dict(job.scenario)
    oracle = MotionOracle(cell, scenario, OracleConfig(build_trajectories=False))
    instance = RearrangementInstance.from_scenario(scenario, cell, oracle)
    model = make_cost_model(job.cost_model, oracle, cell, job.predictor_path, instance, job.endpoint_checks)
    costs = LocationCosts(instance, model)
    n = instance.n
    model_cost: dict[str, float | None] = {}
    for r in job.record["results"]:
        if r.get("status") == "ok" and r.get("success"):
            cells = [(task_to_cell(a, n), task_to_cell(b, n)) for a, b in r["steps"]]
            c = sequence_cost(costs, cells, initial_state(instance))
            model_cost[r["method"]] = float(c) if math.isfinite(c) else None
    if job.known_bound is not None:
        reused = {k: job.known_bound[k] for k in ("bound_s", "root_bound_s", "iterations", "bound_time_s",
                                                  "tables_time_s")}
        return {"n": job.record["n"], "index": job.record["index"], "seed": job.record["seed"],
                "cost_model": job.cost_model, **reused, "bound_reused": True, "model_cost_s": model_cost,
                "wall_s": time.perf_counter() - t0}
    t_tables = time.perf_counter()
    cost, home_s = joint_cost_tables(instance, model)
    tables_time_s = time.perf_counter() - t_tables
    known = [c for c in model_cost.values() if c is not None]
    res = bound_from_tables(cost, home_s, LowerBoundConfig(iterations=job.iterations, time_budget_s=job.time_budget_s),
                            min(known) if known else float("inf"))
    return {"n": job.record["n"], "index": job.record["index"], "seed": job.record["seed"],
            "cost_model": job.cost_model, "bound_s": res.bound_s, "root_bound_s": res.root_bound_s,
            "iterations": res.iterations, "bound_time_s": res.time_s, "tables_time_s": tables_time_s,
            "model_cost_s": model_cost, "wall_s": time.perf_counter() - t0}


def cmd_bound(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """Add the lower bound of every recorded instance of sizes --n to the run in --out
    (`bounds.jsonl`, resumable), then regenerate its report with the gap-to-bound table."""
    out = Path(args.out)
    if not (out / "results.jsonl").is_file() or not (out / "meta.json").is_file():
        raise BenchmarkError(f"{out} holds no run (results.jsonl and meta.json are written by `dual-arm-eval run`)")
    if args.iterations < 0 or args.time_budget_s <= 0:
        raise BenchmarkError(f"--iterations must be >= 0 and --time-budget-s > 0, got {args.iterations}, {args.time_budget_s}")
    meta = json.loads((out / "meta.json").read_text())
    cost_model = meta.get("cost_model", "predicted")
    if cost_model not in COST_MODELS:
        raise BenchmarkError(f"{out}/meta.json names cost model {cost_model!r}: expected one of {COST_MODELS}")
    config = json.loads((out / "config.json").read_text()).get("config", {}) if (out / "config.json").is_file() else {}
    predictor_path = config.get("predictor_path", "")
    if cost_model == "predicted":
        _check_same_predictor(meta, predictor_path)
    records = [r for r in load_records(out / "results.jsonl") if r["n"] in set(args.n)]
    if args.instances is not None:
        records = [r for r in records if r["index"] < args.instances]
    reusable = _reusable_bounds(Path(args.reuse_bounds), meta) if args.reuse_bounds else {}
    sets: dict[int, list[dict]] = {}
    jobs = []
    for rec in records:
        if rec["n"] not in sets:
            sets[rec["n"]] = load_set(set_path(Path(args.sets_dir), rec["n"]))
        scenario = sets[rec["n"]][rec["index"]]
        if scenario.get("seed") != rec["seed"]:
            raise BenchmarkError(f"n = {rec['n']} instance {rec['index']}: the set's seed {scenario.get('seed')} is not "
                                 f"the record's {rec['seed']} (other sets)")
        known = reusable.get((rec["n"], rec["index"], rec["seed"]))
        jobs.append(BoundJob(scenario, rec, cost_model, predictor_path, args.iterations, args.time_budget_s, known,
                             bool(config.get("endpoint_checks", LEGACY_SETTINGS["endpoint_checks"]))))
    jobs.sort(key=lambda j: (j.record["index"], j.record["n"]))
    bounds_path = out / BOUNDS_FILE
    done = _done_keys(bounds_path)
    todo = [j for j in jobs if (j.record["n"], j.record["index"]) not in done]
    _map_to_jsonl(bound_instance, todo, bounds_path, args.workers, progress=not args.quiet)
    meta["bound_command"] = "dual-arm-eval " + " ".join(argv)
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    return cmd_report(args)


def _reusable_bounds(earlier: Path, meta: dict) -> dict[tuple[int, int, int], dict]:
    """An earlier run's bounds by (n, index, seed), when that run planned on the same cost model
    and predictor as this one (BenchmarkError otherwise: its bounds would be of another model)."""
    path, earlier_meta = earlier / BOUNDS_FILE, earlier / "meta.json"
    if not path.is_file() or not earlier_meta.is_file():
        raise BenchmarkError(f"--reuse-bounds {earlier}: no {BOUNDS_FILE} and meta.json there (written by `dual-arm-eval bound`)")
    other = json.loads(earlier_meta.read_text())

    def model_of(m: dict) -> tuple[str, str]:
        return m.get("cost_model", "predicted"), _predictor_named(m)
    if model_of(other) != model_of(meta):
        raise BenchmarkError(f"--reuse-bounds {earlier}: its run planned on {model_of(other)}, this one on "
                             f"{model_of(meta)}; a bound holds only for the model it was computed on")
    return {(b["n"], b["index"], b["seed"]): b for b in load_records(path)}


def _predictor_named(meta: dict) -> str:
    """The cost predictor part of a run's `models_line` ('' for a run without one)."""
    return meta.get("models", "").split("RL allocator")[0].strip(" ,")


def _sha12(file: Path) -> str:
    """A checkpoint's sha256 prefix, as the reports name it."""
    import hashlib

    return hashlib.sha256(file.read_bytes()).hexdigest()[:12] if file.is_file() else "missing"


def _check_same_predictor(meta: dict, predictor_path: str) -> None:
    """The bound must be computed on the predictor the methods planned on: its sha256 prefix must
    be the one the run's header names."""
    from dual_arm_scheduler.paths import shipped_model

    digest = _sha12(Path(predictor_path) if predictor_path else shipped_model("cost_predictor.pt"))
    named = _predictor_named(meta)
    if named and f"sha256 {digest}" not in named:
        raise BenchmarkError(f"the cost predictor here (sha256 {digest}) is not the one the run planned on ({named})")


def _map_to_jsonl(fn, jobs: list, path: Path, workers: int, progress: bool = True) -> None:
    """Run `fn` on every job (a process pool when workers > 1), appending each JSON-ready result to
    `path` as it finishes, so an interrupted run keeps what it did."""
    from tqdm import tqdm

    bar = tqdm(total=len(jobs), desc="instances", unit="inst", disable=not progress)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        def write(rec: dict) -> None:
            fh.write(json.dumps(rec) + "\n")
            fh.flush()
            bar.update(1)

        if workers <= 1:
            for j in jobs:
                write(fn(j))
        else:
            import multiprocessing as mp

            with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as pool:
                for f in as_completed([pool.submit(fn, j) for j in jobs]):
                    write(f.result())
    bar.close()


# ---------------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------------
@dataclass
class TableCell:
    """One (method, n) entry of Table I, accumulated over instances."""

    attempted: int = 0
    successes: int = 0
    costs: list[float] = field(default_factory=list)
    ratios: list[float] = field(default_factory=list)
    times: list[float] = field(default_factory=list)
    oracle_times: list[float] = field(default_factory=list)
    step_backs: list[int] = field(default_factory=list)
    note: str = ""


def _mean(xs: Sequence[float]) -> float:
    return float(sum(xs) / len(xs)) if xs else float("nan")


def summarize(records: list[dict]) -> tuple[dict[tuple[str, int], TableCell], list[str], list[int]]:
    """Table I cells keyed by (method, n); ratios against the best successful method per instance."""
    cells: dict[tuple[str, int], TableCell] = {}
    methods: list[str] = []
    sizes = sorted({r["n"] for r in records})
    for rec in records:
        ok_costs = [r["cost_s"] for r in rec["results"] if r.get("status") == "ok" and r.get("success")]
        best = min(ok_costs) if ok_costs else None
        for r in rec["results"]:
            m = r["method"]
            if m not in methods:
                methods.append(m)
            c = cells.setdefault((m, rec["n"]), TableCell())
            if r.get("status") != "ok":
                c.note = f"{r.get('status')}: {r.get('reason', '')}"
                continue
            c.attempted += 1
            c.times.append(r["planning_time_s"])
            c.oracle_times.append(r["total_time_s"] - r["planning_time_s"])
            c.step_backs.append(r["step_backs"])
            if r["success"]:
                c.successes += 1
                c.costs.append(r["cost_s"])
                c.ratios.append(r["cost_s"] / best)
    return cells, methods, sizes


def _fmt(x: float, digits: int = 2) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


#: The yardsticks of the paired-ratio section: the paper's headline (perfect matching), the best
#: classical plan, and the optimum where the DP reaches.
PAIRED_BASES = ("matching", "matching+ls", "exact")


def paired_ratios(records: list[dict], method: str, base: str, n: int) -> list[float]:
    """cost(method) / cost(base) on each instance of size n where both completed."""
    out = []
    for rec in records:
        if rec["n"] != n:
            continue
        done = {r["method"]: r["cost_s"] for r in rec["results"] if r.get("status") == "ok" and r.get("success")}
        if method in done and base in done:
            out.append(done[method] / done[base])
    return out


def paired_section(records: list[dict], methods: list[str], sizes: list[int]) -> str:
    """Each method's mean per-instance cost ratio to each yardstick of ``PAIRED_BASES`` the run
    holds, over the instances both completed (the count when some were not)."""
    present = {r["method"] for rec in records for r in rec["results"]}
    lines = ["## Against perfect matching, the best classical plan and the optimum", "",
             "Mean over the instances of cost(method) / cost(yardstick), both oracle-measured, on the instances "
             "both completed (their number in brackets where it is not the whole set).", ""]
    counts = {n: sum(1 for r in records if r["n"] == n) for n in sizes}
    for base in (b for b in PAIRED_BASES if b in present):
        cols = [n for n in sizes if paired_ratios(records, base, base, n)]
        lines += [f"| method / `{base}` | " + " | ".join(f"n={n}" for n in cols) + " |",
                  "|---|" + "---|" * len(cols)]
        for m in (m for m in methods if m != base):
            row = []
            for n in cols:
                ratios = paired_ratios(records, m, base, n)
                note = f" ({len(ratios)})" if ratios and len(ratios) < counts[n] else ""
                row.append(_fmt(_mean(ratios), 3) + note if ratios else "–")
            lines.append(f"| `{m}` | " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines)


def loss_section(records: list[dict], cost_model: str) -> str:
    """Predicted-vs-oracle-costs loss: the same method planned on both, on the same instances."""
    pairs = []
    for rec in records:
        o = rec.get("oracle_costs")
        if not o or o.get("status") != "ok":
            continue
        base_name = o["method"].split("@")[0]
        b = next((r for r in rec["results"] if r["method"] == base_name and r.get("status") == "ok"), None)
        if b is None:
            continue
        pairs.append((b, o))
    if not pairs:
        return "_No instance of the loss set was evaluated on oracle costs in this run._\n"
    method = pairs[0][1]["method"].split("@")[0]
    both = [(b["cost_s"], o["cost_s"]) for b, o in pairs if b["success"] and o["success"]]
    lines = [
        f"Method `{method}` on the n = {next(r['n'] for r in records if r.get('oracle_costs'))} set, "
        f"{len(pairs)} instances, planned once on `{cost_model}` costs and once on oracle costs "
        "(every cell motion-planned); both executed by the oracle.", "",
        "| planned on | success | mean oracle cost (s) | mean planning time (s) |",
        "|---|---|---|---|",
    ]
    for label, idx in ((cost_model, 0), ("oracle", 1)):
        rs = [p[idx] for p in pairs]
        succ = sum(r["success"] for r in rs)
        lines.append(f"| {label} | {succ}/{len(rs)} | {_fmt(_mean([r['cost_s'] for r in rs if r['success']]))} "
                     f"| {_fmt(_mean([r['planning_time_s'] for r in rs]), 3)} |")
    if both:
        m_pred, m_orc = _mean([b for b, _ in both]), _mean([o for _, o in both])
        lines += ["", f"On the {len(both)} instances both succeeded: {_fmt(m_pred)} s vs {_fmt(m_orc)} s, "
                  f"i.e. planning on `{cost_model}` costs loses {_fmt(100 * (m_pred / m_orc - 1), 1)} % "
                  "of cumulative cost against planning on oracle costs."]
    return "\n".join(lines) + "\n"


def bound_section(records: list[dict], bounds: list[dict], cost_model: str) -> str:
    """Table I's lower-bound column: per method and n, the mean ratio of its executed plan's cost to
    the instance's certified lower bound, both on the cost model the methods planned on (>= 1 by
    construction; the gap to the optimum is at most ratio - 1), and the oracle-measured cost over
    the same bound (the two models mixed: read it with the predicted-vs-oracle section)."""
    by_key = {(b["n"], b["index"]): b for b in bounds if math.isfinite(b.get("bound_s", math.inf))}
    sizes = sorted({k[0] for k in by_key})
    if not sizes:
        return ""
    methods: list[str] = []
    model_ratios: dict[tuple[str, int], list[float]] = {}
    oracle_ratios: dict[tuple[str, int], list[float]] = {}
    for rec in records:
        b = by_key.get((rec["n"], rec["index"]))
        if b is None:
            continue
        for r in rec["results"]:
            if r["method"] not in methods:
                methods.append(r["method"])
            priced = b["model_cost_s"].get(r["method"])
            if r.get("status") == "ok" and r.get("success") and priced is not None:
                model_ratios.setdefault((r["method"], rec["n"]), []).append(priced / b["bound_s"])
                oracle_ratios.setdefault((r["method"], rec["n"]), []).append(r["cost_s"] / b["bound_s"])
    counts = {n: sum(1 for k in by_key if k[0] == n) for n in sizes}
    lines = [
        "## Gap to the certified lower bound", "",
        f"A lower bound on the optimal cumulative cost of each instance on the `{cost_model}` cost model the "
        "methods plan on (`methods/lower_bound.py`: a state-space relaxation over (tasks taken, left location, "
        "right location) with Lagrange multipliers on taking each task once; proof in its docstring; within "
        "about 1 % of the exact DP's optimum on small instances, see the benchmarks README). "
        "model / LB: the method's executed joint actions priced on that model, over the bound (>= 1 by "
        "construction: the method is at most this far from the optimum on its own model). "
        "oracle / LB: the oracle-measured cost over the same bound (mixes the two models). "
        "Instances bounded: " + ", ".join(f"n = {n}: {counts[n]}" for n in sizes) + ".", "",
        "| method | " + " | ".join(f"n={n} model / LB | oracle / LB" for n in sizes) + " |",
        "|---|" + "---|---|" * len(sizes),
    ]
    for m in methods:
        row = [f"`{m}`"]
        for n in sizes:
            row += [_fmt(_mean(model_ratios.get((m, n), [])), 3), _fmt(_mean(oracle_ratios.get((m, n), [])), 3)]
        lines.append("| " + " | ".join(row) + " |")
    row = ["mean bound (s), time (s)"]
    for n in sizes:
        bs = [b for k, b in by_key.items() if k[0] == n]
        row += [_fmt(_mean([b["bound_s"] for b in bs])), _fmt(_mean([b["bound_time_s"] + b["tables_time_s"] for b in bs]), 1)]
    lines.append("| " + " | ".join(row) + " |")
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# How the numbers moved: a run against an earlier run of the same sets
# ---------------------------------------------------------------------------------------------
COMPARED_FILE = "compared.json"


def instance_outcomes(records: list[dict]) -> dict[str, dict]:
    """Per instance ("n/index"): its seed and each method's success, cost and planning time; what a
    later run is compared against (`compared.json` keeps it, so the report regenerates without
    the earlier run's directory)."""
    return {f"{rec['n']}/{rec['index']}": {
        "seed": rec["seed"],
        "results": {r["method"]: {"success": bool(r.get("status") == "ok" and r.get("success")),
                                  "cost_s": r.get("cost_s"), "planning_time_s": r.get("planning_time_s")}
                    for r in rec["results"] if r.get("status") == "ok"}} for rec in records}


def moved_section(records: list[dict], compared: dict) -> str:
    """Per method and n, on the instances both runs hold: success, mean cost and mean planning
    time before -> after, and the mean per-instance cost ratio after / before over the instances
    both runs completed (the fair comparison: a mean cost over a changed set of successes is not)."""
    before_all = compared["instances"]
    rows: dict[tuple[str, int], dict[str, list]] = {}
    methods: list[str] = []
    for key, now in instance_outcomes(records).items():
        before = before_all.get(key)
        if before is None or before["seed"] != now["seed"]:
            continue
        n = int(key.partition("/")[0])
        for m, a in now["results"].items():
            b = before["results"].get(m)
            if b is None:       # a method the earlier run did not run: nothing to compare
                continue
            if m not in methods:
                methods.append(m)
            row = rows.setdefault((m, n), {k: [] for k in ("ok0", "ok1", "c0", "c1", "t0", "t1", "ratio")})
            row["ok0"].append(b["success"])
            row["ok1"].append(a["success"])
            row["t0"].append(b["planning_time_s"])
            row["t1"].append(a["planning_time_s"])
            if b["success"]:
                row["c0"].append(b["cost_s"])
            if a["success"]:
                row["c1"].append(a["cost_s"])
            if a["success"] and b["success"]:
                row["ratio"].append(a["cost_s"] / b["cost_s"])
    sizes = sorted({n for _, n in rows})
    lines = [
        "## How the numbers moved", "",
        f"Against the earlier run `{compared['base']}` (`{compared['base_command']}`), on the instances both runs "
        "hold (same seeds). Before -> after: success rate, mean oracle cost over each run's successes, mean "
        "planning time; after / before: the mean per-instance cost ratio over the instances both runs completed.",
        "", "| method | n | instances | success | cost (s) | after / before | plan time (s) |",
        "|---|---|---|---|---|---|---|"]
    for m in methods:
        for n in sizes:
            r = rows.get((m, n))
            if r is None:
                continue
            lines.append(
                f"| `{m}` | {n} | {len(r['ok0'])} | {100 * _mean(r['ok0']):.0f} -> {100 * _mean(r['ok1']):.0f} % | "
                f"{_fmt(_mean(r['c0']))} -> {_fmt(_mean(r['c1']))} | {_fmt(_mean(r['ratio']), 3)} | "
                f"{_fmt(_mean(r['t0']), 3)} -> {_fmt(_mean(r['t1']), 3)} |")
    return "\n".join(lines) + "\n"


def cmd_compare(args: argparse.Namespace) -> int:
    """Record an earlier run of the same sets beside ``--out`` and regenerate its report with the
    section saying how the numbers moved (``moved_section``)."""
    base, out = Path(args.base), Path(args.out)
    metas = []
    for d in (base, out):
        if not (d / "results.jsonl").is_file() or not (d / "meta.json").is_file():
            raise BenchmarkError(f"{d} holds no run (results.jsonl and meta.json are written by `dual-arm-eval run`)")
        metas.append(json.loads((d / "meta.json").read_text()))
    if metas[0].get("cell_hash") != metas[1].get("cell_hash"):
        raise BenchmarkError(f"the runs are of other cells: {metas[0].get('cell_hash')} vs {metas[1].get('cell_hash')}")
    compared = {"base": args.base, "base_command": metas[0]["command"],
                "instances": instance_outcomes(load_records(base / "results.jsonl"))}
    (out / COMPARED_FILE).write_text(json.dumps(compared))
    return cmd_report(args)


def write_plot(cells: dict, methods: list[str], sizes: list[int], path: Path) -> None:
    """2 x 2 panels against n: mean oracle cost, mean cost ratio to the best, success rate,
    planning time (log scale)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("mean oracle cost (s, successful runs)", "Cumulative cost", lambda c: _mean(c.costs), "linear"),
        ("mean cost / best on the instance", "Cost ratio to the best method", lambda c: _mean(c.ratios), "linear"),
        ("success rate (%)", "Single-shot success", lambda c: 100.0 * c.successes / c.attempted, "linear"),
        ("mean planning time (s)", "Planning time", lambda c: _mean(c.times), "log"),
    ]
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for ax, (ylabel, title, value, scale) in zip(axes.ravel(), panels):
        for m in methods:
            pts = [(n, value(cells[(m, n)])) for n in sizes if (m, n) in cells and cells[(m, n)].attempted]
            pts = [(n, v) for n, v in pts if not math.isnan(v)]
            if pts:
                ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=m)
        ax.set(xlabel="number of tasks n", ylabel=ylabel, title=title, yscale=scale)
        ax.grid(True, alpha=0.3)
    axes[0, 1].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _feasibility_note(meta: dict) -> str:
    """How the predicted model decided feasibility, for the report's cost-model line (a run
    recorded before the endpoint checks has no key: the network alone)."""
    if meta.get("cost_model") != "predicted":
        return ""
    if meta.get("endpoint_checks", LEGACY_SETTINGS["endpoint_checks"]):
        return " (feasibility: exact start/goal collision checks, the network deciding the rest)"
    return " (feasibility: the network alone)"


def _sets_dir_name(sets_dir: str | None) -> str:
    """How a report names its sets' directory: `benchmarks/` for the package's, else the path given."""
    if not sets_dir:
        return "benchmarks/"
    try:
        if Path(sets_dir).resolve() == default_sets_dir().resolve():
            return "benchmarks/"
    except FileNotFoundError:
        pass
    return sets_dir


def write_report(records: list[dict], out_dir: Path, meta: dict) -> Path:
    """Generate `report.md` and `table1.png` in `out_dir` from the per-instance records."""
    out_dir = Path(out_dir)
    cells, methods, sizes = summarize(records)
    counts = {n: sum(1 for r in records if r["n"] == n) for n in sizes}
    set_counts = {n: int(meta.get("set_counts", {}).get(str(n), SET_COUNT)) for n in sizes}
    reduced = any(counts[n] < SET_COUNT for n in sizes)
    lines = ["# Table I on our cell: scheduling methods on the benchmark sets", ""]
    if reduced:
        small_sets = (f" (sets smaller than the protocol's {SET_COUNT} instances)"
                      if any(set_counts[n] < SET_COUNT for n in sizes) else "")
        lines += ["**Reduced run, not the full benchmark: "
                  + "; ".join(f"n = {n}: {counts[n]} of {set_counts[n]} instances" for n in sizes)
                  + f"{small_sets}.**", ""]
    lines += [
        f"Generated {meta['date']} by `{meta['command']}` on {meta['machine']}.",
        *([meta["replaced"]] if meta.get("replaced") else []),
        f"Cost model the methods plan on: `{meta['cost_model']}`{_feasibility_note(meta)}; each method runs through the scheduler node's "
        "online loop (`online.run_online`): every joint action is executed by the motion-planning oracle (OMPL + "
        "time parameterization) and never reverted; a failed one is masked and the method re-decides.",
        f"Cell config hash `{meta.get('cell_hash', '?')}` (cell config `{meta.get('cell_config', '(default)')}`); "
        f"sets from recorded seeds in `{_sets_dir_name(meta.get('sets_dir'))}`.",
        *meta.get("notes", []),
        *([f"Models: {meta['models']}."] if meta.get("models") else []), "",
        "Success: the whole rearrangement completed. Cost: mean oracle-measured cumulative "
        "duration (eq. 1, s) over successful runs. Ratio: mean of cost / best successful method's cost on the "
        "same instance. Planning time: the method's own compute including cost-model queries (s); the "
        "oracle's time is in the second table. Costs and ratios average over a method's successful runs "
        "only, so a method that fails on the hard instances looks cheaper than it is: read them with "
        "the success rate.", "",
    ]
    header = "| method | " + " | ".join(f"n={n} success | cost (s) | ratio | plan time (s)" for n in sizes) + " |"
    lines += [header, "|---|" + "---|---|---|---|" * len(sizes)]
    for m in methods:
        row = [f"`{m}`"]
        for n in sizes:
            c = cells.get((m, n))
            if c is None or c.attempted == 0:
                note = c.note.split(":")[0] if c else "–"
                row += [note, "–", "–", "–"]
                continue
            row += [f"{100 * c.successes / c.attempted:.0f} %", _fmt(_mean(c.costs)), _fmt(_mean(c.ratios), 3),
                    _fmt(_mean(c.times), 3)]
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", paired_section(records, methods, sizes).rstrip()]
    bounds_path = out_dir / BOUNDS_FILE
    if bounds_path.is_file():
        lines += ["", bound_section(records, load_records(bounds_path), meta["cost_model"]).rstrip(),
                  *([f"Bounds computed by `{meta['bound_command']}`."] if meta.get("bound_command") else [])]
    lines += ["", "Mean step-backs and oracle time per planning run:", "",
              "| method | " + " | ".join(f"n={n} step-backs | oracle time (s)" for n in sizes) + " |",
              "|---|" + "---|---|" * len(sizes)]
    for m in methods:
        row = [f"`{m}`"]
        for n in sizes:
            c = cells.get((m, n))
            row += ([_fmt(_mean(c.step_backs), 1), _fmt(_mean(c.oracle_times))] if c and c.attempted else ["–", "–"])
        lines.append("| " + " | ".join(row) + " |")
    notes = sorted({f"`{m}` at n={n}: {c.note}" for (m, n), c in cells.items() if c.note})
    if notes:
        lines += ["", "Not run:", ""] + [f"- {x}" for x in notes]
    compared_path = out_dir / COMPARED_FILE
    if compared_path.is_file():
        lines += ["", moved_section(records, json.loads(compared_path.read_text())).rstrip()]
    lines += ["", "## Planning on predicted vs oracle costs", "",
              loss_section([r for r in records if r.get("oracle_costs")], meta["cost_model"])]
    lines += ["![cost and planning time against n](table1.png)", "",
              f"Raw per-instance records: `results.jsonl` ({len(records)} instances).", ""]
    out_dir.mkdir(parents=True, exist_ok=True)
    write_plot(cells, methods, sizes, out_dir / "table1.png")
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    return path


# ---------------------------------------------------------------------------------------------
# Command line
# ---------------------------------------------------------------------------------------------
def models_line(config: EvalConfig) -> str:
    """Which checkpoints a run used (path and sha256 prefix) and the predictor's inference precision:
    a committed report stays readable after a model is replaced."""
    from dual_arm_scheduler.paths import shipped_model
    from dual_arm_scheduler.learning.predictor.inference import resolve_precision

    parts = []
    for role, path, default in (("cost predictor", config.predictor_path, "cost_predictor.pt"),
                                ("RL allocator", config.allocator_path, "allocator.pt")):
        file = Path(path) if path else shipped_model(default)
        parts.append(f"{role} `{file.name if not path else path}` (sha256 {_sha12(file)})")
    parts.append(f"predictor inference in {resolve_precision('auto')}")
    return ", ".join(parts)


def _check_resumable(out: Path, config: EvalConfig) -> None:
    """A run resumes the records in ``out`` only when they were made with the same settings: the
    records are keyed by instance alone, so another method list or cost model would silently
    keep the old records (and leave the new methods out of the report)."""
    old_path = out / "config.json"
    if not (out / "results.jsonl").is_file() or not old_path.is_file():
        return
    old = json.loads(old_path.read_text()).get("config", {})
    new = json.loads(json.dumps(asdict(config)))
    defaults = {**json.loads(json.dumps(asdict(EvalConfig()))), **LEGACY_SETTINGS}
    changed = sorted(k for k in new if old.get(k, defaults[k]) != new[k])
    if changed:
        raise BenchmarkError(f"{out} holds a run with other settings ({', '.join(changed)}): resume it with "
                             "the same arguments, or choose another --out")


def check_models_cell(config: EvalConfig, cell_hash: str, n_joints: int) -> list[str]:
    """The cell binding of the run's models (`learning.cell_binding`): CellMismatchError for a
    predictor trained for another cell (unless `allow_cell_mismatch`); the warning lines to print
    for an allocator trained on another cell's costs, or an overridden predictor mismatch."""
    from dual_arm_scheduler.learning.cell_binding import check_predictor_cell
    from dual_arm_scheduler.learning.predictor.model import load_checkpoint
    from dual_arm_scheduler.methods import ALLOCATOR_METHODS
    from dual_arm_scheduler.paths import shipped_model

    warnings = []
    if config.cost_model == "predicted":
        path = config.predictor_path or shipped_model("cost_predictor.pt")
        net, info = load_checkpoint(path)
        warnings.append(check_predictor_cell(path, info.cell_hash, cell_hash, config.cell_config,
                                             config.allow_cell_mismatch, (net.config.n_joints, n_joints)))
    if any(m.partition("+")[0] in ALLOCATOR_METHODS for m in config.methods):
        from dual_arm_scheduler.methods.rl import allocator_cell_warning

        warnings.append(allocator_cell_warning(config.allocator_path or None, cell_hash))
    return [w for w in warnings if w]


def _load_sets(args: argparse.Namespace, cell_hash: str) -> tuple[dict[int, list[dict]], set[str]]:
    """The scenarios of each requested set, checked against the cell (unless --skip-cell-check),
    and the cell hashes the sets were made for."""
    sets, hashes = {}, set()
    for n in args.n:
        path = set_path(Path(args.sets_dir), n)
        sets[n] = load_set(path, None if args.skip_cell_check else cell_hash, args.cell_config)
        hashes.add(str(json.loads(path.read_text()).get("cell_hash")))
    return sets, hashes


def _cell_shipped_model(filename: str, cell_hash: str) -> str:
    """The path of the cell's own shipped model where one ships (`paths.shipped_model`), else ''
    (the default shipped model, which the binding refuses for another cell)."""
    from dual_arm_scheduler.paths import shipped_model

    path = shipped_model(filename, cell_hash)
    return "" if path == shipped_model(filename) else str(path)


def cmd_run(args: argparse.Namespace, argv: Sequence[str]) -> int:
    if args.cost_model not in COST_MODELS:
        raise BenchmarkError(f"--cost-model must be one of {COST_MODELS}, got {args.cost_model!r}")
    cell_config = str(Path(args.cell_config).resolve()) if args.cell_config else ""
    cell = load_cell(cell_config)
    cell_hash = cell.config.config_hash()
    config = EvalConfig(
        methods=tuple(args.methods), cost_model=args.cost_model,
        predictor_path=args.predictor or _cell_shipped_model("cost_predictor.pt", cell_hash),
        endpoint_checks=not args.no_endpoint_checks,
        cell_config=cell_config, allow_cell_mismatch=args.allow_cell_mismatch,
        allocator_path=args.allocator or _cell_shipped_model("allocator.pt", cell_hash),
        loss_n=args.loss_n, loss_method=args.loss_method,
        loss_instances=args.loss_instances,
        exact_max_n=args.exact_max_n, time_limit_s=args.time_limit_s,
        oracle_planning_time_s=args.oracle_planning_time_s, planning_budget=args.planning_budget,
    )
    notes = check_models_cell(config, cell_hash, cell.n_joints)
    cell.close()
    for note in notes:
        print(f"dual-arm-eval: warning: {note}", file=sys.stderr)
    sets, set_hashes = _load_sets(args, cell_hash)
    if set_hashes != {cell_hash}:
        notes.append(f"The sets were made for cell {', '.join(sorted(set_hashes))} and run in cell {cell_hash} "
                     "(--skip-cell-check): their scenarios may not fit this cell.")
    if config.planning_budget == "work":
        notes.append("Planning budget: work (the searches stop after fixed amounts of search, "
                     "`methods/budget.py`, not on wall-clock budgets: planning times vary, plans do not).")
    jobs = []
    for n, scenarios in sets.items():
        k = len(scenarios) if args.instances is None else min(args.instances, len(scenarios))
        jobs += [InstanceJob(n, i, scenarios[i], config) for i in range(k)]
    # interleave the sets (instance 0 of every n, then instance 1, ...): a run stopped early still
    # covers every set evenly, and `dual-arm-eval report` turns it into an honest reduced table
    jobs.sort(key=lambda j: (j.index, j.n))
    out = Path(args.out)
    _check_resumable(out, config)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps({"config": asdict(config), "argv": list(argv)}, indent=2))
    meta = {
        "command": "dual-arm-eval " + " ".join(argv),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {args.workers if not args.ray_address else 'Ray'} workers",
        "cost_model": args.cost_model, "endpoint_checks": config.endpoint_checks, "cell_hash": cell_hash,
        "cell_config": args.cell_config or "(default)",
        "sets_dir": args.sets_dir, "set_counts": {str(n): len(v) for n, v in sets.items()}, "notes": notes,
    }
    meta["models"] = models_line(config)
    (out / "meta.json").write_text(json.dumps(meta, indent=2))
    run_jobs(jobs, out / "results.jsonl", args.workers, args.ray_address, progress=not args.quiet)
    wanted = {(j.n, j.index) for j in jobs}
    records = [r for r in load_records(out / "results.jsonl") if (r["n"], r["index"]) in wanted]
    records.sort(key=lambda r: (r["n"], r["index"]))
    meta["date"] = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    path = write_report(records, out, meta)
    print(f"report: {path}")
    return 0


def cmd_report(args: argparse.Namespace) -> int:
    """Regenerate the report from the records a (possibly unfinished) run left in --out."""
    out = Path(args.out)
    if not (out / "results.jsonl").is_file() or not (out / "meta.json").is_file():
        raise BenchmarkError(f"{out} holds no run (results.jsonl and meta.json are written by `dual-arm-eval run`)")
    meta = json.loads((out / "meta.json").read_text())
    meta["date"] = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC") + " (report regenerated from the records)"
    records = sorted(load_records(out / "results.jsonl"), key=lambda r: (r["n"], r["index"]))
    print(f"report: {write_report(records, out, meta)}")
    return 0


def merge_records(base: list[dict], update: list[dict]) -> tuple[list[dict], list[str]]:
    """``base``'s records with every method that ``update`` ran replaced by ``update``'s results on
    the same instances (a model changed: re-run its methods only, keep the rest of the table).
    Returns the merged records and the replaced methods; BenchmarkError when ``update`` does not
    cover every instance of ``base`` or ran them on other scenarios."""
    by_key = {(r["n"], r["index"]): r for r in update}
    methods = sorted({x["method"] for r in update for x in r["results"]})
    merged = []
    for rec in base:
        new = by_key.get((rec["n"], rec["index"]))
        if new is None:
            raise BenchmarkError(f"the update lacks n = {rec['n']} instance {rec['index']}: run it on the same sets")
        if new["seed"] != rec["seed"]:
            raise BenchmarkError(f"n = {rec['n']} instance {rec['index']}: seed {new['seed']} in the update, "
                                 f"{rec['seed']} in the base (other sets)")
        kept = [x for x in rec["results"] if x["method"] not in methods]
        out = {**rec, "results": kept + [x for x in new["results"] if x["method"] in methods]}
        out["wall_s"] = rec["wall_s"] + new["wall_s"]
        merged.append(out)
    return merged, methods


def cmd_merge(args: argparse.Namespace) -> int:
    """Write a report of ``--base`` with the methods of ``--update`` replaced (``merge_records``)."""
    metas, records = [], []
    for d in (Path(args.base), Path(args.update)):
        if not (d / "results.jsonl").is_file() or not (d / "meta.json").is_file():
            raise BenchmarkError(f"{d} holds no run (results.jsonl and meta.json are written by `dual-arm-eval run`)")
        metas.append(json.loads((d / "meta.json").read_text()))
        records.append(load_records(d / "results.jsonl"))
    base_meta, update_meta = metas
    for key in ("cost_model", "cell_hash"):
        if base_meta.get(key) != update_meta.get(key):
            raise BenchmarkError(f"the runs differ in {key}: {base_meta.get(key)!r} vs {update_meta.get(key)!r}")
    configs = [json.loads((d / "config.json").read_text()) if (d / "config.json").is_file() else {}
               for d in (Path(args.base), Path(args.update))]
    base_config, update_config = (c.get("config", {}) for c in configs)
    for key in MODEL_SETTINGS:   # what the methods planned on: `bound` re-prices their plans with it
        if key in base_config and key in update_config and base_config[key] != update_config[key]:
            raise BenchmarkError(f"the runs differ in {key}: {base_config[key]!r} vs {update_config[key]!r}")
    merged, methods = merge_records(records[0], records[1])
    merged.sort(key=lambda r: (r["n"], r["index"]))
    named = ", ".join(f"`{m}`" for m in methods)
    # a base that is itself a merge keeps its own note: the notes then read in the order of the runs
    earlier = base_meta.get("replaced", "")
    meta = {**base_meta,
            "replaced": (f"{earlier} " if earlier else "")
                        + f"Methods {named} replaced by those of `{update_meta['command']}`, run later on the "
                          "same instances.",
            "machine": base_meta["machine"] + (f"; the update on {update_meta['machine']}"
                                               if update_meta["machine"] != base_meta["machine"] else ""),
            "models": f"{base_meta.get('models', '?')}; methods {named}: {update_meta.get('models', '?')}",
            "date": datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC") + " (merged)"}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "results.jsonl", "w") as fh:
        fh.writelines(json.dumps(r) + "\n" for r in merged)
    (out / "meta.json").write_text(json.dumps({k: v for k, v in meta.items() if k != "date"}, indent=2))
    if configs[0]:   # the base's settings (the cost model included), every update's after them in run order
        updates = configs[0].get("updates", []) + [configs[1]]
        (out / "config.json").write_text(json.dumps({**configs[0], "updates": updates}, indent=2))
    print(f"report: {write_report(merged, out, meta)}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dual-arm-eval", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="evaluate methods on the benchmark sets and write the report")
    r.add_argument("--n", type=int, nargs="+", default=list(SET_SIZES), help="set sizes to run")
    r.add_argument("--instances", type=int, default=None, help="first K instances per set (a reduced run)")
    r.add_argument("--methods", nargs="+", default=list(DEFAULT_METHODS))
    r.add_argument("--cost-model", default="predicted", help=f"one of {COST_MODELS}")
    r.add_argument("--predictor", default="", help="predictor checkpoint ('' = shipped)")
    r.add_argument("--allocator", default="", help="RL allocator checkpoint ('' = shipped)")
    r.add_argument("--no-endpoint-checks", action="store_true",
                   help="the predictor's network alone decides feasibility (no exact start/goal collision checks)")
    # methods.budget.BUDGET_MODES, spelled out: importing the methods package costs the CLI 1.3 s
    r.add_argument("--planning-budget", default="time", choices=("time", "work"),
                   help="how the searching methods stop: wall-clock budgets, or fixed amounts of search "
                        "(the same plans on any machine; the scheduler's planning_budget)")
    r.add_argument("--loss-n", type=int, default=10, help="set on which planning on oracle costs is compared")
    r.add_argument("--loss-method", default="greedy")
    r.add_argument("--loss-instances", type=int, default=100, help="first K instances of the loss set")
    r.add_argument("--exact-max-n", type=int, default=16)
    r.add_argument("--time-limit-s", type=float, default=120.0, help="per planning run")
    r.add_argument("--oracle-planning-time-s", type=float, default=1.0, help="OMPL budget per motion")
    r.add_argument("--workers", type=int, default=2)
    r.add_argument("--ray-address", default="", help="run on this Ray cluster instead of a local pool")
    r.add_argument("--sets-dir", default=str(default_sets_dir()))
    r.add_argument("--out", default="out/table1")
    r.add_argument("--cell-config", default="", help="cell YAML ('' = dual_arm_sim's config/cell.yaml); "
                   "the sets and the predictor must be made for it")
    r.add_argument("--allow-cell-mismatch", action="store_true",
                   help="plan on a predictor trained for another cell (experts: its costs may be wrong)")
    r.add_argument("--skip-cell-check", action="store_true", help="accept sets made for another cell hash")
    r.add_argument("--quiet", action="store_true")
    g = sub.add_parser("report", help="regenerate report.md and table1.png from a run's records")
    g.add_argument("--out", default="out/table1")
    j = sub.add_parser("merge", help="a run's report with some methods replaced by another run's (same sets)")
    j.add_argument("--base", required=True, help="the full run")
    j.add_argument("--update", required=True, help="a run of some methods on the same instances")
    j.add_argument("--out", required=True)
    c = sub.add_parser("compare", help="add to a run's report how its numbers moved from an earlier run of the same sets")
    c.add_argument("--base", required=True, help="the earlier run")
    c.add_argument("--out", default="out/table1", help="the later run, whose report gains the section")
    b = sub.add_parser("bound", help="add each instance's certified lower bound to a run's report (gap to the optimum)")
    b.add_argument("--out", default="out/table1", help="the run (results.jsonl, meta.json) to bound")
    b.add_argument("--n", type=int, nargs="+", default=list(BOUND_SIZES), help="set sizes to bound")
    b.add_argument("--instances", type=int, default=None, help="first K instances per set")
    b.add_argument("--iterations", type=int, default=60, help="multiplier steps per instance")
    b.add_argument("--time-budget-s", type=float, default=30.0, help="per instance, tables excluded")
    b.add_argument("--workers", type=int, default=1)
    b.add_argument("--reuse-bounds", default="", metavar="EARLIER",
                   help="take each instance's bound from an earlier run of the same sets on the same cost model "
                        "(its bounds.jsonl); only this run's plans are priced")
    b.add_argument("--sets-dir", default=str(default_sets_dir()))
    b.add_argument("--quiet", action="store_true")
    m = sub.add_parser("make-sets", help="(re)build the benchmark sets from their recorded seeds")
    m.add_argument("--n", type=int, nargs="+", default=list(SET_SIZES))
    m.add_argument("--count", type=int, default=SET_COUNT)
    m.add_argument("--sets-dir", default=str(default_sets_dir()))
    m.add_argument("--cell-config", default="", help="cell YAML ('' = dual_arm_sim's config/cell.yaml)")
    m.add_argument("--force", action="store_true")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `dual-arm-eval`."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        if args.command == "make-sets":
            return cmd_make_sets(args)
        if args.command == "report":
            return cmd_report(args)
        if args.command == "merge":
            return cmd_merge(args)
        if args.command == "compare":
            return cmd_compare(args)
        if args.command == "bound":
            return cmd_bound(args, argv)
        return cmd_run(args, argv)
    except (BenchmarkError, CellMismatchError) as exc:
        print(f"dual-arm-eval: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
