"""Label generation with the real oracle (CLI, manifest, resume, determinism) and training on it.

One small dataset (2 shards x 60 motions, a few seconds of oracle time) is generated once for
the module; training on it must lower the loss at least 3-fold (stated factor), and an
interrupted-then-resumed training run must end where an uninterrupted one does.
"""

from __future__ import annotations

import csv
import json
import os

import numpy as np
import pytest
import torch

from dual_arm_scheduler.learning.predictor import labels, report
from dual_arm_scheduler.learning.predictor.dataset import MANIFEST_NAME, load_dataset, read_shard
from dual_arm_scheduler.learning.predictor.features import MotionLayout
from dual_arm_scheduler.learning.predictor.model import load_checkpoint
from dual_arm_scheduler.learning.predictor.train import main as train_main

SMALL = ["--num-motions", "120", "--scenarios-per-shard", "1", "--motions-per-scenario", "60", "--seed", "3",
         "--tasks-per-scenario", "6", "--no-progress"]
LOSS_FACTOR = 3.0  # training must divide the initial loss by at least this


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("labels") / "small"
    assert labels.main(["--out", str(out), "--workers", "2", *SMALL]) == 0
    return out


def test_manifest_records_inputs_labels_seeds_and_settings(dataset):
    manifest = json.loads((dataset / MANIFEST_NAME).read_text())
    from dual_arm_sim.cell import load_cell_config

    assert manifest["total_motions"] == 120 and len(manifest["shards"]) == 2
    assert manifest["cell_hash"] == load_cell_config().config_hash()
    assert manifest["input_names"] == MotionLayout(6).names()
    assert manifest["settings"]["seed"] == 3 and manifest["oracle_config"]["planner"]
    assert manifest["oracle_code_hash"] == labels.oracle_code_hash()
    assert [s["scenario_seeds"] for s in manifest["shards"]] == [[30_000_000, 30_000_000], [30_001_000, 30_001_000]]
    data, _ = load_dataset([dataset])
    assert len(data) == 120
    assert np.all(np.isfinite(data.duration_s[data.feasible])) and np.all(np.isnan(data.duration_s[~data.feasible]))
    assert np.all(data.duration_s[data.feasible] > 0)
    layout = MotionLayout(6)
    moved = data.x[:, layout.q_goal] != data.x[:, layout.q_start]
    assert moved.any(axis=1).all(), "never both arms idle"
    idle_arm = ~moved[:, :6].any(axis=1) | ~moved[:, 6:].any(axis=1)
    assert idle_arm.any(), "idle arms are sampled"
    transfer = data.sample_type == 1
    assert data.x[transfer][:, layout.held].any(axis=1).all() and not data.x[~transfer][:, layout.held].any()


