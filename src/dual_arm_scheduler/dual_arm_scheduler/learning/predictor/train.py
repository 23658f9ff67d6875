"""Training CLI of the cost predictor: progress bar, CSV log, checkpoints every epoch, resume.

    dual-arm-train-predictor --data data/labels/train --out runs/predictor [--hidden 512,512,512]

Writes into --out: `log.csv` (one row per epoch: losses, validation metrics, learning rate, time),
`train_state.pt` (everything needed to resume), `best.pt` (the self-contained predictor checkpoint
with the best validation score so far) and `args.json`. The validation split is by scenario (no
scenario contributes to both sides), drawn from --seed, so a resumed run sees the same split.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from dual_arm_scheduler.learning.predictor.dataset import MotionDataset, load_dataset
from dual_arm_scheduler.learning.predictor.metrics import prediction_metrics
from dual_arm_scheduler.learning.predictor.kinematics import FK_POINT_SETS, TwoArmFK, chains_from_cell_config
from dual_arm_scheduler.learning.predictor.model import (
    CheckpointInfo,
    CostPredictorNet,
    PredictorConfig,
    checkpoint_dict,
    load_checkpoint,
    net_from_checkpoint_dict,
)

LOG_FIELDS = (
    "epoch",
    "step",
    "train_loss",
    "train_bce",
    "train_straight_bce",
    "train_mse",
    "val_loss",
    "val_feasibility_accuracy",
    "val_false_feasible_rate",
    "val_rel_duration_error",
    "val_spearman",
    "lr",
    "elapsed_s",
)


@dataclass(frozen=True)
class TrainConfig:
    """Hyper-parameters of one training run (saved beside the checkpoints)."""

    data: tuple[str, ...]
    out: str
    hidden: tuple[int, ...] = (512, 512, 512)
    kinematics: bool = True  # FK inter-arm distance features (see kinematics.py)
    fk_points: str = "dense"  # kinematics.FK_POINT_SETS
    epochs: int = 40
    batch_size: int = 1024
    lr: float = 1e-3
    weight_decay: float = 1e-5
    duration_weight: float = 1.0  # weight of the duration MSE against the feasibility BCE
    val_fraction: float = 0.05
    max_motions: int | None = None
    seed: int = 0
    threads: int = 2
    cell_config: str | None = None  # the labels' cell YAML (None: the path their manifest records)
    init_from: str | None = None  # fine-tune: start from this checkpoint's weights and normalization

    def __post_init__(self) -> None:
        if self.epochs <= 0 or self.batch_size <= 0:
            raise ValueError("epochs and batch_size must be positive")
        if not 0.0 < self.val_fraction < 0.5:
            raise ValueError(f"val_fraction must be in (0, 0.5), got {self.val_fraction}")
        if self.lr <= 0:
            raise ValueError(f"lr must be positive, got {self.lr}")


def split_by_scenario(data: MotionDataset, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Row indices (train, val) with whole scenarios on one side, so validation measures
    generalization to unseen scenarios rather than to neighbouring motions of the same one."""
    seeds = np.unique(data.scenario_seed)
    rng = np.random.default_rng(seed)
    n_val = max(1, int(round(val_fraction * seeds.size)))
    val_seeds = rng.choice(seeds, size=n_val, replace=False)
    is_val = np.isin(data.scenario_seed, val_seeds)
    return np.flatnonzero(~is_val), np.flatnonzero(is_val)


def build_net(config: TrainConfig, manifest: dict) -> CostPredictorNet:
    net_config = PredictorConfig(n_joints=int(manifest["n_joints"]), hidden=tuple(config.hidden),
                                 kinematics=config.kinematics, fk_points=config.fk_points)
    fk = _fk_for(manifest, config.cell_config) if config.kinematics else None
    return CostPredictorNet(net_config, manifest["velocity_limits"], manifest["acceleration_limits"], fk)


