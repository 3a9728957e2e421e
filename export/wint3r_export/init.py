"""Seeded random weights for checkpoint-free testing and benchmarks.

Weights are drawn with a fan-in scale (truncated normal, std 1/sqrt(fan_in)) so that activations
stay O(1) through every stack, and every bias, norm and scale is perturbed away from its default,
so a parity test exercises every parameter (a zero bias would hide a dropped bias add).
"""

from __future__ import annotations

import math

import torch
from torch import nn


@torch.no_grad()
def randomize(model: nn.Module, seed: int) -> nn.Module:
    gen = torch.Generator().manual_seed(seed)

    def normal(shape, std):
        t = torch.empty(shape)
        t.normal_(0.0, std, generator=gen)
        return t.clamp_(-2 * std, 2 * std)

    for name, p in model.named_parameters():
        leaf = name.rsplit(".", 1)[-1]
        if p.ndim >= 2 and leaf == "weight" and "register_tokens" not in name:
            # Linear (out, in) and Conv (out, in, kh, kw): fan_in = in * kh * kw;
            # ConvTranspose (in, out, kh, kw): fan_in = in * kh * kw / stride^2 = in.
            fan_in = (
                p[0].numel()
                if "upsample_blocks" not in name or not name.endswith("0.0.weight")
                else p.shape[0]
            )
            p.copy_(normal(p.shape, 1.0 / math.sqrt(fan_in)))
        elif "register_tokens" in name:
            p.copy_(normal(p.shape, 1.0))
        elif leaf == "bias":
            p.copy_(normal(p.shape, 0.02))
        elif leaf == "gamma":  # LayerScale: small, as trained, but not constant
            p.copy_(0.1 + normal(p.shape, 0.02))
        elif leaf == "weight":  # LayerNorm / GroupNorm affine
            p.copy_(1.0 + normal(p.shape, 0.1))
        else:  # cam_token, empty_pose_tokens
            p.copy_(normal(p.shape, 0.5))
    return model
