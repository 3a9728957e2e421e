"""A model directory whose camera head reads a float16 key/value cache: half the memory per frame.

The camera cache is the one thing of a stream that grows without bound (192 KiB per frame in
float16 for the full model, against 384 KiB in float32). The transformed camera head takes
`past_keys.*` / `past_values.*` as float16 and casts each layer's buffers to float32 just before
its attention, so the products and the softmax stay float32; its outputs (this window's keys and
values, float32) are rounded to float16 by the runtime when it stores them. Casting float16 to
float32 is exact: the graph on a float16 cache computes what the float32 graph computes on the
same values, and the only deviation is the rounding of the stored keys and values.

float16, not bfloat16: keys and values are products of layer-normed tokens with fixed weights,
far inside float16's range, where its 11-bit significand is 8× finer than bfloat16's; the runtime
refuses a key or value beyond float16's range rather than store an infinity.

Every other file of the directory is copied (onnx refuses external data with several links).
"""

from __future__ import annotations

import json
from pathlib import Path

import onnx

from . import manifest as manifest_mod
from .checkpoint import sha256_file
from .files import copy_file

CACHE_INPUTS = ("past_keys.", "past_values.")


def _is_cache_input(name: str) -> bool:
    return name.startswith(CACHE_INPUTS)


def half_cache_graph(src: Path, dst: Path) -> int:
    """Writes the camera head `src` with float16 cache inputs to `dst` (atomically); returns the
    number of inputs changed."""
    model = onnx.load(str(src))
    g = model.graph
    changed = []
    for inp in g.input:
        if not _is_cache_input(inp.name):
            continue
        if inp.type.tensor_type.elem_type != onnx.TensorProto.FLOAT:
            raise ValueError(f"{src}: input {inp.name} is not float32; is the cache already half?")
        inp.type.tensor_type.elem_type = onnx.TensorProto.FLOAT16
        changed.append(inp.name)
    if not changed:
        raise ValueError(f"{src}: no past_keys.* / past_values.* inputs; not a camera head")
    rename = {name: f"{name}.float32" for name in changed}
    for node in g.node:
        for i, name in enumerate(node.input):
            if name in rename:
                node.input[i] = rename[name]
    # Each Cast sits just before the layer that reads it: ONNX Runtime frees its float32 copy
    # after that layer's attention, so at most one layer is widened at a time.
    first_use = {}
    for pos, node in enumerate(g.node):
        for name in node.input:
            first_use.setdefault(name, pos)
    casts = sorted(
        (first_use[rename[n]], onnx.helper.make_node("Cast", [n], [rename[n]], to=onnx.TensorProto.FLOAT))
        for n in changed
        if rename[n] in first_use
    )
    nodes = list(g.node)
    for offset, (pos, cast) in enumerate(casts):
        nodes.insert(pos + offset, cast)
    del g.node[:]
    g.node.extend(nodes)
    model.metadata_props.add(key="wint3r.camera_cache", value="float16")  # a half graph is refused above
    onnx.checker.check_model(model)
    tmp = Path(dst).with_suffix(".onnx.tmp")
    onnx.save_model(model, str(tmp))
    tmp.replace(dst)
    return len(changed)


def half_cache_dir(src: Path, dst: Path, log=print) -> dict:
    """Writes the model directory `dst`: `src` with a camera head that reads a float16 cache."""
    src, dst = Path(src), Path(dst)
    if src.resolve() == dst.resolve():
        raise ValueError(f"{dst}: the output must be another directory than the model")
    m = json.loads((src / "manifest.json").read_text())
    dst.mkdir(parents=True, exist_ok=True)
    for name, g in m["graphs"].items():
        if name != "camera_head":
            for f in manifest_mod.graph_files(g):
                copy_file(src / f, dst / f)
            continue
        log(f"camera head with a float16 cache -> {dst / g['file']}")
        half_cache_graph(src / g["file"], dst / g["file"])
        g["sha256"] = sha256_file(dst / g["file"])
        g.pop("data", None)  # the rewritten graph holds its weights inline
        for t in g["inputs"]:
            if _is_cache_input(t["name"]):
                t["dtype"] = "float16"
    copy_file(src / m["initial_state"]["file"], dst / m["initial_state"]["file"])
    m["source"]["camera_cache_from"] = str(src.name)
    manifest_mod.write(dst / "manifest.json", m)
    return m
