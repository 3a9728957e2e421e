"""What the int8 modules share: a graph's deviation from fp32, the CPU session it is measured in,
the point head's convolution inputs typed float, and the point head's inputs from frames (the
calibration samples of `conv-static`).

The int8 modules import in one direction: `quant_study` (measuring and choosing schemes) →
`quantize` (the schemes, the recipes, the int8 directory) → `conv_static` (the point head's
calibrated scheme) → this module, which imports none of them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx

from .reference import OnnxGraphs, schedule


def deviation(got: np.ndarray, ref: np.ndarray, scale: float | None = None) -> dict:
    """max |got - ref| / `scale` (max |ref| unless given) and the median relative error."""
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    if got.shape != ref.shape:
        raise ValueError(f"shape {got.shape} != {ref.shape}")
    if not (np.isfinite(got).all() and np.isfinite(ref).all()):
        return {"max": float("inf"), "median": float("inf")}
    diff = np.abs(got - ref)
    scale = float(np.abs(ref).max()) if scale is None else scale
    big = np.abs(ref) > 1e-3 * scale
    median = float(np.median(diff[big] / np.abs(ref[big]))) if big.any() else 0.0
    return {"max": float(diff.max() / max(scale, 1e-30)), "median": median}


def cpu_session(path: Path, threads: int):
    """An ONNX Runtime session of the graph at `path` on its CPU kernels, `threads` threads."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def declare_conv_inputs_float(src: Path, dst: Path) -> None:
    """Writes `src` with every Conv input declared float. The point head pads with sizes computed
    at run time, and ONNX's shape inference cannot type those Pads' outputs; the quantizer then
    leaves the convolutions after them in fp32 (12 of the point head's 19)."""
    model = onnx.load(str(src))
    typed = {v.name for v in (*model.graph.value_info, *model.graph.input, *model.graph.output)}
    typed |= {i.name for i in model.graph.initializer}
    for n in model.graph.node:
        if n.op_type == "Conv" and n.input[0] not in typed:
            model.graph.value_info.append(
                onnx.helper.make_tensor_value_info(n.input[0], onnx.TensorProto.FLOAT, None)
            )
            typed.add(n.input[0])
    onnx.save_model(model, str(dst))


def frame_feeds(dec: dict) -> list[dict]:
    """A decoder step's outputs as the point head's inputs, one frame each (calibration samples)."""
    return [
        {k: dec[k][j : j + 1] for k in ("feat_global", "feat_final")} for j in range(len(dec["feat_final"]))
    ]


def point_head_feeds(fp32_dir: Path, images: np.ndarray, threads: int = 2) -> list[dict]:
    """The point head's inputs, one frame each, for every window of `images` (N, 3, H, W) through
    the fp32 encoder and decoder step of `fp32_dir` (ONNX Runtime's CPU kernels)."""
    graphs = OnnxGraphs(fp32_dir, threads=threads, cpu_only=True)
    win = graphs.manifest["window"]
    state, tokens, feeds = graphs.initial_state, {}, []
    for frames in schedule(images.shape[0], win["size"], win["stride"]):
        new = [f for f in frames if f not in tokens]
        enc = graphs.run("encoder", images=np.ascontiguousarray(images[new]))["tokens"]
        tokens.update(zip(new, enc, strict=True))
        dec = graphs.run("decoder_step", tokens=np.stack([tokens[f] for f in frames]), state=state)
        state = dec["state_out"]
        feeds += frame_feeds(dec)
    return feeds
