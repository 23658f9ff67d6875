"""Label generator CLI: motion-planner labels for the cost predictor, sharded, resumable, parallel.

    dual-arm-labels --out data/labels/train --seed 0 --num-motions 300000 [--workers 2]
    dual-arm-labels --out data/labels/test --seed 1 --num-motions 20000 --ray-address auto

Motions are sampled as they occur in rearrangement. For each sampled scenario (its own seed) and
each sampled motion: both arms rest at home or at the pre-place configuration of an earlier task;
a *transit* goes to the pre-grasp configurations of two other tasks, a *transfer* goes from
pre-grasp to pre-place with the boxes held, a *return-home* goes back to the home configurations.
Either arm may be idle (it stays where it is), never both. Cells that a hard rule forbids (the
same task twice, an unreachable task, the 0.1 m safety rule) are not sampled: inference masks them
without asking the model. Each motion is labelled by `dual_arm_sim.motion.MotionOracle.plan_motion`
(feasible, duration_s, reason) with the oracle's cached IK.

Work is split into shards of whole scenarios; shard k depends only on (--seed, k, the settings), so
the output is deterministic by seed, whatever the number of workers, and an interrupted run resumes
by skipping the shards already written. Workers: a process pool over all cores by default, or a Ray
cluster with --ray-address (the same function runs in both).

With --hard-example-model, each label goes to the motion a trained predictor is least sure of
among --hard-example-candidates sampled ones (`hard_examples.py`): labels near the feasibility
boundary, where the predictor's false feasibles come from.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dual_arm_scheduler.learning.predictor.dataset import (
    DATASET_FORMAT,
    DATASET_VERSION,
    MANIFEST_NAME,
    REASONS,
    SAMPLE_TYPES,
    MotionDataset,
    read_manifest,
    read_shard_meta,
    reason_code,
    shard_name,
    write_manifest,
    write_shard,
)
from dual_arm_scheduler.learning.predictor.features import TRANSFER, TRANSIT, MotionLayout, encode_motions
from dual_arm_scheduler.learning.predictor.hard_examples import file_digest, load_scorer, most_uncertain
from dual_arm_sim.rules import HOME, IDLE

SEED_STRIDE = 10_000_000  # scenario seed = seed * SEED_STRIDE + shard * SCENARIO_STRIDE + k
SCENARIO_STRIDE = 1000
MAX_SAMPLING_TRIES = 200


@dataclass(frozen=True)
class LabelSettings:
    """Everything that determines the labels of a shard (hashed into every shard and the manifest)."""

    seed: int = 0
    tasks_per_scenario: int = 10
    scenarios_per_shard: int = 5
    motions_per_scenario: int = 200  # many per scenario: its IK (~0.5 s) is paid once
    p_home: float = 0.3  # an arm's location is home (else the pre-place of an earlier task)
    p_idle: float = 0.15  # an arm takes no task in this step
    p_return_home: float = 0.05  # share of return-home motions
    p_transfer: float = 0.5  # share of transfers among the other motions
    planning_time_s: float | None = None  # oracle budget override (None: the oracle's default)
    cell_config: str | None = None  # cell YAML (None: dual_arm_sim's default)
    hard_example_model: str | None = None  # a predictor: label its least certain motions (hard_examples.py)
    hard_example_candidates: int = 8  # motions sampled per label in a hard-example run

    def __post_init__(self) -> None:
        if not 0 <= self.seed < 200:
            raise ValueError(f"seed must be in 0..199 (scenario seeds are seed * {SEED_STRIDE} + ...), got {self.seed}")
        if self.tasks_per_scenario < 2:
            raise ValueError(f"tasks_per_scenario must be >= 2, got {self.tasks_per_scenario}")
        if not 1 <= self.scenarios_per_shard < SCENARIO_STRIDE:
            raise ValueError(f"scenarios_per_shard must be in 1..{SCENARIO_STRIDE - 1}, got {self.scenarios_per_shard}")
        if self.motions_per_scenario < 1:
            raise ValueError(f"motions_per_scenario must be >= 1, got {self.motions_per_scenario}")
        for name in ("p_home", "p_idle", "p_return_home", "p_transfer"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be a probability in [0, 1], got {value}")
        if self.p_idle >= 1.0:
            raise ValueError("p_idle must be < 1: both arms idle is never a motion")
        if self.planning_time_s is not None and not self.planning_time_s > 0:
            raise ValueError(f"planning_time_s must be positive, got {self.planning_time_s}")
        if self.hard_example_candidates < 2:
            raise ValueError(f"hard_example_candidates must be >= 2, got {self.hard_example_candidates}")
        if self.hard_example_model is not None and not Path(self.hard_example_model).is_file():
            raise ValueError(f"hard_example_model {self.hard_example_model} does not exist")

    @property
    def motions_per_shard(self) -> int:
        return self.scenarios_per_shard * self.motions_per_scenario

    def scenario_seed(self, shard: int, k: int) -> int:
        if not 0 <= shard < SEED_STRIDE // SCENARIO_STRIDE:
            raise ValueError(f"shard index {shard} out of range")
        return self.seed * SEED_STRIDE + shard * SCENARIO_STRIDE + k


def settings_hash(settings: LabelSettings, cell_hash: str, oracle_config: dict, code_hash: str) -> str:
    """What a shard's labels depend on. A plain run hashes without the hard-example fields (its
    hash is that of runs made before they existed, which keep resuming); a hard-example run hashes
    its scoring model by content."""
    fields = dataclasses.asdict(settings)
    model = fields.pop("hard_example_model")
    candidates = fields.pop("hard_example_candidates")
    if model is not None:
        fields["hard_examples"] = {"model": file_digest(model), "candidates": candidates}
    text = json.dumps(
        {"settings": fields, "cell_hash": cell_hash, "oracle": oracle_config, "code": code_hash},
        sort_keys=True,
    )
    return hashlib.sha256(text.encode()).hexdigest()[:16]


ORACLE_SOURCES = ("cell.py", "scenario.py", "motion.py")


def oracle_code_hash() -> str:
    """Hash of the dual_arm_sim sources that decide a label (cell, scenario sampling, oracle).

    Labels are only as good as the oracle version they came from: a shard records this hash, and
    a run stops when a worker sees other sources than the run started with (an edit mid-run)."""
    import dual_arm_sim

    root = Path(dual_arm_sim.__file__).resolve().parent
    digest = hashlib.sha256()
    for name in ORACLE_SOURCES:
        digest.update(name.encode())
        digest.update((root / name).read_bytes())
    return digest.hexdigest()[:16]


def run_digest(settings: LabelSettings) -> str:
    """The settings hash as this process sees the cell, the oracle config and the oracle code."""
    cell = worker_cell(settings.cell_config)
    return settings_hash(settings, cell.config.config_hash(), oracle_config_dict(settings), oracle_code_hash())


# --- per-process cell -----------------------------------------------------------------------------
_WORKER_CELL: dict[str | None, object] = {}


def worker_cell(cell_config: str | None):
    """The process's Cell (PyBullet allows one cheap DIRECT world per process; build it once)."""
    if cell_config not in _WORKER_CELL:
        from dual_arm_sim.cell import Cell, load_cell_config

        _WORKER_CELL[cell_config] = Cell(load_cell_config(cell_config))
    return _WORKER_CELL[cell_config]


