"""Attention and MLP layers with the checkpoint's parameter names (qkv/proj, projq/projk/projv)."""

from __future__ import annotations

import torch
from torch import nn

from .lowering import attention
from .rope import RoPE2D


class Mlp(nn.Module):
    def __init__(self, dim: int, hidden: int, out: int | None = None):
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, out or dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(self.act(self.fc1(x)))


def split_heads(x: torch.Tensor, heads: int) -> torch.Tensor:
    """(B, N, C) -> (B, heads, N, C // heads)."""
    b, n, c = x.shape
    return x.reshape(b, n, heads, c // heads).transpose(1, 2)


def merge_heads(x: torch.Tensor) -> torch.Tensor:
    """(B, heads, N, d) -> (B, N, heads * d)."""
    b, h, n, d = x.shape
    return x.transpose(1, 2).reshape(b, n, h * d)


class SelfAttention(nn.Module):
    """Multi-head self-attention with RoPE on q and k."""

    def __init__(self, dim: int, heads: int, rope: RoPE2D):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)
        self.rope = rope

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        q, k, v = (split_heads(t, self.heads) for t in self.qkv(x).chunk(3, dim=-1))
        q, k = self.rope(q, pos), self.rope(k, pos)
        return self.proj(merge_heads(attention(q, k, v)))


class CrossAttention(nn.Module):
    """Queries from one token set, keys and values from another, RoPE on both sides."""

    def __init__(self, dim: int, heads: int, rope: RoPE2D):
        super().__init__()
        self.heads = heads
        self.projq = nn.Linear(dim, dim)
        self.projk = nn.Linear(dim, dim)
        self.projv = nn.Linear(dim, dim)
        self.proj = nn.Linear(dim, dim)
        self.rope = rope

    def forward(
        self, x: torch.Tensor, mem: torch.Tensor, xpos: torch.Tensor, mpos: torch.Tensor
    ) -> torch.Tensor:
        q = self.rope(split_heads(self.projq(x), self.heads), xpos)
        k = self.rope(split_heads(self.projk(mem), self.heads), mpos)
        v = split_heads(self.projv(mem), self.heads)
        return self.proj(merge_heads(attention(q, k, v)))
