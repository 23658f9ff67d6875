"""`dual-arm-calibrate`: from a cell YAML to models for that cell, in one resumable command.

    dual-arm-calibrate --cell-config my_cell.yaml --out models/my_cell/ [--ray-address auto]

Stages, in order, each stamped in `OUT/stamps/<stage>.json` when it finishes (a stopped run
started again with the same arguments skips the stamped stages and resumes the unfinished one:
label shards, training epochs and benchmark instances are each kept as they finish):

1. `check`: the cell loads (URDFs, joints, limits), its joints and limits, the share of the box
   region each arm reaches and both reach (pre-place IK on a grid), and a picture of the cell and
   its reach (`cell_check.png`, `cell_check.json`). A cell where an arm reaches none of the region
   stops here.
2. `labels_train`, `labels_test`: oracle labels (`dual-arm-labels`; process pool, or Ray with
   `--ray-address`), training and held-out sets from separate seeds.
3. `train`: the cost predictor (`dual-arm-train-predictor`).
   With `--hard-motions N`, the hard-example step follows: `labels_hard` labels N motions that this
   predictor is least sure of (`learning/predictor/hard_examples.py`; the feasibility boundary,
   where false feasibles come from), and `finetune` trains it further on the random and the hard
   labels together. The last predictor is copied to `OUT/cost_predictor.pt`.
4. `report`: the held-out report (`cost_predictor_report.md`) and the model card (`cost_predictor.md`).
5. `allocator` (only with `--allocator-iterations N`): PPO fine-tuning of the shipped RL allocator on
   this cell's predicted costs, exported to `OUT/allocator.pt`.
6. `table1`: a reduced Table I on this cell (`dual-arm-eval` on sets made for it): `OUT/table1/`.

An estimate of the total time, from a short label probe in this cell, is printed before the work
starts; each stage shows a progress bar with its ETA (tqdm). Bad input (a cell that does not load,
labels of other settings in OUT) ends with one line and exit code 2.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

STAGES = ("check", "labels_train", "labels_test", "train", "labels_hard", "finetune", "report", "allocator",
          "table1")
TRAIN_SEED, TEST_SEED, HARD_SEED = 0, 1, 2
#: Peak learning rate of the fine-tuning on hard examples (a third of a fresh run's: the weights
#: start trained).
FINETUNE_LR = 3e-4
#: Training time per motion and epoch, one torch thread, 3 x 512 MLP with FK features: 390 s for
#: 300,000 motions x 30 epochs on this 2-core machine (models/cost_predictor.md).
TRAIN_S_PER_MOTION_EPOCH = 390.0 / (300_000 * 30)
#: Oracle-executed benchmark time per instance and method, n = 10-20, one worker: 37 min for
#: 500 instances x 9 methods with 2 workers (src/dual_arm_scheduler/benchmarks/report_predicted/).
TABLE_S_PER_INSTANCE_METHOD = 37 * 60 * 2 / (500 * 9)
TABLE_METHODS = ("greedy", "matching", "matching+ls", "rl+ls", "portfolio+ls")


class CalibrationError(ValueError):
    """A cell or an argument calibrate cannot work with; the message names what is wrong."""


@dataclass(frozen=True)
class CalibrateConfig:
    """Everything a calibration run does (each stage's stamp records the fields it depends on)."""

    cell_config: str
    out: str
    train_motions: int = 300_000
    test_motions: int = 6_000
    tasks_per_scenario: int = 10
    scenarios_per_shard: int = 5
    motions_per_scenario: int = 200
    epochs: int = 30
    hidden: tuple[int, ...] = (512, 512, 512)
    batch_size: int = 512
    threads: int = 1
    workers: int = 2
    ray_address: str = ""
    reach_grid: int = 11
    hard_motions: int = 0
    hard_candidates: int = 8
    finetune_epochs: int = 10
    allocator_iterations: int = 0
    allocator_pool: int = 128
    table_sizes: tuple[int, ...] = (10, 20)
    table_instances: int = 30
    table_methods: tuple[str, ...] = TABLE_METHODS

    @property
    def out_dir(self) -> Path:
        return Path(self.out)

    @property
    def predictor_stage(self) -> str:
        """The stage that makes the predictor the later stages use."""
        return "finetune" if self.hard_motions > 0 else "train"

    def stages(self) -> list[str]:
        """The stages this run has (the hard-example and allocator steps are optional)."""
        off = set() if self.hard_motions > 0 else {"labels_hard", "finetune"}
        if self.allocator_iterations <= 0:
            off.add("allocator")
        return [s for s in STAGES if s not in off]


#: The stages whose results a stage uses: a change upstream re-runs it ("predictor": the stage
#: that makes the predictor, `CalibrateConfig.predictor_stage`).
DEPENDS_ON = {"check": (), "labels_train": (), "labels_test": (), "train": ("labels_train",),
              "labels_hard": ("train",), "finetune": ("train", "labels_hard"),
              "report": ("predictor", "labels_test"), "allocator": ("predictor",), "table1": ("predictor", "allocator")}
#: What a stage writes in --out besides its stamp: removed before the stage re-runs with other settings
#: (a finished result of other settings is superseded; an unfinished one of the same settings resumes).
WORK = {"check": ("cell_check.json", "cell_check.png"), "labels_train": ("labels/train",),
        "labels_test": ("labels/test",), "train": ("predictor_run", "cost_predictor.pt"),
        "labels_hard": ("labels/hard",), "finetune": ("finetune_run", "cost_predictor.pt"),
        "report": ("cost_predictor_report.md", "cost_predictor_report.json", "cost_predictor.md"),
        "allocator": ("allocator_run", "allocator.pt"), "table1": ("sets", "table1")}


def stage_settings(config: CalibrateConfig, stage: str, cell_hash: str) -> dict:
    """What a stage's result depends on, its upstream stages' settings included: a stamp with
    other settings is not reused."""
    labels = {"tasks_per_scenario": config.tasks_per_scenario, "scenarios_per_shard": config.scenarios_per_shard,
              "motions_per_scenario": config.motions_per_scenario}
    own = {
        "check": {"reach_grid": config.reach_grid},
        "labels_train": {**labels, "motions": config.train_motions},
        "labels_test": {**labels, "motions": config.test_motions},
        "train": {"epochs": config.epochs, "hidden": list(config.hidden), "batch_size": config.batch_size},
        "labels_hard": {**labels, "motions": config.hard_motions, "candidates": config.hard_candidates},
        "finetune": {"epochs": config.finetune_epochs, "lr": FINETUNE_LR},
        "report": {},
        "allocator": {"iterations": config.allocator_iterations, "pool": config.allocator_pool},
        "table1": {"sizes": list(config.table_sizes), "instances": config.table_instances,
                   "methods": list(config.table_methods)},
    }[stage]
    upstream_stages = [config.predictor_stage if s == "predictor" else s for s in DEPENDS_ON[stage]]
    upstream = {s: stage_settings(config, s, cell_hash) for s in upstream_stages}
    return {"cell_hash": cell_hash, **own, **({"upstream": upstream} if upstream else {})}


def clear_work(config: CalibrateConfig, stage: str) -> None:
    """Remove what `stage` wrote (before it re-runs with other settings)."""
    for name in WORK[stage]:
        path = config.out_dir / name
        if path.is_dir():
            shutil.rmtree(path)
        else:
            path.unlink(missing_ok=True)


# ---------------------------------------------------------------------------------------------
# Stage 1: the cell
# ---------------------------------------------------------------------------------------------
def reach_grid(cell, n_side: int) -> dict:
    """Which grid points of the box region each arm can place a box at (pre-place IK, yaw 0)."""
    import numpy as np
    from tqdm import tqdm

    r = cell.config.box_region
    size = tuple(cell.config.box_size_m)
    z = cell.config.table.top_z_m + 0.5 * size[2]
    xs, ys = np.linspace(r.x_min, r.x_max, n_side), np.linspace(r.y_min, r.y_max, n_side)
    reach = np.zeros((2, n_side, n_side), bool)
    for i in tqdm(range(n_side), desc="check: reach", unit="row"):
        for j in range(n_side):
            for arm in (0, 1):
                reach[arm, i, j] = cell.approach_q(arm, (xs[i], ys[j], z), 0.0, size, True)[0] is not None
    return {"x_m": xs.tolist(), "y_m": ys.tolist(), "reach": reach.tolist()}


def check_cell(cell, config: CalibrateConfig) -> dict:
    """The check stage's record: joints and limits per arm, reach shares, and the picture."""
    import numpy as np

    grid = reach_grid(cell, config.reach_grid)
    reach = np.asarray(grid["reach"], bool)
    n = cell.n_joints
    arms = []
    for arm, arm_config in enumerate(cell.config.arms):
        part = slice(arm * n, (arm + 1) * n)
        arms.append({"name": arm_config.name, "urdf": arm_config.urdf, "joints": cell.joint_names(arm),
                     "lower_rad": cell.lower_limits[part].tolist(), "upper_rad": cell.upper_limits[part].tolist(),
                     "velocity_rad_s": cell.velocity_limits[part].tolist(),
                     "acceleration_rad_s2": cell.acceleration_limits[part].tolist(),
                     "reach_share": float(reach[arm].mean())})
    record = {"cell_hash": cell.config.config_hash(), "cell_config": config.cell_config, "n_joints": n,
              "arms": arms, "both_reach_share": float((reach[0] & reach[1]).mean()),
              "any_reach_share": float((reach[0] | reach[1]).mean()), "grid": grid}
    write_cell_picture(cell, record, config.out_dir / "cell_check.png")
    unreached = [a["name"] for a in arms if a["reach_share"] == 0.0]
    if unreached:
        raise CalibrationError(f"arm {', '.join(unreached)} reaches none of the box region "
                               f"(see {config.out_dir / 'cell_check.png'}): move its base or the region")
    return record


def write_cell_picture(cell, record: dict, path: Path) -> None:
    """Two panels: the cell at home (PyBullet TinyRenderer) and a top view of who reaches where."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from dual_arm_sim.render import CellRenderer

    renderer = CellRenderer(cell.config)
    try:
        image = renderer.render(cell.home_q(), [])
    finally:
        renderer.close()
    reach = np.asarray(record["grid"]["reach"], bool)
    code = reach[0].astype(int) + 2 * reach[1].astype(int)   # 0 none, 1 left, 2 right, 3 both
    fig, (ax_img, ax_top) = plt.subplots(1, 2, figsize=(11, 4.5))
    ax_img.imshow(image)
    ax_img.set_axis_off()
    ax_img.set_title(f"cell {record['cell_hash']} at home")
    colors = np.array([[0.85, 0.85, 0.85], [0.3, 0.5, 0.9], [0.9, 0.5, 0.3], [0.3, 0.7, 0.3]])
    xs, ys = np.asarray(record["grid"]["x_m"]), np.asarray(record["grid"]["y_m"])
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    ax_top.scatter(gx.ravel(), gy.ravel(), c=colors[code.ravel()], s=60, marker="s")
    for arm, label in ((0, "left base"), (1, "right base")):
        base = cell.config.arms[arm].base_xyz
        ax_top.plot(base[0], base[1], "k^", ms=10)
        ax_top.annotate(label, (base[0], base[1]), textcoords="offset points", xytext=(0, 8), ha="center")
    ax_top.set(aspect="equal", xlabel="x (m)", ylabel="y (m)",
               title=f"pre-place reach: both arms {100 * record['both_reach_share']:.0f} % (green)\n"
                     "left only (blue), right only (orange), neither (grey)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# Stages 2-6
# ---------------------------------------------------------------------------------------------
def label_settings(config: CalibrateConfig, seed: int, hard_example_model: Path | None = None):
    from dual_arm_scheduler.learning.predictor.labels import LabelSettings

    return LabelSettings(seed=seed, tasks_per_scenario=config.tasks_per_scenario,
                         scenarios_per_shard=config.scenarios_per_shard,
                         motions_per_scenario=config.motions_per_scenario, cell_config=config.cell_config,
                         hard_example_model=str(hard_example_model) if hard_example_model else None,
                         hard_example_candidates=config.hard_candidates)


def run_labels(config: CalibrateConfig, seed: int, motions: int, name: str,
               hard_example_model: Path | None = None) -> dict:
    from dual_arm_scheduler.learning.predictor import labels

    settings = label_settings(config, seed, hard_example_model.resolve() if hard_example_model else None)
    options = labels.RunOptions(out=str(config.out_dir / "labels" / name),
                                num_shards=math.ceil(motions / settings.motions_per_shard),
                                workers=config.workers, ray_address=config.ray_address or None)
    manifest = labels.run(settings, options)
    return {"motions": manifest["total_motions"], "feasible": manifest["total_feasible"],
            "label_seconds": manifest["label_seconds"]}


def train_config(config: CalibrateConfig, stage: str = "train"):
    """The predictor's training run (`train`), or its fine-tuning on random and hard labels
    (`finetune`), which starts from the first run's best weights."""
    from dual_arm_scheduler.learning.predictor.train import TrainConfig

    labels = config.out_dir / "labels"
    common = dict(hidden=config.hidden, batch_size=config.batch_size, threads=config.threads,
                  cell_config=config.cell_config)
    if stage == "train":
        return TrainConfig(data=(str(labels / "train"),), out=str(config.out_dir / "predictor_run"),
                           epochs=config.epochs, **common)
    return TrainConfig(data=(str(labels / "train"), str(labels / "hard")), out=str(config.out_dir / "finetune_run"),
                       epochs=config.finetune_epochs, lr=FINETUNE_LR, init_from=str(first_predictor(config)),
                       **common)


def first_predictor(config: CalibrateConfig) -> Path:
    """The best checkpoint of the `train` stage (it scores the hard-example candidates)."""
    return Path(train_config(config).out) / "best.pt"


def run_training(config: CalibrateConfig, stage: str = "train") -> dict:
    from dual_arm_scheduler.learning.predictor.train import train

    tc = train_config(config, stage)
    best = train(tc, resume=(Path(tc.out) / "train_state.pt").is_file())
    return {"best_val": best}


def install_predictor(config: CalibrateConfig) -> Path:
    """Copy the best checkpoint of the predictor stage to `OUT/cost_predictor.pt`, the model the
    report, the allocator, the benchmark and the suite use."""
    installed = config.out_dir / "cost_predictor.pt"
    best = Path(train_config(config, config.predictor_stage).out) / "best.pt"
    if not best.is_file():
        raise CalibrationError(f"{best} is missing: remove {_stamp_path(config, config.predictor_stage)} "
                               "to train it again")
    if not installed.is_file() or installed.read_bytes() != best.read_bytes():
        shutil.copyfile(best, installed)
    return installed


def run_report(config: CalibrateConfig, cell_hash: str) -> dict:
    from dual_arm_scheduler.learning.predictor import report

    out = config.out_dir
    card = out / "cost_predictor.md"
    card.write_text(model_card(config, cell_hash))
    argv = ["--model", str(out / "cost_predictor.pt"), "--test", str(out / "labels" / "test"),
            "--train", str(out / "labels" / "train"), "--cell-config", config.cell_config,
            "--out", str(out / "cost_predictor_report.md"), "--json", str(out / "cost_predictor_report.json"),
            "--card", str(card), "--threads", str(config.threads)]
    if report.main(argv) != 0:
        raise CalibrationError("the held-out report failed (see the line above)")
    rows = json.loads((out / "cost_predictor_report.json").read_text())["rows"]
    # the row of what the suite runs: the predictor with its endpoint checks (the report's second)
    name = next((k for k in rows if "endpoint checks" in k), next(iter(rows)))
    return {"row": name, **{k: v for k, v in rows[name].items() if isinstance(v, (int, float))}}


def model_card(config: CalibrateConfig, cell_hash: str) -> str:
    """The card of this cell's predictor; the report stage fills the block between the markers."""
    from dual_arm_scheduler.learning.predictor.report import CARD_BEGIN, CARD_END

    hard_args, hard_text = "", ""
    if config.hard_motions > 0:
        hard_args = (f" --hard-motions {config.hard_motions} --hard-candidates {config.hard_candidates}"
                     f" --finetune-epochs {config.finetune_epochs}")
        hard_text = (f" Hard-example step: {config.hard_motions} more motions (seed {HARD_SEED}), each the one of "
                     f"{config.hard_candidates} sampled that the first predictor (`predictor_run/best.pt`) was "
                     f"least sure of; the shipped model is that predictor fine-tuned on both label sets for "
                     f"{config.finetune_epochs} epochs (peak learning rate {FINETUNE_LR}, `finetune_run/`).")
    return "\n".join([
        f"# Model card: `cost_predictor.pt` for cell `{cell_hash}`", "",
        f"The learned cost predictor of the cell `{config.cell_config}` (config hash `{cell_hash}`, recorded in "
        "the checkpoint: every node and tool refuses it in another cell). Made by:", "",
        "```",
        f"dual-arm-calibrate --cell-config {config.cell_config} --out {config.out} "
        f"--train-motions {config.train_motions} --test-motions {config.test_motions} --epochs {config.epochs} "
        f"--hidden {','.join(map(str, config.hidden))}{hard_args}",
        "```", "",
        f"Labels: {config.train_motions} training motions (seed {TRAIN_SEED}) and {config.test_motions} held-out "
        f"motions (seed {TEST_SEED}) from the motion-planning oracle in this cell, "
        f"{config.tasks_per_scenario} tasks per scenario.{hard_text} The cell check is `cell_check.png` / "
        "`cell_check.json`. "
        "Use it with `cost_predictor --ros-args -p cell_config:=... -p model_path:=.../cost_predictor.pt`, "
        "`dual-arm-eval run --cell-config ... --predictor ...`.", "",
        "## Held-out evaluation", "", CARD_BEGIN, "(filled by the report stage)", CARD_END, "",
    ])


def run_allocator(config: CalibrateConfig) -> dict:
    """PPO fine-tuning of the shipped allocator on this cell's predicted costs (n = 10)."""
    from dual_arm_scheduler.learning.allocator import ppo
    from dual_arm_scheduler.learning.allocator.policy import load_policy
    from dual_arm_scheduler.methods.rl import default_model_path

    shipped, _ = load_policy(default_model_path())
    c = shipped.config
    run_dir = config.out_dir / "allocator_run"
    args = ppo.Args(run_dir=str(run_dir), costs="predicted", predictor_path=str(config.out_dir / "cost_predictor.pt"),
                    cell_config=config.cell_config, init_from=str(default_model_path()),
                    n_tasks=config.tasks_per_scenario, pool_size=config.allocator_pool, pool_refresh=0,
                    num_envs=min(64, config.allocator_pool), eval_instances=min(64, config.allocator_pool),
                    total_iterations=config.allocator_iterations, threads=config.threads,
                    d_model=c.d_model, n_heads=c.n_heads, d_coop=c.d_coop)
    ppo.train(args)
    meta = ppo.export_policy(run_dir, config.out_dir / "allocator.pt")
    return {"iterations": meta["iterations"], "train_wall_s": meta["train_wall_s"]}


def run_table(config: CalibrateConfig) -> dict:
    from dual_arm_scheduler.tools import evaluation

    sets = config.out_dir / "sets"
    common = ["--cell-config", config.cell_config, "--sets-dir", str(sets)]
    sizes = [str(n) for n in config.table_sizes]
    if evaluation.main(["make-sets", *common, "--n", *sizes, "--count", str(config.table_instances)]) != 0:
        raise CalibrationError("making this cell's benchmark sets failed (see the line above)")
    allocator = config.out_dir / "allocator.pt"
    argv = ["run", *common, "--n", *sizes, "--methods", *config.table_methods,
            "--predictor", str(config.out_dir / "cost_predictor.pt"),
            *(["--allocator", str(allocator)] if allocator.is_file() else []),
            "--loss-n", sizes[0], "--loss-instances", "10",
            "--workers", str(config.workers), *(["--ray-address", config.ray_address] if config.ray_address else []),
            "--out", str(config.out_dir / "table1")]
    if evaluation.main(argv) != 0:
        raise CalibrationError("the reduced Table I failed (see the line above)")
    return {"report": str(config.out_dir / "table1" / "report.md")}


# ---------------------------------------------------------------------------------------------
# Estimate, stamps, the run
# ---------------------------------------------------------------------------------------------
def label_probe_s_per_motion(config: CalibrateConfig) -> float:
    """Seconds per label in this cell, measured on one scenario's motions (its IK amortized as in
    the real shards)."""
    from dual_arm_scheduler.learning.predictor import labels

    settings = dataclasses.replace(label_settings(config, TRAIN_SEED), scenarios_per_shard=1)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        labels.generate_shard(settings, 0, tmp, labels.run_digest(settings))
        return (time.perf_counter() - t0) / settings.motions_per_shard


def estimate_s(config: CalibrateConfig, s_per_label: float) -> dict[str, float]:
    """Seconds each remaining stage should take here (labels from the probe, the rest from the
    measured rates above)."""
    parallel = max(1, config.workers if not config.ray_address else (os.cpu_count() or 1))
    width = config.hidden[0] / 512
    return {
        "labels_train": s_per_label * config.train_motions / parallel,
        "labels_test": s_per_label * config.test_motions / parallel,
        "train": TRAIN_S_PER_MOTION_EPOCH * width ** 2 * config.train_motions * config.epochs,
        # candidates are sampled and scored, not planned: their cost is small against the oracle's
        "labels_hard": s_per_label * config.hard_motions / parallel,
        "finetune": TRAIN_S_PER_MOTION_EPOCH * width ** 2 * (config.train_motions + config.hard_motions)
                    * config.finetune_epochs,
        "table1": TABLE_S_PER_INSTANCE_METHOD * config.table_instances * len(config.table_sizes)
                  * len(config.table_methods) / max(1, config.workers),
    }


def _stamp_path(config: CalibrateConfig, stage: str) -> Path:
    return config.out_dir / "stamps" / f"{stage}.json"


def stamped(config: CalibrateConfig, stage: str, settings: dict) -> dict | None:
    """The stamp of a finished stage with these settings, else None."""
    path = _stamp_path(config, stage)
    if not path.is_file():
        return None
    stamp = json.loads(path.read_text())
    return stamp if stamp.get("settings") == settings else None


def write_stamp(config: CalibrateConfig, stage: str, settings: dict, result: dict, seconds: float) -> None:
    path = _stamp_path(config, stage)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"settings": settings, "result": result, "seconds": round(seconds, 2)}, indent=1))
    tmp.replace(path)