def oracle_config_for(settings: LabelSettings, seed: int):
    """The oracle's defaults (labels must match the oracle that executes and scores), except that
    no trajectory is sampled (labels need only the duration, which does not change)."""
    from dual_arm_sim.motion import OracleConfig

    config = OracleConfig()
    changes = {"seed": int(seed), "build_trajectories": False}
    if settings.planning_time_s is not None:
        changes["planning_time_s"] = float(settings.planning_time_s)
    return dataclasses.replace(config, **changes)


def oracle_config_dict(settings: LabelSettings) -> dict:
    """The oracle settings of the labels (seed excluded: it is each scenario's seed)."""
    out = dataclasses.asdict(oracle_config_for(settings, 0))
    out.pop("seed", None)
    return out


# --- sampling -----------------------------------------------------------------------------------
@dataclass
class _Motion:
    sample_type: int  # index into SAMPLE_TYPES
    q_start: np.ndarray  # [2J]
    q_goal: np.ndarray  # [2J]
    held: tuple  # (size or None, size or None)
    ee_start: np.ndarray  # [2, 3]
    ee_goal: np.ndarray  # [2, 3]


class _ScenarioSampler:
    """Draws motions of one scenario as they occur in rearrangement (see the module docstring)."""

    def __init__(self, cell, oracle, scenario, settings: LabelSettings, rng: np.random.Generator) -> None:
        self.cell, self.oracle, self.settings, self.rng = cell, oracle, settings, rng
        self.n = len(scenario.tasks)
        self.sizes = [tuple(float(v) for v in t.size_m) for t in scenario.tasks]
        self.reach = [[t for t in range(self.n) if oracle.reachable(arm, t)] for arm in (0, 1)]
        self._fk: dict[tuple, np.ndarray] = {}

    def _ee(self, arm: int, key: tuple, q: np.ndarray) -> np.ndarray:
        """Fingertip position of a named configuration, cached (for the Euclidean baseline)."""
        if (arm, key) not in self._fk:
            self._fk[(arm, key)] = np.asarray(self.cell.fk(arm, q)[0], float)
        return self._fk[(arm, key)]

    def _location(self, arm: int, exclude: set[int]) -> int:
        options = [t for t in self.reach[arm] if t not in exclude]
        if not options or self.rng.random() < self.settings.p_home:
            return HOME
        return int(self.rng.choice(options))

    def _target(self, arm: int, exclude: set[int]) -> int:
        options = [t for t in self.reach[arm] if t not in exclude]
        if not options or self.rng.random() < self.settings.p_idle:
            return IDLE
        return int(self.rng.choice(options))

    def _sample_state(self) -> tuple[int, int, int, int] | None:
        loc_l = self._location(0, set())
        loc_r = self._location(1, {loc_l} - {HOME})
        done = {loc_l, loc_r} - {HOME}
        task_l = self._target(0, done)
        task_r = self._target(1, done | ({task_l} - {IDLE}))
        if task_l == IDLE and task_r == IDLE:
            return None
        if task_l != IDLE and task_r != IDLE and not self.oracle.safety_ok(task_l, task_r):
            return None
        return loc_l, loc_r, task_l, task_r

    def sample(self) -> _Motion:
        s = self.settings
        u = self.rng.random()
        if u < s.p_return_home:
            kind = 2
        else:
            kind = 1 if self.rng.random() < s.p_transfer else 0
        for _ in range(MAX_SAMPLING_TRIES):
            state = self._sample_state()
            if state is None:
                continue
            loc_l, loc_r, task_l, task_r = state
            if kind == 2 and loc_l == HOME and loc_r == HOME:
                continue
            return self._motion(kind, loc_l, loc_r, task_l, task_r)
        raise RuntimeError("could not sample a motion: too few reachable tasks in the scenario")

    def _arm_ends(self, kind: int, arm: int, loc: int, task: int):
        """(q_start, q_goal, ee_start, ee_goal, held size) of one arm."""
        q_loc = np.asarray(self.oracle.location_q(arm, loc), float)
        ee_loc = self._ee(arm, ("loc", loc), q_loc)
        if kind == 2:
            q_home = np.asarray(self.oracle.location_q(arm, HOME), float)
            return q_loc, q_home, ee_loc, self._ee(arm, ("loc", HOME), q_home), None
        if task == IDLE:
            return q_loc, q_loc, ee_loc, ee_loc, None
        q_grasp = np.asarray(self.oracle.pregrasp_q(arm, task), float)
        ee_grasp = self._ee(arm, ("grasp", task), q_grasp)
        if kind == 0:
            return q_loc, q_grasp, ee_loc, ee_grasp, None
        q_place = np.asarray(self.oracle.preplace_q(arm, task), float)
        return q_grasp, q_place, ee_grasp, self._ee(arm, ("place", task), q_place), self.sizes[task]

    def _motion(self, kind: int, loc_l: int, loc_r: int, task_l: int, task_r: int) -> _Motion:
        left = self._arm_ends(kind, 0, loc_l, task_l)
        right = self._arm_ends(kind, 1, loc_r, task_r)
        return _Motion(
            sample_type=kind,
            q_start=np.concatenate([left[0], right[0]]),
            q_goal=np.concatenate([left[1], right[1]]),
            held=(left[4], right[4]),
            ee_start=np.stack([left[2], right[2]]),
            ee_goal=np.stack([left[3], right[3]]),
        )


