"""Parity checks of a model directory against the PyTorch model it was exported from.

Each graph is run at shapes other than its export shape (three buckets incl. a portrait one,
1-4 frames, camera pools up to 64 slots) and the streaming loop over ONNX is compared with the
PyTorch oracle end to end. Error = max |onnx - torch| / max |torch| per output.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .graphs import example_inputs, specs
from .model import WinT3R
from .reference import OnnxGraphs, camera_cache, run_onnx, run_torch

# (rows, cols) of patch grids: 512x384 landscape, 384x512 portrait, 512x224 wide, small ones.
GRAPH_SHAPES = [
    dict(rows=24, cols=32, frames=1, past=0),
    dict(rows=32, cols=24, frames=2, past=4),
    dict(rows=14, cols=32, frames=3, past=16),
    dict(rows=4, cols=6, frames=4, past=64),
]
QUICK_GRAPH_SHAPES = [
    dict(rows=6, cols=8, frames=1, past=0),
    dict(rows=8, cols=6, frames=2, past=4),
    dict(rows=4, cols=10, frames=3, past=64),
]
SEQUENCE_LENGTHS = (1, 2, 3, 5, 7, 8)


@dataclass
class Row:
    check: str
    output: str
    max_abs: float
    rel: float
    tolerance: float

    @property
    def ok(self) -> bool:
        return bool(np.isfinite(self.rel)) and self.rel <= self.tolerance

    def __str__(self) -> str:
        flag = "ok" if self.ok else "FAIL"
        return (
            f"{self.check:<44} {self.output:<15} max_abs {self.max_abs:9.2e}  rel {self.rel:9.2e}  "
            f"(tol {self.tolerance:.0e}) {flag}"
        )


def compare(check: str, output: str, got: np.ndarray, ref: np.ndarray, tol: float) -> Row:
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    if got.shape != ref.shape:
        return Row(check, f"{output} shape {got.shape}!={ref.shape}", np.inf, np.inf, tol)
    diff = float(np.abs(got - ref).max()) if got.size else 0.0
    scale = float(np.abs(ref).max()) if ref.size else 1.0
    return Row(check, output, diff, diff / max(scale, 1e-30), tol)


def _half_inputs(graphs: OnnxGraphs, graph: str) -> set[str]:
    """The graph's float16 inputs (a half-cache camera head's keys and values)."""
    return {i.name for i in graphs.sessions[graph].get_inputs() if i.type == "tensor(float16)"}


def _as_graph_reads(graphs: OnnxGraphs, spec, args: tuple) -> tuple:
    """The example inputs as the graph reads them: float16 inputs rounded (the reference then
    sees the same values, and a graph that widens them exactly must match it at fp32 tolerance)."""
    half = _half_inputs(graphs, spec.name)
    return tuple(a.half().float() if t.name in half else a for t, a in zip(spec.inputs, args, strict=True))


def _typed(graphs: OnnxGraphs, graph: str, feeds: dict) -> dict:
    half = _half_inputs(graphs, graph)
    return {k: v.astype(np.float16) if k in half else v for k, v in feeds.items()}


@torch.no_grad()
def graph_parity(model: WinT3R, graphs: OnnxGraphs, tol: float, shapes=GRAPH_SHAPES) -> list[Row]:
    rows = []
    for spec in specs(model.cfg):
        wrapper = spec.wrapper(model).eval()
        for shape in shapes:
            args = _as_graph_reads(graphs, spec, example_inputs(spec, model.cfg, **shape))
            ref = wrapper(*args)
            ref = (ref,) if isinstance(ref, torch.Tensor) else ref
            feeds = {t.name: a.numpy() for t, a in zip(spec.inputs, args, strict=True)}
            got = graphs.run(spec.name, **_typed(graphs, spec.name, feeds))
            label = f"{spec.name} {shape}"
            if spec.name == "decoder_step":
                label = f"{spec.name} rows={shape['rows']} cols={shape['cols']}"
            elif spec.name == "camera_head":
                label = f"{spec.name} past={shape['past']}"
            for t, r in zip(spec.outputs, ref, strict=True):
                rows.append(compare(label, t.name, got[t.name], r.numpy(), tol))
    return rows


@torch.no_grad()
def camera_incremental_vs_pool(model: WinT3R, graphs: OnnxGraphs, tol: float, windows: int = 20) -> list[Row]:
    """The incremental ONNX camera head, window by window, against the masked full pool (80 slots)."""
    cfg = model.cfg
    gen = torch.Generator().manual_seed(7)
    pool = torch.randn(windows * cfg.window_size, cfg.cam_dim, generator=gen)
    ref = model.cam_head.forward_pool(pool)[-1].numpy()
    cache = camera_cache(graphs.manifest)  # starts at capacity 0, grows past 64 slots
    got = []
    for w in range(windows):
        out = graphs.run("camera_head", camera=pool[w * 4 : w * 4 + 4].numpy(), **cache.inputs())
        cache.append(out["present_keys"], out["present_values"])
        got.append(out["poses"])
    return [
        compare(
            f"camera_head incremental vs pool ({len(pool)} slots)", "poses", np.concatenate(got), ref, tol
        )
    ]


def sequence_parity(
    model: WinT3R, graphs: OnnxGraphs, tol: float, size=(64, 96), lengths=SEQUENCE_LENGTHS
) -> list[Row]:
    rows = []
    gen = torch.Generator().manual_seed(11)
    for n in lengths:
        images = torch.randn(n, 3, *size, generator=gen)
        ref = run_torch(model, images)
        got = run_onnx(graphs, images.numpy())
        label = f"sequence N={n} {size[1]}x{size[0]}"
        same = bool((ref.point_slot == got.point_slot).all() and (ref.pose_slot == got.pose_slot).all())
        rows.append(Row(label, "chosen slots", 0.0 if same else np.inf, 0.0 if same else np.inf, 0.0))
        for name in ("points_local", "conf", "poses", "points_world"):
            rows.append(compare(label, name, getattr(got, name), getattr(ref, name), tol))
    return rows
