"""The cost predictor network (the paper's MLP) and its self-contained checkpoint format.

Input: raw motion rows (see `features.MotionLayout`). Output: a feasibility logit and the motion's
duration. Two things are folded into the network so that a checkpoint needs nothing else:
- the joint velocity / acceleration limits of the cell, from which the network derives a
  rest-to-rest time lower bound per joint (the straight, synchronized motion the oracle prefers
  takes about as long as its slowest joint, so the bound carries most of the duration signal);
- the input and output normalization fitted on the training data.
Three heads: a feasibility logit; a "straight" logit (the straight joint-space segment is free,
so the oracle's duration is exactly the lower bound: ruckig, phase-synchronized, acceleration-
limited); and, for motions that need the planner, log(duration / lower bound), normalized. Relative
error is what scheduling cares about, and a log residual makes the loss measure it directly; the
straight head lets the common case be predicted exactly instead of approximately.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from dual_arm_scheduler.learning.predictor.features import MotionLayout
from dual_arm_scheduler.learning.predictor.kinematics import FK_POINT_SETS, TwoArmFK, geometric_features, n_geometric_features

CHECKPOINT_FORMAT = "dual_arm_cost_predictor"
CHECKPOINT_VERSION = 1
MIN_DURATION_S = 1e-3  # floor of the lower bound: a motion where no joint moves takes no time


@dataclass(frozen=True)
class PredictorConfig:
    """Shape of the network. The paper's predictor is 3 hidden layers of 512."""

    n_joints: int = 6
    hidden: tuple[int, ...] = (512, 512, 512)
    kinematics: bool = False  # inter-arm distances from FK (`kinematics.py`) as extra features
    fk_points: str = "joints"  # which arm points those distances use (kinematics.FK_POINT_SETS)

    def __post_init__(self) -> None:
        if self.n_joints <= 0:
            raise ValueError(f"n_joints must be positive, got {self.n_joints}")
        if not self.hidden or any(int(h) <= 0 for h in self.hidden):
            raise ValueError(f"hidden must be a non-empty list of positive widths, got {self.hidden}")
        if self.fk_points not in FK_POINT_SETS:
            raise ValueError(f"fk_points must be one of {FK_POINT_SETS}, got {self.fk_points!r}")


