"""The int8 schemes (what each writes into a graph), recipes, and the study's choice rule."""

import json
from collections import Counter

import numpy as np
import onnx
import pytest
from onnx import numpy_helper

from wint3r_export import quant_common, quant_study
from wint3r_export.quantize import GRAPHS, RECIPES, check_scheme, quantize_dir, quantize_graph


def ops(path) -> Counter:
    return Counter(n.op_type for n in onnx.load(str(path)).graph.node)


def constant_matmuls(path) -> int:
    g = onnx.load(str(path)).graph
    weights = {i.name for i in g.initializer}
    return sum(n.op_type == "MatMul" and n.input[1] in weights for n in g.node)


def scale_of(node) -> str:
    """The weight scale of a MatMulInteger the quantizer wrote (`W_quantized` has `W_scale`)."""
    return node.input[1].removesuffix("_quantized") + "_scale"


@pytest.fixture(scope="module")
def camera_head(repo):
    return repo / "onnx" / "tiny" / "camera_head.onnx"


def test_dynamic_quantizes_every_constant_weight_product_per_tensor(camera_head, tmp_path):
    dst = tmp_path / "q.onnx"
    quantize_graph(camera_head, dst, "dynamic")
    linear = constant_matmuls(camera_head)
    assert linear > 0
    assert ops(dst)["MatMulInteger"] == linear
    model = onnx.load(str(dst))
    inits = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    scales = [inits[scale_of(n)] for n in model.graph.node if n.op_type == "MatMulInteger"]
    assert all(s.size == 1 for s in scales)


def test_dynamic_channel_has_a_scale_per_output_channel_and_7_bit_weights(camera_head, tmp_path):
    dst = tmp_path / "q.onnx"
    quantize_graph(camera_head, dst, "dynamic-channel")
    model = onnx.load(str(dst))
    inits = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    products = [n for n in model.graph.node if n.op_type == "MatMulInteger"]
    assert len(products) == constant_matmuls(camera_head)
    for n in products:
        w = inits[n.input[1]]
        assert w.dtype == np.int8
        # 7 bits: no u8 x s8 pair can saturate vpmaddubsw's 16-bit sums.
        assert w.min() >= -64 and w.max() <= 64, (n.name, w.min(), w.max())
        assert inits[scale_of(n)].shape == (w.shape[1],)


@pytest.mark.parametrize("block", [32, 128])
def test_nbits8_writes_matmulnbits_with_8_bit_blocks(camera_head, tmp_path, block):
    dst = tmp_path / "q.onnx"
    quantize_graph(camera_head, dst, f"nbits8-b{block}")
    nodes = [n for n in onnx.load(str(dst)).graph.node if n.op_type == "MatMulNBits"]
    assert len(nodes) == constant_matmuls(camera_head)
    for n in nodes:
        attrs = {a.name: onnx.helper.get_attribute_value(a) for a in n.attribute}
        assert (attrs["bits"], attrs["block_size"], attrs["accuracy_level"]) == (8, block, 4)


def test_conv_dynamic_makes_the_point_heads_convolutions_integer(repo, tmp_path):
    src = repo / "onnx" / "tiny" / "point_head.onnx"
    dst = tmp_path / "q.onnx"
    quantize_graph(src, dst, "conv-dynamic")
    before, after = ops(src), ops(dst)
    assert after["ConvInteger"] == before["Conv"] > 0
    assert after["ConvTranspose"] == before["ConvTranspose"]


def test_unknown_scheme_and_incomplete_recipes_are_refused(repo, tmp_path):
    with pytest.raises(ValueError, match="unknown quantization scheme"):
        quantize_graph(repo / "onnx" / "tiny" / "camera_head.onnx", tmp_path / "q.onnx", "int4")
    with pytest.raises(ValueError, match="a recipe names a scheme for each"):
        quantize_dir(repo / "onnx" / "tiny", tmp_path / "d", {"encoder": "dynamic"})
    bad = {**RECIPES["int8"], "point_head": "dynamic"}
    with pytest.raises(ValueError, match="graph point_head: scheme 'dynamic'"):
        quantize_dir(repo / "onnx" / "tiny", tmp_path / "d", bad)
    with pytest.raises(ValueError, match="unknown recipe"):
        quantize_dir(repo / "onnx" / "tiny", tmp_path / "d", "int3")