def _fk_for(manifest: dict, cell_path: str | None = None) -> TwoArmFK:
    """The FK chain of the cell the labels were made in (`cell_path`, else the config file their
    manifest names; checked by hash)."""
    from dual_arm_sim.cell import load_cell_config

    path = cell_path or manifest["settings"].get("cell_config")
    cell_config = load_cell_config(path)
    if cell_config.config_hash() != manifest["cell_hash"]:
        raise ValueError(
            f"the labels were made in cell {manifest['cell_hash']}, but the cell config "
            f"{path or '(default)'} hashes to {cell_config.config_hash()}: give the labels' cell YAML "
            "with --cell-config, train with --no-kinematics, or regenerate the labels"
        )
    return TwoArmFK.from_chains(chains_from_cell_config(cell_config))


def start_from(net: CostPredictorNet, path: str) -> None:
    """Load a checkpoint's weights and input normalization into `net` (fine-tuning keeps the
    features the weights were learned on); one of another architecture is refused."""
    loaded, _ = load_checkpoint(path)
    try:
        net.load_state_dict(loaded.state_dict())
    except RuntimeError as exc:
        raise ValueError(f"--init-from {path} is a predictor of another architecture than this run's "
                         f"({str(exc).splitlines()[0]})") from None


def loss_terms(net: CostPredictorNet, feats: torch.Tensor, feasible: torch.Tensor, planner: torch.Tensor,
               target: torch.Tensor):
    """(BCE of feasibility over all rows, BCE of "straight" over feasible rows, MSE of the
    normalized log-residual over feasible rows that needed the planner); feats = net.features(x)."""
    logit, straight, residual = net.head(feats)
    zero = torch.zeros((), dtype=feats.dtype)
    bce = F.binary_cross_entropy_with_logits(logit, feasible.float())
    bce_straight = F.binary_cross_entropy_with_logits(straight[feasible], (~planner[feasible]).float()) if bool(
        feasible.any()) else zero
    planned = feasible & planner
    mse = F.mse_loss(residual[planned], target[planned]) if bool(planned.any()) else zero
    return bce, bce_straight, mse


@torch.no_grad()
def evaluate(net: CostPredictorNet, data: MotionDataset, duration_weight: float, batch_size: int = 8192) -> dict:
    """Validation loss and the paper's metrics on `data`."""
    net.eval()
    x = torch.from_numpy(data.x)
    feasible = torch.from_numpy(data.feasible)
    planner = torch.from_numpy(data.used_planner)
    duration = torch.from_numpy(np.nan_to_num(data.duration_s, nan=1.0))
    probs, preds, losses = [], [], []
    for start in range(0, len(data), batch_size):
        sl = slice(start, start + batch_size)
        target = net.target_from_duration(x[sl], duration[sl])
        bce, bce_straight, mse = loss_terms(net, net.features(x[sl]), feasible[sl], planner[sl], target)
        losses.append(float(bce + bce_straight + duration_weight * mse) * (x[sl].shape[0]))
        p, d = net.predict(x[sl])
        probs.append(p.numpy())
        preds.append(d.numpy())
    metrics = prediction_metrics(data.feasible, np.concatenate(probs), data.duration_s, np.concatenate(preds))
    metrics["loss"] = sum(losses) / max(1, len(data))
    return metrics


def _log_initial(net: CostPredictorNet, train_data: MotionDataset, val_data: MotionDataset, config: TrainConfig,
                 out: Path) -> None:
    """Row 'epoch 0' of the log: the losses of the untrained network (what training improves on)."""
    sample = train_data.subset(np.arange(min(len(train_data), 20000)))
    before = evaluate(net, sample, config.duration_weight)
    val = evaluate(net, val_data, config.duration_weight)
    with open(out / "log.csv", "a", newline="") as fh:
        csv.writer(fh).writerow([0, 0, before["loss"], "", "", "", val["loss"], val["feasibility_accuracy"],
                                 val["false_feasible_rate"], val["rel_duration_error"], val["spearman"], 0.0, 0.0])


def _score(metrics: dict) -> float:
    """Model selection: validation loss (lower is better)."""
    return metrics["loss"]


