"""The allocator policy: node + coop encoders, the shared action generator, the joint-action distribution.

The joint distribution over the (n+1)x(n+1) joint actions is the outer product of the two arms'
distributions filtered by the global mask and renormalized (the paper's joint probability map):
``log p(i, j) = log p_L(i) + log p_R(j) - log Z`` over the feasible cells. Each arm's own softmax only
admits choices that have at least one feasible partner, so every feasible cell has a finite score.

The policy also carries a value head (for PPO) on the pooled encodings: one encoder pass serves actor
and critic, which halves the compute per step on a CPU; the critic's gradient stops at the encodings.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path

import torch
from torch import nn

from dual_arm_scheduler.learning.allocator.decoder import AttentionActionGenerator, MLPActionGenerator
from dual_arm_scheduler.learning.allocator.encoder import CoopEncoder, NodeEncoder, nodes_for_arm

#: Per-cell features built by ``cell_features``.
CELL_FEATURES = ("transit_s", "transfer_s", "total_rel", "total_minus_min_rel", "feasible",
                 "row_idle", "col_idle")
F_CELL = len(CELL_FEATURES)


@dataclass(frozen=True)
class PolicyConfig:
    """Sizes and variant switches of the allocator network (saved inside each checkpoint)."""

    f_task: int
    """Features per task node, including the done flag appended by ``observation_from_tensors``."""
    f_depot: int
    """Features per depot node."""
    f_cell: int = F_CELL
    """Features per coop-matrix cell (see ``CELL_FEATURES``)."""
    d_model: int = 128
    """Node embedding width (the paper's d = 128)."""
    n_heads: int = 8
    """Heads of the node attention layers."""
    n_node_layers: int = 2
    """Self-attention layers of the node encoder."""
    d_coop: int = 64
    """Cell embedding width: half of d_model, because there are (n+1)^2 cells and they dominate the
    compute on a CPU."""
    coop_heads: int = 4
    """Heads of the row/column attention."""
    n_coop_layers: int = 2
    """Row/column attention layers of the coop encoder."""
    n_decoder_layers: int = 2
    """MHSA + row-MHCA layers of the action generator."""
    logit_clip: float = 10.0
    """tanh clipping of the per-arm logits."""
    coop_encoder: str = "attention"
    """'attention' (row/column MHSA) or 'mlp' (the Table II ablation: per-cell MLP)."""
    action_generator: str = "attention"
    """'attention' (the paper's generator) or 'mlp' (the Table II ablation)."""
    pair_scores: bool = False
    """Add a learned score of each joint action, read from its cell's coop encoding, to the two
    arms' log-probabilities (``joint_log_probs``). Without it the joint map is the paper's
    p_L(i) p_R(j) on the mask: a product of the arms' marginals, which can prefer "left takes i"
    and "right takes j" but not the pair (i, j) over (i, j') and (i', j): the pairing a
    perfect matching decides. Off in the checkpoints trained before it (they load unchanged)."""

    def __post_init__(self) -> None:
        if self.coop_encoder not in ("attention", "mlp"):
            raise ValueError(f"coop_encoder must be 'attention' or 'mlp', got {self.coop_encoder!r}")
        if self.action_generator not in ("attention", "mlp"):
            raise ValueError(
                f"action_generator must be 'attention' or 'mlp', got {self.action_generator!r}")


@dataclass
class PolicyInput:
    """What the network reads: one batch of states of equal n (N = n+1 choices per arm)."""

    task_x: torch.Tensor   # [B, n, f_task]
    depot_x: torch.Tensor  # [B, 2, f_depot]
    done: torch.Tensor     # bool [B, n]
    cell_x: torch.Tensor   # [B, N, N, f_cell]
    mask: torch.Tensor     # bool [B, N, N], global mask, row = left choice, column = right choice

    def index(self, idx: torch.Tensor) -> "PolicyInput":
        """Rows ``idx`` of the batch (minibatching in PPO)."""
        return PolicyInput(*(getattr(self, f.name)[idx] for f in fields(self)))


def cell_features(transit_s: torch.Tensor, transfer_s: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Per-cell features [B, N, N, F_CELL] from the cost matrices (s) and the global mask.

    Absolute durations keep the scale the reward is paid in; relative totals (divided by the mean
    feasible total of the state, and the excess over the cheapest feasible cell) make the features
    comparable across states and instance sizes. Masked cells get zero costs: their values may be nan.
    """
    maskf = mask.float()
    mv = torch.where(mask, transit_s, torch.zeros_like(transit_s))
    tf = torch.where(mask, transfer_s, torch.zeros_like(transfer_s))
    total = mv + tf
    count = maskf.sum(dim=(1, 2)).clamp_min(1.0)
    mean_total = (total.sum(dim=(1, 2)) / count).clamp_min(1e-3)[:, None, None]
    min_total = torch.where(mask, total, torch.full_like(total, float("inf"))).amin(dim=(1, 2))
    min_total = torch.where(torch.isfinite(min_total), min_total, torch.zeros_like(min_total))
    n1 = mask.shape[-1]
    idle = torch.zeros(n1, dtype=maskf.dtype, device=mask.device)
    idle[-1] = 1.0
    row_idle = idle.view(1, n1, 1).expand_as(maskf)
    col_idle = idle.view(1, 1, n1).expand_as(maskf)
    feats = [mv, tf, total / mean_total, (total - min_total[:, None, None]) / mean_total * maskf,
             maskf, row_idle, col_idle]
    return torch.stack(feats, dim=-1)


def observation_from_tensors(task_features: torch.Tensor, depot_features: torch.Tensor,
                             done: torch.Tensor, transit_s: torch.Tensor, transfer_s: torch.Tensor,
                             mask: torch.Tensor) -> PolicyInput:
    """Build the network input from the environment's state tensors (see ``EnvState`` in core_api)."""
    n = task_features.shape[1]
    if mask.shape[-2:] != (n + 1, n + 1):
        raise ValueError(f"mask has shape {tuple(mask.shape)}, expected [B, {n + 1}, {n + 1}]")
    task_x = torch.cat([task_features.float(), done.float().unsqueeze(-1)], dim=-1)
    return PolicyInput(task_x=task_x, depot_x=depot_features.float(), done=done.bool(),
                       cell_x=cell_features(transit_s.float(), transfer_s.float(), mask), mask=mask)


def observation_from_state(state) -> PolicyInput:
    """Network input from a ``problem.EnvState``."""
    return observation_from_tensors(state.task_features, state.depot_features, state.done,
                                    state.transit_s, state.transfer_s, state.mask)


def joint_log_probs(logits_left: torch.Tensor, logits_right: torch.Tensor,
                    mask: torch.Tensor, pair_scores: torch.Tensor | None = None) -> torch.Tensor:
    """log p(i, j) over the flattened N*N joint actions: outer product filtered by the mask, plus
    ``pair_scores`` [B, N, N] (a score of each joint action itself) where given.

    A state with no feasible joint action (a finished episode) gets a uniform dummy distribution so
    the tensors stay finite; callers never act on such states.
    """
    logp_left = torch.log_softmax(logits_left, dim=-1)
    logp_right = torch.log_softmax(logits_right, dim=-1)
    scores = logp_left.unsqueeze(2) + logp_right.unsqueeze(1)        # [B, N, N]
    if pair_scores is not None:
        scores = scores + pair_scores
    scores = scores.masked_fill(~mask, float("-inf"))
    has_action = mask.flatten(1).any(dim=1)
    scores = torch.where(has_action[:, None, None], scores, torch.zeros_like(scores))
    return torch.log_softmax(scores.flatten(1), dim=-1)              # [B, N*N]


def compact_observation(obs: PolicyInput) -> tuple[PolicyInput, torch.Tensor]:
    """Drop the done tasks from a batch, padded to the batch's largest number of undone tasks.

    Done tasks cannot be chosen and never attended to by the node encoder; removing their rows and
    columns from the (n+1)^2 cells cuts the cost of a decision roughly by (n_undone / n)^2, a factor of
    2.5 over an n = 10 episode. Training and inference both decide on compact inputs. Returns the
    compact input (M = max undone, M+1 choices) and ``index`` [B, M+1]: compact choice -> real
    choice (the last entry is idle). Rows with fewer undone tasks are padded with done ones (masked).
    """
    b, n = obs.done.shape
    m = int((~obs.done).sum(1).max()) if b else 0
    order = torch.argsort(obs.done.to(torch.int8), dim=1, stable=True)[:, :m]        # undone first
    index = torch.cat([order, torch.full((b, 1), n, dtype=torch.long)], dim=1)       # [B, M+1]
    if m == n:
        return obs, index
    rows = torch.arange(b)[:, None, None]
    task_x = obs.task_x.gather(1, order[..., None].expand(-1, -1, obs.task_x.shape[-1]))
    cell_x = obs.cell_x[rows, index[:, :, None], index[:, None, :]]
    mask = obs.mask[rows, index[:, :, None], index[:, None, :]]
    return PolicyInput(task_x, obs.depot_x, obs.done.gather(1, order), cell_x, mask), index


def expand_actions(actions: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """Compact actions [B, 2] -> real choice indices [B, 2] (see ``compact_observation``)."""
    return index.gather(1, actions)


@dataclass
class PolicyOutput:
    joint_logp: torch.Tensor   # [B, N*N], -inf on masked cells
    value: torch.Tensor        # [B]


class AllocatorPolicy(nn.Module):
    """Encoders + shared action generator + value head. Both arms are decoded in one batched pass."""

    def __init__(self, config: PolicyConfig) -> None:
        super().__init__()
        c = config
        self.config = c
        self.node_encoder = NodeEncoder(c.f_task, c.f_depot, c.d_model, c.n_heads, c.n_node_layers,
                                        2 * c.d_model)
        self.coop_encoder = CoopEncoder(c.f_cell, c.d_coop, c.coop_heads, c.n_coop_layers,
                                        2 * c.d_coop, attention=c.coop_encoder == "attention")
        if c.action_generator == "attention":
            self.action_generator: nn.Module = AttentionActionGenerator(
                c.d_model, c.d_coop, c.n_heads, c.n_decoder_layers, 2 * c.d_model, c.logit_clip)
        else:
            self.action_generator = MLPActionGenerator(c.d_model, c.d_coop, 2 * c.d_model,
                                                       c.logit_clip)
        if c.pair_scores:
            self.pair_head = nn.Sequential(nn.Linear(c.d_coop, c.d_coop), nn.ReLU(), nn.Linear(c.d_coop, 1))
            nn.init.zeros_(self.pair_head[-1].weight)   # starts as the product map: a trained policy
            nn.init.zeros_(self.pair_head[-1].bias)     # given the head decides as before
        self.value_head = nn.Sequential(nn.Linear(c.d_model + c.d_coop + 2, c.d_model), nn.ReLU(),
                                        nn.Linear(c.d_model, c.d_model), nn.ReLU(),
                                        nn.Linear(c.d_model, 1))

    def forward(self, obs: PolicyInput) -> PolicyOutput:
        b, n = obs.done.shape
        node_h = self.node_encoder(obs.task_x, obs.depot_x, obs.done)             # [B, n+2, d]
        coop_h = self.coop_encoder(obs.cell_x)                                    # [B, N, N, dc]
        # arm 0 reads rows of C, arm 1 reads rows of C^T; fold arms into the batch
        x = torch.cat([nodes_for_arm(node_h, 0), nodes_for_arm(node_h, 1)], dim=0)  # [2B, N, d]
        coop = torch.cat([coop_h, coop_h.transpose(1, 2)], dim=0)                  # [2B, N, N, dc]
        allowed = torch.cat([obs.mask.any(dim=2), obs.mask.any(dim=1)], dim=0)      # [2B, N]
        allowed = allowed | ~allowed.any(dim=1, keepdim=True)   # finished states: keep softmax finite
        arm = torch.arange(2, device=obs.mask.device).repeat_interleave(b)         # [2B]
        logits = self.action_generator(x, coop, allowed, arm)                     # [2B, N]
        pair = None
        if self.config.pair_scores:
            clip = self.config.logit_clip
            pair = clip * torch.tanh(self.pair_head(coop_h).squeeze(-1) / clip)        # [B, N, N]
        joint_logp = joint_log_probs(logits[:b], logits[b:], obs.mask, pair)
        # the critic reads the encodings but does not train them: its large early regression errors
        # would otherwise swamp the policy gradient in the shared encoders
        value = self._value(node_h.detach(), coop_h.detach(), obs)
        return PolicyOutput(joint_logp=joint_logp, value=value)

    def _value(self, node_h: torch.Tensor, coop_h: torch.Tensor, obs: PolicyInput) -> torch.Tensor:
        b, n = obs.done.shape
        keep = torch.cat([~obs.done, obs.done.new_ones(b, 2)], dim=1).float()  # [B, n+2]
        node_pool = (node_h * keep.unsqueeze(-1)).sum(1) / keep.sum(1, keepdim=True)
        coop_pool = coop_h.mean(dim=(1, 2))
        undone = (~obs.done).float().sum(1, keepdim=True)
        cells = obs.cell_x
        mean_cost = ((cells[..., 0] + cells[..., 1]).sum((1, 2))
                     / cells[..., 4].sum((1, 2)).clamp_min(1.0)).unsqueeze(1)       # [B, 1] s
        extra = torch.cat([undone / max(n, 1), undone * mean_cost / 10.0], dim=1)
        return self.value_head(torch.cat([node_pool, coop_pool, extra], dim=1)).squeeze(-1)


def decode_action(flat: torch.Tensor, n_choices: int) -> torch.Tensor:
    """Flat joint-action index [B] -> actions long [B, 2] (left, right), index n = idle."""
    return torch.stack([flat // n_choices, flat % n_choices], dim=1)


def select_actions(joint_logp: torch.Tensor, mask: torch.Tensor, greedy: bool,
                   generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """Greedy (argmax of the joint map) or sampled joint actions -> (actions [B, 2], flat index [B]).

    Asserts the invariants of rl4co: no NaN log-probabilities, and never a masked action on a state
    that has a feasible one.
    """
    assert not torch.isnan(joint_logp).any(), "NaN in joint log-probabilities"
    if greedy:
        flat = joint_logp.argmax(dim=1)
    else:
        flat = torch.multinomial(joint_logp.exp(), 1, generator=generator).squeeze(1)
    flat_mask = mask.flatten(1)
    live = flat_mask.any(dim=1)
    chosen_ok = flat_mask.gather(1, flat.unsqueeze(1)).squeeze(1)
    assert bool((chosen_ok | ~live).all()), "a masked joint action was chosen"
    return decode_action(flat, mask.shape[-1]), flat


def save_policy(policy: AllocatorPolicy, path: str | Path, meta: dict | None = None) -> None:
    """Self-contained checkpoint: the config, the weights and free-form metadata (training record)."""
    torch.save({"config": asdict(policy.config), "state_dict": policy.state_dict(),
                "meta": meta or {}}, str(path))


def policy_from_checkpoint(blob: dict, pair_scores: bool = False) -> AllocatorPolicy:
    """The network of a checkpoint (its config and weights); with ``pair_scores`` and a checkpoint
    without the pair head, the head is added, zero-initialized (the policy then decides as the
    checkpoint did): how a trained policy gains the head to be trained further."""
    config = PolicyConfig(**blob["config"])
    if pair_scores and not config.pair_scores:
        config = replace(config, pair_scores=True)
    policy = AllocatorPolicy(config)
    missing, unexpected = policy.load_state_dict(blob["state_dict"], strict=False)
    if unexpected or any(not k.startswith("pair_head.") for k in missing) or (missing and not pair_scores):
        raise ValueError(f"the checkpoint does not fit the network: missing {missing}, unexpected {unexpected}")
    return policy


def load_policy(path: str | Path, map_location: str = "cpu") -> tuple[AllocatorPolicy, dict]:
    """Load a checkpoint written by ``save_policy`` (or a PPO checkpoint, which has the same keys)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"allocator checkpoint not found: {path}")
    blob = torch.load(str(path), map_location=map_location, weights_only=False)
    for key in ("config", "state_dict"):
        if key not in blob:
            raise ValueError(f"{path} is not an allocator checkpoint: key {key!r} missing")
    policy = AllocatorPolicy(PolicyConfig(**blob["config"]))
    policy.load_state_dict(blob["state_dict"])
    policy.eval()
    return policy, blob.get("meta", {})
