"""`mix`: a model directory with a precision per graph, from directories of one export."""

import json
import os
import shutil

import pytest

from wint3r_export import cli
from wint3r_export import manifest as manifest_mod
from wint3r_export.half_cache import half_cache_dir
from wint3r_export.mix import GRAPHS, mix_dir
from wint3r_export.quantize import quantize_dir

QUIET = {"log": lambda *_: None}


@pytest.fixture(scope="module")
def tiny(repo):
    return repo / "onnx" / "tiny"


@pytest.fixture(scope="module")
def openvino(repo):
    return repo / "onnx" / "tiny-openvino"


@pytest.fixture(scope="module")
def int8(tiny, tmp_path_factory):
    out = tmp_path_factory.mktemp("int8") / "tiny-int8"
    quantize_dir(tiny, out, "int8-vnni", **QUIET)
    return out


@pytest.fixture(scope="module")
def plan(tiny, openvino, int8):
    return {"encoder": int8, "decoder_step": openvino, "point_head": openvino, "camera_head": tiny}


def linked_copy(src, dst):
    """`src` copied into `dst`, for a test to rewrite its manifest (copies, not links: pytest
    keeps its last folders, and a link left to a committed directory's external data makes
    onnx's checker refuse that directory)."""
    shutil.copytree(src, dst)
    return dst


def edit(d, change):
    m = json.loads((d / "manifest.json").read_text())
    change(m)
    manifest_mod.write(d / "manifest.json", m)
    return d


def test_each_graph_keeps_its_entry_and_files(plan, tiny, tmp_path):
    out = tmp_path / "mixed"
    m = mix_dir(plan, out, **QUIET)
    assert m == json.loads((out / "manifest.json").read_text())
    base = json.loads((tiny / "manifest.json").read_text())
    for g in GRAPHS:
        src = json.loads((plan[g] / "manifest.json").read_text())
        assert m["graphs"][g] == src["graphs"][g], g
        for f in manifest_mod.graph_files(m["graphs"][g]):
            assert (out / f).read_bytes() == (plan[g] / f).read_bytes(), f
            assert (out / f).stat().st_nlink == 1, f"{f} is linked to its source"
    got = {g: (e["precision"], e.get("provider", "cpu")) for g, e in m["graphs"].items()}
    assert got == {
        "encoder": ("int8", "cpu"),
        "decoder_step": ("bf16", "openvino"),
        "point_head": ("bf16", "openvino"),
        "camera_head": ("fp32", "cpu"),
    }
    assert m["precision"] == "mixed"
    assert m["source"]["mixed_from"] == {g: d.name for g, d in plan.items()}
    assert m["source"]["checkpoint"] == base["source"]["checkpoint"]
    # The int8 encoder's recipe was chosen on VNNI: the runtime's warning elsewhere still holds.
    assert m["source"]["int8_chosen_on"] == "vnni"
    assert "quantized_from" not in m["source"]
    for k in ("config", "window", "preprocess", "initial_state"):
        assert m[k] == base[k], k
    assert (out / "initial_state.npy").read_bytes() == (tiny / "initial_state.npy").read_bytes()


def test_one_source_keeps_its_precision(tiny, openvino, tmp_path):
    for src in (tiny, openvino):
        out = tmp_path / src.name
        m = mix_dir(dict.fromkeys(GRAPHS, src), out, **QUIET)
        want = json.loads((src / "manifest.json").read_text())
        assert m["precision"] == want["precision"]
        assert m["graphs"] == want["graphs"]


