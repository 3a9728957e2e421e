"""Exports the four graphs and the initial state of a WinT3R model into a model directory.

Graphs use the torch.export-based ONNX exporter with named dynamic axes: one encoder for every
height and width that are multiples of 16, any number of frames for the heads, any camera pool.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import subprocess
import tempfile
import warnings
from pathlib import Path

import numpy as np
import onnx
import torch
from torch.export import Dim

from . import __version__, manifest, mha
from .checkpoint import sha256_file
from .config import Config
from .graphs import GraphSpec, example_inputs, specs
from .model import WinT3R, lowering

MAX_GRID = 64  # rows/cols of patches: images up to 1024 px on a side


def dynamic_shapes(spec: GraphSpec) -> dict:
    rows, cols = Dim("rows", min=1, max=MAX_GRID), Dim("cols", min=1, max=MAX_GRID)
    frames = Dim("frames", min=1, max=1024)
    capacity = Dim("capacity", min=0, max=1 << 24)
    table = {
        "encoder": {"images": {0: frames, 2: 16 * rows, 3: 16 * cols}},
        "decoder_step": {"tokens": {1: rows, 2: cols}, "state": None},
        "point_head": {
            "feat_global": {0: frames, 1: rows, 2: cols},
            "feat_final": {0: frames, 1: rows, 2: cols},
        },
        # Positional: camera, past_length, then the per-layer caches (a *args tuple).
        "camera_head": (None, None, tuple({1: capacity} for _ in spec.inputs[2:])),
    }
    return table[spec.name]


def _name_dims(model: onnx.ModelProto, spec: GraphSpec) -> None:
    """Gives graph inputs/outputs the contract's symbolic dim names (the exporter invents its own)."""
    for values, tensors in ((model.graph.input, spec.inputs), (model.graph.output, spec.outputs)):
        by_name = {t.name: t for t in tensors}
        for v in values:
            t = by_name[v.name]
            dims = v.type.tensor_type.shape.dim
            if len(dims) != len(t.shape):
                raise RuntimeError(f"{spec.name}.{v.name}: rank {len(dims)}, contract says {len(t.shape)}")
            for d, s in zip(dims, t.shape, strict=True):
                if isinstance(s, str):
                    d.Clear()
                    d.dim_param = s
                elif d.HasField("dim_value") and d.dim_value != s:
                    raise RuntimeError(f"{spec.name}.{v.name}: dim {d.dim_value}, contract says {s}")


def _strip_debug_info(model: onnx.ModelProto) -> None:
    """Drops per-node stack traces, doc strings and the exporter's graph-level notes: they are most
    of a small graph's bytes, and the notes list symbolic ranges in hash order (not reproducible)."""
    del model.graph.metadata_props[:]
    for node in model.graph.node:
        del node.metadata_props[:]
        node.doc_string = ""
    del model.graph.value_info[:]


def _fold_weight_transposes(model: onnx.ModelProto) -> None:
    """Stores W^T for every `Transpose(initializer)`: the exporter folds a linear layer's transpose
    only when the layer is used once, and the camera head reuses its trunk in every iteration.
    Quantization needs the weight as a constant MatMul input to see it."""
    from onnx import numpy_helper

    g = model.graph
    inits = {i.name: i for i in g.initializer}
    keep = []
    for node in g.node:
        if node.op_type != "Transpose" or node.input[0] not in inits:
            keep.append(node)
            continue
        w = numpy_helper.to_array(inits[node.input[0]])
        perm = next((list(a.ints) for a in node.attribute if a.name == "perm"), None)
        g.initializer.append(numpy_helper.from_array(np.ascontiguousarray(w.transpose(perm)), node.output[0]))
    del g.node[:]
    g.node.extend(keep)
    used = {i for n in g.node for i in n.input} | {o.name for o in g.output}
    live = [i for i in g.initializer if i.name in used]
    del g.initializer[:]
    g.initializer.extend(live)


def _set_metadata(model: onnx.ModelProto, cfg: Config, spec: GraphSpec, precision: str) -> None:
    meta = {
        "wint3r.schema": manifest.SCHEMA,
        "wint3r.schema_version": str(manifest.SCHEMA_VERSION),
        "wint3r.graph": spec.name,
        "wint3r.config": cfg.name,
        "wint3r.precision": precision,
        "wint3r.window_size": str(cfg.window_size),
        "wint3r.window_stride": str(cfg.window_stride),
        "wint3r.enc_dim": str(cfg.enc_dim),
        "wint3r.dec_dim": str(cfg.dec_dim),
        "wint3r.state_size": str(cfg.state_size),
        "wint3r.cam_dim": str(cfg.cam_dim),
    }
    del model.metadata_props[:]
    for k, v in meta.items():
        model.metadata_props.add(key=k, value=v)
    model.producer_name = "wint3r-export"
    model.producer_version = __version__


