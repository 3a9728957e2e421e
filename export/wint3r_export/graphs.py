"""The four exported graphs: a wrapper module each and one table that declares their contract.

Names, dtypes and symbolic shapes here are the runtime's contract (written into manifest.json);
changing any of them is a contract change and needs a schema version bump.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn

from .config import Config
from .model import WinT3R


class EncoderGraph(nn.Module):
    def __init__(self, model: WinT3R):
        super().__init__()
        self.model = model

    def forward(self, images):
        return self.model.encode(images)


class DecoderStepGraph(nn.Module):
    def __init__(self, model: WinT3R):
        super().__init__()
        self.model = model

    def forward(self, tokens, state):
        return self.model.decode_window(tokens, state)


class PointHeadGraph(nn.Module):
    def __init__(self, model: WinT3R):
        super().__init__()
        self.head = model.pts_head

    def forward(self, feat_global, feat_final):
        return self.head(feat_global, feat_final)


class CameraHeadGraph(nn.Module):
    """Incremental camera head; returns only the last refinement iteration's poses.

    Inputs: camera, past_length, then the per-layer key buffers and the per-layer value buffers.
    """

    def __init__(self, model: WinT3R):
        super().__init__()
        self.head = model.cam_head

    def forward(self, camera, past_length, *caches):
        layers = len(caches) // 2
        poses, keys, values = self.head.forward_window(camera, past_length, caches[:layers], caches[layers:])
        return poses[-1], keys, values


def cache_names(cfg: Config) -> tuple[list[str], list[str]]:
    """The camera head's per-layer cache inputs: past_keys.0.., past_values.0.."""
    layers = cfg.cam_iters * cfg.cam_depth
    return [f"past_keys.{i}" for i in range(layers)], [f"past_values.{i}" for i in range(layers)]


@dataclass(frozen=True)
class TensorSpec:
    name: str
    dtype: str
    shape: tuple  # ints and symbolic names


@dataclass(frozen=True)
class GraphSpec:
    name: str
    file: str
    inputs: tuple[TensorSpec, ...]
    outputs: tuple[TensorSpec, ...]
    wrapper: type
    # Relative tolerance of ONNX vs PyTorch (max |diff| / max |reference|) per config.
    tolerance: dict = field(default_factory=lambda: {"tiny": 1e-4, "full": 1e-3})


def specs(cfg: Config) -> list[GraphSpec]:
    e, d, c = cfg.enc_dim, cfg.dec_dim, cfg.cam_dim
    w = cfg.window_size
    layers = cfg.cam_iters * cfg.cam_depth
    heads, hd = cfg.cam_heads, cfg.cam_dim // cfg.cam_heads
    f32 = "float32"
    return [
        GraphSpec(
            "encoder",
            "encoder.onnx",
            (TensorSpec("images", f32, ("frames", 3, "height", "width")),),
            (TensorSpec("tokens", f32, ("frames", "rows", "cols", e)),),
            EncoderGraph,
        ),
        GraphSpec(
            "decoder_step",
            "decoder_step.onnx",
            (
                TensorSpec("tokens", f32, (w, "rows", "cols", e)),
                TensorSpec("state", f32, (cfg.state_size, d)),
            ),
            (
                TensorSpec("state_out", f32, (cfg.state_size, d)),
                TensorSpec("feat_final", f32, (w, "rows", "cols", d)),
                TensorSpec("feat_global", f32, (w, "rows", "cols", d)),
                TensorSpec("camera", f32, (w, c)),
            ),
            DecoderStepGraph,
        ),
        GraphSpec(
            "point_head",
            "point_head.onnx",
            (
                TensorSpec("feat_global", f32, ("frames", "rows", "cols", d)),
                TensorSpec("feat_final", f32, ("frames", "rows", "cols", d)),
            ),
            (
                TensorSpec("points", f32, ("frames", "height", "width", 3)),
                TensorSpec("conf", f32, ("frames", "height", "width")),
            ),
            PointHeadGraph,
        ),
        GraphSpec(
            "camera_head",
            "camera_head.onnx",
            (
                TensorSpec("camera", f32, (w, c)),
                TensorSpec("past_length", "int64", (1,)),
                *(TensorSpec(n, f32, (heads, "capacity", hd)) for n in sum(cache_names(cfg), [])),
            ),
            (
                TensorSpec("poses", f32, (w, 7)),
                TensorSpec("present_keys", f32, (layers, heads, w, hd)),
                TensorSpec("present_values", f32, (layers, heads, w, hd)),
            ),
            CameraHeadGraph,
        ),
    ]


def example_inputs(
    spec: GraphSpec, cfg: Config, rows: int = 6, cols: int = 8, frames: int = 2, past: int = 8
):
    """Small random inputs of the right shapes; used for export tracing and parity checks.

    The camera cache gets 3 slots of padding beyond its `past` valid ones, filled with noise
    like the rest: the graph must ignore them.
    """
    gen = torch.Generator().manual_seed(1234)
    sizes = {
        "frames": frames,
        "rows": rows,
        "cols": cols,
        "height": rows * cfg.patch_size,
        "width": cols * cfg.patch_size,
        "capacity": past + 3,
    }
    out = []
    for t in spec.inputs:
        if t.name == "past_length":
            out.append(torch.tensor([past], dtype=torch.int64))
            continue
        shape = [sizes[s] if isinstance(s, str) else s for s in t.shape]
        out.append(torch.randn(shape, generator=gen))
    return tuple(out)
