"""Where a section's results are kept (beside the report, one file per section) and what a run
with --only or --render-only does with them: a partial run keeps the other steps' figures from
that file, and is refused where the report has the section but the file is missing. A run that
stops keeps its steps in unfinished/, and the next run measures only the others."""

import argparse
import copy
from pathlib import Path

import perf_report.__main__ as report_main
import pytest
from perf_report import schema
from perf_report.__main__ import kept_results, main, missing_steps, plan, render_kept
from perf_report.classes import BY_KEY, Section
from perf_report.common import (
    REPO,
    portable,
    results_dir,
    results_path,
    unfinished_path,
)
from perf_report.render import render
from perf_report.splice import sections, tables_of
from perf_report.steps import ORDER, STEPS, env

FIXTURES = Path(__file__).parent / "fixtures" / "perf"


@pytest.fixture()
def results() -> dict:
    return schema.load(FIXTURES / "results.json", schema.RESULTS)


def as_section(res: dict, sec: Section) -> dict:
    """`res` as if measured on a machine of section `sec`."""
    res = copy.deepcopy(res)
    res["env"]["cpu_class"] = sec.cls.key
    res["env"]["cpu_core"] = sec.core
    return res


CORE = Section(BY_KEY["avx2"], "AMD family 23 model 1")
OTHER = Section(BY_KEY["avx2"], "AMD family 25 model 1")


def test_each_section_has_its_file_beside_the_report():
    report = Path("docs/performance.md")
    assert results_dir(report) == Path("docs/performance-results")
    assert results_path(report, CORE.key) == Path(
        "docs/performance-results/avx2@amd-family-23-model-1.json"
    )


def test_a_partial_run_keeps_the_sections_results(tmp_path, results):
    out = tmp_path / "performance.md"
    kept = results_path(out, CORE.key)
    schema.dump(kept, as_section(results, CORE), schema.RESULTS)
    out.write_text(render(as_section(results, CORE)))
    old = kept_results(kept, out, CORE, "build")
    assert old["bench"] == results["bench"]
    assert kept_results(kept, out, CORE, None) == {}, "a whole run keeps nothing"


def test_a_partial_run_without_the_sections_results_is_refused(tmp_path, results):
    out = tmp_path / "performance.md"
    out.write_text(render(as_section(results, CORE)))
    with pytest.raises(schema.SchemaError) as e:
        kept_results(results_path(out, CORE.key), out, CORE, "quant,open")
    msg = str(e.value)
    assert "--only quant,open" in msg and CORE.key in msg
    assert "avx2@amd-family-23-model-1.json are missing" in msg
    # A core the report does not have yet may be measured a few steps at a time.
    assert kept_results(results_path(out, OTHER.key), out, OTHER, "quant") == {}


def test_kept_results_of_another_core_are_refused(tmp_path, results):
    out = tmp_path / "performance.md"
    kept = results_path(out, OTHER.key)
    schema.dump(kept, as_section(results, CORE), schema.RESULTS)
    with pytest.raises(schema.SchemaError, match="cannot share a section"):
        kept_results(kept, out, OTHER, "build")


def test_main_refuses_a_partial_run_that_would_drop_figures(tmp_path, results, capsys):
    """The real entry point, on this machine's section: refused before anything is measured."""
    here = env.section()
    out = tmp_path / "performance.md"
    out.write_text(render(as_section(results, here)))
    before = out.read_text()
    with pytest.raises(SystemExit) as e:
        main(["--only", "build", "--out", str(out)])
    assert e.value.code == 2
    assert "are missing" in capsys.readouterr().err
    assert out.read_text() == before


def test_render_only_rewrites_every_section_that_has_results(tmp_path, results):
    out = tmp_path / "performance.md"
    for sec in (CORE, OTHER):
        schema.dump(
            results_path(out, sec.key), as_section(results, sec), schema.RESULTS
        )
    assert render_kept(out, None, None) == 0
    text = out.read_text()
    assert [b.key for b in sections(text)] == [CORE.key, OTHER.key]
    assert main(["--render-only", "--out", str(out)]) == 0
    assert out.read_text() == text, "rendering the same results twice changes nothing"