# --- one shard --------------------------------------------------------------------------------------
def generate_shard(settings: LabelSettings, shard: int, out_dir: str, settings_digest: str) -> dict:
    """Sample and label the motions of one shard, write it, and return its manifest entry.

    Runs in a pool worker or a Ray worker; everything it needs comes in the arguments.
    """
    from dual_arm_sim.motion import MotionOracle
    from dual_arm_sim.scenario import sample_scenario

    t0 = time.perf_counter()
    cell = worker_cell(settings.cell_config)
    seen = run_digest(settings)
    if seen != settings_digest:
        raise RuntimeError(
            f"shard {shard}: the cell, oracle config or oracle code changed since the run started "
            f"(settings hash {seen}, run {settings_digest}); restart into a new --out directory"
        )
    layout = MotionLayout(cell.n_joints)
    rng = np.random.default_rng([settings.seed, shard])
    motions: list[_Motion] = []
    results = []
    seeds = []
    # OMPL has one global seed per process: every shard runs in a fresh process (see the runners)
    # and seeds it with its first scenario's seed, so a shard's labels depend on nothing else.
    oracle_config = oracle_config_for(settings, settings.scenario_seed(shard, 0))
    scorer = None
    if settings.hard_example_model is not None:
        scorer = load_scorer(settings.hard_example_model, cell.config.config_hash(), cell.n_joints)
    for k in range(settings.scenarios_per_shard):
        scenario_seed = settings.scenario_seed(shard, k)
        scenario = sample_scenario(cell, settings.tasks_per_scenario, scenario_seed)
        oracle = MotionOracle(cell, scenario, oracle_config)
        sampler = _ScenarioSampler(cell, oracle, scenario, settings, rng)
        for motion in _scenario_motions(sampler, layout, settings, scorer):
            motions.append(motion)
            results.append(oracle.plan_motion(motion.q_start, motion.q_goal, held=motion.held))
            seeds.append(scenario_seed)
    data = _to_dataset(layout, motions, results, seeds)
    elapsed_s = time.perf_counter() - t0
    entry = {
        "index": shard,
        "file": shard_name(shard),
        "count": len(data),
        "feasible": int(data.feasible.sum()),
        "used_planner": int(data.used_planner.sum()),
        "scenario_seeds": [settings.scenario_seed(shard, 0), settings.scenario_seed(shard, settings.scenarios_per_shard - 1)],
        "seconds": round(elapsed_s, 3),
        "settings_hash": settings_digest,
    }
    write_shard(Path(out_dir) / shard_name(shard), data, entry)
    return entry