def test_another_export_is_refused_naming_the_field(plan, tmp_path):
    cases = [
        ("config.enc_dim", lambda m: m["config"].update(enc_dim=m["config"]["enc_dim"] * 2)),
        ("window.stride", lambda m: m["window"].update(stride=1)),
        ("source.checkpoint", lambda m: m["source"].update(checkpoint="random:1")),
        ("initial_state.sha256", lambda m: m["initial_state"].update(sha256="0" * 64)),
        ("preprocess.long_edge", lambda m: m["preprocess"].update(long_edge=640)),
    ]
    for i, (field, change) in enumerate(cases):
        other = edit(linked_copy(plan["point_head"], tmp_path / f"other{i}"), change)
        with pytest.raises(ValueError, match=field.replace(".", r"\.")) as e:
            mix_dir({**plan, "point_head": other}, tmp_path / f"out{i}", **QUIET)
        assert str(other) in str(e.value), e.value
        assert not (tmp_path / f"out{i}" / "manifest.json").exists()


def test_a_mixed_camera_cache_is_refused_naming_it(plan, tiny, tmp_path):
    half = tmp_path / "tiny-half-cache"
    half_cache_dir(tiny, half, **QUIET)
    # A float16 camera head beside graphs of float32 directories, and the other way round.
    for sources in ({**plan, "camera_head": half}, {**plan, "encoder": half}):
        with pytest.raises(ValueError, match="camera cache dtype") as e:
            mix_dir(sources, tmp_path / "out", **QUIET)
        assert "float16" in str(e.value) and "half-cache" in str(e.value), e.value
    # Every graph from float16 directories: the cache is float16, and says where it came from.
    m = mix_dir({**dict.fromkeys(GRAPHS, half), "encoder": half}, tmp_path / "ok", **QUIET)
    assert m["source"]["camera_cache_from"] == "tiny"
    # A camera head whose manifest says float16 but whose file reads float32.
    fp32_sha = json.loads((tiny / "manifest.json").read_text())["graphs"]["camera_head"]["sha256"]
    lying = edit(
        linked_copy(half, tmp_path / "lying"), lambda m: m["graphs"]["camera_head"].update(sha256=fp32_sha)
    )
    (lying / "camera_head.onnx").unlink()
    os.link(tiny / "camera_head.onnx", lying / "camera_head.onnx")
    with pytest.raises(ValueError, match=r"camera_head\.inputs\.past_keys\.0\.dtype"):
        mix_dir(dict.fromkeys(GRAPHS, lying), tmp_path / "out2", **QUIET)


def test_a_damaged_or_missing_source_is_refused(plan, tmp_path):
    damaged = linked_copy(plan["decoder_step"], tmp_path / "damaged")
    data = damaged / "decoder_step.onnx.data"
    b = bytearray(data.read_bytes())
    b[len(b) // 2] ^= 1
    data.unlink()  # a new file: the linked fixture is kept
    data.write_bytes(bytes(b))
    with pytest.raises(ValueError, match=r"graphs\.decoder_step: .*decoder_step\.onnx\.data has sha256"):
        mix_dir({**plan, "decoder_step": damaged}, tmp_path / "out", **QUIET)
    with pytest.raises(FileNotFoundError, match="no manifest.json"):
        mix_dir({**plan, "encoder": tmp_path}, tmp_path / "out", **QUIET)
    with pytest.raises(ValueError, match="none given for camera_head"):
        mix_dir({g: d for g, d in plan.items() if g != "camera_head"}, tmp_path / "out", **QUIET)
    with pytest.raises(ValueError, match="another directory than the sources"):
        mix_dir(plan, plan["encoder"], **QUIET)


def test_the_command(plan, tiny, tmp_path, capsys):
    out = tmp_path / "mixed"
    args = ["mix", "--out", str(out), "--base", str(tiny), "--encoder", str(plan["encoder"])]
    assert cli.main([*args, "--point-head", str(plan["point_head"])]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["source"]["mixed_from"] == {
        "encoder": plan["encoder"].name,
        "decoder_step": "tiny",
        "point_head": "tiny-openvino",
        "camera_head": "tiny",
    }
    assert m["precision"] == "mixed"
    # Without --base every graph must be named: the missing ones are.
    assert cli.main(["mix", "--out", str(tmp_path / "x"), "--encoder", str(tiny)]) == 2
    err = capsys.readouterr().err
    assert "mix: " in err and "none given for decoder_step, point_head, camera_head" in err, err