class CostPredictorNet(nn.Module):
    """MLP from raw motion rows [B, D] to (feasibility logit, straight logit, normalized log-residual)."""

    def __init__(
        self,
        config: PredictorConfig,
        velocity_limits: np.ndarray | torch.Tensor,
        acceleration_limits: np.ndarray | torch.Tensor,
        fk: TwoArmFK | None = None,
    ) -> None:
        super().__init__()
        if config.kinematics != (fk is not None):
            raise ValueError("PredictorConfig.kinematics needs an FK chain (and only then)")
        if fk is not None and fk.n_joints != config.n_joints:
            raise ValueError(f"the FK chain has {fk.n_joints} joints per arm, the config {config.n_joints}")
        self.fk = fk
        self.config = config
        self.layout = MotionLayout(config.n_joints)
        joints = 2 * config.n_joints
        vel = torch.as_tensor(np.asarray(velocity_limits, dtype=np.float32)).reshape(-1)
        acc = torch.as_tensor(np.asarray(acceleration_limits, dtype=np.float32)).reshape(-1)
        if vel.numel() != joints or acc.numel() != joints:
            raise ValueError(
                f"velocity/acceleration limits need {joints} values, got {vel.numel()} and {acc.numel()}"
            )
        if not (torch.all(vel > 0) and torch.all(acc > 0)):
            raise ValueError("velocity and acceleration limits must be positive")
        self.register_buffer("velocity_limits", vel)
        self.register_buffer("acceleration_limits", acc)
        n_features = self.layout.dim + 3 * joints + 4
        if fk is not None:
            n_features += n_geometric_features(config.n_joints, config.fk_points)
        self.register_buffer("feature_mean", torch.zeros(n_features))
        self.register_buffer("feature_std", torch.ones(n_features))
        self.register_buffer("target_mean", torch.zeros(()))
        self.register_buffer("target_std", torch.ones(()))
        layers: list[nn.Module] = []
        width = n_features
        for hidden in config.hidden:
            layers += [nn.Linear(width, int(hidden)), nn.ReLU()]
            width = int(hidden)
        layers.append(nn.Linear(width, 3))
        self.mlp = nn.Sequential(*layers)

    # --- features -----------------------------------------------------------------------------
    def lower_bound_s(self, x: torch.Tensor) -> torch.Tensor:
        """Rest-to-rest time of the slowest joint [B] (floored at MIN_DURATION_S)."""
        return self._joint_times(x).amax(dim=1).clamp_min(MIN_DURATION_S)

    def _joint_times(self, x: torch.Tensor) -> torch.Tensor:
        """Per-joint minimum rest-to-rest time [B, 2J] under velocity and acceleration limits."""
        lay = self.layout
        dist = (x[:, lay.q_goal] - x[:, lay.q_start]).abs()
        vel, acc = self.velocity_limits, self.acceleration_limits
        triangle = 2.0 * torch.sqrt(dist / acc)
        trapezoid = dist / vel + vel / acc
        return torch.where(dist <= vel * vel / acc, triangle, trapezoid)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Unnormalized network features [B, F] derived from raw rows."""
        lay = self.layout
        delta = x[:, lay.q_goal] - x[:, lay.q_start]
        times = self._joint_times(x)
        j = self.config.n_joints
        per_arm = torch.stack([times[:, :j].amax(dim=1), times[:, j:].amax(dim=1)], dim=1)
        slowest = times.amax(dim=1, keepdim=True)
        log_slowest = torch.log(slowest.clamp_min(MIN_DURATION_S))
        parts = [x, delta, delta.abs(), times, per_arm, slowest, log_slowest]
        if self.fk is not None:
            parts.append(geometric_features(self.fk, x[:, lay.q_start], x[:, lay.q_goal], self.config.fk_points))
        return torch.cat(parts, dim=1)

    # --- forward / predict --------------------------------------------------------------------
    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(feasibility logit [B], straight logit [B], normalized log-residual [B])."""
        return self.head(self.features(x))

    def head(
        self, features: torch.Tensor, mlp: nn.Module | None = None
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The learned part on precomputed `features(x)` (training computes features once).

        `mlp`: a copy of `self.mlp` in another dtype (inference in bfloat16); features are
        computed and normalized in float32 either way, and the outputs come back as float32.
        """
        mlp = self.mlp if mlp is None else mlp
        dtype = next(mlp.parameters()).dtype
        out = mlp(((features - self.feature_mean) / self.feature_std).to(dtype)).float()
        return out[:, 0], out[:, 1], out[:, 2]

    def duration_from_output(
        self, x: torch.Tensor, residual_norm: torch.Tensor, straight_logit: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Seconds [B]: the lower bound where the straight head says so, else bound * residual."""
        log_residual = residual_norm * self.target_std + self.target_mean
        duration = self.lower_bound_s(x) * torch.exp(log_residual)
        if straight_logit is not None:
            duration = torch.where(straight_logit >= 0, self.lower_bound_s(x), duration)
        return duration

    def target_from_duration(self, x: torch.Tensor, duration_s: torch.Tensor) -> torch.Tensor:
        """The normalized log-residual that `duration_from_output` maps back to `duration_s`."""
        log_residual = torch.log(duration_s.clamp_min(MIN_DURATION_S)) - torch.log(self.lower_bound_s(x))
        return (log_residual - self.target_mean) / self.target_std

    @torch.inference_mode()
    def predict(self, x: torch.Tensor, mlp: nn.Module | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """(feasibility probability [B], duration_s [B]) for raw rows [B, D] (`mlp`: see `head`)."""
        logit, straight, residual = self.head(self.features(x), mlp)
        return torch.sigmoid(logit), self.duration_from_output(x, residual, straight)

    # --- normalization ------------------------------------------------------------------------
    @torch.no_grad()
    def fit_normalization(
        self, x: torch.Tensor, feasible: torch.Tensor, duration_s: torch.Tensor, used_planner: torch.Tensor | None = None
    ) -> None:
        """Fit feature and target statistics on training rows (the residual's on feasible motions
        that needed the planner, the ones the residual head learns; all feasible ones if too few)."""
        feats = self.features(x)
        self.feature_mean.copy_(feats.mean(dim=0))
        self.feature_std.copy_(feats.std(dim=0).clamp_min(1e-6))
        ok = feasible & torch.isfinite(duration_s)
        if used_planner is not None and int((ok & used_planner).sum()) >= 2:
            ok = ok & used_planner
        if int(ok.sum()) >= 2:
            log_residual = torch.log(duration_s[ok].clamp_min(MIN_DURATION_S)) - torch.log(
                self.lower_bound_s(x[ok])
            )
            self.target_mean.copy_(log_residual.mean())
            self.target_std.copy_(log_residual.std().clamp_min(1e-3))

    def parameter_count(self) -> int:
        return sum(p.numel() for p in self.parameters())


# --- checkpoints ------------------------------------------------------------------------------
@dataclass
class CheckpointInfo:
    """What a checkpoint says about itself besides its weights."""

    cell_hash: str = ""
    metadata: dict = field(default_factory=dict)


def checkpoint_dict(net: CostPredictorNet, info: CheckpointInfo) -> dict:
    """A plain dict (tensors, strings, numbers) that `torch.load(weights_only=True)` can read."""
    return {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "config": {"n_joints": net.config.n_joints, "hidden": list(net.config.hidden),
                   "kinematics": net.config.kinematics, "fk_points": net.config.fk_points},
        "input_names": net.layout.names(),
        "cell_hash": info.cell_hash,
        "metadata": info.metadata,
        "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()},
    }


def save_checkpoint(path: str | Path, net: CostPredictorNet, info: CheckpointInfo) -> None:
    """Write a self-contained predictor checkpoint atomically (a crash never leaves half a file)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(checkpoint_dict(net, info), tmp)
    tmp.replace(path)


def net_from_checkpoint_dict(ckpt: dict) -> tuple[CostPredictorNet, CheckpointInfo]:
    """Rebuild the network from `checkpoint_dict` output, checking format and layout."""
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"not a {CHECKPOINT_FORMAT} checkpoint")
    if ckpt.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"checkpoint version {ckpt.get('version')} is not {CHECKPOINT_VERSION}")
    config = PredictorConfig(
        n_joints=int(ckpt["config"]["n_joints"]),
        hidden=tuple(ckpt["config"]["hidden"]),
        kinematics=bool(ckpt["config"].get("kinematics", False)),
        fk_points=str(ckpt["config"].get("fk_points", "joints")),
    )
    state = ckpt["state_dict"]
    fk = None
    if config.kinematics:
        fk = TwoArmFK(state["fk.origins"], state["fk.axes"], state["fk.bases"], state["fk.tcp"])
    net = CostPredictorNet(config, state["velocity_limits"].numpy(), state["acceleration_limits"].numpy(), fk)
    if list(ckpt["input_names"]) != net.layout.names():
        raise ValueError("checkpoint input layout differs from this code's MotionLayout")
    net.load_state_dict(state)
    net.eval()
    return net, CheckpointInfo(cell_hash=str(ckpt.get("cell_hash", "")), metadata=dict(ckpt.get("metadata", {})))


def load_checkpoint(path: str | Path) -> tuple[CostPredictorNet, CheckpointInfo]:
    """Load a predictor checkpoint written by `save_checkpoint` (weights only: no code runs)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"predictor checkpoint {path} does not exist")
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    return net_from_checkpoint_dict(ckpt)