@pytest.mark.parametrize("name", sorted(RECIPES))
def test_every_shipped_recipe_names_an_allowed_scheme_per_graph(name):
    assert set(RECIPES[name]) == set(GRAPHS)
    for graph, scheme in RECIPES[name].items():
        check_scheme(graph, scheme)


def test_the_manifest_records_each_graphs_scheme(repo, tmp_path):
    recipe = {
        "encoder": "fp32",
        "decoder_step": "dynamic-channel",
        "point_head": "fp32",
        "camera_head": "dynamic",
    }
    m = quantize_dir(repo / "onnx" / "tiny", tmp_path / "d", recipe, log=lambda _: None)
    on_disk = json.loads((tmp_path / "d" / "manifest.json").read_text())
    assert on_disk == m
    assert {g: m["graphs"][g]["quantization"] for g in GRAPHS} == recipe
    assert m["graphs"]["encoder"]["precision"] == "fp32"
    assert m["graphs"]["decoder_step"]["precision"] == "int8"


def test_a_studied_graph_is_reused_only_while_its_key_matches(tmp_path, monkeypatch):
    manifest = {"graphs": {"point_head": {"file": "point_head.onnx", "sha256": "aa"}}}
    path = quant_study.graph_path(tmp_path, manifest, "point_head", "conv-static")
    path.parent.mkdir(parents=True)
    path.write_bytes(b"graph")
    frames = np.zeros((2, 3, 4, 4), np.float32)
    assert quant_study.made_graph(tmp_path, manifest, "point_head", "conv-static") is None  # no key
    key = path.with_name(path.name + ".key.json")
    key.write_text("{not json")
    assert quant_study.made_graph(tmp_path, manifest, "point_head", "conv-static") is None
    key.write_text(json.dumps(quant_study.graph_key(manifest, "point_head", "conv-static", frames)))
    assert quant_study.made_graph(tmp_path, manifest, "point_head", "conv-static", frames) == path
    assert quant_study.made_graph(tmp_path, manifest, "point_head", "conv-static") == path
    assert quant_study.made_graph(tmp_path, manifest, "point_head", "conv-static", frames + 1) is None
    assert quant_study.made_graph(tmp_path, manifest, "point_head", "fp32") is None
    changed = {"graphs": {"point_head": {"file": "point_head.onnx", "sha256": "bb"}}}
    assert quant_study.made_graph(tmp_path, changed, "point_head", "conv-static") is None
    # another ONNX Runtime quantizer
    import onnxruntime

    with monkeypatch.context() as m:
        m.setattr(onnxruntime, "__version__", "0.0.0")
        assert quant_study.made_graph(tmp_path, manifest, "point_head", "conv-static") is None
    assert quant_study.made_graph(tmp_path, manifest, "point_head", "conv-static") == path
    # other quantizing code: as after an edit of quantize.py, conv_static.py or quant_common.py
    monkeypatch.setattr(quant_study, "_QUANTIZERS", ("quantize.py",))
    assert quant_study.made_graph(tmp_path, manifest, "point_head", "conv-static") is None


def test_deviation_is_relative_and_fails_on_nan():
    ref = np.array([1.0, -4.0, 2.0, 1e-9])
    got = ref + np.array([0.1, 0.0, -0.2, 1.0])
    d = quant_common.deviation(got, ref)
    assert d["max"] == pytest.approx(1.0 / 4.0)
    # Elements under 1e-3 of the maximum are left out of the median: |0.1/1|, 0, |0.2/2|.
    assert d["median"] == pytest.approx(0.1)
    assert quant_common.deviation(np.array([np.nan, 1.0]), np.array([1.0, 1.0]))["max"] == float("inf")
    with pytest.raises(ValueError):
        quant_common.deviation(np.zeros(3), np.zeros(4))


def _row(seconds: float, dev: float, outputs=("out",)) -> dict:
    seq = {o: {"max": dev, "median": dev / 10} for o in outputs}
    return {"median_s": seconds, "deviation": {"room": seq, "random": seq}}


def _result(stages: dict) -> dict:
    return {"stages": {g: {"schemes": rows} for g, rows in stages.items()}}


