"""The predictor checkpoint's input/output contract, for a fresh network and for the shipped model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from dual_arm_scheduler.learning.predictor.features import TRANSFER, TRANSIT, MotionLayout, encode_motions
from dual_arm_scheduler.learning.predictor.model import (
    CostPredictorNet,
    PredictorConfig,
    CheckpointInfo,
    load_checkpoint,
    save_checkpoint,
)

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "src/dual_arm_scheduler/models/cost_predictor.pt"
VEL, ACC = np.full(12, 3.14), np.full(12, 6.0)


def random_rows(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    held = rng.random((n, 2)) < 0.5
    kind = np.where(held.any(axis=1), TRANSFER, TRANSIT)
    return encode_motions(MotionLayout(6), rng.uniform(-2, 2, (n, 12)), rng.uniform(-2, 2, (n, 12)), held,
                          np.full((n, 2, 3), 0.05), kind)


def test_layout_names_and_encoding():
    layout = MotionLayout(6)
    names = layout.names()
    assert layout.dim == 33 == len(names)
    assert names[0] == "q_start_left_j1" and names[12] == "q_goal_left_j1" and names[-1] == "kind_transfer"
    rows = encode_motions(layout, np.ones((1, 12)), np.zeros((1, 12)), np.array([[True, False]]),
                          np.full((1, 2, 3), 0.05), np.array([TRANSFER]))
    assert rows[0, layout.held].tolist() == [1.0, 0.0]
    assert rows[0, layout.box_size].tolist() == pytest.approx([0.05] * 3 + [0.0] * 3)  # idle arm: no box
    assert rows[0, layout.kind] == 1.0
    with pytest.raises(ValueError, match=r"q_goal has shape \(1, 11\), expected \(1, 12\)"):
        encode_motions(layout, np.ones((1, 12)), np.zeros((1, 11)), np.zeros((1, 2), bool),
                       np.zeros((1, 2, 3)), np.zeros(1))


def test_checkpoint_is_self_contained(tmp_path):
    torch.manual_seed(0)
    net = CostPredictorNet(PredictorConfig(), VEL, ACC)
    x = torch.from_numpy(random_rows(256))
    feasible = torch.rand(256) < 0.7
    duration = net.lower_bound_s(x) * (1.0 + torch.rand(256))
    net.fit_normalization(x, feasible, duration)
    assert not torch.allclose(net.feature_std, torch.ones_like(net.feature_std))
    save_checkpoint(tmp_path / "m.pt", net, CheckpointInfo(cell_hash="abc", metadata={"note": "test"}))
    loaded, info = load_checkpoint(tmp_path / "m.pt")  # weights_only: no code in the file
    assert info.cell_hash == "abc" and info.metadata["note"] == "test"
    p0, d0 = net.eval().predict(x)
    p1, d1 = loaded.predict(x)
    torch.testing.assert_close(p0, p1)
    torch.testing.assert_close(d0, d1)
    assert p1.shape == d1.shape == (256,)
    assert torch.all((p1 >= 0) & (p1 <= 1)) and torch.all(d1 > 0)
    # the duration head round-trips through its normalized target
    target = loaded.target_from_duration(x, duration)
    torch.testing.assert_close(loaded.duration_from_output(x, target), duration, rtol=1e-5, atol=1e-6)


def test_lower_bound_is_the_slowest_joint_rest_to_rest_time():
    net = CostPredictorNet(PredictorConfig(hidden=(8,)), VEL, ACC)
    rows = np.zeros((2, 33), np.float32)
    rows[0, 12] = 0.5  # short move: triangle profile, t = 2 sqrt(d / a)
    rows[1, 12 + 7] = 3.0  # long move: trapezoid, t = d / v + v / a
    t = net.lower_bound_s(torch.from_numpy(rows)).numpy()
    assert t[0] == pytest.approx(2 * np.sqrt(0.5 / 6.0), rel=1e-5)
    assert t[1] == pytest.approx(3.0 / 3.14 + 3.14 / 6.0, rel=1e-5)


def test_bad_checkpoints_and_configs_get_their_message(tmp_path):
    torch.save({"format": "something else"}, tmp_path / "x.pt")
    with pytest.raises(ValueError, match="not a dual_arm_cost_predictor checkpoint"):
        load_checkpoint(tmp_path / "x.pt")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint(tmp_path / "none.pt")
    with pytest.raises(ValueError, match="hidden must be a non-empty list of positive widths"):
        PredictorConfig(hidden=())
    with pytest.raises(ValueError, match="limits need 12 values"):
        CostPredictorNet(PredictorConfig(), np.ones(6), np.ones(12))
    with pytest.raises(ValueError, match="must be positive"):
        CostPredictorNet(PredictorConfig(), np.zeros(12), np.ones(12))


def test_shipped_model_contract():
    """The shipped checkpoint: 3 x 512, under 20 MB, the current input layout and cell, sane outputs."""
    from dual_arm_sim.cell import load_cell_config

    assert SHIPPED.is_file(), f"{SHIPPED} is missing"
    assert SHIPPED.stat().st_size < 20e6
    net, info = load_checkpoint(SHIPPED)
    assert tuple(net.config.hidden) == (512, 512, 512)
    assert net.layout.names() == MotionLayout(6).names()
    assert info.cell_hash == load_cell_config().config_hash(), "trained for another cell configuration"
    assert info.metadata["train_motions"] > 0
    p, d = net.predict(torch.from_numpy(random_rows(64)))
    assert p.shape == d.shape == (64,)
    assert torch.all(torch.isfinite(d)) and torch.all(d > 0)


def test_straight_head_predicts_the_lower_bound_exactly():
    """A motion the straight head calls unobstructed takes exactly the slowest joint's time."""
    torch.manual_seed(0)
    net = CostPredictorNet(PredictorConfig(hidden=(8,)), VEL, ACC)
    x = torch.from_numpy(random_rows(16))
    with torch.no_grad():
        net.mlp[-1].weight.zero_()
        net.mlp[-1].bias.copy_(torch.tensor([0.0, 5.0, 1.0]))  # straight logit > 0
        _, d_straight = net.predict(x)
        net.mlp[-1].bias.copy_(torch.tensor([0.0, -5.0, 1.0]))  # needs the planner
        _, d_planned = net.predict(x)
    torch.testing.assert_close(d_straight, net.lower_bound_s(x))
    assert torch.all(d_planned > d_straight)  # residual exp(1 * std + mean) > 1 with unit statistics