def test_resume_skips_finished_shards_and_rejects_other_settings(dataset, capsys):
    first = dataset / "shard_00000.npz"
    second = dataset / "shard_00001.npz"
    mtime = first.stat().st_mtime_ns
    kept = read_shard(second)[0]
    second.unlink()
    assert labels.main(["--out", str(dataset), "--workers", "1", *SMALL]) == 0
    assert first.stat().st_mtime_ns == mtime, "a finished shard was regenerated"
    again = read_shard(second)[0]
    np.testing.assert_array_equal(again.x, kept.x)  # deterministic by seed
    straight = ~kept.used_planner & ~again.used_planner  # OMPL outcomes depend on its time budget
    np.testing.assert_array_equal(again.feasible[straight], kept.feasible[straight])
    np.testing.assert_allclose(again.duration_s[straight], kept.duration_s[straight], rtol=1e-6)
    capsys.readouterr()
    assert labels.main(["--out", str(dataset), "--p-idle", "0.3", *SMALL]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith("dual-arm-labels:") and "other settings" in line


def test_a_shard_refuses_an_oracle_changed_since_the_run_started(tmp_path):
    settings = labels.LabelSettings(seed=3, scenarios_per_shard=1, motions_per_scenario=2)
    with pytest.raises(RuntimeError, match="changed since the run started"):
        labels.generate_shard(settings, 0, str(tmp_path), "0123456789abcdef")
    assert not list(tmp_path.iterdir())


def test_bad_label_arguments_get_their_message(tmp_path, capsys):
    with pytest.raises(SystemExit):
        labels.main(["--out", str(tmp_path), "--num-motions", "0"])
    assert "--num-motions must be positive" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        labels.main(["--out", str(tmp_path), "--num-motions", "10", "--p-idle", "1.5"])
    assert "p_idle must be a probability" in capsys.readouterr().err


def _log(run) -> list[dict]:
    with open(run / "log.csv") as fh:
        return list(csv.DictReader(fh))


def test_training_lowers_the_loss_and_resumes(dataset, tmp_path, capsys):
    args = ["--data", str(dataset), "--epochs", "30", "--batch-size", "32", "--lr", "2e-3", "--val-fraction", "0.2",
            "--threads", "1"]
    full = tmp_path / "full"
    assert train_main([*args, "--out", str(full)]) == 0
    log = _log(full)
    assert [int(r["epoch"]) for r in log] == list(range(31))
    initial, final = float(log[0]["train_loss"]), float(log[-1]["train_loss"])
    assert final * LOSS_FACTOR <= initial, f"loss {initial:.4f} -> {final:.4f}: not {LOSS_FACTOR}x lower"
    net, info = load_checkpoint(full / "best.pt")
    assert tuple(net.config.hidden) == (512, 512, 512)
    assert info.metadata["train_motions"] + info.metadata["val_motions"] == 120

    cut = tmp_path / "cut"
    assert train_main([*args, "--out", str(cut), "--stop-after", "12"]) == 0
    assert len(_log(cut)) == 13
    assert train_main([*args, "--out", str(cut), "--resume"]) == 0
    assert [r["epoch"] for r in _log(cut)] == [r["epoch"] for r in log]
    a = torch.load(full / "train_state.pt", weights_only=False)["model"]["state_dict"]
    b = torch.load(cut / "train_state.pt", weights_only=False)["model"]["state_dict"]
    for key in a:
        torch.testing.assert_close(a[key], b[key], rtol=1e-4, atol=1e-5)
    capsys.readouterr()
    assert train_main([*args[:-2], "--threads", "2", "--out", str(cut), "--resume"]) == 2
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert line.startswith("dual-arm-train-predictor:") and "other settings" in line

    # the held-out report, written into a model card between its markers
    small = tmp_path / "small64"
    assert train_main([*args[:2], "--hidden", "64,64", "--epochs", "3", "--out", str(small)]) == 0
    card = tmp_path / "card.md"
    card.write_text(f"# Card\n\n{report.CARD_BEGIN}\nthe stale block\n{report.CARD_END}\n\ntail\n")
    out = tmp_path / "report.md"
    assert report.main(["--model", str(full / "best.pt"), "--ablation", str(small / "best.pt"), "--test", str(dataset),
                        "--train", str(dataset), "--out", str(out), "--card", str(card), "--threads", "1"]) == 0
    text = out.read_text()
    for row in ("learned MLP 3x512", "learned MLP 2x64", "Euclidean distance", "Joint-space distance"):
        assert f"| {row}" in text
    assert "Held-out label set: seed 3: 120 motions in 2 shards" in text
    new_card = card.read_text()
    assert "the stale block" not in new_card and "| learned MLP 3x512" in new_card and new_card.endswith("tail\n")


def test_ray_runs_the_same_shards(dataset, tmp_path):
    """--ray-address on a local Ray instance gives the same labels as the process pool."""
    pytest.importorskip("ray")
    import ray

    out = tmp_path / "ray"
    os.environ.setdefault("RAY_DISABLE_USAGE_STATS", "1")
    try:
        assert labels.main(["--out", str(out), "--ray-address", "local", *SMALL]) == 0
    finally:
        ray.shutdown()
    for name in ("shard_00000.npz", "shard_00001.npz"):
        a, b = read_shard(dataset / name)[0], read_shard(out / name)[0]
        np.testing.assert_array_equal(a.x, b.x)
        straight = ~a.used_planner & ~b.used_planner  # OMPL outcomes depend on its time budget
        assert straight.mean() > 0.5
        np.testing.assert_array_equal(a.feasible[straight], b.feasible[straight])
        np.testing.assert_allclose(a.duration_s[straight], b.duration_s[straight], rtol=1e-6)