def export_graph(
    spec: GraphSpec,
    model: WinT3R,
    cfg: Config,
    path: Path,
    verbose: bool = False,
    opset: int = manifest.OPSET,
    precision: str = "fp32",
    external_data: bool = False,
) -> None:
    wrapper = spec.wrapper(model).eval()
    args = example_inputs(spec, cfg)
    quiet = contextlib.nullcontext() if verbose else contextlib.redirect_stdout(io.StringIO())
    with torch.no_grad(), warnings.catch_warnings(), quiet:
        warnings.simplefilter("ignore")
        logging.getLogger("torch").setLevel(logging.ERROR)
        program = torch.onnx.export(
            wrapper,
            args,
            dynamo=True,
            external_data=False,
            input_names=[t.name for t in spec.inputs],
            output_names=[t.name for t in spec.outputs],
            dynamic_shapes=dynamic_shapes(spec),
            opset_version=opset,
            optimize=True,
            verify=False,
        )
    proto = program.model_proto
    _name_dims(proto, spec)
    _fold_weight_transposes(proto)
    mha.rewrite(proto)  # opset 18 (OpenVINO) has no Attention op: nothing to rewrite there
    _strip_debug_info(proto)
    _set_metadata(proto, cfg, spec, precision)
    save_graph(proto, path, external_data)


def data_file(graph_file: str) -> str:
    """The name of a graph's external weights file, beside it."""
    return graph_file + ".data"


def save_graph(proto: onnx.ModelProto, path: Path, external_data: bool = False) -> None:
    """Writes `proto` to `path` atomically; `external_data`: every weight of 1 KiB or more in
    `data_file(path.name)` beside it (written first, so that a graph file never names weights
    that are not there yet)."""
    tmp = path.with_name(path.name + ".tmp")
    if not external_data:
        onnx.save_model(proto, str(tmp))
        tmp.replace(path)
        return
    with tempfile.TemporaryDirectory(dir=path.parent, prefix=".export-") as work:
        staged = Path(work) / path.name
        onnx.save_model(
            proto,
            str(staged),
            save_as_external_data=True,
            all_tensors_to_one_file=True,
            location=data_file(path.name),
            size_threshold=1024,
        )
        data = staged.with_name(data_file(path.name))
        # onnx creates the data file owner-only; a model directory is read by whoever runs it.
        umask = os.umask(0)
        os.umask(umask)
        data.chmod(0o666 & ~umask)
        data.replace(path.with_name(data.name))
        staged.replace(path)


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=Path(__file__).parent,
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_initial_state(model: WinT3R, path: Path) -> dict:
    with torch.no_grad():
        state = model.initial_state().numpy().astype(np.float32)
    tmp = path.with_suffix(".npy.tmp")
    with open(tmp, "wb") as f:
        np.save(f, state)
    tmp.replace(path)
    return {"file": path.name, "sha256": sha256_file(path), "dtype": "float32", "shape": list(state.shape)}


def export_model(model: WinT3R, out_dir: Path, checkpoint: str, log=print, openvino: bool = False) -> dict:
    """Writes the four graphs, initial_state.npy and manifest.json; returns the manifest.

    `openvino`: graphs for ONNX Runtime's OpenVINO execution provider, run at bf16 (opset 18,
    which OpenVINO reads, written as `lowering.for_openvino` says; the files stay fp32 and
    OpenVINO lowers the products to AMX-BF16). Their weights go to a data file beside each graph:
    the provider hands OpenVINO the graph ONNX Runtime parsed, so inline weights are parsed and
    held twice (on a Zen 4 EPYC, AVX-512 without AMX, the full model opened in 27-30 s at 10.8 GB
    peak, and in 8-13 s at 8.3 GB with the weights beside the graphs)."""
    opset, precision, provider = (
        (manifest.OPENVINO_OPSET, "bf16", "openvino") if openvino else (manifest.OPSET, "fp32", "cpu")
    )
    cfg = model.cfg
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model.eval()
    graphs = {}
    for spec in specs(cfg):
        log(f"exporting {spec.name} -> {out_dir / spec.file}")
        with lowering.for_openvino() if openvino else contextlib.nullcontext():
            export_graph(
                spec,
                model,
                cfg,
                out_dir / spec.file,
                opset=opset,
                precision=precision,
                external_data=openvino,
            )
        sha = sha256_file(out_dir / spec.file)
        data = None
        if openvino:
            name = data_file(spec.file)
            data = {"file": name, "sha256": sha256_file(out_dir / name)}
        graphs[spec.name] = manifest.graph_entry(spec, sha, precision, opset, provider, data)
    state = write_initial_state(model, out_dir / "initial_state.npy")
    source = {
        "checkpoint": checkpoint,
        "exporter_version": __version__,
        "exporter_commit": git_commit(),
        "torch": torch.__version__.split("+")[0],
        "onnx": onnx.__version__,
    }
    m = manifest.build(cfg, graphs, state, source, precision)
    manifest.write(out_dir / "manifest.json", m)
    return m