def train(config: TrainConfig, resume: bool = False, show_progress: bool = True, stop_after: int | None = None) -> dict:
    """Train (or resume) a predictor; returns the best validation metrics.

    `stop_after`: run at most this many epochs in this call (then resume later): training in
    slices on a shared machine, and how the resume test interrupts a run.
    """
    torch.set_num_threads(config.threads)
    out = Path(config.out)
    out.mkdir(parents=True, exist_ok=True)
    data, manifests = load_dataset(list(config.data), max_motions=config.max_motions)
    manifest = manifests[0]
    train_idx, val_idx = split_by_scenario(data, config.val_fraction, config.seed)
    train_data, val_data = data.subset(train_idx), data.subset(val_idx)
    state_path = out / "train_state.pt"

    torch.manual_seed(config.seed)
    net = build_net(config, manifest)
    x = torch.from_numpy(train_data.x)
    feasible = torch.from_numpy(train_data.feasible)
    duration = torch.from_numpy(np.nan_to_num(train_data.duration_s, nan=1.0))
    planner = torch.from_numpy(train_data.used_planner)
    net.fit_normalization(x, feasible, torch.from_numpy(train_data.duration_s), planner)
    if config.init_from is not None:
        start_from(net, config.init_from)
    optimizer = torch.optim.AdamW(net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    steps_per_epoch = math.ceil(len(train_data) / config.batch_size)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=config.lr, total_steps=config.epochs * steps_per_epoch, pct_start=0.1
    )
    start_epoch, step, elapsed_s, best = 0, 0, 0.0, None
    generator = torch.Generator().manual_seed(config.seed)
    if resume and state_path.is_file():
        state = torch.load(state_path, map_location="cpu", weights_only=False)
        if state["config"] != asdict(config):
            raise ValueError(f"{state_path} was written with other settings; use a new --out or the same arguments")
        loaded, _ = net_from_checkpoint_dict(state["model"])
        net.load_state_dict(loaded.state_dict())
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        generator.set_state(state["generator"])
        start_epoch, step, elapsed_s, best = state["epoch"] + 1, state["step"], state["elapsed_s"], state["best"]
    elif resume:
        raise FileNotFoundError(f"--resume given but {state_path} does not exist")
    else:
        (out / "args.json").write_text(json.dumps(asdict(config), indent=1))
        with open(out / "log.csv", "w", newline="") as fh:
            csv.writer(fh).writerow(LOG_FIELDS)

    info = CheckpointInfo(
        cell_hash=str(manifest.get("cell_hash", "")),
        metadata={
            "train_config": asdict(config),
            "train_motions": int(len(train_data)),
            "val_motions": int(len(val_data)),
            "loaded_motions": int(len(data)),
            "datasets": [
                {"settings": m.get("settings"), "shards_used": m.get("loaded_shards"), "cell_hash": m.get("cell_hash"),
                 "oracle_code_hash": m.get("oracle_code_hash")}
                for m in manifests
            ],
        },
    )
    target_all = net.target_from_duration(x, duration)
    with torch.no_grad():  # the features are fixed functions of the rows: compute them once
        feats_all = torch.cat([net.features(x[k : k + 8192]) for k in range(0, len(x), 8192)])
    if start_epoch == 0:
        _log_initial(net, train_data, val_data, config, out)
    end_epoch = config.epochs if stop_after is None else min(config.epochs, start_epoch + stop_after)
    for epoch in range(start_epoch, end_epoch):
        t0 = time.perf_counter()
        net.train()
        order = torch.randperm(len(train_data), generator=generator)
        sums = np.zeros(4)
        bar = tqdm(range(steps_per_epoch), desc=f"epoch {epoch + 1}/{config.epochs}", disable=not show_progress,
                   unit="batch", mininterval=2.0)
        for b in bar:
            idx = order[b * config.batch_size : (b + 1) * config.batch_size]
            bce, bce_straight, mse = loss_terms(net, feats_all[idx], feasible[idx], planner[idx], target_all[idx])
            loss = bce + bce_straight + config.duration_weight * mse
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            step += 1
            sums += np.array([loss.item(), bce.item(), bce_straight.item(), mse.item()]) * idx.numel()
            if b % 20 == 0:
                bar.set_postfix(loss=f"{loss.item():.4f}")
        sums /= len(train_data)
        val = evaluate(net, val_data, config.duration_weight)
        elapsed_s += time.perf_counter() - t0
        row = [epoch + 1, step, *sums, val["loss"], val["feasibility_accuracy"], val["false_feasible_rate"],
               val["rel_duration_error"], val["spearman"], scheduler.get_last_lr()[0], round(elapsed_s, 2)]
        with open(out / "log.csv", "a", newline="") as fh:
            csv.writer(fh).writerow(row)
        if best is None or _score(val) < _score(best):
            best = dict(val, epoch=epoch + 1)
            info.metadata["best_val"] = best
            info.metadata["training_time_s"] = elapsed_s
            torch.save(checkpoint_dict(net, info), out / "best.pt.tmp")
            (out / "best.pt.tmp").replace(out / "best.pt")
        if show_progress:
            tqdm.write(
                f"epoch {epoch + 1}: train {sums[0]:.4f}  val {val['loss']:.4f}  acc {val['feasibility_accuracy']:.4f}"
                f"  rel.err {val['rel_duration_error']:.4f}  spearman {val['spearman']:.4f}"
            )
        state = {
            "config": asdict(config),
            "model": checkpoint_dict(net, info),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "generator": generator.get_state(),
            "epoch": epoch,
            "step": step,
            "elapsed_s": elapsed_s,
            "best": best,
        }
        torch.save(state, out / "train_state.pt.tmp")
        (out / "train_state.pt.tmp").replace(state_path)
    return best or {}