def _scenario_motions(sampler: _ScenarioSampler, layout: MotionLayout, settings: LabelSettings,
                      scorer) -> list[_Motion]:
    """The motions to label in one scenario: sampled, or (with a scorer) the least certain of
    `hard_example_candidates` times as many."""
    wanted = settings.motions_per_scenario
    if scorer is None:
        return [sampler.sample() for _ in range(wanted)]
    candidates = [sampler.sample() for _ in range(wanted * settings.hard_example_candidates)]
    p_feasible, _ = scorer.predict_rows(_rows(layout, candidates))
    return [candidates[i] for i in most_uncertain(p_feasible, wanted)]


def _rows(layout: MotionLayout, motions: list[_Motion]) -> np.ndarray:
    """The predictor's raw input rows of `motions` (what a dataset stores as x)."""
    held = np.array([[h is not None for h in m.held] for m in motions], bool)
    sizes = np.array([[h if h is not None else (0.0, 0.0, 0.0) for h in m.held] for m in motions], float)
    sample_type = np.array([m.sample_type for m in motions], np.int8)
    return encode_motions(
        layout,
        np.stack([m.q_start for m in motions]),
        np.stack([m.q_goal for m in motions]),
        held,
        sizes,
        np.where(sample_type == 1, TRANSFER, TRANSIT),
    )


