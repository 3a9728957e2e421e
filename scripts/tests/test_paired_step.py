"""Step paired: each mode's stream right after its GEMM rate, and the targets' shares read from
those pairs (no GEMM or stream run here: both are replaced by fakes)."""

from pathlib import Path
from types import SimpleNamespace

import pytest
from perf_report import __main__ as main
from perf_report import tables
from perf_report.derived import derived, paired_shares
from perf_report.steps import STEPS, paired
from test_host_step import CFG, bench


def test_each_round_streams_every_mode_right_after_its_gemm(monkeypatch):
    calls = []
    rates = iter([180.0, 600.0, 150.0, 500.0])
    frames = iter([[7000.0, 7200.0, 6800.0], [3000.0], [8000.0], [3500.0, 3700.0]])

    def gemm(mode, threads, repeats):
        calls.append(("gemm", mode))
        return next(rates)

    def soak(d, lib, threads):
        calls.append(("soak", Path(d).name, lib))
        return {"ms_per_frame": next(frames)}

    monkeypatch.setattr(paired, "gemm_rate", gemm)
    monkeypatch.setattr(paired, "soak_run", soak)
    monkeypatch.setattr(paired, "quiet", lambda args: 0.5)
    monkeypatch.setattr(paired, "loadavg", lambda: 1.0)
    monkeypatch.setattr(paired, "ort_lib", lambda res, k: f"lib-{k}")
    dirs = {"fp32": Path("models/full"), "bf16": Path("models/full-openvino")}
    args = SimpleNamespace(threads=2, gemm_repeats=3, open_rounds=2)
    got = paired.measure(args, dirs, {})
    # The modes interleave within a round; each stream follows its own mode's GEMM.
    assert (
        calls
        == [
            ("gemm", "fp32"),
            ("soak", "full", "lib-fp32"),
            ("gemm", "bf16"),
            ("soak", "full-openvino", "lib-bf16"),
        ]
        * 2
    )
    r = got["modes"]["fp32"]
    assert [x["gemm_gflops"] for x in r] == [180.0, 150.0]
    assert [x["ms_per_frame"] for x in r] == [7000.0, 8000.0]
    assert got["modes"]["bf16"][1]["ms_per_frame"] == 3600.0
    assert got["modes"]["bf16"][1]["windows_ms_per_frame"] == [3500.0, 3700.0]


def test_the_targets_read_the_paired_share_and_keep_the_other_beside_it():
    pairs = {
        "fp32": [
            {"gemm_gflops": 180.0, "ms_per_frame": 7000.0, "load": 0.5},
            {"gemm_gflops": 150.0, "ms_per_frame": 8000.0, "load": 0.6},
        ],
        "bf16": [
            {"gemm_gflops": 600.0, "ms_per_frame": 3000.0, "load": 0.5},
            {"gemm_gflops": 500.0, "ms_per_frame": 3600.0, "load": 0.6},
            {"gemm_gflops": 650.0, "ms_per_frame": 3500.0, "load": 0.4},
        ],
    }
    res = {
        "config": CFG,
        "env": {"cores": 2},
        "bench": {"fp32": bench(7000), "bf16": bench(4300)},
        "gemm": {
            "runs": [
                {"shapes": [{"fp32": {"gflops": 176.0}, "bf16": {"gflops": 597.0}}]}
            ]
        },
        "paired": {"shape": [2048] * 3, "modes": pairs},
    }
    d = derived(res)
    f = d["flops_frame"] / 1e9
    shares = paired_shares(res, d, "bf16")
    assert shares == pytest.approx([f / 3.0 / 600, f / 3.6 / 500, f / 3.5 / 650])
    assert paired_shares(res, d, "int8") == []
    # The verdict is the median pair's; the bench's frame against the run's rate stays beside.
    frac, got = tables.paired_verdict(res, d, "bf16", 0.5, "taken alone")
    assert frac == pytest.approx(sorted(shares)[1])
    assert "median of 3 rounds" in got and got.endswith("taken apart: taken alone")
    text = "\n".join(tables.paired_rate(res, d))
    assert "| OpenVINO bf16 | 2 | 500.0 | 3,600 |" in text
    assert (
        f"| **OpenVINO bf16, median** | | | | | **{100 * sorted(shares)[1]:.1f}%** | |"
        in text
    )
    # Without the step the verdict is the bench's, as before.
    bare = {k: v for k, v in res.items() if k != "paired"}
    assert tables.paired_verdict(bare, derived(bare), "bf16", 0.5, "x") == (0.5, "x")
    assert tables.paired_rate(bare, d) is None


def test_wired_after_the_second_gemm():
    assert STEPS["paired"] is paired.measure
    order = [n for n, _ in main.plan(None, {})]
    gemms = [i for i, n in enumerate(order) if n == "gemm"]
    assert gemms[-1] < order.index("paired") < order.index("soak")
