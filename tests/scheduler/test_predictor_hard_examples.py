"""The hard-example step: labels go to the motions a trained predictor is least sure of.

A small dataset and a tiny predictor trained on it (seconds) score the candidates; the shard made
with it must hold motions nearer the predictor's feasibility boundary than a plain shard of the
same seed, whose motions are among its candidates. Its hash names the model by content, a model of
another cell is refused up front, and fine-tuning starts from the given weights.
"""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from cell_configs import write_closer_cell
from dual_arm_scheduler.learning.predictor import labels
from dual_arm_scheduler.learning.predictor.dataset import read_shard
from dual_arm_scheduler.learning.predictor.hard_examples import most_uncertain
from dual_arm_scheduler.learning.predictor.inference import CostPredictor
from dual_arm_scheduler.learning.predictor.model import load_checkpoint
from dual_arm_scheduler.learning.predictor.train import TrainConfig, build_net, start_from
from dual_arm_scheduler.learning.predictor.train import main as train_main

SEED = 4
SMALL = ["--scenarios-per-shard", "1", "--motions-per-scenario", "40", "--seed", str(SEED),
         "--tasks-per-scenario", "6", "--no-progress", "--workers", "1"]


@pytest.fixture(scope="module")
def scorer(tmp_path_factory):
    """(labels directory, a 2 x 64 predictor trained on them): random labels of the default cell."""
    root = tmp_path_factory.mktemp("hard")
    data = root / "plain"
    assert labels.main(["--out", str(data), "--num-motions", "80", *SMALL]) == 0
    run = root / "run"
    assert train_main(["--data", str(data), "--out", str(run), "--hidden", "64,64", "--epochs", "5",
                       "--batch-size", "16", "--val-fraction", "0.3", "--threads", "1"]) == 0
    return data, run / "best.pt"


def test_most_uncertain_keeps_the_probabilities_nearest_one_half_in_index_order():
    p = np.array([0.9, 0.5, 0.1, 0.45, 0.58, 0.7])
    np.testing.assert_array_equal(most_uncertain(p, 3), [1, 3, 4])
    np.testing.assert_array_equal(most_uncertain(p, 1), [1])
    np.testing.assert_array_equal(most_uncertain(np.array([0.6, 0.4]), 1), [0])   # a tie: the earlier
    with pytest.raises(ValueError, match="keep must be in 1..6"):
        most_uncertain(p, 7)
    with pytest.raises(ValueError, match="one-dimensional"):
        most_uncertain(p.reshape(2, 3), 1)


def test_the_settings_hash_names_the_scoring_model_by_content(scorer, tmp_path):
    _, model = scorer
    plain = labels.LabelSettings(seed=SEED)
    args = ("cell", {"oracle": 1}, "code")
    assert labels.settings_hash(plain, *args) == labels.settings_hash(
        labels.LabelSettings(seed=SEED, hard_example_candidates=3), *args), "unused fields changed a plain hash"
    copy = tmp_path / "copy.pt"
    shutil.copyfile(model, copy)
    hard = labels.settings_hash(labels.LabelSettings(seed=SEED, hard_example_model=str(model)), *args)
    assert hard != labels.settings_hash(plain, *args)
    assert hard == labels.settings_hash(labels.LabelSettings(seed=SEED, hard_example_model=str(copy)), *args)
    other = tmp_path / "other.pt"
    other.write_bytes(model.read_bytes() + b"\0")
    assert hard != labels.settings_hash(labels.LabelSettings(seed=SEED, hard_example_model=str(other)), *args)
    with pytest.raises(ValueError, match="does not exist"):
        labels.LabelSettings(hard_example_model=str(tmp_path / "none.pt"))
    with pytest.raises(ValueError, match="hard_example_candidates must be >= 2"):
        labels.LabelSettings(hard_example_candidates=1)


def test_a_hard_example_shard_labels_the_motions_nearest_the_boundary(scorer, tmp_path):
    data, model = scorer
    hard = tmp_path / "hard"
    assert labels.main(["--out", str(hard), "--num-motions", "40", "--hard-example-model", str(model),
                        "--hard-example-candidates", "6", *SMALL]) == 0
    manifest = json.loads((hard / "manifest.json").read_text())
    assert manifest["settings"]["hard_example_model"] == str(model.resolve())
    assert manifest["total_motions"] == 40
    chosen = read_shard(hard / "shard_00000.npz")[0]
    # the plain shard of this seed drew its 40 motions first from the same stream: they are among
    # the 240 candidates, so the chosen 40 are at least as near the boundary, motion for motion
    first = read_shard(data / "shard_00000.npz")[0]
    predictor = CostPredictor.load(model, precision="float32")
    hard_margin = np.sort(np.abs(predictor.predict_rows(chosen.x)[0] - 0.5))
    plain_margin = np.sort(np.abs(predictor.predict_rows(first.x)[0] - 0.5))
    assert np.all(hard_margin <= plain_margin + 1e-6)
    assert hard_margin.mean() < plain_margin.mean()
    # labelled by the oracle like any other shard: durations exactly where feasible
    assert np.all(np.isfinite(chosen.duration_s[chosen.feasible]))
    assert np.all(np.isnan(chosen.duration_s[~chosen.feasible]))


def test_a_scoring_model_of_another_cell_is_refused_in_one_line(scorer, tmp_path, capsys):
    _, model = scorer
    closer = write_closer_cell(tmp_path)
    out = tmp_path / "closer"
    assert labels.main(["--out", str(out), "--num-motions", "40", "--cell-config", str(closer),
                        "--hard-example-model", str(model), *SMALL]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dual-arm-labels:") and "dual-arm-calibrate" in lines[0]
    assert not list(out.glob("shard_*.npz"))


def test_fine_tuning_starts_from_the_given_weights(scorer, tmp_path, capsys):
    data, model = scorer
    manifest = json.loads((data / "manifest.json").read_text())
    net = build_net(TrainConfig(data=(str(data),), out=str(tmp_path), hidden=(64, 64)), manifest)
    start_from(net, str(model))
    trained, _ = load_checkpoint(model)
    for key, value in trained.state_dict().items():
        torch.testing.assert_close(net.state_dict()[key], value)
    wide = build_net(TrainConfig(data=(str(data),), out=str(tmp_path), hidden=(32,)), manifest)
    with pytest.raises(ValueError, match="another architecture"):
        start_from(wide, str(model))
    assert train_main(["--data", str(data), "--out", str(tmp_path / "wrong"), "--hidden", "32", "--epochs", "1",
                       "--init-from", str(model), "--threads", "1"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1].startswith("dual-arm-train-predictor:") and "another architecture" in lines[-1]