def test_choose_keeps_the_fastest_scheme_no_worse_than_dynamic():
    judged = {g: quant_study.JUDGED[g] for g in GRAPHS}
    res = _result(
        {
            "encoder": {
                "fp32": _row(10, 0, judged["encoder"]),
                "dynamic": _row(4, 0.1, judged["encoder"]),
                "dynamic-channel": _row(3, 0.2, judged["encoder"]),  # faster but worse
                "nbits8-b32": _row(9, 0.01, judged["encoder"]),
            },
            "decoder_step": {
                "fp32": _row(10, 0, judged["decoder_step"]),
                "dynamic": _row(5, 0.3, judged["decoder_step"]),
                # 15x more accurate, but 27.5% slower than the fastest: beyond ACCURATE_TIE.
                "dynamic-channel": _row(5.1, 0.02, judged["decoder_step"]),
                "nbits8-b32": _row(4.0, 0.3, judged["decoder_step"]),  # as bad as dynamic: allowed
            },
            "camera_head": {
                "fp32": _row(1, 0, judged["camera_head"]),
                "dynamic": _row(2, 0.1, judged["camera_head"]),  # slower than fp32
            },
            "point_head": {
                "fp32": _row(2, 0, judged["point_head"]),
                "conv-dynamic": _row(1, 0.5, judged["point_head"]),  # worse than every stage kept
            },
        }
    )
    assert quant_study.choose(res) == {
        "encoder": "dynamic",
        "decoder_step": "nbits8-b32",
        "point_head": "fp32",
        "camera_head": "fp32",
    }
    # A point head within the worst kept stage's deviation is quantized.
    res["stages"]["point_head"]["schemes"]["conv-dynamic"] = _row(1, 0.25, judged["point_head"])
    assert quant_study.choose(res)["point_head"] == "conv-dynamic"


def test_choose_breaks_a_speed_tie_by_accuracy():
    judged = {g: quant_study.JUDGED[g] for g in GRAPHS}
    res = _result(
        {
            "encoder": {
                "fp32": _row(10, 0, judged["encoder"]),
                "dynamic": _row(4.0, 0.3, judged["encoder"]),
                "dynamic-channel": _row(4.1, 0.02, judged["encoder"]),  # 2.5% slower: a tie
            },
            **{
                g: {"fp32": _row(1, 0, judged[g]), "dynamic": _row(2, 0, judged[g])}
                for g in ("decoder_step", "camera_head")
            },
            "point_head": {"fp32": _row(1, 0, judged["point_head"])},
        }
    )
    assert quant_study.choose(res)["encoder"] == "dynamic-channel"
    enc = res["stages"]["encoder"]["schemes"]
    # 10% slower, but 15x closer to fp32: accuracy bought at a price within ACCURATE_TIE.
    enc["dynamic-channel"]["median_s"] = 4.4
    assert quant_study.choose(res)["encoder"] == "dynamic-channel"
    # 30% slower: the speed wins.
    enc["dynamic-channel"]["median_s"] = 5.2
    assert quant_study.choose(res)["encoder"] == "dynamic"
    # 10% slower and less than twice as accurate: the speed wins.
    enc["dynamic-channel"] = _row(4.4, 0.2, judged["encoder"])
    assert quant_study.choose(res)["encoder"] == "dynamic"


# Studies on two CPU classes (full model, 512x384, 2 threads; ms per call, worst max relative
# deviation). Zen 3 (AVX2 only): per-tensor weights saturate its 16-bit pair sums, and the
# per-tensor encoder was 9% faster at 8.6x the deviation. Zen 5 (AVX-512 VNNI): export/README.md.
STUDIES = {
    "int8-avx2": {
        "encoder": {
            "fp32": (12314.6, 0),
            "dynamic": (7481.7, 3.28e-1),
            "dynamic-channel": (8161.8, 3.83e-2),
            "nbits8-b32": (15828.7, 1.97e-2),
            "nbits8-b128": (14205.0, 2.41e-2),
        },
        "decoder_step": {
            "fp32": (26966.0, 0),
            "dynamic": (18462.6, 2.59e-1),
            "dynamic-channel": (18421.4, 3.21e-2),
            "nbits8-b32": (34285.1, 2.27e-2),
            "nbits8-b128": (30703.5, 2.65e-2),
        },
        "point_head": {"fp32": (4494.7, 0), "conv-dynamic": (17605.4, 9.34e-2)},
        "camera_head": {
            "fp32": (158.7, 0),
            "dynamic": (87.8, 3.34e-1),
            "dynamic-channel": (84.5, 4.14e-2),
            "nbits8-b32": (122.5, 2.71e-2),
            "nbits8-b128": (108.7, 2.81e-2),
        },
    },
    "int8-vnni": {
        "encoder": {
            "fp32": (4160, 0),
            "dynamic": (1670, 2.3e-2),
            "dynamic-channel": (1630, 3.7e-2),
            "nbits8-b32": (3110, 1.9e-2),
            "nbits8-b128": (2740, 2.3e-2),
        },
        "decoder_step": {
            "fp32": (6580, 0),
            "dynamic": (3780, 2.5e-2),
            "dynamic-channel": (3770, 3.3e-2),
            "nbits8-b32": (5950, 2.2e-2),
            "nbits8-b128": (5350, 2.6e-2),
        },
        "point_head": {"fp32": (1290, 0), "conv-dynamic": (6520, 1.1e-1)},
        "camera_head": {
            "fp32": (133, 0),
            "dynamic": (44, 3.5e-2),
            "dynamic-channel": (79, 4.0e-2),
            "nbits8-b32": (74, 2.3e-2),
            "nbits8-b128": (57, 3.0e-2),
        },
    },
}