def test_fk_features_match_the_cell_and_survive_the_checkpoint(tmp_path):
    """The FK layer reproduces dual_arm_sim's fingertip FK; a kinematic checkpoint reloads exactly."""
    from dual_arm_scheduler.learning.predictor.kinematics import TwoArmFK, chains_from_cell_config, n_geometric_features
    from dual_arm_sim.cell import Cell, load_cell_config

    config = load_cell_config()
    fk = TwoArmFK.from_chains(chains_from_cell_config(config))
    cell = Cell(config)
    try:
        rng = np.random.default_rng(1)
        q = rng.uniform(np.maximum(cell.lower_limits, -3), np.minimum(cell.upper_limits, 3), (8, 12))
        tips = fk(torch.tensor(q, dtype=torch.float32))[:, :, -1].numpy()
        for i in range(8):
            for arm in (0, 1):
                np.testing.assert_allclose(tips[i, arm], cell.fk(arm, q[i, 6 * arm : 6 * arm + 6])[0], atol=1e-5)
    finally:
        cell.close()
    torch.manual_seed(0)
    net = CostPredictorNet(PredictorConfig(hidden=(16,), kinematics=True), VEL, ACC, fk)
    x = torch.from_numpy(random_rows(32))
    assert net.features(x).shape == (32, 33 + 36 + 4 + n_geometric_features(6))
    net.fit_normalization(x, torch.ones(32, dtype=torch.bool), net.lower_bound_s(x) * 1.1)
    save_checkpoint(tmp_path / "k.pt", net, CheckpointInfo())
    loaded, _ = load_checkpoint(tmp_path / "k.pt")
    assert loaded.config.kinematics
    torch.testing.assert_close(loaded.predict(x)[1], net.eval().predict(x)[1])
    with pytest.raises(ValueError, match="kinematics needs an FK chain"):
        CostPredictorNet(PredictorConfig(kinematics=True), VEL, ACC)
    dense = CostPredictorNet(PredictorConfig(hidden=(16,), kinematics=True, fk_points="dense"), VEL, ACC, fk)
    assert dense.features(x).shape == (32, 33 + 36 + 4 + n_geometric_features(6, "dense"))
    assert n_geometric_features(6, "dense") == 3 * 12 * 12 + 2 * 12
    with pytest.raises(ValueError, match="fk_points must be one of"):
        PredictorConfig(fk_points="all")


def test_unique_rows_reconstructs_every_row():
    from dual_arm_scheduler.learning.predictor.kinematics import _unique_rows

    base = torch.randn(7, 24)
    rows = base[torch.tensor([0, 3, 3, 6, 0, 1, 1, 1, 5])]
    unique, inverse = _unique_rows(rows)
    assert unique.shape[0] == 5
    assert torch.equal(unique[inverse], rows)


def test_duration_error_sources_split_the_mean_by_what_the_oracle_and_the_model_chose():
    """Four feasible motions and one infeasible: the shares are each group's part of the mean
    relative error over the feasible ones, and they sum to it."""
    from dual_arm_scheduler.learning.predictor.dataset import MotionDataset
    from dual_arm_scheduler.learning.predictor.report import duration_error_sources

    n = 5
    true_s = np.array([1.0, 2.0, 4.0, 1.0, np.nan], np.float32)
    straight_s = np.array([1.0, 1.0, 2.0, 1.0, 1.0])         # the lower bound of each motion
    predicted_s = np.array([1.0, 1.0, 5.0, 1.2, 3.0])        # straight, straight, planner, planner, -
    data = MotionDataset(
        x=np.zeros((n, 1), np.float32), feasible=np.array([True, True, True, True, False]),
        duration_s=true_s, reason=np.zeros(n, np.int8), sample_type=np.zeros(n, np.int8),
        used_planner=np.array([False, True, True, False, False]), planning_time_s=np.zeros(n, np.float32),
        scenario_seed=np.zeros(n, np.int64), ee_start=np.zeros((n, 2, 3), np.float32),
        ee_goal=np.zeros((n, 2, 3), np.float32))
    sources = duration_error_sources(data, predicted_s, straight_s)
    assert {k: v["count"] for k, v in sources.items()} == {
        "oracle straight, model straight": 1, "oracle straight, model planner": 1,
        "oracle planner, model straight": 1, "oracle planner, model planner": 1}
    assert sources["oracle planner, model straight"]["rel_duration_error"] == pytest.approx(0.5)   # 1 s for 2
    assert sources["oracle planner, model planner"]["rel_duration_error"] == pytest.approx(0.25)   # 5 s for 4
    assert sources["oracle straight, model planner"]["rel_duration_error"] == pytest.approx(0.2)
    assert sources["oracle straight, model straight"]["share"] == 0.0
    assert sum(v["share"] for v in sources.values()) == pytest.approx((0.5 + 0.25 + 0.2) / 4)