def calibrate(config: CalibrateConfig, log: Callable[[str], None] = print,
              estimate_only: bool = False) -> dict[str, dict]:
    """Run every stage not yet stamped with the same settings; returns each stage's result
    (with `estimate_only`, print the estimate and stop)."""
    from dual_arm_scheduler.tools.evaluation import load_cell

    config.out_dir.mkdir(parents=True, exist_ok=True)
    cell = load_cell(config.cell_config)
    cell_hash = cell.config.config_hash()
    log(f"calibrating cell {cell_hash} ({config.cell_config}) into {config.out_dir}")
    stages = config.stages()
    todo = [s for s in stages if stamped(config, s, stage_settings(config, s, cell_hash)) is None]
    if any(s in todo for s in ("labels_train", "labels_test", "train", "labels_hard", "finetune", "table1")):
        rates = estimate_s(config, label_probe_s_per_motion(config))
        total = sum(v for s, v in rates.items() if s in todo)
        log("estimate: " + ", ".join(f"{s} {v / 60:.1f} min" for s, v in rates.items() if s in todo)
            + f"; about {total / 3600:.2f} h in all (labels from a probe in this cell)")
    if estimate_only:
        cell.close()
        return {}
    runners: dict[str, Callable[[], dict]] = {
        "check": lambda: check_cell(cell, config),
        "labels_train": lambda: run_labels(config, TRAIN_SEED, config.train_motions, "train"),
        "labels_test": lambda: run_labels(config, TEST_SEED, config.test_motions, "test"),
        "train": lambda: run_training(config),
        "labels_hard": lambda: run_labels(config, HARD_SEED, config.hard_motions, "hard", first_predictor(config)),
        "finetune": lambda: run_training(config, "finetune"),
        "report": lambda: run_report(config, cell_hash),
        "allocator": lambda: run_allocator(config),
        "table1": lambda: run_table(config),
    }
    results = {}
    for stage in stages:
        if stage == "report":
            install_predictor(config)
        settings = stage_settings(config, stage, cell_hash)
        stamp = stamped(config, stage, settings)
        if stamp is not None:
            log(f"{stage}: done earlier ({_stamp_path(config, stage)}), skipped")
            results[stage] = stamp["result"]
            continue
        if _stamp_path(config, stage).is_file():   # finished with other settings: superseded
            clear_work(config, stage)
            _stamp_path(config, stage).unlink()
        t0 = time.perf_counter()
        result = runners[stage]()
        if stage == "check":
            (config.out_dir / "cell_check.json").write_text(json.dumps(result, indent=1))
            result = {k: v for k, v in result.items() if k != "grid"}
        write_stamp(config, stage, settings, result, time.perf_counter() - t0)
        log(f"{stage}: done in {time.perf_counter() - t0:.1f} s")
        results[stage] = result
    cell.close()
    return results


