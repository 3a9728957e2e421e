"""Step openvino: finding the attentions in OpenVINO's compiled graph, splitting its profile, and
the table rendered from the results (the runs themselves need the OpenVINO runtime wheels and
the full model: they are the report's, not a test's)."""

import copy
from pathlib import Path

import pytest
from perf_report import schema
from perf_report.derived import derived
from perf_report.steps.ov_kernels import attention_layers, time_shares
from perf_report.tables import ov_kernels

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


def table(res: dict) -> list[str] | None:
    return ov_kernels(res, derived(res))


def cells(row: str) -> list[str]:
    return [c.strip() for c in row.strip("|").split(" | ")]


def test_the_table_compares_the_versions_round_by_round(results):
    assert table(results) is None
    chain, sdpa, fused = (
        {"Softmax": 8},
        {"ScaledDotProductAttention": 8},
        {"Subgraph": 8},
    )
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
    lines = table(with_step(results, rounds))
    row = cells(next(x for x in lines if x.startswith("| 2026.4.1 | opset 18")))
    assert row[2:8] == [
        "8 `Softmax`",
        "8 in `Subgraph`",
        "0",
        "10.0 (10.0–10.0)",
        "2.40 (1.60–3.20)",
        "1.25× (1.25–1.25)",
    ]
    assert row[10] == "75"
    # 400 of 600 + 400 + 75 ms: the attention's share; its rate against the linear layers'.
    assert row[11] == "37%"
    opset23 = cells(next(x for x in lines if x.startswith("| 2026.4.1 | opset 23")))
    assert opset23[2:4] == ["8 `ScaledDotProductAttention`", "8 in `Subgraph`"]
    assert opset23[7] == "0.80× (0.80–0.80)"


def test_the_table_says_so_when_an_attention_is_not_fused(results):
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
    lines = table(with_step(results, rounds))
    assert cells(lines[2])[3:5] == ["6 in `Subgraph`, 2 not found", "0"]
    assert cells(lines[3])[3:5] == [
        "2 in `ScaledDotProductAttention`, 6 in `Subgraph`",
        "2",
    ]