def test_render_only_refuses_a_misnamed_or_missing_file(tmp_path, results):
    out = tmp_path / "performance.md"
    with pytest.raises(schema.SchemaError, match="holds no section's results"):
        render_kept(out, None, None)
    schema.dump(results_path(out, OTHER.key), as_section(results, CORE), schema.RESULTS)
    with pytest.raises(schema.SchemaError, match=f"rename it to {CORE.key}.json"):
        render_kept(out, None, None)
    assert not out.exists()


def test_dirty_ignores_what_the_report_writes(tmp_path):
    inside = argparse.Namespace(
        out=REPO / "docs" / "performance.md", readme=REPO / "README.md"
    )
    assert env.code_paths(inside) == [
        ".",
        ":(exclude)docs/performance.md",
        ":(exclude)docs/performance-results",
        ":(exclude)README.md",
    ]
    outside = argparse.Namespace(out=tmp_path / "performance.md", readme=None)
    assert env.code_paths(outside) == ["."], "git refuses a path outside the checkout"


def test_the_committed_sections_are_their_kept_results():
    """Each results file under docs/performance-results/ renders to its section of the
    committed report, byte for byte: the figures a later --only run keeps are the ones shown.
    Every section with tables has its file; the others are kept as text."""
    report = REPO / "docs" / "performance.md"
    text = report.read_text()
    files = sorted(results_dir(report).glob("*.json"))
    rendered = [b.key for b in sections(text) if tables_of(text, b.key)]
    assert sorted(f.stem for f in files) == sorted(rendered)
    for f in files:
        res = schema.load(f, schema.RESULTS)
        assert render(res, text) == text, f"{f.name} does not render to its section"


def test_a_whole_run_plans_every_step_and_a_continued_one_the_rest():
    whole = plan(None, {})
    assert [n for n, _ in whole] == list(ORDER)
    assert ("gemm", "start") in whole and ("gemm", "end") in whole
    done = {"steps": {"build": {}, "quant": {}, "gemm": {}}}
    assert plan(None, done) == whole[3:]
    assert plan({"gemm"}, done) == [("gemm", "start")], "a lone gemm runs once"
    assert plan({"gemm", "build"}, {}) == [
        ("build", "start"),
        ("gemm", "start"),
        ("gemm", "end"),
    ]


def test_missing_steps_counts_a_failed_step_as_run():
    res = {"steps": {label: {} for label in ("build", "gemm", "gemm (again)")}}
    res["errors"] = {"quant": "no int8"}
    left = missing_steps(res)
    assert "build" not in left and "quant" not in left and "gemm" not in left
    assert set(left) == set(STEPS) - {"build", "quant", "gemm"}
    res["steps"].pop("gemm (again)")
    assert "gemm" in missing_steps(res), "the second GEMM run is a step of its own"


@pytest.fixture()
def fake_steps(monkeypatch, results):
    """Every step replaced by one that returns the fixture's results (or its failure where the
    fixture has none), recording what ran; `stop["at"]` names a step that stops the run the way
    a lost machine or a ^C does. Nothing is measured, the orchestration is the real one."""
    ran: list[str] = []
    stop: dict = {"at": None}

    def fake(name):
        def step(args, dirs, res, when="start"):
            ran.append(name if when == "start" else f"{name} (again)")
            if name == stop["at"]:
                raise KeyboardInterrupt
            if name not in results:
                raise RuntimeError(f"{name} is not in the fixture")
            return copy.deepcopy(results[name])

        return step

    monkeypatch.setattr(report_main, "STEPS", {n: fake(n) for n in STEPS})
    monkeypatch.setattr(report_main, "make_int8", lambda *a: None)
    monkeypatch.setattr(
        report_main.coverage, "measure", lambda dirs: copy.deepcopy(results["coverage"])
    )
    return ran, stop