def parse_args(argv: Sequence[str] | None) -> tuple[CalibrateConfig, bool]:
    d = CalibrateConfig(cell_config="", out="")
    p = argparse.ArgumentParser(prog="dual-arm-calibrate", description=__doc__.split("\n")[0])
    p.add_argument("--cell-config", required=True, help="the cell YAML")
    p.add_argument("--out", required=True, help="where the models, reports and stage stamps go")
    p.add_argument("--train-motions", type=int, default=d.train_motions)
    p.add_argument("--test-motions", type=int, default=d.test_motions)
    p.add_argument("--tasks-per-scenario", type=int, default=d.tasks_per_scenario)
    p.add_argument("--scenarios-per-shard", type=int, default=d.scenarios_per_shard)
    p.add_argument("--motions-per-scenario", type=int, default=d.motions_per_scenario)
    p.add_argument("--epochs", type=int, default=d.epochs)
    p.add_argument("--hidden", default=",".join(map(str, d.hidden)), help="predictor hidden widths")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--threads", type=int, default=d.threads, help="torch threads")
    p.add_argument("--workers", type=int, default=d.workers, help="label and benchmark processes")
    p.add_argument("--ray-address", default="", help="label and benchmark on this Ray cluster")
    p.add_argument("--reach-grid", type=int, default=d.reach_grid, help="grid points per side of the region")
    p.add_argument("--hard-motions", type=int, default=d.hard_motions,
                   help="hard-example step: label N motions the first predictor is least sure of, and "
                        "fine-tune it on all labels (0: no such step)")
    p.add_argument("--hard-candidates", type=int, default=d.hard_candidates,
                   help="motions sampled per hard-example label")
    p.add_argument("--finetune-epochs", type=int, default=d.finetune_epochs,
                   help="epochs of the fine-tuning on random and hard labels")
    p.add_argument("--allocator-iterations", type=int, default=0,
                   help="PPO iterations fine-tuning the RL allocator on this cell (0: keep the shipped one)")
    p.add_argument("--allocator-pool", type=int, default=d.allocator_pool, help="PPO training instances")
    p.add_argument("--table-sizes", type=int, nargs="+", default=list(d.table_sizes))
    p.add_argument("--table-instances", type=int, default=d.table_instances)
    p.add_argument("--table-methods", nargs="+", default=list(d.table_methods))
    p.add_argument("--estimate-only", action="store_true", help="print the time estimate and stop")
    a = p.parse_args(argv)
    try:
        hidden = tuple(int(h) for h in a.hidden.split(","))
    except ValueError:
        p.error(f"--hidden must be comma-separated integers, got {a.hidden!r}")
    for name in ("train_motions", "test_motions", "epochs", "workers", "reach_grid", "table_instances",
                 "finetune_epochs"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1, got {getattr(a, name)}")
    if a.hard_motions < 0:
        p.error(f"--hard-motions must be >= 0, got {a.hard_motions}")
    if a.hard_candidates < 2:
        p.error(f"--hard-candidates must be at least 2, got {a.hard_candidates}")
    if not Path(a.cell_config).is_file():
        p.error(f"--cell-config {a.cell_config} does not exist")
    return CalibrateConfig(
        cell_config=str(Path(a.cell_config).resolve()), out=a.out, train_motions=a.train_motions,
        test_motions=a.test_motions, tasks_per_scenario=a.tasks_per_scenario,
        scenarios_per_shard=a.scenarios_per_shard, motions_per_scenario=a.motions_per_scenario, epochs=a.epochs,
        hidden=hidden, batch_size=a.batch_size, threads=a.threads, workers=a.workers, ray_address=a.ray_address,
        reach_grid=a.reach_grid, hard_motions=a.hard_motions, hard_candidates=a.hard_candidates,
        finetune_epochs=a.finetune_epochs, allocator_iterations=a.allocator_iterations,
        allocator_pool=a.allocator_pool,
        table_sizes=tuple(a.table_sizes), table_instances=a.table_instances,
        table_methods=tuple(a.table_methods)), a.estimate_only


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of `dual-arm-calibrate`."""
    config, estimate_only = parse_args(argv)
    try:
        results = calibrate(config, estimate_only=estimate_only)
        if estimate_only:
            return 0
    except ValueError as exc:   # CalibrationError, labels of other settings, a bad label setting
        print(f"dual-arm-calibrate: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"out": config.out, **{s: r for s, r in results.items() if s != "check"}}, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
