"""The int8 ceiling: a frame with every product in int8 at the best rate the run measured for its
kind. Checked on the committed kept results of a full-model run (whose int8 decoder step was
profiled) and on the tiny fixture (whose was not)."""

import copy
from pathlib import Path

import pytest
from perf_report import schema
from perf_report.common import REPO, results_dir
from perf_report.derived import derived, int8_ceiling, kind_flops
from perf_report.flops import flops_per_frame
from perf_report.tables import ceiling

FIXTURES = Path(__file__).parent / "fixtures" / "perf"


def kept_with_int8_profile() -> list[dict]:
    out = []
    for path in sorted(results_dir(REPO / "docs" / "performance.md").glob("*.json")):
        res = schema.load(path, schema.RESULTS)
        if any(
            p["precision"] == "int8" and p["graph"] == "decoder_step"
            for p in res.get("profile", {}).get("profiles", [])
        ):
            out.append(res)
    return out


@pytest.fixture(scope="module")
def full() -> dict:
    kept = kept_with_int8_profile()
    assert kept, (
        "no kept results profile the int8 decoder step: the test has nothing to check"
    )
    return kept[0]


def test_the_kinds_add_up_to_a_frame(full):
    tiny = schema.load(FIXTURES / "results.json", schema.RESULTS)
    for cfg in (full["config"], tiny["config"]):
        kinds = kind_flops(cfg)
        assert sum(kinds.values()) == pytest.approx(
            flops_per_frame(cfg, 384, 512), rel=1e-12
        )
        assert all(v > 0 for v in kinds.values())


def test_the_ceiling_is_faster_than_every_measured_int8_frame(full):
    d = derived(full)
    c = int8_ceiling(full, d)
    assert c is not None
    for kind, k in c["kinds"].items():
        assert k["ms"] == pytest.approx(k["flops"] / (k["gflops"] * 1e9) * 1e3)
        assert k["gflops"] > 0, kind
    assert c["ms"] == pytest.approx(sum(k["ms"] for k in c["kinds"].values()))
    # Every rate is the best one measured, and nothing outside the products counts.
    assert c["ms"] < d["times"]["int8"]["frame"]
    assert c["kinds"]["attention"]["gain"] >= 1
    assert c["kinds"]["convolution"]["gain"] >= 1


def last_row(res: dict) -> str:
    """The int8 ceiling's row (a bf16 row may follow it)."""
    return next(r for r in ceiling(res, derived(res)) if "a frame at the ceiling" in r)


def test_the_verdict_follows_the_target(full):
    d = derived(full)
    ms = int8_ceiling(full, d)["ms"]
    tpf = full["torch"]["seconds_per_frame"]
    speed = tpf / (ms / 1e3)
    assert (
        f"| {speed:.2f}× the PyTorch fp32 loop's {tpf:.2f} s/frame; the target, 2.5×,"
        in last_row(full)
    )
    res = copy.deepcopy(full)
    res["torch"]["seconds_per_frame"] = tpf * 2.5 / speed * 1.01
    assert "is within reach |" in last_row(res)
    res["torch"]["seconds_per_frame"] = tpf * 2.5 / speed * 0.99
    assert "is out of any int8 recipe's reach |" in last_row(res)


def test_no_ceiling_without_a_profiled_int8_graph_with_attention(full):
    tiny = schema.load(FIXTURES / "results.json", schema.RESULTS)
    assert (
        int8_ceiling(tiny, derived(tiny)) is None
    )  # it profiled the int8 point head only
    res = copy.deepcopy(full)
    res["profile"]["profiles"] = [
        p for p in res["profile"]["profiles"] if p["precision"] != "int8"
    ]
    assert int8_ceiling(res, derived(res)) is None
    assert ceiling(res, derived(res)) is None


def test_a_bf16_gemm_rate_adds_the_frame_at_that_rate(full):
    """The AVX2 kept results have no bf16 GEMM: with one added, a row gives the frame at it."""
    assert not any("bf16 GEMM rate" in r for r in ceiling(full, derived(full)))
    res = copy.deepcopy(full)
    for run in res["gemm"]["runs"]:
        run["shapes"][0]["bf16"] = {"gflops": 700.0}
    row = next(r for r in ceiling(res, derived(res)) if "bf16 GEMM rate" in r)
    ms = flops_per_frame(res["config"], 384, 512) / 700e9 * 1e3
    speed = res["torch"]["seconds_per_frame"] / (ms / 1e3)
    assert row.endswith(f"| {ms:,.0f} |")
    assert (
        f"| 700 | OpenVINO bf16's 2048³ GEMM; {speed:.2f}× the PyTorch fp32 loop" in row
    )
