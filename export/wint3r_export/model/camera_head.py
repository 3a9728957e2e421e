"""Camera head: iterative pose refinement over the pool of camera tokens, block-causal by window.

A token of window w attends to every token of windows 0..w (its own window included) and never
to later ones, so a window's outputs never change once computed. `forward_pool` runs the whole
pool under that mask (the oracle); `forward_window` runs one window against cached keys/values
of the earlier windows, one cache entry per (iteration, block).

The cache is laid out for the graph to read in place: one (heads, capacity, head_dim) buffer per
layer, of which the first `past_length` slots are valid. Attention scores against the cache and
against the window's own keys are computed apart and joined only after the matrix products, so
no step copies, splits or transposes the cache; the capacity beyond `past_length` is masked out,
which lets the runtime append a window in place and grow the buffers geometrically.
"""

from __future__ import annotations

import torch
from torch import nn

from ..config import Config
from .layers import Mlp, merge_heads, split_heads
from .lowering import attention


class LayerScale(nn.Module):
    def __init__(self, dim: int):
        super().__init__()
        self.gamma = nn.Parameter(torch.full((dim,), 0.01))

    def forward(self, x):
        return x * self.gamma


class TrunkAttention(nn.Module):
    def __init__(self, dim: int, heads: int):
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def qkv_heads(self, x):
        return [split_heads(t, self.heads) for t in self.qkv(x).chunk(3, dim=-1)]

    def forward(self, x, mask):
        q, k, v = self.qkv_heads(x)
        return self.proj(merge_heads(attention(q, k, v, mask)))


class TrunkBlock(nn.Module):
    def __init__(self, dim: int, heads: int, mlp_ratio: int):
        super().__init__()
        self.norm1 = nn.LayerNorm(dim)
        self.attn = TrunkAttention(dim, heads)
        self.ls1 = LayerScale(dim)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = Mlp(dim, dim * mlp_ratio)
        self.ls2 = LayerScale(dim)

    def forward(self, x, mask):
        x = x + self.ls1(self.attn(self.norm1(x), mask))
        return x + self.ls2(self.mlp(self.norm2(x)))

    def forward_cached(self, x, past_k, past_v, valid):
        """x (1, S, C); past_k/v (heads, capacity, hd) of which `valid` (capacity,) bool are real.

        Returns the output and this window's k, v (heads, S, hd). Same result as attending over
        concat(past, present) with the invalid slots dropped.
        """
        q, k, v = (t[0] for t in self.attn.qkv_heads(self.norm1(x)))
        q = q * q.shape[-1] ** -0.5
        past = torch.where(valid, q @ past_k.transpose(-1, -2), float("-inf"))
        weights = torch.softmax(torch.cat((past, q @ k.transpose(-1, -2)), dim=-1), dim=-1)
        cap = past_k.shape[1]
        a = weights[..., :cap] @ past_v + weights[..., cap:] @ v
        x = x + self.ls1(self.attn.proj(merge_heads(a[None])))
        return x + self.ls2(self.mlp(self.norm2(x))), k, v


def block_causal_mask(n: int | torch.SymInt, window: int) -> torch.Tensor:
    """(n, n) bool, True where query i may attend key j: window(j) <= window(i)."""
    w = torch.arange(n) // window
    return w[:, None] >= w[None, :]


class CameraHead(nn.Module):
    def __init__(self, cfg: Config):
        super().__init__()
        dim = cfg.cam_dim
        self.iters = cfg.cam_iters
        self.depth = cfg.cam_depth
        self.heads = cfg.cam_heads
        self.window = cfg.window_size
        self.trunk = nn.Sequential(
            *(TrunkBlock(dim, cfg.cam_heads, cfg.mlp_ratio) for _ in range(cfg.cam_depth))
        )
        self.token_norm = nn.LayerNorm(dim)
        self.trunk_norm = nn.LayerNorm(dim)
        self.empty_pose_tokens = nn.Parameter(torch.zeros(1, 1, 7))
        self.embed_pose = nn.Linear(7, dim)
        self.poseLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim, 3 * dim))
        self.adaln_norm = nn.LayerNorm(dim, elementwise_affine=False, eps=1e-6)
        self.pose_branch = Mlp(dim, dim // 2, 7)

    def _modulated(self, tokens, pose):
        """AdaLN modulation of the (normalised) tokens by the embedding of the current pose."""
        if pose is None:
            pose = self.empty_pose_tokens.expand(tokens.shape[0], tokens.shape[1], 7)
        shift, scale, gate = self.poseLN_modulation(self.embed_pose(pose)).chunk(3, dim=-1)
        return gate * (self.adaln_norm(tokens) * (1 + scale) + shift) + tokens

    def forward_pool(self, pool: torch.Tensor) -> list[torch.Tensor]:
        """pool (N, dim) camera tokens of all windows so far -> per iteration (N, 7) poses."""
        tokens = self.token_norm(pool)[None]
        mask = block_causal_mask(pool.shape[0], self.window)
        pose, out = None, []
        for _ in range(self.iters):
            y = self._modulated(tokens, pose)
            for blk in self.trunk:
                y = blk(y, mask)
            delta = self.pose_branch(self.trunk_norm(y))
            pose = delta if pose is None else pose + delta
            out.append(pose[0])
        return out

    def forward_window(self, camera, past_length, past_keys, past_values):
        """One window against the cache.

        camera (S, dim); past_length (1,) int64; past_keys/past_values one (heads, capacity,
        head_dim) tensor per layer (iteration-major, iters*depth of them) whose first
        `past_length` slots are valid. Returns poses (iters, S, 7) and this window's
        present_k/present_v (iters*depth, heads, S, head_dim).
        """
        tokens = self.token_norm(camera)[None]
        valid = torch.arange(past_keys[0].shape[1]) < past_length
        pose, poses, new_k, new_v = None, [], [], []
        layer = 0
        for _ in range(self.iters):
            y = self._modulated(tokens, pose)
            for blk in self.trunk:
                y, k, v = blk.forward_cached(y, past_keys[layer], past_values[layer], valid)
                new_k.append(k)
                new_v.append(v)
                layer += 1
            delta = self.pose_branch(self.trunk_norm(y))
            pose = delta if pose is None else pose + delta
            poses.append(pose[0])
        return torch.stack(poses), torch.stack(new_k), torch.stack(new_v)