@pytest.mark.parametrize("recipe", sorted(STUDIES))
def test_choose_gives_each_shipped_recipe_from_the_study_it_came_from(recipe):
    res = _result(
        {
            g: {s: _row(ms / 1e3, d, quant_study.JUDGED[g]) for s, (ms, d) in rows.items()}
            for g, rows in STUDIES[recipe].items()
        }
    )
    assert quant_study.choose(res) == RECIPES[recipe]


def test_a_stage_that_costs_nothing_next_to_the_window_stays_accurate():
    judged = {g: quant_study.JUDGED[g] for g in GRAPHS}
    res = _result(
        {
            "encoder": {"fp32": _row(9, 0, judged["encoder"]), "dynamic": _row(4.5, 0.3, judged["encoder"])},
            "decoder_step": {
                "fp32": _row(37, 0, judged["decoder_step"]),
                "dynamic": _row(25, 0.3, judged["decoder_step"]),
            },
            "point_head": {"fp32": _row(5.8, 0, judged["point_head"])},
            # 127 ms against 65 ms: half the time, but 0.1% of a 52 s window.
            "camera_head": {
                "fp32": _row(0.127, 0, judged["camera_head"]),
                "dynamic": _row(0.065, 0.3, judged["camera_head"]),
            },
        }
    )
    assert quant_study.choose(res)["camera_head"] == "fp32"
    assert quant_study.choose(res)["decoder_step"] == "dynamic"


def test_choose_ignores_outputs_a_stage_is_not_judged_by():
    rows = {
        "fp32": _row(10, 0, ("tokens", "other")),
        "dynamic": _row(5, 0.1, ("tokens",)),
        "dynamic-channel": {
            "median_s": 4,
            "deviation": {
                s: {"tokens": {"max": 0.05, "median": 0}, "other": {"max": 9.0, "median": 0}}
                for s in ("room", "random")
            },
        },
    }
    rest = {
        g: {"fp32": _row(1, 0, quant_study.JUDGED[g]), "dynamic": _row(2, 0, quant_study.JUDGED[g])}
        for g in ("decoder_step", "camera_head")
    }
    res = _result({"encoder": rows, **rest, "point_head": {"fp32": _row(1, 0, ("points", "conf"))}})
    assert quant_study.choose(res)["encoder"] == "dynamic-channel"


