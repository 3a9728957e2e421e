"""int8 weights for OpenVINO directories: which products change, how far each weight moves,
what the manifest says, and what is refused."""

import json
from collections import Counter

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import numpy_helper

from wint3r_export.checkpoint import sha256_file
from wint3r_export.int8_weights import GRAPHS, int8_weights_dir, int8_weights_graph, quantize_columns


@pytest.fixture(scope="module")
def ov(repo):
    return repo / "onnx" / "tiny-openvino"


@pytest.fixture(scope="module")
def w8(ov, tmp_path_factory):
    out = tmp_path_factory.mktemp("w8") / "tiny-openvino-int8-weights"
    int8_weights_dir(ov, out, log=lambda *_: None)
    return out


def _weights(model):
    return {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}


def _session(path):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    # ONNX Runtime's CPU kernels: they compute the graph as written, the weights widened to fp32.
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def test_columns_round_to_within_half_a_step():
    rng = np.random.default_rng(0)
    w = rng.standard_normal((96, 40)).astype(np.float32) * np.linspace(0.01, 3, 40, dtype=np.float32)
    w[:, 7] = 0
    q, scale = quantize_columns(w)
    assert q.dtype == np.int8 and scale.dtype == np.float32 and scale.shape == (40,)
    assert np.abs(q).max() == 127 and q.min() >= -127
    assert scale[7] == 1 and not q[:, 7].any()
    err = np.abs(q * scale - w)
    assert (err <= scale / 2 * (1 + 1e-5)).all()
    # Each column's largest magnitude is exact up to the scale's own rounding.
    np.testing.assert_allclose(np.abs(q * scale).max(axis=0), np.abs(w).max(axis=0), rtol=1e-6)


@pytest.mark.parametrize("graph", GRAPHS)
def test_every_matmul_on_a_constant_weight_reads_int8_and_nothing_else_changes(ov, w8, graph):
    src = onnx.load(str(ov / f"{graph}.onnx"))
    dst = onnx.load(str(w8 / f"{graph}.onnx"))
    before, after = _weights(src), _weights(dst)
    matmuls = [n for n in src.graph.node if n.op_type == "MatMul"]
    on_weights = [n for n in matmuls if n.input[1] in before and before[n.input[1]].ndim == 2]
    assert on_weights, graph
    added = Counter(n.op_type for n in dst.graph.node) - Counter(n.op_type for n in src.graph.node)
    assert added == Counter({"DequantizeLinear": len({n.input[1] for n in on_weights})})
    producers = {o: n for n in dst.graph.node for o in n.output}
    for n in dst.graph.node:
        if n.op_type != "MatMul":
            continue
        dq = producers.get(n.input[1])
        if dq is None or dq.op_type != "DequantizeLinear":
            assert n.input[1] not in after or after[n.input[1]].ndim != 2, n.name
            continue
        q, scale, zero = (after[x] for x in dq.input)
        assert q.dtype == np.int8 and zero.dtype == np.int8 and not zero.any()
        assert {a.name: a.i for a in dq.attribute} == {"axis": 1}
        w = before[dq.input[0].removesuffix(".int8")]
        assert scale.shape == (w.shape[1],)
        # Half a step, up to float32's rounding of the quotient.
        assert (np.abs(q * scale - w) <= scale / 2 * (1 + 1e-5)).all()
    # No float 2-D weight is left for a MatMul, and the graph's interface is the same.
    assert not any(a.ndim == 2 and a.dtype == np.float32 and n in before for n, a in after.items())
    assert [i.name for i in dst.graph.input] == [i.name for i in src.graph.input]
    assert [o.name for o in dst.graph.output] == [o.name for o in src.graph.output]
    assert {p.key: p.value for p in dst.metadata_props}["wint3r.weights"] == "int8"


