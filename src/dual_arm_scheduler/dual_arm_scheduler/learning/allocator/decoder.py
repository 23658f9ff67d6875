"""Action generators: per-arm logits over the arm's n+1 choices (n tasks, index n = idle).

Both arms are decoded by the same module in one batched call (the arm axis is folded into the batch):
arm 0 (left) reads the coop encoding C with its choice on the rows, arm 1 (right) reads C transposed,
so for both "row i" means "my choice i, the other arm's choice varies along the row".
"""

from __future__ import annotations

import torch
from torch import nn

from dual_arm_scheduler.learning.allocator.encoder import FeedForward, NodeSelfAttention, NodeSelfAttentionBlock


class RowCrossAttention(nn.Module):
    """MHCA where node i attends only to the cells of its own row of the coop encoding.

    Node i is "I take choice i"; the cells of row i are the joint actions that include that choice, one
    per choice of the other arm, so the attention reads how good choice i is given what the other arm
    may do.
    """

    def __init__(self, d_model: int, d_coop: int, n_heads: int) -> None:
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model={d_model} is not divisible by n_heads={n_heads}")
        self.n_heads = n_heads
        self.d_head = d_model // n_heads
        self.q = nn.Linear(d_model, d_model)
        self.kv = nn.Linear(d_coop, 2 * d_model)
        self.out = nn.Linear(d_model, d_model)

    def forward(self, x: torch.Tensor, coop: torch.Tensor) -> torch.Tensor:
        # x [B, N, d]; coop [B, N, N, d_coop] (row = this arm's choice) -> [B, N, d]
        b, n, d = x.shape
        q = self.q(x).view(b, n, self.n_heads, self.d_head)                          # [B, N, H, dh]
        k, v = self.kv(coop).view(b, n, n, 2, self.n_heads, self.d_head).unbind(dim=3)  # [B,N,N,H,dh]
        scores = torch.einsum("bihd,bikhd->bhik", q, k) * self.d_head ** -0.5       # [B, H, N, N]
        weights = torch.softmax(scores, dim=-1)
        out = torch.einsum("bhik,bikhd->bihd", weights, v)                          # [B, N, H, dh]
        return self.out(out.reshape(b, n, d))


class DecoderLayer(nn.Module):
    """MHSA over the arm's nodes, then MHCA into each node's row of coop features, then FF."""

    def __init__(self, d_model: int, d_coop: int, n_heads: int, d_hidden: int) -> None:
        super().__init__()
        self.self_block = NodeSelfAttentionBlock(d_model, n_heads, d_hidden)
        self.norm_cross = nn.LayerNorm(d_model)
        self.cross = RowCrossAttention(d_model, d_coop, n_heads)
        self.norm_ff = nn.LayerNorm(d_model)
        self.ff = FeedForward(d_model, d_hidden)

    def forward(self, x: torch.Tensor, coop: torch.Tensor, blocked: torch.Tensor) -> torch.Tensor:
        x = self.self_block(x, key_padding_mask=blocked)
        x = x + self.cross(self.norm_cross(x), coop)
        return x + self.ff(self.norm_ff(x))


def _masked_clipped_logits(raw: torch.Tensor, allowed: torch.Tensor, clip: float) -> torch.Tensor:
    """Soft clipping to [-clip, clip] (tanh, as attention-learn-to-route) bounds how peaked a policy
    can get; raw / clip inside keeps the slope 1 near zero, so the initial policy is near uniform and
    one optimizer step moves it no more than an unclipped head would. Blocked choices -> -inf."""
    logits = clip * torch.tanh(raw / clip) if clip > 0 else raw
    return logits.masked_fill(~allowed, float("-inf"))


class AttentionActionGenerator(nn.Module):
    """The paper's action generator: 2 x (MHSA + row MHCA), masked self-attention, MLP -> logits."""

    def __init__(self, d_model: int = 128, d_coop: int = 64, n_heads: int = 8, n_layers: int = 2,
                 d_hidden: int = 256, logit_clip: float = 10.0) -> None:
        super().__init__()
        self.arm_embed = nn.Parameter(torch.randn(2, d_model) * 0.1)
        self.layers = nn.ModuleList(
            [DecoderLayer(d_model, d_coop, n_heads, d_hidden) for _ in range(n_layers)])
        self.norm_final = nn.LayerNorm(d_model)
        self.final_attn = NodeSelfAttention(d_model, n_heads)
        self.head = nn.Sequential(nn.Linear(d_model, d_model), nn.ReLU(), nn.Linear(d_model, 1))
        self.logit_clip = logit_clip

    def forward(self, x: torch.Tensor, coop: torch.Tensor, allowed: torch.Tensor,
                arm: torch.Tensor) -> torch.Tensor:
        # x [B, N, d] arm's nodes; coop [B, N, N, d_coop]; allowed bool [B, N]; arm long [B]
        # -> logits [B, N], -inf where not allowed
        blocked = ~allowed
        x = x + self.arm_embed[arm].unsqueeze(1)
        for layer in self.layers:
            x = layer(x, coop, blocked)
        h = self.norm_final(x)
        attn_out = self.final_attn(h, key_padding_mask=blocked)
        raw = self.head(x + attn_out).squeeze(-1)                                 # [B, N]
        return _masked_clipped_logits(raw, allowed, self.logit_clip)


class MLPActionGenerator(nn.Module):
    """Ablation: the action generator replaced by a per-node MLP over [node, mean and max of its row]."""

    def __init__(self, d_model: int = 128, d_coop: int = 64, d_hidden: int = 256,
                 logit_clip: float = 10.0) -> None:
        super().__init__()
        self.arm_embed = nn.Parameter(torch.randn(2, d_model) * 0.1)
        self.head = nn.Sequential(
            nn.Linear(d_model + 2 * d_coop, d_hidden), nn.ReLU(),
            nn.Linear(d_hidden, d_hidden), nn.ReLU(), nn.Linear(d_hidden, 1))
        self.logit_clip = logit_clip

    def forward(self, x: torch.Tensor, coop: torch.Tensor, allowed: torch.Tensor,
                arm: torch.Tensor) -> torch.Tensor:
        x = x + self.arm_embed[arm].unsqueeze(1)
        feats = torch.cat([x, coop.mean(dim=2), coop.amax(dim=2)], dim=-1)       # [B, N, d+2dc]
        return _masked_clipped_logits(self.head(feats).squeeze(-1), allowed, self.logit_clip)
