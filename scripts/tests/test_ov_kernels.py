"""Step openvino: finding the attentions in OpenVINO's compiled graph, splitting its profile, and
the section rendered from the results (the runs themselves need the OpenVINO runtime wheels and
the full model: they are the report's, not a test's)."""

import copy
from pathlib import Path

import pytest
from perf_report import schema
from perf_report.render import section
from perf_report.steps.ov_kernels import attention_layers, time_shares

FIXTURES = Path(__file__).parent / "fixtures" / "perf"


@pytest.fixture(scope="module")
def results() -> dict:
    return schema.load(FIXTURES / "results.json", schema.RESULTS)


def test_an_attention_is_the_compiled_layer_holding_its_op():
    layers = [
        {
            "name": "mha0",
            "type": "Subgraph",
            "fused": ["mul_1", "softmax_0", "matmul_1"],
        },
        {"name": "ln", "type": "Subgraph", "fused": ["mul_9", "layer_norm"]},
        {"name": "sdpa1", "type": "ScaledDotProductAttention", "fused": ["sdpa_1"]},
        {"name": "fc", "type": "FullyConnected", "fused": ["matmul_7"]},
    ]
    got = attention_layers({"softmax_0", "sdpa_1", "softmax_lost"}, layers)
    assert got == {
        "names": ["mha0", "sdpa1"],
        "types": {"Subgraph": 1, "ScaledDotProductAttention": 1},
    }


def test_the_profile_splits_into_linear_attention_and_the_rest():
    profile = [
        {"name": "fc0", "type": "FullyConnected", "ms": 3.0},
        {"name": "mha0", "type": "Subgraph", "ms": 2.0},
        {"name": "ln", "type": "Subgraph", "ms": 0.5},
        {"name": "fc1", "type": "FullyConnected", "ms": 1.0},
        {"name": "t", "type": "Transpose", "ms": 0.75},
    ]
    assert time_shares(profile, {"mha0"}) == {
        "linear_ms": 4.0,
        "attention_ms": 2.0,
        "other_ms": {"Transpose": 0.75, "Subgraph": 0.5},
    }


def sample(run_s, attentions, types, sdpa=0, linear=600.0, attention=400.0):
    return {
        "version": "x",
        "capabilities": ["BF16"],
        "compile_s": 10.0,
        "run_s": run_s,
        "attentions": attentions,
        "attention_types": types,
        "sdpa_layers": sdpa,
        "linear_ms": linear,
        "attention_ms": attention,
        "other_ms": {"Transpose": 50.0, "Split": 25.0},
    }


def with_step(results, rounds):
    res = copy.deepcopy(results)
    res["openvino"] = {
        "precision": "bf16",
        "graphs": {"opset18": "a/decoder_step.onnx", "opset23": "b/decoder_step.onnx"},
        "variants": ["2025.4.1 opset18", "2026.4.1 opset18", "2026.4.1 opset23"],
        "rounds": rounds,
    }
    return res


def test_the_section_compares_the_versions_round_by_round(results):
    assert "OpenVINO's kernels" not in section(results)
    chain = {"Softmax": 8}
    sdpa = {"ScaledDotProductAttention": 8}
    fused = {"Subgraph": 8}
    rounds = [
        {
            "2025.4.1 opset18": sample([2.0, 2.0, 2.2], chain, fused),
            "2026.4.1 opset18": sample([1.6, 1.6, 1.7], chain, fused),
            "2026.4.1 opset23": sample([2.5, 2.6, 2.5], sdpa, fused),
        },
        {
            # a slower round for every variant: the per-round ratio does not see it
            "2025.4.1 opset18": sample([4.0, 4.0, 4.0], chain, fused),
            "2026.4.1 opset18": sample([3.2, 3.2, 3.2], chain, fused),
            "2026.4.1 opset23": sample([5.0, 5.0, 5.0], sdpa, fused),
        },
    ]
    res = with_step(results, rounds)
    res["env"]["cpu_core"] = "AMD family 25 model 1"
    text = section(res)
    assert "### OpenVINO's kernels for the decoder step — AVX2" in text
    assert "plugin, which offers no device on AMD CPUs such as this one" in text
    lines = text.splitlines()
    row = next(x for x in lines if x.startswith("| 2026.4.1 | opset 18"))
    cells = [c.strip() for c in row.split("|")[1:-1]]
    assert cells[2:7] == [
        "8 `Softmax`",
        "8 in `Subgraph`",
        "10.0 (10.0–10.0)",
        "2.40 (1.60–3.20)",
        "1.25× (1.25–1.25)",
    ]
    assert cells[9] == "75"
    opset23 = next(x for x in lines if x.startswith("| 2026.4.1 | opset 23"))
    assert "| 8 `ScaledDotProductAttention` | 8 in `Subgraph` |" in opset23
    assert "0.80× (0.80–0.80)" in opset23
    assert "No run has a `ScaledDotProductAttention` layer" in text
    assert (
        "ops (2026.4.1 opset 23), the CPU plugin decomposed them into the same kind of `Subgraph`"
        in text
    )
    assert (
        "- OpenVINO 2026.4.1 opset 18 against 2025.4 on opset 18: 1.25× (1.25–1.25)"
        in text
    )
    assert "the attention takes 37% of the profiled step" in text


def test_the_section_says_so_when_an_attention_is_not_fused(results):
    rounds = [
        {
            "2025.4.1 opset18": sample([2.0], {"Softmax": 8}, {"Subgraph": 6}),
            "2026.4.1 opset18": sample(
                [2.0],
                {"Softmax": 8},
                {"Subgraph": 6, "ScaledDotProductAttention": 2},
                sdpa=2,
            ),
        }
    ]
    text = section(with_step(results, rounds))
    assert "6 in `Subgraph`, 2 not found" in text
    assert "No run has a `ScaledDotProductAttention` layer" not in text
    assert "2 `ScaledDotProductAttention` layers over all runs" in text