def test_the_rewritten_graph_computes_the_original_on_rounded_weights(ov, w8):
    """On ONNX Runtime's CPU kernels both graphs run in fp32: the outputs differ by the weights'
    rounding only, which moves the tiny decoder step's outputs by about 1e-2 of their range."""
    m = json.loads((ov / "manifest.json").read_text())
    g = m["graphs"]["decoder_step"]
    rng = np.random.default_rng(1)
    feed = {}
    for t in g["inputs"]:
        shape = [d if isinstance(d, int) else {"rows": 4, "cols": 6}[d] for d in t["shape"]]
        feed[t["name"]] = rng.standard_normal(shape).astype(np.float32)
    a = _session(ov / g["file"]).run(None, feed)
    b = _session(w8 / g["file"]).run(None, feed)
    for x, y, t in zip(a, b, g["outputs"], strict=True):
        rel = np.abs(x - y).max() / np.abs(x).max()
        print(f"decoder_step {t['name']}: max rel {rel:.2e}")
        assert 0 < rel < 5e-2, t["name"]


def test_the_manifest_names_the_scheme_and_every_file_it_lists(ov, w8):
    src = json.loads((ov / "manifest.json").read_text())
    m = json.loads((w8 / "manifest.json").read_text())
    assert m["precision"] == src["precision"] == "bf16"
    assert m["source"]["quantized_from"] == "tiny-openvino"
    assert m["source"]["quantization_recipe"] == "int8-weights"
    for name, g in m["graphs"].items():
        assert g["provider"] == "openvino" and g["precision"] == "bf16"
        assert g["quantization"] == ("int8-weights" if name in GRAPHS else "fp32")
        assert g["sha256"] == sha256_file(w8 / g["file"])
        assert g["data"]["sha256"] == sha256_file(w8 / g["data"]["file"])
        assert {k: v for k, v in g.items() if k not in ("sha256", "data", "quantization")} == {
            k: v for k, v in src["graphs"][name].items() if k not in ("sha256", "data")
        }
        size = sum((w8 / f).stat().st_size for f in (g["file"], g["data"]["file"]))
        was = sum((ov / f).stat().st_size for f in (g["file"], g["data"]["file"]))
        if name in GRAPHS:
            # The rewritten weights take a quarter of their bytes, plus a scale per column and the
            # graph file's new nodes.
            before = _weights(onnx.load(str(ov / g["file"])))
            dq = [n for n in onnx.load(str(w8 / g["file"]), load_external_data=False).graph.node]
            rewritten = sum(
                before[n.input[0].removesuffix(".int8")].nbytes for n in dq if n.op_type == "DequantizeLinear"
            )
            assert was - size > 0.7 * rewritten > 0, name
        else:
            assert (w8 / g["data"]["file"]).read_bytes() == (ov / g["data"]["file"]).read_bytes()
            # Copied, not linked: onnx refuses external data with several links.
            assert (w8 / g["data"]["file"]).stat().st_nlink == 1


def test_it_refuses_a_cpu_directory_its_own_directory_and_a_graph_without_weights(repo, ov, w8, tmp_path):
    with pytest.raises(ValueError, match=r"tiny: .*CPU provider.*--openvino"):
        int8_weights_dir(repo / "onnx" / "tiny", tmp_path / "out", log=lambda *_: None)
    assert not (tmp_path / "out").exists()
    with pytest.raises(ValueError, match="another directory"):
        int8_weights_dir(w8, w8, log=lambda *_: None)
    # Rewritten once, no float weight is left to rewrite.
    with pytest.raises(ValueError, match="nothing to rewrite"):
        int8_weights_graph(w8 / "encoder.onnx", tmp_path / "encoder.onnx")
    assert not list(tmp_path.glob("*.onnx*"))


def test_the_cli_writes_it_and_names_a_bad_directory(ov, tmp_path, capsys):
    from wint3r_export.cli import main

    assert main(["int8-weights", str(ov), "--out", str(tmp_path / "w8")]) == 0
    assert (tmp_path / "w8" / "manifest.json").is_file()
    assert main(["int8-weights", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x")]) == 2
    assert "nowhere" in capsys.readouterr().err
