"""The two-branch decoder that runs once per window.

Image branch (GlobalLocalDecoderBlock): cross-attention to the state, global self-attention over
all frames of the window, MLP, then per-frame ("local") self-attention and a second MLP. State
branch (DecoderBlock): self-attention, cross-attention to the window's tokens, MLP. At every layer
both branches read the previous layer's outputs of both (a parallel update).
"""

from __future__ import annotations

from torch import nn

from .encoder import LayerNorm6
from .layers import CrossAttention, Mlp, SelfAttention
from .rope import RoPE2D


class GlobalLocalDecoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: int, rope: RoPE2D):
        super().__init__()
        self.norm1 = LayerNorm6(dim)
        self.attn = SelfAttention(dim, heads, rope)
        self.attn_local = SelfAttention(dim, heads, rope)
        self.cross_attn = CrossAttention(dim, heads, rope)
        self.norm2 = LayerNorm6(dim)
        self.norm3 = LayerNorm6(dim)
        self.norm4 = LayerNorm6(dim)
        self.norm5 = LayerNorm6(dim)
        self.mlp = Mlp(dim, dim * mlp_ratio)
        self.mlp1 = Mlp(dim, dim * mlp_ratio)
        self.norm_y = LayerNorm6(dim)

    def forward(self, x, state, xpos, spos, frames: int):
        """x (1, S*T, C) window tokens, S frames of T tokens. Returns (x, x after the global stage)."""
        mem = self.norm_y(state)
        x = x + self.cross_attn(self.norm2(x), mem, xpos, spos)
        x = x + self.attn(self.norm1(x), xpos)
        x = x + self.mlp(self.norm3(x))
        x_global = x
        _, n, c = x.shape
        xl = x.reshape(frames, n // frames, c)
        pl = xpos.reshape(frames, n // frames, 2)
        xl = xl + self.attn_local(self.norm4(xl), pl)
        xl = xl + self.mlp1(self.norm5(xl))
        return xl.reshape(1, n, c), x_global


class DecoderBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: int, rope: RoPE2D):
        super().__init__()
        self.norm1 = LayerNorm6(dim)
        self.attn = SelfAttention(dim, heads, rope)
        self.cross_attn = CrossAttention(dim, heads, rope)
        self.norm2 = LayerNorm6(dim)
        self.norm3 = LayerNorm6(dim)
        self.mlp = Mlp(dim, dim * mlp_ratio)
        self.norm_y = LayerNorm6(dim)

    def forward(self, s, x, spos, xpos):
        s = s + self.attn(self.norm1(s), spos)
        mem = self.norm_y(x)
        s = s + self.cross_attn(self.norm2(s), mem, spos, xpos)
        return s + self.mlp(self.norm3(s))
