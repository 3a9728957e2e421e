"""The report's renderer, snapshot-tested from a committed results file.

fixtures/perf/results.json is a real run of the tiny model (`make bench-report` without
models/full, at a shorter soak and fewer repeats); fixtures/perf/performance.md is its rendering.
After a deliberate change to render.py (or to the FLOP model), regenerate the rendering with

    PYTHONPATH=scripts .venv/bin/python -m perf_report --render-only \\
        --results scripts/tests/fixtures/perf/results.json --out scripts/tests/fixtures/perf/performance.md

and review the diff.
"""

import copy
import difflib
from pathlib import Path

import pytest
from perf_report import schema
from perf_report.render import render

FIXTURES = Path(__file__).parent / "fixtures" / "perf"


@pytest.fixture(scope="module")
def results() -> dict:
    return schema.load(FIXTURES / "results.json", schema.RESULTS)


def test_the_rendering_of_the_committed_results_is_unchanged(results):
    want = (FIXTURES / "performance.md").read_text()
    got = render(results)
    if got != want:
        diff = "".join(
            difflib.unified_diff(
                want.splitlines(True),
                got.splitlines(True),
                "performance.md",
                "render(results.json)",
            )
        )
        pytest.fail(
            f"the rendering changed (regenerate as this module's docstring says):\n{diff[:6000]}"
        )


def test_the_committed_results_cover_every_measured_section(results):
    """The snapshot is only as good as what it renders: every step's section is in it."""
    text = render(results)
    for heading in (
        "## Setup",
        "## Targets",
        "### Why, in numbers",
        "## Milliseconds per stage",
        "## GEMM reference",
        "## PyTorch reference",
        "## Memory",
        "## Orchestration",
        "## Lower resolution (`--size`)",
        "## Levers measured and not kept",
        "## int8",
        "## Profiles",
        "## FLOPs per stage",
        "## How to reproduce",
    ):
        assert f"\n{heading}" in text, heading


def test_a_step_that_failed_is_listed_and_its_section_left_out(results):
    res = copy.deepcopy(results)
    del res["torch"]
    res["errors"] = {"torch": "worker torch failed (exit 1)"}
    text = render(res)
    assert "## PyTorch reference\n\nNot measured in this run." in text
    assert text.endswith("## Not measured\n\n- torch: worker torch failed (exit 1)\n")
    assert "≥ 1.3× faster per frame than the PyTorch reference" not in text


def test_the_renderer_reads_nothing_but_its_argument(results, monkeypatch):
    """A pure function of the results: no file is opened while rendering."""
    import builtins

    def refuse(*a, **k):
        raise AssertionError(f"render opened {a[0] if a else k}")

    monkeypatch.setattr(builtins, "open", refuse)
    monkeypatch.setattr(Path, "read_text", refuse)
    render(results)


def test_render_only_refuses_results_of_another_layout_naming_the_file(tmp_path):
    import subprocess
    import sys

    old = tmp_path / "results.json"
    old.write_text(
        '{"env": {}, "config": {}, "args": {}}'
    )  # written before the schema existed
    out = tmp_path / "performance.md"
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "perf_report",
            "--render-only",
            "--results",
            str(old),
            "--out",
            str(out),
        ],
        check=False,
        cwd=FIXTURES,
        env={"PYTHONPATH": str(Path(__file__).resolve().parents[1]), "PATH": ""},
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2, p.stderr
    assert f"{old}: field `schema` is None, expected 'wint3r.perf-results'" in p.stderr
    assert not out.exists()
