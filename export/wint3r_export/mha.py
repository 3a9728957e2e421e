"""Rewrites ONNX `Attention` nodes as `com.microsoft.MultiHeadAttention`, for ONNX Runtime's CPU.

Same maths, another kernel: onnxruntime 1.31 computes an unmasked opset-23 `Attention` by
materialising every head's full probability matrix (12 × 3,076² floats = 454 MB for the decoder's
global attention), while its `MultiHeadAttention` runs MLAS's tiled flash attention, which keeps
its blocks in L2. `MultiHeadAttention` takes (batch, tokens, heads·dim) tensors where `Attention`
took (batch, heads, tokens, dim), so each input gets a transpose and a reshape, and the output the
reverse; ONNX Runtime's transpose optimiser cancels them against the heads split and merge the
exporter already wrote around the attention.
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import helper, numpy_helper, shape_inference

MS_DOMAIN = "com.microsoft"


def _shapes(model: onnx.ModelProto) -> dict[str, list[int | None]]:
    """The static dims (None where symbolic) of every 4-D tensor that shape inference can tell.

    Inferred on a copy whose weights are declared inputs of their shapes: shape inference
    serialises the model, and a full-size graph is over a gigabyte of weights."""
    g = model.graph
    small, weights = [], []
    for i in g.initializer:
        if np.prod(i.dims, dtype=np.int64) <= 64:
            small.append(i)
        else:
            weights.append(helper.make_tensor_value_info(i.name, i.data_type, list(i.dims)))
    light = helper.make_model(
        helper.make_graph(g.node, g.name, [*g.input, *weights], g.output, small),
        opset_imports=model.opset_import,
    )
    light.ir_version = model.ir_version
    inferred = shape_inference.infer_shapes(light, data_prop=True)
    out = {}
    for v in list(inferred.graph.value_info) + list(inferred.graph.input):
        dims = v.type.tensor_type.shape.dim
        if len(dims) == 4:
            out[v.name] = [d.dim_value if d.HasField("dim_value") else None for d in dims]
    return out


def rewrite(model: onnx.ModelProto, single_sequence_only: bool = True) -> int:
    """Replaces the unmasked, non-causal `Attention` nodes of (B, heads, N, d) inputs in `model`
    in place; returns how many. With `single_sequence_only`, only those whose batch is statically
    1: attention over a whole window or the state, where flash attention pays; per-frame attention
    (a batch of frames, under 1,000 tokens each) ran faster materialised. Anything else an
    `Attention` node uses (a mask, a cache, a scale, a soft cap) is refused rather than dropped,
    and so is a query whose head count is not static."""
    g = model.graph
    if not any(n.op_type == "Attention" for n in g.node):
        return 0
    shape_of = _shapes(model)
    nodes, count, shapes = [], 0, {}
    for node in g.node:
        if node.op_type != "Attention" or node.domain not in ("", "ai.onnx"):
            nodes.append(node)
            continue
        q = shape_of.get(node.input[0], [None] * 4)
        if single_sequence_only and q[0] != 1:
            nodes.append(node)
            continue
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        unsupported = {
            k: v
            for k, v in attrs.items()
            if not (k in ("is_causal", "qk_matmul_output_mode") and v == 0 or k == "softcap" and v == 0.0)
        }
        if len(node.input) != 3 or len(node.output) != 1 or unsupported:
            raise ValueError(
                f"Attention node {node.name!r}: only plain (q, k, v) attention can become "
                f"MultiHeadAttention; it has {len(node.input)} inputs, {len(node.output)} outputs"
                f", attributes {unsupported}"
            )
        heads = q[1]
        if heads is None:
            raise ValueError(
                f"Attention node {node.name!r}: the head count of {node.input[0]!r} is not static"
            )
        shape3 = "wint3r_mha_bsd_shape"
        shape4 = f"wint3r_mha_bsnh_shape_{heads}"
        shapes[shape3] = [0, 0, -1]
        shapes[shape4] = [0, 0, heads, -1]
        tag = node.output[0]
        flat = []
        for i, x in enumerate(node.input):
            t = f"{tag}_mha_in{i}_t"
            f = f"{tag}_mha_in{i}"
            nodes.append(helper.make_node("Transpose", [x], [t], perm=[0, 2, 1, 3]))
            nodes.append(helper.make_node("Reshape", [t, shape3], [f]))
            flat.append(f)
        out3, out4 = f"{tag}_mha_out", f"{tag}_mha_out4"
        nodes.append(
            helper.make_node(
                "MultiHeadAttention", flat, [out3], domain=MS_DOMAIN, num_heads=heads, name=node.name
            )
        )
        nodes.append(helper.make_node("Reshape", [out3, shape4], [out4]))
        nodes.append(helper.make_node("Transpose", [out4], [node.output[0]], perm=[0, 2, 1, 3]))
        count += 1
    if not count:
        return 0
    del g.node[:]
    g.node.extend(nodes)
    g.initializer.extend(numpy_helper.from_array(np.array(v, np.int64), k) for k, v in shapes.items())
    if not any(o.domain == MS_DOMAIN for o in model.opset_import):
        model.opset_import.append(helper.make_opsetid(MS_DOMAIN, 1))
    return count