def _to_dataset(layout: MotionLayout, motions: list[_Motion], results: list, seeds: list[int]) -> MotionDataset:
    sample_type = np.array([m.sample_type for m in motions], np.int8)
    x = _rows(layout, motions)
    feasible = np.array([bool(r.feasible) for r in results], bool)
    duration = np.array([float(r.duration_s) if r.feasible else np.nan for r in results], np.float32)
    return MotionDataset(
        x=x,
        feasible=feasible,
        duration_s=duration,
        reason=np.array([reason_code(r.reason) for r in results], np.int8),
        sample_type=sample_type,
        used_planner=np.array([bool(r.used_planner) for r in results], bool),
        planning_time_s=np.array([float(r.planning_time_s) for r in results], np.float32),
        scenario_seed=np.array(seeds, np.int64),
        ee_start=np.stack([m.ee_start for m in motions]).astype(np.float32),
        ee_goal=np.stack([m.ee_goal for m in motions]).astype(np.float32),
    )


# --- the run ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunOptions:
    """How to run (not part of what the labels are)."""

    out: str
    num_shards: int
    workers: int | None = None  # None: all cores
    ray_address: str | None = None
    show_progress: bool = True


def _base_manifest(settings: LabelSettings, digest: str) -> dict:
    cell = worker_cell(settings.cell_config)
    return {
        "format": DATASET_FORMAT,
        "version": DATASET_VERSION,
        "settings": dataclasses.asdict(settings),
        "settings_hash": digest,
        "cell_hash": cell.config.config_hash(),
        "oracle_config": oracle_config_dict(settings),
        "oracle_code_hash": oracle_code_hash(),
        "oracle_code_path": str(Path(sys.modules["dual_arm_sim"].__file__).resolve().parent),
        "n_joints": int(cell.n_joints),
        "velocity_limits": [float(v) for v in cell.velocity_limits],
        "acceleration_limits": [float(v) for v in cell.acceleration_limits],
        "input_names": MotionLayout(cell.n_joints).names(),
        "reasons": list(REASONS),
        "sample_types": list(SAMPLE_TYPES),
        "seed_rule": f"scenario seed = seed * {SEED_STRIDE} + shard * {SCENARIO_STRIDE} + k",
        "shards": [],
    }


def _existing_shards(out: Path, digest: str) -> dict[int, dict]:
    """Finished shards in `out` (resume). A shard of other settings is an error, not a skip."""
    done = {}
    for path in sorted(out.glob("shard_*.npz")):
        if path.name.endswith(".tmp.npz"):
            continue
        try:
            meta = read_shard_meta(path)
        except (OSError, ValueError) as exc:  # a damaged shard is regenerated
            print(f"warning: unreadable shard {path.name} will be regenerated ({exc})", file=sys.stderr)
            continue
        if meta.get("settings_hash") != digest:
            raise ValueError(
                f"{path} was generated with other settings (hash {meta.get('settings_hash')}, now {digest}); "
                "use another --out directory"
            )
        done[int(meta["index"])] = meta
    return done