def parse_args(argv: list[str] | None) -> tuple[TrainConfig, bool, int | None]:
    parser = argparse.ArgumentParser(prog="dual-arm-train-predictor", description=__doc__.split("\n")[0])
    parser.add_argument("--data", nargs="+", required=True, help="label dataset directories (manifest.json inside)")
    parser.add_argument("--out", required=True, help="run directory for log.csv and checkpoints")
    parser.add_argument("--hidden", default="512,512,512", help="hidden layer widths, comma-separated")
    parser.add_argument("--no-kinematics", action="store_true", help="joint-space features only (no FK distances)")
    parser.add_argument("--fk-points", default="dense", choices=FK_POINT_SETS,
                        help="arm points of the FK distances: joint frames only, or with link midpoints")
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--batch-size", type=int, default=1024)
    parser.add_argument("--lr", type=float, default=1e-3, help="peak learning rate of the one-cycle schedule")
    parser.add_argument("--weight-decay", type=float, default=1e-5)
    parser.add_argument("--duration-weight", type=float, default=1.0)
    parser.add_argument("--val-fraction", type=float, default=0.05)
    parser.add_argument("--max-motions", type=int, default=None, help="use only the first N motions")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--resume", action="store_true", help="continue from OUT/train_state.pt")
    parser.add_argument("--cell-config", default=None,
                        help="the labels' cell YAML (default: the path their manifest records)")
    parser.add_argument("--stop-after", type=int, default=None, help="run at most N epochs now (resume later)")
    parser.add_argument("--init-from", default=None, help="fine-tune: start from this predictor checkpoint")
    args = parser.parse_args(argv)
    try:
        hidden = tuple(int(h) for h in args.hidden.split(","))
    except ValueError:
        parser.error(f"--hidden must be comma-separated integers, got {args.hidden!r}")
    config = TrainConfig(
        data=tuple(args.data), out=args.out, hidden=hidden, kinematics=not args.no_kinematics, fk_points=args.fk_points,
        epochs=args.epochs, batch_size=args.batch_size,
        lr=args.lr, weight_decay=args.weight_decay, duration_weight=args.duration_weight,
        val_fraction=args.val_fraction, max_motions=args.max_motions, seed=args.seed, threads=args.threads,
        cell_config=args.cell_config, init_from=args.init_from,
    )
    return config, args.resume, args.stop_after


def main(argv: list[str] | None = None) -> int:
    config, resume, stop_after = parse_args(argv)
    try:
        best = train(config, resume=resume, stop_after=stop_after)
    except (ValueError, FileNotFoundError) as exc:   # data of two cells, a bad --init-from or --resume
        print(f"dual-arm-train-predictor: {exc}", file=sys.stderr)
        return 2
    print(json.dumps({"best_val": best}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