def test_the_quantize_command_takes_a_named_or_a_file_recipe(repo, tmp_path, capsys):
    from wint3r_export import cli

    out = tmp_path / "tiny-int8"
    assert (
        cli.main(["quantize", str(repo / "onnx" / "tiny"), "--out", str(out), "--recipe", "int8-avx2"]) == 0
    )
    m = json.loads((out / "manifest.json").read_text())
    assert {g: m["graphs"][g]["quantization"] for g in GRAPHS} == RECIPES["int8-avx2"]
    assert m["source"]["quantization_recipe"] == "int8-avx2"
    assert m["source"]["int8_chosen_on"] == "avx2"  # where the shipped recipe was measured

    mapping = tmp_path / "recipe.json"
    mapping.write_text(json.dumps({"chosen": {**RECIPES["int8"], "encoder": "nbits8-b128"}}))
    out2 = tmp_path / "custom"
    assert (
        cli.main(["quantize", str(repo / "onnx" / "tiny"), "--out", str(out2), "--recipe", str(mapping)]) == 0
    )
    m2 = json.loads((out2 / "manifest.json").read_text())
    assert m2["graphs"]["encoder"]["quantization"] == "nbits8-b128"
    assert "int8_chosen_on" not in m2["source"]  # a recipe from a file: measured who knows where

    assert (
        cli.main(["quantize", str(repo / "onnx" / "tiny"), "--out", str(tmp_path / "x"), "--recipe", "int3"])
        == 2
    )
    assert "not one of auto" in capsys.readouterr().err
    mapping.write_text(json.dumps({"encoder": "dynamic"}))
    assert (
        cli.main(
            ["quantize", str(repo / "onnx" / "tiny"), "--out", str(tmp_path / "y"), "--recipe", str(mapping)]
        )
        == 2
    )
    assert "a recipe names a scheme for each" in capsys.readouterr().err


def float_constant_matmuls(path) -> list[str]:
    g = onnx.load(str(path)).graph
    weights = {i.name for i in g.initializer}
    made_by = {o: n for n in g.node for o in n.output}

    def weight(b):
        return b in weights or (
            b in made_by and made_by[b].op_type == "Transpose" and made_by[b].input[0] in weights
        )

    return [n.name for n in g.node if n.op_type == "MatMul" and weight(n.input[1])]


@pytest.mark.parametrize("base", ["dynamic", "dynamic-channel"])
def test_a_lead_scheme_keeps_the_first_share_of_linear_layers_fp32(repo, tmp_path, base):
    from wint3r_export.quantize import leading_linear_layers

    src = repo / "onnx" / "tiny" / "encoder.onnx"
    linear = float_constant_matmuls(src)
    assert len(linear) >= 8
    keep = leading_linear_layers(src, 33)
    assert keep == linear[: round(len(linear) * 0.33)] and keep
    dst = tmp_path / "q.onnx"
    quantize_graph(src, dst, f"{base}+lead33")
    assert float_constant_matmuls(dst) == keep  # the first ones, in graph order, and no others
    assert ops(dst)["MatMulInteger"] == len(linear) - len(keep)
    check_scheme("decoder_step", f"{base}+lead50")
    with pytest.raises(ValueError, match="graph point_head"):
        check_scheme("point_head", f"{base}+lead17")
    with pytest.raises(ValueError, match="unknown quantization scheme"):
        quantize_graph(src, dst, f"{base}+lead20")


def _ladder_result(chosen_base: str) -> dict:
    judged = {g: quant_study.JUDGED[g] for g in GRAPHS}
    rows = {}
    for g in ("encoder", "decoder_step"):
        rows[g] = {"fp32": _row(10, 0, judged[g]), "dynamic": _row(4, 0.1, judged[g])}
        rows[g]["dynamic-channel"] = _row(4, 0.05, judged[g])
        for p, s in zip((17, 33, 50), (5, 6, 7), strict=True):
            rows[g][f"{chosen_base}+lead{p}"] = _row(s, 0.1 / (p / 10), judged[g])
    rows["point_head"] = {
        "fp32": _row(2, 0, judged["point_head"]),
        "conv-static": _row(1, 0.1, judged["point_head"]),
    }
    rows["camera_head"] = {"fp32": _row(0.1, 0, judged["camera_head"])}
    return _result(rows)


def _recipe(encoder: str, decoder: str) -> dict:
    return {"encoder": encoder, "decoder_step": decoder, "point_head": "conv-static", "camera_head": "fp32"}


def test_the_ladder_keeps_a_growing_lead_on_the_chosen_base():
    res = _ladder_result("dynamic-channel")
    chosen = _recipe("dynamic-channel", "nbits8-b32")
    rungs = quant_study.ladder(res, chosen)
    assert list(rungs) == ["chosen", "lead17", "lead33", "lead50"]
    assert rungs["chosen"] == chosen
    # The decoder step's nbits has no lead variant: it keeps its scheme; the rest are untouched.
    assert rungs["lead33"] == {**chosen, "encoder": "dynamic-channel+lead33"}
    # A chosen lead is not undone: only larger shares make rungs.
    chosen = {**chosen, "encoder": "dynamic-channel+lead33", "decoder_step": "fp32"}
    assert list(quant_study.ladder(res, chosen)) == ["chosen", "lead50"]