def _write_manifest(out: Path, base: dict, entries: dict[int, dict]) -> None:
    manifest = dict(base)
    manifest["shards"] = [entries[k] for k in sorted(entries)]
    manifest["total_motions"] = sum(e["count"] for e in manifest["shards"])
    manifest["total_feasible"] = sum(e["feasible"] for e in manifest["shards"])
    manifest["label_seconds"] = round(sum(e["seconds"] for e in manifest["shards"]), 2)
    write_manifest(out, manifest)


def run(settings: LabelSettings, options: RunOptions) -> dict:
    """Generate the missing shards 0..num_shards-1 and return the final manifest."""
    if options.num_shards <= 0:
        raise ValueError(f"the number of shards must be positive, got {options.num_shards}")
    out = Path(options.out)
    out.mkdir(parents=True, exist_ok=True)
    digest = run_digest(settings)
    if settings.hard_example_model is not None:   # refused here, not in every worker
        cell = worker_cell(settings.cell_config)
        load_scorer(settings.hard_example_model, cell.config.config_hash(), cell.n_joints)
    if (out / MANIFEST_NAME).is_file():
        old = read_manifest(out)
        if old.get("settings_hash") != digest:
            raise ValueError(f"{out} holds labels made with other settings ({old.get('settings_hash')}); use another --out")
    base = _base_manifest(settings, digest)
    entries = {k: v for k, v in _existing_shards(out, digest).items() if k < options.num_shards}
    todo = [k for k in range(options.num_shards) if k not in entries]
    _write_manifest(out, base, entries)
    bar = tqdm(
        total=options.num_shards * settings.motions_per_shard,
        initial=len(entries) * settings.motions_per_shard,
        unit="motion",
        desc=f"labels {out.name}",
        disable=not options.show_progress,
        smoothing=0.1,
        mininterval=5.0,
    )
    runner = _run_ray if options.ray_address else _run_pool
    try:
        for entry in runner(settings, todo, str(out), digest, options):
            entries[entry["index"]] = entry
            _write_manifest(out, base, entries)
            bar.update(entry["count"])
    finally:
        bar.close()
    return read_manifest(out)


def _run_pool(settings, todo, out, digest, options):
    """Shards on a local process pool: a fresh spawned process per shard (OMPL's global seed, and
    no state inherited from the caller), which builds its own Cell."""
    import multiprocessing as mp

    if not todo:
        return
    workers = options.workers or os.cpu_count() or 1
    ctx = mp.get_context("spawn")
    with ctx.Pool(processes=min(workers, len(todo)), maxtasksperchild=1) as pool:
        args = [(settings, shard, out, digest) for shard in todo]
        for entry in pool.imap_unordered(_generate_star, args):
            yield entry


def _generate_star(args) -> dict:
    return generate_shard(*args)


def _run_ray(settings, todo, out, digest, options):
    """The same shards as Ray tasks (one CPU each) on the cluster at `options.ray_address`."""
    import ray

    if not ray.is_initialized():
        ray.init(address=options.ray_address, runtime_env={"env_vars": {"PYTHONPATH": _python_path()}},
                 include_dashboard=False, log_to_driver=False)
    remote = ray.remote(num_cpus=1, max_calls=1)(generate_shard)  # fresh worker per shard (OMPL seed)
    pending = [remote.remote(settings, shard, out, digest) for shard in todo]
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        for ref in ready:
            yield ray.get(ref)


