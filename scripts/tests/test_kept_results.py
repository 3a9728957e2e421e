"""Where a section's results are kept (beside the report, one file per section) and what a run
with --only or --render-only does with them: a partial run keeps the other steps' figures from
that file, and is refused where the report has the section but the file is missing."""

import argparse
import copy
from pathlib import Path

import pytest
from perf_report import schema
from perf_report.__main__ import kept_results, main, render_kept
from perf_report.classes import BY_KEY, Section
from perf_report.common import REPO, results_dir, results_path
from perf_report.render import render
from perf_report.steps import env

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
    assert f"<!-- perf-class:{CORE.key}:begin -->" in text
    assert f"<!-- perf-class:{OTHER.key}:begin -->" in text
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
    committed report, byte for byte: the figures a later --only run keeps are the ones shown."""
    report = REPO / "docs" / "performance.md"
    files = sorted(results_dir(report).glob("*.json"))
    if not files:
        pytest.skip("no section of docs/performance.md has kept results yet")
    text = report.read_text()
    for f in files:
        res = schema.load(f, schema.RESULTS)
        assert render(res, text) == text, f"{f.name} does not render to its section"
