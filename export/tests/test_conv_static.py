"""The point head's calibrated int8 convolutions (`conv-static`): what they write, the budget they
keep, and how a recipe gets its calibration frames."""

import json
from collections import Counter

import numpy as np
import onnx
import onnxruntime as ort
import pytest

from wint3r_export import conv_static, preprocess
from wint3r_export.quant_common import declare_conv_inputs_float, deviation, point_head_feeds
from wint3r_export.quantize import GRAPHS, RECIPES, quantize_dir, quantize_graph

SIZE = (128, 96)


def frames(repo, n, skip=0):
    paths = sorted((repo / "samples" / "scene").glob("*.jpg"))[skip : skip + n]
    assert len(paths) == n, "the committed samples/scene frames"
    return np.stack([preprocess.load(p, SIZE)[0] for p in paths])


def session(path, optimized=None):
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    if optimized:
        opts.optimized_model_filepath = str(optimized)
    return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])


@pytest.fixture(scope="module")
def quantized(repo, tmp_path_factory):
    """The tiny point head in conv-static, calibrated on the first 6 sample frames."""
    tiny = repo / "onnx" / "tiny"
    feeds = point_head_feeds(tiny, frames(repo, 6), threads=1)
    dst = tmp_path_factory.mktemp("conv_static") / "point_head.onnx"
    report = conv_static.quantize(tiny / "point_head.onnx", dst, feeds, threads=1, log=lambda _: None)
    return tiny / "point_head.onnx", dst, feeds, report


def test_each_window_gives_a_calibration_sample_per_frame(quantized):
    _, _, feeds, _ = quantized
    assert len(feeds) == 8  # 6 frames: windows 0-3 and 2-5
    assert all(f["feat_global"].shape[0] == 1 and f.keys() == {"feat_global", "feat_final"} for f in feeds)


def test_ranges_read_back_from_the_first_trial_make_the_same_graph(quantized, tmp_path):
    """The budget search calibrates once: a later trial with the ranges file must write what a
    calibration of its own would."""
    src, _, feeds, report = quantized
    typed = tmp_path / "typed.onnx"
    declare_conv_inputs_float(src, typed)
    convs = [n.name for n in onnx.load(str(typed)).graph.node if n.op_type == "Conv"]
    ranges = tmp_path / "ranges.json"
    conv_static._qdq(typed, tmp_path / "first.onnx", feeds, convs[:1], ranges)
    assert ranges.is_file()
    conv_static._qdq(typed, tmp_path / "cached.onnx", feeds, report["kept"], ranges)
    conv_static._qdq(typed, tmp_path / "own.onnx", feeds, report["kept"])
    assert (tmp_path / "cached.onnx").read_bytes() == (tmp_path / "own.onnx").read_bytes()


def test_the_kept_convolutions_are_int8_and_the_head_stays_within_the_budget(quantized):
    src, dst, feeds, report = quantized
    convs = Counter(n.op_type for n in onnx.load(str(src)).graph.node)["Conv"]
    assert report["convolutions"] == convs and 0 < len(report["kept"]) <= convs
    assert set(report["alone"]) >= set(report["kept"])
    # Each kept Conv reads a dequantized activation and a dequantized weight.
    graph = onnx.load(str(dst)).graph
    made = {o: n.op_type for n in graph.node for o in n.output}
    qdq = [n for n in graph.node if n.op_type == "Conv" and made.get(n.input[0]) == "DequantizeLinear"]
    assert sorted(n.name for n in qdq) == sorted(report["kept"])
    ref, got = session(src), session(dst)
    worst = max(
        deviation(g, r)["max"] for f in feeds for g, r in zip(got.run(None, f), ref.run(None, f), strict=True)
    )
    assert 0 < worst <= conv_static.BUDGET
    assert worst == pytest.approx(report["deviation"], rel=1e-6)


def test_frames_it_was_not_calibrated_on_stay_close(repo, quantized):
    src, dst, _, _ = quantized
    unseen = point_head_feeds(repo / "onnx" / "tiny", frames(repo, 4, skip=4), threads=1)
    ref, got = session(src), session(dst)
    for f in unseen:
        for g, r in zip(got.run(None, f), ref.run(None, f), strict=True):
            assert np.isfinite(g).all()
            assert deviation(g, r)["max"] <= 3 * conv_static.BUDGET