def _python_path() -> str:
    """PYTHONPATH for Ray workers: this package's and dual_arm_sim's roots, then the caller's."""
    import dual_arm_scheduler
    import dual_arm_sim

    roots = [str(Path(package.__file__).resolve().parents[1]) for package in (dual_arm_scheduler, dual_arm_sim)]
    existing = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    return os.pathsep.join(dict.fromkeys(roots + existing))


def parse_args(argv: list[str] | None) -> tuple[LabelSettings, RunOptions]:
    parser = argparse.ArgumentParser(prog="dual-arm-labels", description=__doc__.split("\n")[0])
    parser.add_argument("--out", required=True, help="dataset directory (shards + manifest.json)")
    parser.add_argument("--seed", type=int, default=0, help="dataset seed (0..199); test sets use another")
    parser.add_argument("--num-motions", type=int, required=True, help="motions wanted (rounded up to whole shards)")
    parser.add_argument("--tasks-per-scenario", type=int, default=LabelSettings.tasks_per_scenario)
    parser.add_argument("--scenarios-per-shard", type=int, default=LabelSettings.scenarios_per_shard)
    parser.add_argument("--motions-per-scenario", type=int, default=LabelSettings.motions_per_scenario)
    parser.add_argument("--p-home", type=float, default=LabelSettings.p_home)
    parser.add_argument("--p-idle", type=float, default=LabelSettings.p_idle)
    parser.add_argument("--p-return-home", type=float, default=LabelSettings.p_return_home)
    parser.add_argument("--p-transfer", type=float, default=LabelSettings.p_transfer)
    parser.add_argument("--planning-time-s", type=float, default=None, help="override the oracle's planning budget")
    parser.add_argument("--cell-config", default=None, help="cell YAML (default: dual_arm_sim's config/cell.yaml)")
    parser.add_argument("--hard-example-model", default=None,
                        help="a predictor of this cell: label the motions it is least sure of (hard examples)")
    parser.add_argument("--hard-example-candidates", type=int, default=LabelSettings.hard_example_candidates,
                        help="motions sampled per label with --hard-example-model")
    parser.add_argument("--workers", type=int, default=None, help="pool processes (default: all cores)")
    parser.add_argument("--ray-address", default=None, help="run on this Ray cluster ('auto', 'local', host:port)")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    if args.num_motions <= 0:
        parser.error(f"--num-motions must be positive, got {args.num_motions}")
    if args.workers is not None and args.workers <= 0:
        parser.error(f"--workers must be positive, got {args.workers}")
    try:
        settings = LabelSettings(
            seed=args.seed,
            tasks_per_scenario=args.tasks_per_scenario,
            scenarios_per_shard=args.scenarios_per_shard,
            motions_per_scenario=args.motions_per_scenario,
            p_home=args.p_home,
            p_idle=args.p_idle,
            p_return_home=args.p_return_home,
            p_transfer=args.p_transfer,
            planning_time_s=args.planning_time_s,
            cell_config=str(Path(args.cell_config).resolve()) if args.cell_config else None,
            hard_example_model=str(Path(args.hard_example_model).resolve()) if args.hard_example_model else None,
            hard_example_candidates=args.hard_example_candidates,
        )
    except ValueError as exc:
        parser.error(str(exc))
    options = RunOptions(
        out=args.out,
        num_shards=math.ceil(args.num_motions / settings.motions_per_shard),
        workers=args.workers,
        ray_address=args.ray_address,
        show_progress=not args.no_progress,
    )
    return settings, options


def main(argv: list[str] | None = None) -> int:
    settings, options = parse_args(argv)
    try:
        manifest = run(settings, options)
    except ValueError as exc:   # labels of other settings in --out, a scoring model of another cell
        print(f"dual-arm-labels: {exc}", file=sys.stderr)
        return 2
    print(
        json.dumps(
            {
                "out": options.out,
                "shards": len(manifest["shards"]),
                "total_motions": manifest["total_motions"],
                "total_feasible": manifest["total_feasible"],
                "label_seconds": manifest["label_seconds"],
            }
        )
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
