"""An OpenVINO model directory whose linear layers keep their weights in int8: a quarter of the
bytes on disk and far less memory, the products still in the directory's precision.

Each `MatMul` on a constant 2-D weight reads it through a `DequantizeLinear` of s8 values with one
scale per output column (symmetric: the column's largest magnitude maps to 127). OpenVINO compiles
such a graph at the directory's precision as before, so a bf16 run multiplies what it multiplied
before up to the weights' rounding, and holds far less memory for them; ONNX Runtime's own CPU
kernels would widen the weights to fp32 and ran slower than the fp32 graph (the full decoder step
at 512×384 on a Zen 4 EPYC: 20.6 s against 18.0 s), so only OpenVINO directories are taken.
Attention products (activations × activations) and the point head's convolutions are left as
they are; that graph is copied.

What it costs in accuracy and buys in memory is measured, per CPU class, in docs/performance.md.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

import numpy as np
import onnx
from onnx import numpy_helper

from . import manifest as manifest_mod
from .checkpoint import sha256_file
from .files import copy_file

SCHEME = "int8-weights"
# The graphs whose linear layers are rewritten; the point head is convolutions.
GRAPHS = ("encoder", "decoder_step", "camera_head")


def quantize_columns(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """s8 values and one float32 scale per column of the 2-D weight `w`, symmetric: `q * scale`
    is within half a scale of `w`. An all-zero column gets scale 1 (its values stay 0)."""
    w = np.asarray(w, np.float32)
    scale = np.abs(w).max(axis=0) / np.float32(127)
    scale = np.where(scale > 0, scale, np.float32(1)).astype(np.float32)
    q = np.clip(np.rint(w / scale), -127, 127).astype(np.int8)
    return q, scale


def int8_weights_model(model: onnx.ModelProto) -> int:
    """Rewrites `model` in place; returns the number of `MatMul`s that now read int8 weights."""
    g = model.graph
    inits = {i.name: i for i in g.initializer}
    readers: dict[str, list[tuple[onnx.NodeProto, int]]] = {}
    for n in g.node:
        for k, name in enumerate(n.input):
            readers.setdefault(name, []).append((n, k))

    def is_weight(name: str) -> bool:
        t = inits.get(name)
        return (
            t is not None
            and len(t.dims) == 2
            and t.data_type == onnx.TensorProto.FLOAT
            # Read only as a MatMul's B: a weight read elsewhere too must stay float.
            and all(n.op_type == "MatMul" and k == 1 for n, k in readers[name])
        )

    weights = sorted({n.input[1] for n in g.node if n.op_type == "MatMul" and is_weight(n.input[1])})
    if not weights:
        return 0
    new_inits, dq_nodes = [], {}
    for name in weights:
        q, scale = quantize_columns(numpy_helper.to_array(inits[name]))
        new_inits += [
            numpy_helper.from_array(q, f"{name}.int8"),
            numpy_helper.from_array(scale, f"{name}.scale"),
            numpy_helper.from_array(np.zeros_like(scale, np.int8), f"{name}.zero"),
        ]
        dq_nodes[name] = onnx.helper.make_node(
            "DequantizeLinear",
            [f"{name}.int8", f"{name}.scale", f"{name}.zero"],
            [f"{name}.dequantized"],
            name=f"{name}.DequantizeLinear",
            axis=1,
        )
    nodes, placed, rewritten = [], set(), 0
    for n in g.node:
        if n.op_type == "MatMul" and n.input[1] in dq_nodes:
            w = n.input[1]
            if w not in placed:  # just before its first reader, so the graph stays sorted
                nodes.append(dq_nodes[w])
                placed.add(w)
            n.input[1] = f"{w}.dequantized"
            rewritten += 1
        nodes.append(n)
    kept = [i for i in g.initializer if i.name not in dq_nodes]
    del g.initializer[:]
    g.initializer.extend(kept + new_inits)
    del g.node[:]
    g.node.extend(nodes)
    model.metadata_props.add(key="wint3r.weights", value="int8")
    return rewritten


def int8_weights_graph(src: Path, dst: Path) -> int:
    """Writes the graph `src` (with its weights file, if any) rewritten to `dst` and
    `dst`.data; returns the number of `MatMul`s rewritten. Both files appear at once: they are
    written in a folder beside `dst` and moved into place, the weights first."""
    src, dst = Path(src), Path(dst)
    model = onnx.load(str(src))  # loads the weights file beside it too
    count = int8_weights_model(model)
    if count == 0:
        raise ValueError(f"{src}: no MatMul reads a constant 2-D float weight; nothing to rewrite")
    onnx.checker.check_model(model)
    data = dst.name + ".data"
    with tempfile.TemporaryDirectory(dir=dst.parent, prefix=f".{dst.name}.") as tmp:
        tmp = Path(tmp)
        onnx.save_model(
            model, str(tmp / dst.name), save_as_external_data=True, location=data, size_threshold=1024
        )
        # onnx creates the weights file private (0600); give it the graph file's mode.
        os.chmod(tmp / data, (tmp / dst.name).stat().st_mode & 0o777)
        (tmp / data).replace(dst.parent / data)
        (tmp / dst.name).replace(dst)
    return count


def int8_weights_dir(src: Path, dst: Path, log=print) -> dict:
    """Writes the model directory `dst`: the OpenVINO directory `src` with int8 weights in the
    linear layers of its encoder, decoder step and camera head."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError(f"{dst}: the output must be another directory than the model")
    m = json.loads((src / "manifest.json").read_text())
    cpu = sorted(n for n, g in m["graphs"].items() if g.get("provider", "cpu") != "openvino")
    if cpu:
        raise ValueError(
            f"{src}: {', '.join(cpu)} run on ONNX Runtime's CPU provider, which widens int8 weights "
            "to fp32 and runs slower than the fp32 graph; int8-weights is for directories exported "
            "with --openvino (for the CPU provider, see the quantize command)"
        )
    dst.mkdir(parents=True, exist_ok=True)
    for name, g in m["graphs"].items():
        if name not in GRAPHS:
            for f in manifest_mod.graph_files(g):
                copy_file(src / f, dst / f)
            g["quantization"] = "fp32"
            continue
        log(f"{name} with int8 weights -> {dst / g['file']}")
        count = int8_weights_graph(src / g["file"], dst / g["file"])
        log(f"  {count} MatMuls read int8 weights")
        g["sha256"] = sha256_file(dst / g["file"])
        data = g["file"] + ".data"
        g["data"] = {"file": data, "sha256": sha256_file(dst / data)}
        g["quantization"] = SCHEME
    copy_file(src / m["initial_state"]["file"], dst / m["initial_state"]["file"])
    m["source"]["quantized_from"] = str(src.name)
    m["source"]["quantization_recipe"] = SCHEME
    manifest_mod.write(dst / "manifest.json", m)
    return m