def test_onnx_runtime_runs_them_as_qlinearconv(quantized, tmp_path):
    # The speed comes from ONNX Runtime fusing each QDQ group into its integer convolution.
    _, dst, _, report = quantized
    session(dst, optimized=tmp_path / "opt.onnx")
    ops = Counter(n.op_type for n in onnx.load(str(tmp_path / "opt.onnx")).graph.node)
    assert ops["QLinearConv"] == len(report["kept"])


def test_a_budget_nothing_meets_is_refused(quantized, tmp_path):
    src, _, feeds, _ = quantized
    with pytest.raises(ValueError, match="no convolution stays within"):
        conv_static.quantize(src, tmp_path / "q.onnx", feeds[:1], budget=0.0, threads=1, log=lambda _: None)
    assert not (tmp_path / "q.onnx").exists()
    with pytest.raises(ValueError, match="needs calibration frames"):
        conv_static.quantize(src, tmp_path / "q.onnx", [], log=lambda _: None)


def test_a_recipe_with_conv_static_needs_calibration_frames(repo, tmp_path):
    recipe = {**RECIPES["int8"], "point_head": "conv-static"}
    with pytest.raises(ValueError, match="conv-static calibrates"):
        quantize_dir(repo / "onnx" / "tiny", tmp_path / "d", recipe)
    with pytest.raises(ValueError, match="conv-static calibrates"):
        quantize_graph(repo / "onnx" / "tiny" / "point_head.onnx", tmp_path / "q.onnx", "conv-static")


def test_the_quantize_command_calibrates_on_a_folder_of_frames(repo, tmp_path, capsys):
    from wint3r_export import cli

    want = {**RECIPES["int8"], "point_head": "conv-static"}
    recipe = tmp_path / "recipe.json"
    recipe.write_text(json.dumps(want))
    args = ["quantize", str(repo / "onnx" / "tiny"), "--recipe", str(recipe)]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli.main([*args, "--out", str(tmp_path / "x"), "--calibration", str(empty)]) == 2
    assert "no .png or .jpg frames" in capsys.readouterr().err
    assert cli.main([*args, "--out", str(tmp_path / "y")]) == 2
    assert "conv-static calibrates" in capsys.readouterr().err
    out = tmp_path / "tiny-int8"
    assert cli.main([*args, "--out", str(out), "--calibration", str(repo / "samples" / "scene")]) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert {g: m["graphs"][g]["quantization"] for g in GRAPHS} == want
    assert m["graphs"]["point_head"]["precision"] == "int8"
    ops = Counter(n.op_type for n in onnx.load(str(out / "point_head.onnx")).graph.node)
    assert ops["QuantizeLinear"] > 0 and ops["Conv"] > 0


def test_auto_measures_on_the_given_frames_and_says_when_it_has_none(repo, tmp_path, capsys, monkeypatch):
    from wint3r_export import cli, quant_study

    monkeypatch.setattr(quant_study, "ROOM", tmp_path / "no-room")  # a user's clone has no shared room
    args = ["quantize", str(repo / "onnx" / "tiny"), "--recipe", "auto", "--rounds", "1", "--threads", "1"]
    assert cli.main([*args, "--out", str(tmp_path / "x")]) == 2
    assert "--calibration DIR" in capsys.readouterr().err
    out = tmp_path / "tiny-int8"
    assert cli.main([*args, "--out", str(out), "--calibration", str(repo / "samples" / "scene")]) == 0
    study = json.loads((tmp_path / "tiny-int8.study" / "study.json").read_text())
    assert set(study["stages"]["point_head"]["schemes"]) == {"fp32", "conv-dynamic", "conv-static"}
    m = json.loads((out / "manifest.json").read_text())
    assert {g: m["graphs"][g]["quantization"] for g in GRAPHS} == study["chosen"]
    # Every graph the study made is keyed to what made it: the calibrated one to its frames too.
    work, fp32 = (
        tmp_path / "tiny-int8.study",
        json.loads((repo / "onnx" / "tiny" / "manifest.json").read_text()),
    )
    frames = cli._calibration_frames(repo / "samples" / "scene")
    for graph, stage in study["stages"].items():
        for scheme in set(stage["schemes"]) - {"fp32"}:
            assert quant_study.made_graph(work, fp32, graph, scheme, frames) is not None, (graph, scheme)
    other = frames[::-1].copy()
    assert quant_study.made_graph(work, fp32, "point_head", "conv-static", other) is None
    assert quant_study.made_graph(work, fp32, "point_head", "conv-dynamic", other) is not None
