"""The Rust writers of the results documents, run for real: their output passes the schema."""

import json
import os
import shutil
import subprocess

import pytest
from perf_report import schema
from perf_report.common import ORT_LIB, REPO


@pytest.fixture(scope="module")
def cargo_env() -> dict:
    if shutil.which("cargo") is None:
        pytest.fail(
            "cargo is missing: install Rust (https://rustup.rs) to run the bench and the soak"
        )
    lib = os.environ.get("ORT_DYLIB_PATH", str(ORT_LIB))
    if not os.path.isfile(lib):
        pytest.fail(
            f"{lib} is missing: `make ort` (scripts/fetch-onnxruntime.sh) fetches it"
        )
    return {**os.environ, "ORT_DYLIB_PATH": lib}


# `--profile test`: the artifacts `cargo test --all-targets` (make test-rust) already built.
def cargo(args: list[str], env: dict) -> subprocess.CompletedProcess:
    p = subprocess.run(
        ["cargo", *args],
        check=False,
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert p.returncode == 0, f"cargo {' '.join(args)} failed:\n{p.stderr[-3000:]}"
    return p


def test_the_soak_writes_a_soak_document(cargo_env, tmp_path):
    out = tmp_path / "soak.json"
    args = [
        "--frames",
        "6",
        "--at",
        "2",
        "--every",
        "2",
        "--block",
        "3",
        "--json",
        str(out),
    ]
    p = cargo(
        ["run", "--profile", "test", "--quiet", "--example", "soak", "--", *args],
        cargo_env,
    )
    doc = schema.load(out, schema.SOAK)
    assert doc["frames"] == 6 and doc["at"] == 2
    assert [b["first_frame"] for b in doc["blocks"]] == [0, 3]
    assert [s["frames"] for s in doc["samples"]] == [2, 4, 6]
    assert (
        doc["cache_bytes_per_slot"]
        == 2 * 4 * doc["cache_layers"] * doc["cache_heads"] * doc["cache_head_dim"]
    )
    # stdout carries the same document
    assert schema.check(json.loads(p.stdout), schema.SOAK) == doc


def test_the_soak_refuses_a_zero_block_with_a_usage_error(cargo_env):
    p = subprocess.run(
        [
            "cargo",
            "run",
            "--profile",
            "test",
            "--quiet",
            "--example",
            "soak",
            "--",
            "--block",
            "0",
        ],
        check=False,
        cwd=REPO,
        env=cargo_env,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert p.returncode == 2, p.stderr
    assert "--block" in p.stderr


def test_the_bench_writes_a_bench_document(cargo_env, tmp_path):
    """`cargo test --bench stages` runs every bench once (criterion's test mode), then writes."""
    out = tmp_path / "bench.json"
    env = {k: v for k, v in cargo_env.items() if not k.startswith("WINT3R_BENCH_")}
    cargo(
        ["test", "--quiet", "--bench", "stages"], {**env, "WINT3R_BENCH_JSON": str(out)}
    )
    doc = schema.load(out, schema.BENCH)
    assert [m["group"] for m in doc["models"]] == ["tiny"]
    tiny = doc["models"][0]
    assert {f"tiny/{b}" for b in schema.BENCHES.values()} <= set(tiny["benches"])
    assert tiny["orchestration"]["frames"] == 8
    assert 0 < tiny["orchestration"]["seconds"]
