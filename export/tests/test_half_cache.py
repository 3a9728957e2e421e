"""The half-cache camera head: float16 cache inputs widened exactly, every other file shared."""

import json
import shutil
from collections import Counter

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from wint3r_export.checkpoint import sha256_file
from wint3r_export.half_cache import half_cache_dir, half_cache_graph
from wint3r_export.reference import camera_cache


@pytest.fixture(scope="module")
def tiny(repo):
    return repo / "onnx" / "tiny"


@pytest.fixture(scope="module")
def half_dir(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("half") / "tiny-half-cache"
    half_cache_dir(tiny, out, log=lambda *_: None)
    return out


def session(path):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


def test_cache_inputs_become_float16_and_everything_else_stays(tiny, half_dir):
    src, dst = onnx.load(str(tiny / "camera_head.onnx")), onnx.load(str(half_dir / "camera_head.onnx"))
    layers = sum(i.name.startswith("past_keys.") for i in src.graph.input)
    assert layers > 0
    types = {i.name: i.type.tensor_type.elem_type for i in dst.graph.input}
    for name, t in types.items():
        want = onnx.TensorProto.FLOAT16 if name.startswith(("past_keys.", "past_values.")) else None
        assert want is None or t == want, name
    assert types["camera"] == onnx.TensorProto.FLOAT and types["past_length"] == onnx.TensorProto.INT64
    assert all(o.type.tensor_type.elem_type == onnx.TensorProto.FLOAT for o in dst.graph.output)
    added = Counter(n.op_type for n in dst.graph.node) - Counter(n.op_type for n in src.graph.node)
    assert added == Counter({"Cast": 2 * layers})
    # Each cast comes just before the first node that reads its output.
    nodes = list(dst.graph.node)
    for i, n in enumerate(nodes):
        if n.op_type == "Cast" and n.input[0].startswith("past_"):
            assert n.output[0] in nodes[i + 1].input or nodes[i + 1].op_type == "Cast"
    assert {p.key: p.value for p in dst.metadata_props}["wint3r.camera_cache"] == "float16"


def test_the_manifest_declares_it_and_the_other_files_are_the_same(tiny, half_dir):
    m = json.loads((half_dir / "manifest.json").read_text())
    src = json.loads((tiny / "manifest.json").read_text())
    cam = m["graphs"]["camera_head"]
    assert cam["sha256"] == sha256_file(half_dir / "camera_head.onnx")
    assert cam["sha256"] != src["graphs"]["camera_head"]["sha256"]
    dtypes = {t["name"]: t["dtype"] for t in cam["inputs"]}
    assert {d for n, d in dtypes.items() if n.startswith(("past_keys.", "past_values."))} == {"float16"}
    assert dtypes["camera"] == "float32"
    for name, g in m["graphs"].items():
        if name != "camera_head":
            assert g == src["graphs"][name]
            assert (half_dir / g["file"]).read_bytes() == (tiny / g["file"]).read_bytes()
            # Copied, not linked: onnx refuses external data with several links.
            assert (half_dir / g["file"]).stat().st_nlink == 1
    assert m["source"]["camera_cache_from"] == "tiny"
    assert m["precision"] == src["precision"]


def test_the_graph_on_a_float16_cache_is_the_float32_graph_on_its_values(tiny, half_dir):
    full, half = session(tiny / "camera_head.onnx"), session(half_dir / "camera_head.onnx")
    m = json.loads((half_dir / "manifest.json").read_text())
    rng = np.random.default_rng(3)
    c16 = camera_cache(m)
    assert c16.dtype == np.float16
    cam_dim = m["config"]["cam_dim"]
    for _ in range(3):
        feed = {"camera": rng.standard_normal((4, cam_dim), np.float32), **c16.inputs()}
        wide = {k: v.astype(np.float32) if v.dtype == np.float16 else v for k, v in feed.items()}
        a, b = half.run(None, feed), full.run(None, wide)
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)
        c16.append(a[1], a[2])
    assert c16.len == 12 and c16.keys[0].dtype == np.float16


def test_it_refuses_a_half_graph_another_graph_and_its_own_directory(tiny, half_dir, tmp_path):
    with pytest.raises(ValueError, match="already half"):
        half_cache_graph(half_dir / "camera_head.onnx", tmp_path / "x.onnx")
    with pytest.raises(ValueError, match="not a camera head"):
        half_cache_graph(tiny / "encoder.onnx", tmp_path / "x.onnx")
    copy = tmp_path / "copy"
    shutil.copytree(tiny, copy)
    with pytest.raises(ValueError, match="another directory"):
        half_cache_dir(copy, copy, log=lambda *_: None)
    assert not list(tmp_path.glob("*.onnx"))


def test_verify_passes_a_half_cache_directory_at_the_float32_tolerance(half_dir):
    from wint3r_export.cli import main

    assert main(["verify", str(half_dir), "--quick"]) == 0
