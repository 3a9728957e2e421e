"""How a few operations are written into the exported graph, per target; the maths is the same.

By default attention is `F.scaled_dot_product_attention` (exported at opset 23 as ONNX's fused
`Attention` op) and the patch embedding is a strided convolution, as in upstream. For OpenVINO
(`for_openvino()`, opset 18) attention is the explicit `softmax(q kᵀ · scale) v`, a chain that
OpenVINO's CPU plugin fuses whole, and the patch embedding is one matrix product over flattened
16×16 patches: OpenVINO's convolution kernel for 3 input channels is slow (on the full encoder
it took 12% of the time for 0.2% of the FLOPs).
"""

from __future__ import annotations

import contextlib

import torch
import torch.nn.functional as F

_openvino = False


@contextlib.contextmanager
def for_openvino():
    global _openvino
    before, _openvino = _openvino, True
    try:
        yield
    finally:
        _openvino = before


def attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Softmax attention of (B, heads, N, d) queries over (B, heads, M, d) keys and values;
    `mask` (N, M) bool, True where a query may attend a key."""
    if not _openvino:
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    scores = (q @ k.transpose(-2, -1)) * (q.shape[-1] ** -0.5)
    if mask is not None:
        scores = scores.masked_fill(~mask, float("-inf"))
    return torch.softmax(scores, dim=-1) @ v


def patch_embed(conv: torch.nn.Conv2d, images: torch.Tensor) -> torch.Tensor:
    """`conv` (kernel = stride = p, no padding) over (F, C, H, W) images -> (F, H/p, W/p, dim)."""
    if not _openvino:
        return conv(images).permute(0, 2, 3, 1)
    f, c, h, w = images.shape
    p = conv.kernel_size[0]
    patches = images.reshape(f, c, h // p, p, w // p, p).permute(0, 2, 4, 1, 3, 5)
    patches = patches.reshape(f, h // p, w // p, c * p * p)
    return patches @ conv.weight.reshape(conv.out_channels, -1).t() + conv.bias
