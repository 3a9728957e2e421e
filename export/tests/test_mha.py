"""`mha.rewrite`: ONNX Attention as com.microsoft.MultiHeadAttention, same outputs."""

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper
from tolerance import EPS32, assert_close, rel_err

from wint3r_export import mha


def _attention_graph(batch: int, inputs=("q", "k", "v"), **attrs) -> onnx.ModelProto:
    shape = {"q": [batch, 3, 5, 8], "k": [batch, 3, 7, 8], "v": [batch, 3, 7, 8], "mask": [5, 7]}
    types = {"mask": TensorProto.BOOL}
    g = helper.make_graph(
        [helper.make_node("Attention", list(inputs), ["o"], **attrs)],
        "attention",
        [helper.make_tensor_value_info(n, types.get(n, TensorProto.FLOAT), shape[n]) for n in inputs],
        [helper.make_tensor_value_info("o", TensorProto.FLOAT, [batch, 3, 5, 8])],
    )
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 23)])
    m.ir_version = 10
    return m


def _run(model: onnx.ModelProto, feeds: dict) -> np.ndarray:
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    s = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    return s.run(None, feeds)[0]


def _feeds(batch: int) -> dict:
    rng = np.random.default_rng(0)
    return {
        n: rng.standard_normal((batch, 3, t, 8)).astype(np.float32) for n, t in (("q", 5), ("k", 7), ("v", 7))
    }


def test_single_sequence_attention_becomes_multi_head_attention_with_the_same_output():
    model, feeds = _attention_graph(1), _feeds(1)
    before = _run(model, feeds)
    assert mha.rewrite(model) == 1
    assert [n.op_type for n in model.graph.node if n.op_type.endswith("Attention")] == ["MultiHeadAttention"]
    after = _run(model, feeds)
    err = rel_err(after, before)
    print(f"MultiHeadAttention vs Attention: max relative |Δ| {err:.1e}")
    assert err <= 64 * EPS32


def test_a_batch_of_sequences_stays_attention_unless_asked():
    model, feeds = _attention_graph(4), _feeds(4)
    assert mha.rewrite(model) == 0
    assert [n.op_type for n in model.graph.node] == ["Attention"]
    before = _run(model, feeds)
    assert mha.rewrite(model, single_sequence_only=False) == 1
    assert_close(_run(model, feeds), before, 64 * EPS32, "batched MultiHeadAttention")


def test_a_masked_attention_is_refused_not_dropped():
    model = _attention_graph(1, inputs=("q", "k", "v", "mask"))
    with pytest.raises(ValueError, match="only plain"):
        mha.rewrite(model)
    model = _attention_graph(1, is_causal=1)
    with pytest.raises(ValueError, match="is_causal"):
        mha.rewrite(model)


def test_the_exported_decoder_uses_multi_head_attention_for_window_and_state(repo):
    """The committed tiny decoder: the window-wide and state attentions run as
    MultiHeadAttention; the per-frame local attention (a batch of 4 frames) stays Attention."""
    m = onnx.load(str(repo / "onnx" / "tiny" / "decoder_step.onnx"), load_external_data=False)
    ops = [n.op_type for n in m.graph.node]
    layers = 2
    assert ops.count("MultiHeadAttention") == 4 * layers
    assert ops.count("Attention") == layers
    enc = onnx.load(str(repo / "onnx" / "tiny" / "encoder.onnx"), load_external_data=False)
    assert "MultiHeadAttention" not in [n.op_type for n in enc.graph.node]