def run_report(out: Path) -> int:
    return main(["--models", str(REPO / "onnx" / "tiny"), "--out", str(out)])


def test_a_stopped_run_is_continued_by_the_next(tmp_path, fake_steps):
    ran, stop = fake_steps
    out = tmp_path / "performance.md"
    here = env.section()
    kept, unfinished = (
        results_path(out, here.key),
        unfinished_path(results_path(out, here.key)),
    )
    stop["at"] = "verify"
    with pytest.raises(KeyboardInterrupt):
        run_report(out)
    first = list(ran)
    assert first[-1] == "verify"
    assert not kept.exists() and not out.exists(), (
        "nothing is rendered from part of a run"
    )
    saved = schema.load(unfinished, schema.RESULTS)
    assert list(saved["steps"]) == first[:-1]

    ran.clear()
    stop["at"] = None
    assert run_report(out) == 0
    assert ran[0] == "verify" and not set(ran) & set(first[:-1]), (
        "only the rest is measured"
    )
    assert not unfinished.exists(), "a finished run keeps its results as the section's"
    res = schema.load(kept, schema.RESULTS)
    assert not missing_steps(res)
    assert here.key in [b.key for b in sections(out.read_text(), str(out))]
    assert render(res, out.read_text()) == out.read_text()


def test_an_unfinished_run_leaves_an_existing_section_as_it_is(
    tmp_path, fake_steps, results
):
    ran, stop = fake_steps
    here = env.section()
    out = tmp_path / "performance.md"
    out.write_text(render(as_section(results, here)))
    before = out.read_text()
    stop["at"] = "bench"
    with pytest.raises(KeyboardInterrupt):
        run_report(out)
    # A partial run on top of it: refused before, it now adds its step to the unfinished run.
    stop["at"] = None
    assert (
        main(
            [
                "--models",
                str(REPO / "onnx" / "tiny"),
                "--out",
                str(out),
                "--only",
                "size",
            ]
        )
        == 0
    )
    assert out.read_text() == before
    unfinished = unfinished_path(results_path(out, here.key))
    assert "size" in schema.load(unfinished, schema.RESULTS)["steps"]
    # --restart discards it: a whole run from the first step.
    ran.clear()
    assert (
        main(["--models", str(REPO / "onnx" / "tiny"), "--out", str(out), "--restart"])
        == 0
    )
    assert ran[0] == "build" and "bench" in ran
    assert out.read_text() != before and not unfinished.exists()


def test_a_kept_file_names_no_path_of_this_machine():
    """The results are committed: the run.json of `wint3r reconstruct` inside them names its
    input and cache directory, which must not carry the checkout's or the home's location."""
    import tempfile

    run = {
        "source": {"input": str(REPO / "samples" / "scene"), "frames": 8},
        "open": {"cache_dir": str(Path.home() / ".cache" / "wint3r")},
        "out": [tempfile.gettempdir() + "/x/run.json", "/usr/bin/time -v", "fp32"],
    }
    assert portable(run) == {
        "source": {"input": "samples/scene", "frames": 8},
        "open": {"cache_dir": "~/.cache/wint3r"},
        "out": ["TMP/x/run.json", "/usr/bin/time -v", "fp32"],
    }
    assert portable(str(REPO)) == "."
    # An error message names its paths inside a sentence.
    tmp = tempfile.gettempdir()
    error = (
        f"{REPO}/target/x.json: not found (cd {REPO}; see {tmp}/a.log, not {tmp}x/b)"
    )
    assert portable({"errors": {"rss": error}}) == {
        "errors": {
            "rss": f"target/x.json: not found (cd .; see TMP/a.log, not {tmp}x/b)"
        }
    }
