"""The bench step joins the bench's document with criterion's estimates (no cargo run here:
`run` is replaced by a fake bench that writes both, as benches/stages.rs and criterion do)."""

import json
import os
import subprocess
import time
from pathlib import Path
from types import SimpleNamespace

import pytest
from perf_report import schema, tables
from perf_report.steps import bench


def fake_bench(root: Path, medians: dict[str, float], orchestration: dict[str, float]):
    """A `run` that writes criterion estimates for `medians` ({bench id: ms}) and the document."""

    def run(cmd, timeout, env, **kw):
        assert cmd == ["cargo", "bench", "--bench", "stages"]
        groups = [
            "tiny",
            *(Path(d).name for d in env["WINT3R_BENCH_MODELS"].split(os.pathsep)),
        ]
        for bench_id, ms in medians.items():
            new = root / "target" / "criterion" / bench_id / "new"
            new.mkdir(parents=True)
            ns = ms * 1e6
            est = {
                "median": {
                    "point_estimate": ns,
                    "confidence_interval": {
                        "lower_bound": ns * 0.9,
                        "upper_bound": ns * 1.1,
                    },
                },
                "mean": {"point_estimate": ns * 1.05},
            }
            (new / "estimates.json").write_text(json.dumps(est))
            (new / "sample.json").write_text(
                json.dumps({"iters": [1.0, 2.0], "times": [ns, 2 * ns]})
            )
        doc = {
            "schema": schema.BENCH,
            "version": schema.VERSIONS[schema.BENCH],
            "threads": 2,
            "height": 384,
            "width": 512,
            "models": [
                {
                    "group": g,
                    "dir": g,
                    "benches": [f"{g}/{b}" for b in schema.BENCHES.values()],
                    "orchestration": {
                        "percent": orchestration[g],
                        "frames": 8,
                        "seconds": 1.5,
                    },
                }
                for g in groups
            ],
        }
        Path(env["WINT3R_BENCH_JSON"]).write_text(json.dumps(doc))
        return subprocess.CompletedProcess(cmd, 0, stdout="human output\n")

    return run


@pytest.fixture
def step(tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "REPO", tmp_path)
    monkeypatch.setattr(bench, "WORK", tmp_path / "work")
    monkeypatch.setattr(bench, "quiet", lambda *a, **k: 0.5)
    args = SimpleNamespace(threads=2, bench_secs=1, quiet_wait_heavy=0, quiet_load=99)
    dirs = {"fp32": tmp_path / "tiny", "int8": tmp_path / "tiny-int8"}
    res = {"env": {"tiny_only": True, "ort_lib": "lib.so"}}
    return lambda: bench.measure(args, dirs, res)


def test_each_mode_gets_its_groups_estimates_and_orchestration(
    step, tmp_path, monkeypatch
):
    medians = {
        "tiny/encoder_frame": 2.0,
        "tiny-int8/encoder_frame": 1.0,
        "tiny/camera_head_pool/8": 3.0,
    }
    monkeypatch.setattr(
        bench, "run", fake_bench(tmp_path, medians, {"tiny": 0.25, "tiny-int8": 0.5})
    )
    out = step()
    assert out["groups"] == {"tiny": "tiny", "fp32": "tiny", "int8": "tiny-int8"}
    # Its own measurement time, which a later run of other steps does not change.
    assert out["bench_secs"] == 1
    res = {"args": {"bench_secs": 20}, "env": {}, "bench": out}
    assert "| 1 s |" in "\n".join(tables.bench_run(res, {}))
    enc = out["fp32"]["benches"]["encoder_frame"]
    assert enc["median_ms"] == pytest.approx(2.0, rel=1e-12)
    assert enc["median_ci_ms"] == pytest.approx([1.8, 2.2], rel=1e-12)
    assert enc["iterations"] == 3
    assert enc["samples_ms"] == pytest.approx([2.0, 2.0], rel=1e-12)
    assert out["int8"]["benches"]["encoder_frame"]["median_ms"] == pytest.approx(
        1.0, rel=1e-12
    )
    assert out["fp32"]["benches"]["camera_head_pool_8"]["median_ms"] == pytest.approx(
        3.0, rel=1e-12
    )
    # listed by the bench but without estimates: not measured
    assert out["fp32"]["benches"]["decoder_window"] is None
    assert out["fp32"]["orchestration"]["percent"] == 0.25
    assert out["int8"]["orchestration"]["percent"] == 0.5


def test_estimates_older_than_the_run_are_not_read(step, tmp_path, monkeypatch):
    old = tmp_path / "target" / "criterion" / "tiny" / "decoder_window" / "new"
    old.mkdir(parents=True)
    (old / "estimates.json").write_text("{}")
    past = time.time() - 3600
    os.utime(old / "estimates.json", (past, past))
    monkeypatch.setattr(
        bench, "run", fake_bench(tmp_path, {}, {"tiny": 0.1, "tiny-int8": 0.1})
    )
    assert step()["fp32"]["benches"]["decoder_window"] is None


def test_a_bench_that_wrote_no_document_fails_the_step_naming_the_file(
    step, tmp_path, monkeypatch
):
    monkeypatch.setattr(
        bench,
        "run",
        lambda cmd, *a, **k: subprocess.CompletedProcess(cmd, 0, stdout=""),
    )
    with pytest.raises(
        schema.SchemaError, match=r"bench\.json: cannot read the wint3r\.bench document"
    ):
        step()