def test_accurate_takes_the_fastest_rung_within_the_bound():
    res = _ladder_result("dynamic")
    res["ladder"] = quant_study.ladder(res, _recipe("dynamic", "dynamic"))
    points = {"chosen": 0.08, "lead17": 0.04, "lead33": 0.06, "lead50": 0.03}  # not monotonic
    res["end_to_end"] = {
        n: {
            "recipe": r,
            **{k: {"points": {"max": points[n] * (0.5 if k == "room" else 1)}} for k in ("room", "random")},
        }
        for n, r in res["ladder"].items()
    }
    a = quant_study.accurate(res)
    assert a["bound"] == quant_study.POINTS_BOUND == 5e-2
    assert a["name"] == "lead17" and a["recipe"] == res["ladder"]["lead17"]
    assert a["rungs"]["lead33"]["within"] is False  # random's 0.06, though room's is 0.03
    # fp32 window 10 + 10 + 2 + 0.1; lead17's 5 + 5 + 1 + 0.1
    assert a["rungs"]["lead17"]["speedup"] == pytest.approx(22.1 / 11.1)
    none = quant_study.accurate(res, bound=0.01)
    assert none["name"] is None and none["recipe"] is None


def test_the_accurate_recipe_is_the_fastest_within_the_bound_or_refused(repo, tmp_path, capsys, monkeypatch):
    from wint3r_export import cli, cpu

    work = tmp_path / "work"
    args = ["quantize", str(repo / "onnx" / "tiny"), "--recipe", "accurate", "--work", str(work)]
    args += ["--rounds", "1", "--threads", "1", "--calibration", str(repo / "samples" / "scene")]
    monkeypatch.setattr(quant_study, "POINTS_BOUND", float("inf"))
    # The tiny model's int8 is no faster than its fp32 on a window of its size: start the ladder
    # from the per-tensor recipe whatever the rule picks here.
    monkeypatch.setattr(quant_study, "choose", lambda res: dict(RECIPES["int8"], camera_head="fp32"))
    out = tmp_path / "tiny-int8"
    assert cli.main([*args, "--out", str(out)]) == 0
    study = json.loads((work / "study.json").read_text())
    a = study["accurate"]
    assert list(a["rungs"]) == list(study["ladder"]) == ["chosen", "lead17", "lead33", "lead50"]
    fastest = min(a["rungs"], key=lambda n: a["rungs"][n]["window_s"])
    assert a["name"] == fastest and study["recipe"] == study["ladder"][fastest]
    m = json.loads((out / "manifest.json").read_text())
    assert {g: m["graphs"][g]["quantization"] for g in GRAPHS} == study["recipe"]
    assert m["source"]["int8_chosen_on"] == cpu.int8_kernels()  # measured on this CPU
    for name, rung in a["rungs"].items():  # the bound is judged on the sequences' points
        e2e = study["end_to_end"][name]
        assert rung["points"] == max(e2e[k]["points"]["max"] for k in ("room", "random")) > 0

    monkeypatch.setattr(quant_study, "POINTS_BOUND", 0.0)
    refused = tmp_path / "refused"
    assert cli.main([*args, "--out", str(refused)]) == 2
    err = capsys.readouterr().err
    assert "no recipe keeps the points within 0 of fp32" in err and "closest" in err
    assert not refused.exists()


def test_the_confident_half_is_each_frames_upper_half_on_the_scale_of_all_points():
    conf = np.array([[[1.0, 2.0], [3.0, 4.0]], [[40.0, 30.0], [20.0, 10.0]]])
    ref = np.arange(2 * 2 * 2 * 3, dtype=np.float64).reshape(2, 2, 2, 3)
    got = ref.copy()
    got[0, 0, 0, 0] += 10.0  # conf 1: below frame 0's median
    got[1, 0, 1, 2] += 2.3  # conf 30: kept
    # frame 0 keeps conf 3 and 4, frame 1 conf 40 and 30; the scale is max |ref| = 23, over all
    assert quant_study.confident_deviation(got, ref, conf)["max"] == pytest.approx(2.3 / 23)
    assert quant_common.deviation(got, ref)["max"] == pytest.approx(10 / 23)
    got[1, 1, 1, 0] += 50.0  # conf 10: left out
    assert quant_study.confident_deviation(got, ref, conf)["max"] == pytest.approx(2.3 / 23)
