"""2D rotary position embedding (RoPE, base 100) shared by the encoder and both decoder branches.

The first half of each head is rotated by the token's row, the second half by its column; inside
a half of size D, element k pairs with k + D/2 ("rotate half") at angle pos * base^(-2k/D).

The encoder of the reference rotates q and k in float16 (it casts them before RoPE and back
after). `fp16=True` reproduces that with float32 arithmetic and explicit rounding after every
operation, which is bit-for-bit what float16 arithmetic gives and exports as plain Cast nodes.
"""

from __future__ import annotations

import torch
from torch import nn


def round_fp16(x: torch.Tensor) -> torch.Tensor:
    return x.to(torch.float16).to(torch.float32)


class RoPE2D(nn.Module):
    def __init__(self, freq: float = 100.0, fp16: bool = False):
        super().__init__()
        self.freq = freq
        self.fp16 = fp16

    def _tables(self, pos1d: torch.Tensor, half: int) -> tuple[torch.Tensor, torch.Tensor]:
        """cos/sin of shape (B, 1, N, half) for integer positions pos1d (B, N)."""
        inv_freq = 1.0 / (self.freq ** (torch.arange(0, half, 2, dtype=torch.float32) / half))
        angles = pos1d.to(torch.float32)[..., None] * inv_freq
        if self.fp16:
            angles = round_fp16(angles)
        angles = torch.cat((angles, angles), dim=-1)
        cos, sin = angles.cos(), angles.sin()
        if self.fp16:
            cos, sin = round_fp16(cos), round_fp16(sin)
        return cos[:, None], sin[:, None]

    def _rotate(self, t: torch.Tensor, pos1d: torch.Tensor) -> torch.Tensor:
        half = t.shape[-1]
        cos, sin = self._tables(pos1d, half)
        t1, t2 = t[..., : half // 2], t[..., half // 2 :]
        rotated = torch.cat((-t2, t1), dim=-1)
        if not self.fp16:
            return t * cos + rotated * sin
        return round_fp16(round_fp16(t * cos) + round_fp16(rotated * sin))

    def forward(self, tokens: torch.Tensor, positions: torch.Tensor) -> torch.Tensor:
        """tokens (B, heads, N, head_dim) float32; positions (B, N, 2) int64 as (row, col)."""
        if self.fp16:
            tokens = round_fp16(tokens)
        y, x = tokens.chunk(2, dim=-1)
        y = self._rotate(y, positions[..., 0])
        x = self._rotate(x, positions[..., 1])
        return torch.cat((y, x), dim=-1)
