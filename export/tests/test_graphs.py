"""The committed tiny graphs against the PyTorch model, per graph and end to end (issue: parity).

Errors are printed (run pytest with -s to see the table) and judged against 1e-4 relative.
"""

import json

import onnx
import pytest

from wint3r_export import parity
from wint3r_export.config import TINY
from wint3r_export.graphs import specs
from wint3r_export.manifest import SCHEMA, SCHEMA_VERSION

TOL = 1e-4


def _report(rows):
    for r in rows:
        print(r)
    bad = [str(r) for r in rows if not r.ok]
    assert not bad, "\n".join(bad)


def test_each_graph_at_shapes_other_than_the_export_shape(tiny_model, tiny_graphs):
    _report(parity.graph_parity(tiny_model, tiny_graphs, TOL))


def test_incremental_camera_head_equals_the_masked_pool(tiny_model, tiny_graphs):
    _report(parity.camera_incremental_vs_pool(tiny_model, tiny_graphs, TOL))


@pytest.mark.parametrize("n", parity.SEQUENCE_LENGTHS)
def test_sequence_onnx_vs_torch(tiny_model, tiny_graphs, n):
    _report(parity.sequence_parity(tiny_model, tiny_graphs, TOL, lengths=(n,)))


def test_portrait_sequence(tiny_model, tiny_graphs):
    _report(parity.sequence_parity(tiny_model, tiny_graphs, TOL, size=(96, 64), lengths=(5,)))


def test_manifest_declares_the_graphs_as_exported(repo, tiny_model):
    d = repo / "onnx" / "tiny"
    m = json.loads((d / "manifest.json").read_text())
    assert m["schema"] == SCHEMA and m["schema_version"] == SCHEMA_VERSION
    assert m["config"]["name"] == "tiny" and m["source"]["checkpoint"] == "random:0"
    for spec in specs(tiny_model.cfg):
        g = m["graphs"][spec.name]
        model = onnx.load(str(d / g["file"]))
        meta = {p.key: p.value for p in model.metadata_props}
        assert meta["wint3r.graph"] == spec.name
        assert meta["wint3r.schema_version"] == str(SCHEMA_VERSION)
        ins = [
            (i.name, [d.dim_param or d.dim_value for d in i.type.tensor_type.shape.dim])
            for i in model.graph.input
        ]
        outs = [
            (o.name, [d.dim_param or d.dim_value for d in o.type.tensor_type.shape.dim])
            for o in model.graph.output
        ]
        assert ins == [(t["name"], t["shape"]) for t in g["inputs"]]
        assert outs == [(t["name"], t["shape"]) for t in g["outputs"]]


def test_tiny_graphs_fit_in_5_mb(repo):
    d = repo / "onnx" / "tiny"
    assert sum(p.stat().st_size for p in d.glob("*.onnx")) <= 5 * 2**20


def test_weights_are_stored_as_the_products_use_them(repo):
    """No Transpose of a weight at run time: the int8 quantizer only sees constant MatMul inputs
    (the camera head reuses its trunk in every iteration, which the exporter leaves unfolded)."""
    for f in sorted((repo / "onnx" / "tiny").glob("*.onnx")):
        g = onnx.load(str(f)).graph
        weights = {i.name for i in g.initializer}
        folded = [n.name for n in g.node if n.op_type == "Transpose" and n.input[0] in weights]
        assert not folded, f"{f.name}: {folded}"


def test_int8_quantizes_every_constant_weight_product(repo, tmp_path):
    from wint3r_export.quantize import quantize_graph

    src = repo / "onnx" / "tiny" / "camera_head.onnx"
    quantize_graph(src, tmp_path / "camera_head.onnx")
    before = onnx.load(str(src)).graph
    weights = {i.name for i in before.initializer}
    linear = sum(n.op_type == "MatMul" and n.input[1] in weights for n in before.node)
    # qkv, proj, fc1, fc2 per trunk block and iteration, the pose embedding, modulation, branch.
    cfg = TINY
    assert linear >= 4 * cfg.cam_depth * cfg.cam_iters
    after = onnx.load(str(tmp_path / "camera_head.onnx")).graph
    assert sum(n.op_type == "MatMulInteger" for n in after.node) == linear


# OpenVINO 2025.4's ONNX reader has neither of these; the exporter must lower them for it.
OPENVINO_UNREADABLE = {"Attention", "RotaryEmbedding"}


def test_openvino_directory_is_declared_for_openvino_at_bf16(repo):
    d = repo / "onnx" / "tiny-openvino"
    m = json.loads((d / "manifest.json").read_text())
    assert m["precision"] == "bf16"
    for name, g in m["graphs"].items():
        assert (g["provider"], g["precision"], g["opset"]) == ("openvino", "bf16", 18), name
        model = onnx.load(str(d / g["file"]))
        ops = {n.op_type for n in model.graph.node}
        assert not ops & OPENVINO_UNREADABLE, f"{name}: {ops & OPENVINO_UNREADABLE}"
        meta = {p.key: p.value for p in model.metadata_props}
        assert meta["wint3r.precision"] == "bf16"
    # The fp32 directory names no provider: the CPU one.
    m = json.loads((repo / "onnx" / "tiny" / "manifest.json").read_text())
    assert all("provider" not in g for g in m["graphs"].values())


def test_openvino_graphs_keep_their_weights_in_the_data_file_the_manifest_names(repo):
    """ONNX Runtime hands OpenVINO the graph it parsed: weights inside the file would be parsed
    and held twice, so every weight of 1 KiB or more is in `<graph>.onnx.data` beside it."""
    from onnx.external_data_helper import uses_external_data

    from wint3r_export.checkpoint import sha256_file

    d = repo / "onnx" / "tiny-openvino"
    m = json.loads((d / "manifest.json").read_text())
    for name, g in m["graphs"].items():
        data = g["data"]
        assert data["file"] == g["file"] + ".data", name
        assert sha256_file(d / data["file"]) == data["sha256"], name
        assert (d / data["file"]).stat().st_mode & 0o044 == 0o044, f"{name}: not readable by all"
        model = onnx.load(str(d / g["file"]), load_external_data=False)
        inline = [
            t.name for t in model.graph.initializer if not uses_external_data(t) and len(t.raw_data) >= 1024
        ]
        assert not inline, f"{name}: weights inside the graph file: {inline[:3]}"
        outside = {
            e.value
            for t in model.graph.initializer
            if uses_external_data(t)
            for e in t.external_data
            if e.key == "location"
        }
        assert outside == {data["file"]}, name
    # The CPU directory keeps its weights inline (ONNX Runtime's cache saves a mapped copy).
    m = json.loads((repo / "onnx" / "tiny" / "manifest.json").read_text())
    assert all("data" not in g for g in m["graphs"].values())


def test_openvino_graphs_are_the_same_model_in_fp32(repo, tiny_model):
    """The OpenVINO files hold fp32 weights; run by the CPU provider they are the model exactly
    (bf16 is OpenVINO's run-time choice, whose deviation the Rust tests measure)."""
    from wint3r_export.reference import OnnxGraphs

    graphs = OnnxGraphs(repo / "onnx" / "tiny-openvino", cpu_only=True)
    _report(parity.graph_parity(tiny_model, graphs, TOL, parity.QUICK_GRAPH_SHAPES))
    _report(parity.sequence_parity(tiny_model, graphs, TOL, size=(96, 64), lengths=(5,)))
