"""ViT encoder: 16x16 patch embedding, pre-norm blocks with float16 RoPE, final LayerNorm.

Frames are encoded independently; tokens are laid out row-major over the patch grid.
"""

from __future__ import annotations

from functools import partial

import torch
from torch import nn

from .layers import Mlp, SelfAttention
from .lowering import patch_embed
from .rope import RoPE2D

LayerNorm6 = partial(nn.LayerNorm, eps=1e-6)


class PatchEmbed(nn.Module):
    def __init__(self, patch: int, dim: int):
        super().__init__()
        self.proj = nn.Conv2d(3, dim, kernel_size=patch, stride=patch)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        """(F, 3, H, W) -> (F, H/p, W/p, dim)."""
        return patch_embed(self.proj, images)


class EncoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: int, rope: RoPE2D):
        super().__init__()
        self.norm1 = LayerNorm6(dim)
        self.attn = SelfAttention(dim, heads, rope)
        self.norm2 = LayerNorm6(dim)
        self.mlp = Mlp(dim, dim * mlp_ratio)

    def forward(self, x: torch.Tensor, pos: torch.Tensor) -> torch.Tensor:
        x = x + self.attn(self.norm1(x), pos)
        return x + self.mlp(self.norm2(x))


def grid_positions(rows: int | torch.SymInt, cols: int | torch.SymInt, offset: int = 0) -> torch.Tensor:
    """(1, rows*cols, 2) int64 (row, col) positions in row-major token order."""
    r = torch.arange(rows, dtype=torch.int64)[:, None].expand(rows, cols)
    c = torch.arange(cols, dtype=torch.int64)[None, :].expand(rows, cols)
    return (torch.stack((r, c), dim=-1).reshape(1, -1, 2)) + offset
