"""Step host: the CLI's own work outside the graphs, from `wint3r reconstruct`'s run.json, and
its table and target (no reconstruct run here: it is replaced by a fake)."""

from pathlib import Path
from types import SimpleNamespace

import pytest
from perf_report import __main__ as main
from perf_report import tables
from perf_report.derived import derived
from perf_report.steps import STEPS, host

CFG = {
    "name": "full",
    "patch_size": 16,
    "enc_dim": 1024,
    "enc_depth": 24,
    "enc_heads": 16,
    "dec_dim": 768,
    "dec_depth": 12,
    "dec_heads": 12,
    "state_size": 1024,
    "state_heads": 16,
    "mlp_ratio": 4,
    "cam_depth": 4,
    "cam_heads": 16,
    "cam_iters": 4,
    "pts_proj_dim": 768,
    "pts_upsample": [384, 128, 64],
    "pts_res_blocks": 2,
    "pts_last_conv": 32,
    "pts_group_channels": 32,
    "rope_freq": 100.0,
    "window_size": 4,
    "window_stride": 2,
    "cam_dim": 1536,
}


def bench(frame_ms: float) -> dict:
    return {"benches": {"steady_state_2_frames": {"median_ms": 2 * frame_ms}}}


def run_json(wall, opened, graphs, parts, frames=8):
    stages = dict(zip(host.STAGES, [graphs / 4] * 4, strict=True)) | parts
    return {
        "frames": frames,
        "wall_seconds": wall,
        "stage_seconds": stages,
        "open": {"seconds": opened},
        "filtered": {"pixels": 100, "kept": 80},
    }


def test_measure_times_the_fastest_mode_and_the_tiny_model_outside_their_graphs(
    monkeypatch,
):
    res = {
        "config": CFG,
        "bench": {"fp32": bench(7000), "int8": bench(3900), "bf16": bench(3050)},
    }
    dirs = {k: Path(f"models/{k}") for k in ("fp32", "int8", "bf16")}
    calls = []

    def reconstruct(d, lib, threads, extra, outputs="run"):
        calls.append((Path(d).name, outputs, tuple(extra)))
        if Path(d).name == "tiny":
            return {
                "wall_s": 3.5,
                "run": run_json(3.0, 0.5, 1.0, {"preprocess": 0.1}, frames=8),
            }
        # 8 frames: 41 s, 17 s of it the open, 20 s in the graphs, 1 s after run.json's clock
        # stopped: 4 s outside = 500 ms a frame.
        return {
            "wall_s": 41.0,
            "run": run_json(
                40.0, 17.0, 20.0, {"preprocess": 0.08, "filter": 0.2, "write": 1.6}
            ),
        }

    monkeypatch.setattr(host, "reconstruct_measured", reconstruct)
    monkeypatch.setattr(host, "quiet", lambda args: 0.7)
    monkeypatch.setattr(host, "ort_lib", lambda res, k: f"lib-{k}")
    got = host.measure(SimpleNamespace(threads=2, open_rounds=2), dirs, res)
    assert got["fastest"] == "bf16"
    # Every default output (outputs=None), fastest mode and tiny in each round.
    assert [c[:2] for c in calls] == [("bf16", None), ("tiny", None)] * 2
    assert all("--no-edge-filter" in c[2] for c in calls)
    r = got["runs"]["bf16"]
    assert r["host_ms_per_frame"] == pytest.approx(500.0)
    assert r["graphs_ms_per_frame"] == pytest.approx(2500.0)
    assert r["parts_ms_per_frame"] == pytest.approx(
        {"preprocess": 10.0, "filter": 25.0, "write": 200.0, "finish": 125.0}
    )
    assert len(r["rounds"]) == 2 and r["rounds"][0]["load"] == 0.7
    assert got["runs"]["tiny"]["parts_ms_per_frame"]["filter"] == 0.0

    # Its table and its target, against the bench's frame of the same mode.
    full = {
        **res,
        "env": {},
        "host": got,
        "gemm": {"runs": []},
    }
    full["bench"]["tiny"] = bench(80.0)
    d = derived(full)
    text = "\n".join(tables.host(full, d))
    assert "| OpenVINO bf16 | 8 | 80% | 2,500.0 | 500.0 | 16.39% |" in text
    # tiny: 3.5 - 0.5 - 1.0 s over 8 frames, against its bench frame of 80 ms.
    assert "| tiny (fp32) | 8 | 80% | 125.0 | 250.0 | 312.50% |" in text
    assert "| 10.0 | 25.0 | 200.0 | 125.0 | 140.0 | 2 |" in text
    best, ms, share = tables.host_share(full, d)
    assert (best, ms) == ("bf16", pytest.approx(500.0))
    assert share == pytest.approx(500.0 / 3050)


def test_refused_without_the_bench_and_wired_after_rss():
    args = SimpleNamespace(threads=2, open_rounds=1)
    with pytest.raises(RuntimeError, match="step bench"):
        host.measure(args, {"fp32": Path("a")}, {"bench": {}})
    assert STEPS["host"] is host.measure
    order = [n for n, _ in main.plan(None, {})]
    assert order.index("bench") < order.index("rss") < order.index("host")
    assert tables.host({}, {}) is None


def test_the_target_rows_read_the_fastest_frame_and_its_gemm_rate():
    res = {
        "config": CFG,
        "env": {"cores": 2},
        "bench": {"fp32": bench(7000), "bf16": bench(3050)},
        "gemm": {
            "runs": [
                {
                    "shapes": [
                        {"fp32": {"gflops": 190.0}, "bf16": {"gflops": 745.0}},
                    ]
                }
            ]
        },
        "host": {
            "fastest": "bf16",
            "runs": {"bf16": {"host_ms_per_frame": 20.0}},
        },
    }
    d = derived(res)
    best, frac, g = tables.fastest_rate(res, d)
    assert (best, g) == ("bf16", 745.0)
    assert frac == pytest.approx(d["flops_frame"] / 3.05 / 1e9 / 745.0)
    assert tables.host_share(res, d)[2] == pytest.approx(20 / 3050)
