"""Encoders of the attention allocator: the task-state-graph node encoder and the coop-matrix encoder.

The node encoder embeds the n task nodes and the two depot nodes (one per arm) into d dimensions and
mixes them with self-attention. The coop encoder embeds each cell (i, j) of the (n+1)x(n+1) cooperative
cost matrix and mixes cells with attention restricted to the cell's row and column ("MHSA by row and
column" in the paper): cell (i, j) sees every joint action that shares the left arm's choice i or the
right arm's choice j, i.e. exactly the alternatives it competes with.

Neither encoder uses positional information, so both are equivariant to a permutation of the tasks;
the row/column attention uses one softmax over the cross of the cell with shared weights, so encoding
the transposed matrix gives the transposed encoding up to the idle flags (see ``coop_cell_features``).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


class FeedForward(nn.Module):
    """Position-wise two-layer MLP of a transformer block."""

    def __init__(self, d_model: int, d_hidden: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(d_model, d_hidden), nn.ReLU(), nn.Linear(d_hidden, d_model))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class NodeSelfAttention(nn.Module):
    """Multi-head self-attention over a set of nodes with a key-padding mask.

    Written on ``scaled_dot_product_attention`` rather than ``nn.MultiheadAttention``, whose inference
    fast path rejects some padding-mask shapes.
    """

    def __init__(self, d_model: int, n_heads: int) -> None:
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model={d_model} is not divisible by n_heads={n_heads}")
        self.n_heads = n_heads
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)

    def forward(self, x: torch.Tensor, key_padding_mask: torch.Tensor | None = None) -> torch.Tensor:
        # x [B, N, d]; key_padding_mask bool [B, N], True = not attended -> [B, N, d]
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.n_heads, d // self.n_heads).permute(2, 0, 3, 1, 4)
        attn_mask = None if key_padding_mask is None else ~key_padding_mask[:, None, None, :]
        out = F.scaled_dot_product_attention(q, k, v, attn_mask=attn_mask)    # [B, H, N, dh]
        return self.out(out.transpose(1, 2).reshape(b, n, d))


class NodeSelfAttentionBlock(nn.Module):
    """Pre-norm transformer block over a set of nodes: x + MHSA(LN x), then x + FF(LN x)."""

    def __init__(self, d_model: int, n_heads: int, d_hidden: int) -> None:
        super().__init__()
        self.norm_attn = nn.LayerNorm(d_model)
        self.attn = NodeSelfAttention(d_model, n_heads)
        self.norm_ff = nn.LayerNorm(d_model)
        self.ff = FeedForward(d_model, d_hidden)

    def forward(self, x: torch.Tensor, key_padding_mask: torch.Tensor | None = None) -> torch.Tensor:
        # x [B, N, d]; key_padding_mask bool [B, N], True = this node is not attended to
        h = self.norm_attn(x)
        x = x + self.attn(h, key_padding_mask)
        return x + self.ff(self.norm_ff(x))


class NodeEncoder(nn.Module):
    """Embeds task and depot nodes and runs self-attention layers over all n+2 nodes.

    Task nodes and depot nodes carry different feature sets, so each kind has its own linear embedding
    (as attention-learn-to-route embeds its depot separately). A learned arm embedding is added to each
    depot so the shared decoder knows whose depot it reads. Done tasks are still encoded (their flag is a
    feature) but are not attended to, so finished work cannot distract the remaining nodes.
    """

    def __init__(self, f_task: int, f_depot: int, d_model: int = 128, n_heads: int = 8,
                 n_layers: int = 2, d_hidden: int = 256) -> None:
        super().__init__()
        self.task_embed = nn.Linear(f_task, d_model)
        self.depot_embed = nn.Linear(f_depot, d_model)
        self.arm_embed = nn.Parameter(torch.randn(2, d_model) * 0.1)
        self.layers = nn.ModuleList(
            [NodeSelfAttentionBlock(d_model, n_heads, d_hidden) for _ in range(n_layers)])
        self.norm_out = nn.LayerNorm(d_model)

    def forward(self, task_x: torch.Tensor, depot_x: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        # task_x [B, n, f_task]; depot_x [B, 2, f_depot]; done bool [B, n] -> [B, n+2, d]
        depots = self.depot_embed(depot_x) + self.arm_embed.unsqueeze(0)  # [B, 2, d]
        x = torch.cat([self.task_embed(task_x), depots], dim=1)          # [B, n+2, d]
        padding = torch.cat([done, done.new_zeros(done.shape[0], 2)], dim=1)  # depots always attended
        for layer in self.layers:
            x = layer(x, key_padding_mask=padding)
        return self.norm_out(x)


def nodes_for_arm(node_h: torch.Tensor, arm: int) -> torch.Tensor:
    """The n+1 choice nodes of one arm: all tasks and its own depot (= idle); the other depot dropped."""
    n = node_h.shape[1] - 2
    return torch.cat([node_h[:, :n], node_h[:, n + arm: n + arm + 1]], dim=1)  # [B, n+1, d]


class RowColumnAttention(nn.Module):
    """Multi-head attention where cell (i, j) of an NxN grid attends to the cells of row i and column j.

    One softmax over the 2N cells of the cross (cell (i, j) itself appears twice, which is harmless),
    with the same projections for rows and columns, so the operation commutes with transposition.
    Cost O(B * N^3 * d): at N = 41 and d = 64 this is a few GFLOP per batch of 64, cheap on a CPU.
    """

    def __init__(self, d_model: int, n_heads: int) -> None:
        super().__init__()
        if d_model % n_heads:
            raise ValueError(f"d_model={d_model} is not divisible by n_heads={n_heads}")
        self.n_heads = n_heads
        self.d_head = d_model // n_heads
        self.qkv = nn.Linear(d_model, 3 * d_model)
        self.out = nn.Linear(d_model, d_model)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # x [B, N, N, d] -> [B, N, N, d]
        b, n, _, d = x.shape
        q, k, v = self.qkv(x).view(b, n, n, 3, self.n_heads, self.d_head).unbind(dim=3)
        # each [B, N, N, H, dh]
        scale = self.d_head ** -0.5
        row_scores = torch.einsum("bijhd,bikhd->bhijk", q, k) * scale   # key (i, k): same row
        col_scores = torch.einsum("bijhd,bkjhd->bhijk", q, k) * scale   # key (k, j): same column
        weights = torch.softmax(torch.cat([row_scores, col_scores], dim=-1), dim=-1)
        w_row, w_col = weights.split(n, dim=-1)                          # [B, H, N, N, N] each
        out = (torch.einsum("bhijk,bikhd->bijhd", w_row, v)
               + torch.einsum("bhijk,bkjhd->bijhd", w_col, v))           # [B, N, N, H, dh]
        return self.out(out.reshape(b, n, n, d))


class RowColumnBlock(nn.Module):
    """Pre-norm transformer block with row/column attention over matrix cells."""

    def __init__(self, d_model: int, n_heads: int, d_hidden: int) -> None:
        super().__init__()
        self.norm_attn = nn.LayerNorm(d_model)
        self.attn = RowColumnAttention(d_model, n_heads)
        self.norm_ff = nn.LayerNorm(d_model)
        self.ff = FeedForward(d_model, d_hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm_attn(x))
        return x + self.ff(self.norm_ff(x))


class CellMLPBlock(nn.Module):
    """Per-cell residual MLP block: the Table II ablation that removes the row/column attention."""

    def __init__(self, d_model: int, d_hidden: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(d_model)
        self.ff = FeedForward(d_model, d_hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.ff(self.norm(x))


class CoopEncoder(nn.Module):
    """Embeds each cooperative-matrix cell (MLP to d) and mixes cells by row and column attention.

    With ``attention=False`` the mixing blocks are per-cell MLPs: each cell is encoded in isolation
    (the ablation "coop encoder replaced by an MLP").
    """

    def __init__(self, f_cell: int, d_model: int = 64, n_heads: int = 4, n_layers: int = 2,
                 d_hidden: int = 128, attention: bool = True) -> None:
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(f_cell, d_model), nn.ReLU(), nn.Linear(d_model, d_model))
        if attention:
            blocks = [RowColumnBlock(d_model, n_heads, d_hidden) for _ in range(n_layers)]
        else:
            blocks = [CellMLPBlock(d_model, d_hidden) for _ in range(n_layers)]
        self.layers = nn.ModuleList(blocks)
        self.norm_out = nn.LayerNorm(d_model)

    def forward(self, cell_x: torch.Tensor) -> torch.Tensor:
        # cell_x [B, n+1, n+1, f_cell] -> [B, n+1, n+1, d]
        x = self.embed(cell_x)
        for layer in self.layers:
            x = layer(x)
        return self.norm_out(x)
