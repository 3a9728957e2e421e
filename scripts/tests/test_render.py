"""The report's renderer, snapshot-tested from a committed results file.

fixtures/perf/results.json is a real run of the tiny model (`make bench-report` without
models/full, at a shorter soak and fewer repeats) on the AVX2 class, with step `open` added from
a later `--only open` run on the same class, step `host` from a run of that step alone on an
AVX-512 Zen 5 EPYC and step `paired` (fp32 only) from one on the same class (`env` is the first
run's); fixtures/perf/performance.md
is its rendering into a new report. After a deliberate change to a table (tables.py) or to the
FLOP model, regenerate it with

    rm scripts/tests/fixtures/perf/performance.md
    PYTHONPATH=scripts .venv/bin/python -m perf_report --render-only \\
        --results scripts/tests/fixtures/perf/results.json --out scripts/tests/fixtures/perf/performance.md

and review the diff.
"""

import copy
import difflib
import subprocess
import sys
from pathlib import Path

import pytest
from perf_report import schema
from perf_report.derived import derived
from perf_report.render import NOT_MEASURED, new_section, readme, readme_row, render
from perf_report.splice import block, sections, splice_index, tables_of
from perf_report.tables import TABLES, render_tables

FIXTURES = Path(__file__).parent / "fixtures" / "perf"
REPO = FIXTURES.parents[3]


@pytest.fixture(scope="module")
def fixture() -> dict:
    return schema.load(FIXTURES / "results.json", schema.RESULTS)


@pytest.fixture()
def results(fixture) -> dict:
    return copy.deepcopy(fixture)


def tables(res: dict) -> dict[str, str | None]:
    return render_tables(res, derived(res))


def rows(res: dict, name: str) -> list[str]:
    """The body rows of one table."""
    return tables(res)[name].splitlines()[2:]


def cells(row: str) -> list[str]:
    return [c.strip() for c in row.strip("|").split(" | ")]


def test_the_rendering_of_the_committed_results_is_unchanged(results):
    want = (FIXTURES / "performance.md").read_text()
    got = render(results)
    if got != want:
        diff = difflib.unified_diff(
            want.splitlines(True), got.splitlines(True), "want", "got"
        )
        pytest.fail(
            f"the rendering changed (regenerate as the docstring says):\n{''.join(diff)[:6000]}"
        )


def test_a_new_section_has_each_measured_table_under_its_heading(results):
    text = render(results)
    assert [b.key for b in sections(text)] == ["avx2"]
    got = tables(results)
    assert tables_of(text, "avx2") == [n for n, b in got.items() if b is not None]
    for name, heading, _ in TABLES:
        if got[name] is not None:
            assert f"\n### {heading} — AVX2\n\n{block('avx2', got[name], name)}" in text
    # The tiny fixture measured neither OpenVINO nor step accuracy, and no step failed.
    assert {n for n, b in got.items() if b is None} == {
        "ceiling", "interleaved", "ladder", "verify-bf16", "weights", "weights-verify",
        "weights-room", "ov-kernels", "accuracy", "errors", "torch-bf16", "torch-compile",
        "torch-bf16-compile", "mix", "mix-tries",
    }  # fmt: skip
    assert (
        "| AVX2 without AVX-512 | `avx2`, no `avx512f` | [core not recorded](#avx2-without-avx-512) |"
        in text
    )
    assert (
        "| AMX Xeon | `amx_int8`, `amx_bf16` or any other `amx_*` | not measured yet |"
        in text
    )
    assert render(results, text) == text


def test_a_run_fills_its_tables_and_keeps_the_text_around_them(results):
    """The text written by hand between the tables is kept byte for byte; a table the section
    lacks is added at its end, one whose step did not run says so."""
    skeleton = render(results)
    by_hand = skeleton.replace(
        "### Targets — AVX2\n\n",
        "### Targets — AVX2\n\nWritten by hand,\n\ttabs kept.\n\n",
    ).replace(block("avx2", tables(results)["gemm"], "gemm"), "")
    res = copy.deepcopy(results)
    res["bench"]["fp32"]["benches"]["encoder_frame"]["median_ms"] *= 2
    del res["soak"]
    got = render(res, by_hand)
    assert "Written by hand,\n\ttabs kept.\n\n" in got
    new = tables(res)
    assert block("avx2", new["stages"], "stages") in got
    assert new["stages"] != tables(results)["stages"]
    assert block("avx2", NOT_MEASURED, "soak") in got
    # The GEMM table was taken out: it comes back at the section's end, under its heading.
    tail = f"\n### GEMM reference (ONNX Runtime, Python) — AVX2\n\n{block('avx2', new['gemm'], 'gemm')}"
    assert got.endswith(tail + "<!-- perf:avx2:end -->\n")
    assert render(res, got) == got


def with_core(results: dict, core: str = "AMD family 23 model 1") -> dict:
    res = copy.deepcopy(results)
    res["env"]["cpu_core"] = core
    return res


def part(text: str, key: str) -> str:
    """Section `key`'s block, its markers included."""
    b = next(b for b in sections(text) if b.key == key)
    return "".join(text.splitlines(keepends=True)[b.begin : b.end + 1])


def test_a_run_replaces_its_section_kept_as_text_and_nothing_else(results):
    """The committed report's AVX2 section without a core is kept as text: a run of that
    section writes it anew, with tables; past the index, every other byte stays."""
    committed = (REPO / "docs" / "performance.md").read_text()
    assert not tables_of(committed, "avx2")
    got = render(results, committed)
    new, old = part(got, "avx2"), part(committed, "avx2")
    assert "Kept as text" in old and "Kept as text" not in new
    assert new == block("avx2", new_section(results, tables(results)))
    assert splice_index(got, "").replace(new, "") == splice_index(
        committed, ""
    ).replace(old, "")
    assert "[core not recorded](#avx2-without-avx-512), [AMD family 23 model 1]" in got
    assert render(results, got) == got


def test_a_core_the_report_lacks_gets_a_section_after_its_classs(results):
    committed = (REPO / "docs" / "performance.md").read_text()
    res = with_core(results, "AMD family 25 model 33")
    got = render(res, committed)
    key = "avx2@amd-family-25-model-33"
    assert [b.key for b in sections(got)] == [b.key for b in sections(committed)] + [
        key
    ]
    new = part(got, key)
    assert splice_index(got, "").replace("\n" + new, "") == splice_index(committed, "")
    assert new.startswith(
        f"<!-- perf:{key}:begin -->\n## AVX2 without AVX-512, AMD family 25 model 33\n\n"
    )
    assert "\n### Setup — AVX2, AMD family 25 model 33\n" in new
    assert "| CPU | AMD EPYC (AMD family 25 model 33), 2 cores" in new
    assert (
        "[AMD family 25 model 33](#avx2-without-avx-512-amd-family-25-model-33) |"
        in got
    )
    assert render(res, got) == got


def test_the_readme_row_of_the_results(results):
    row = readme_row(results)
    fr = {
        k: results["bench"][k]["benches"]["steady_state_2_frames"]["median_ms"] / 2e3
        for k in ("fp32", "int8")
    }
    tpf = results["torch"]["seconds_per_frame"]
    assert row == (
        "| [AVX2 without AVX-512](docs/performance.md#avx2-without-avx-512) | "
        f"{fr['fp32']:.2f} s / {fr['int8']:.2f} s / – | "
        # The fixture streamed no Rust windows between PyTorch's: ratios of the steady state.
        f"{tpf / fr['fp32']:.2f}×* / {tpf / fr['int8']:.2f}×* / – | "
        f"compiled: not measured (no native bf16) | {tpf:.2f} s / – / – / – | 2026-12-18 |"
    )
    results["torch"]["interleaved"] = {
        "int8": [{"ms_per_frame": [400.0, 500.0, 600.0]}]
    }
    assert f" / {tpf / 0.5:.2f}× / – | " in readme_row(results)


def with_bf16_loop(results: dict, speedup: float) -> dict:
    """`results` as if measured on a CPU with native bf16, with a bf16-autocast loop
    `speedup`× faster than its fp32 loop."""
    res = copy.deepcopy(results)
    res["env"]["cpu_flags"] = [*res["env"]["cpu_flags"], "avx512f", "avx512_bf16"]
    loop = copy.deepcopy(res["torch"])
    loop["seconds_per_frame"] /= speedup
    loop["autocast"], loop["patch"] = "bf16", "none"
    loop["deviation"] = [{"output": "points_world", "max_abs": 0.5, "rel": 1e-2}]
    res["torch_bf16"] = loop
    return res


def test_the_bf16_autocast_loop_is_compared_and_the_strongest_decides(results):
    fr = results["bench"]["fp32"]["benches"]["steady_state_2_frames"]["median_ms"] / 2e3
    tpf = results["torch"]["seconds_per_frame"]
    res = with_bf16_loop(results, 2.0)
    row = readme_row(res)
    assert f"| {tpf / fr:.2f}×* / " in row  # fp32 against the fp32 loop
    assert f"| {tpf / 2 / fr:.2f}×* / " in row  # and against the bf16-autocast loop
    assert f"| {tpf:.2f} s / {tpf / 2:.2f} s / – / – |" in row
    assert "(PyTorch bf16 autocast) |" in row
    tables = render_tables(res, derived(res))
    assert "vs PyTorch fp32" in tables["vs-torch"]
    assert "vs PyTorch bf16 autocast" in tables["vs-torch"]
    assert "points_world" in tables["torch-bf16"] and "1.0e-02" in tables["torch-bf16"]
    fastest = next(ln for ln in tables["targets"].splitlines() if "fastest mode" in ln)
    assert "PyTorch bf16 autocast" in fastest and "the strongest" in fastest
    # The verdict follows the strongest loop: a bf16 loop slower than fp32 changes nothing.
    slow = render_tables(with_bf16_loop(results, 0.5), derived(results))
    plain = render_tables(results, derived(results))
    verdict = [ln.rsplit("|", 2)[-2] for ln in (slow["targets"], plain["targets"])]
    assert verdict[0] == verdict[1]
    assert plain["torch-bf16"] is None


def test_a_compiled_loop_faster_than_the_others_is_the_strongest(results):
    fr = results["bench"]["fp32"]["benches"]["steady_state_2_frames"]["median_ms"] / 2e3
    tpf = results["torch"]["seconds_per_frame"]
    res = with_bf16_loop(results, 2.0)
    loop = copy.deepcopy(res["torch"])
    loop["seconds_per_frame"] = tpf / 3
    loop["compile"], loop["warmup_seconds"] = "compiled in the warm-up call", 321.0
    res["torch_compile"] = loop
    row = readme_row(res)
    assert f"| {tpf / 3 / fr:.2f}×* / " in row and "(PyTorch fp32 compiled) |" in row
    assert f"| {tpf:.2f} s / {tpf / 2:.2f} s / {tpf / 3:.2f} s / – |" in row
    tables = render_tables(res, derived(res))
    assert "vs PyTorch fp32 compiled" in tables["vs-torch"]
    assert "321 s" in tables["torch-compile"]
    fastest = next(ln for ln in tables["targets"].splitlines() if "fastest mode" in ln)
    assert "PyTorch fp32 compiled" in fastest and "the strongest" in fastest
    assert tables["torch-bf16-compile"] is None
    # Measured but slower than fp32: fp32 stays the strongest, and the row says so.
    res = copy.deepcopy(results)
    loop["seconds_per_frame"] = tpf * 2
    res["torch_compile"] = loop
    assert "PyTorch fp32 is the strongest measured" in readme_row(res)


def test_the_readme_gets_the_row_of_its_section_only(results):
    text = (REPO / "README.md").read_text()
    res = with_core(results)
    got = readme(res, text)
    zen1 = next(line for line in text.splitlines() if "amd-family-23-model-1)" in line)
    assert got == text.replace(zen1, readme_row(res))
    assert readme(res, got) == got
    # A new core's row follows its class's rows.
    res = with_core(results, "AMD family 25 model 33")
    got = readme(res, text)
    zen3 = next(line for line in text.splitlines() if "amd-family-25-model-1)" in line)
    assert got == text.replace(zen3, zen3 + "\n" + readme_row(res))


def test_the_committed_readme_row_is_the_kept_results_row():
    text = (REPO / "README.md").read_text()
    for f in sorted((REPO / "docs" / "performance-results").glob("*.json")):
        row = readme_row(schema.load(f, schema.RESULTS))
        assert row in text.splitlines(), f"{f.name}: {row}"


def with_class(results: dict, key: str) -> dict:
    res = copy.deepcopy(results)
    res["env"]["cpu_class"] = key
    return res


def target(res: dict, start: str) -> list[str]:
    return cells(next(r for r in rows(res, "targets") if r.startswith("| " + start)))


def test_the_fastest_mode_target_is_the_classs(results):
    avx2 = target(results, "fastest mode")
    assert (
        avx2[0]
        == "fastest mode ≥ 2.5× faster per frame than the strongest PyTorch loop (AVX2 without AVX-512)"
    )
    # The fixture's fastest mode reaches 7.17×: above 5×, below the AMX stretch of 8×.
    assert avx2[2] == "**met**, margin 2.87×"
    amx = target(with_class(results, "amx"), "fastest mode")
    assert (
        amx[0]
        == "fastest mode ≥ 5× faster per frame than the strongest PyTorch loop (AMX Xeon, stretch 8×)"
    )
    assert amx[2] == "**met**, margin 1.43×; stretch 8×: 90% of it reached"
    assert render(with_class(results, "avx512")).count("\n### Setup — AVX-512\n") == 1


def test_the_targets_and_their_verdicts(results):
    assert [cells(r)[0] for r in rows(results, "targets")] == [
        "fp32 per-frame pipeline ≥ 85% of the fp32 GEMM rate",
        "fp32 ≥ 1.2× faster per frame than the PyTorch loop",
        "fastest mode ≥ 2.5× faster per frame than the strongest PyTorch loop (AVX2 without AVX-512)",
        "fastest mode's whole frame ≥ 90% of its precision's GEMM rate",
        "the CLI's own work ≤ 1% of the fastest mode's frame",
        "int8 deviation from fp32 on points ≤ 5e-02 max relative",
        "orchestration ≤ 1% of wall time",
        "RSS growth ≤ 0.5 MB/frame over 2,000 frames (tiny)",
    ]
    # The fixture's int8 points deviate by 9.34e-1 (points_world): missed by 18.68×.
    pts = target(results, "int8 deviation")
    assert pts[1].startswith(
        "9.34e-01 (points_world, sequence N=8 96x64, `verify --quick`)"
    )
    assert pts[2] == "**missed** by 18.68×"


def test_the_camera_head_growth_is_the_cache_read_against_the_read_rate(results):
    cfg = results["config"]
    per_slot = 2 * cfg["cam_iters"] * cfg["cam_depth"] * cfg["cam_dim"] * 4
    t = {
        p: results["bench"]["fp32"]["benches"][f"camera_head_pool_{p}"]["median_ms"]
        for p in (8, 4096)
    }
    row = cells(
        next(r for r in rows(results, "cache") if r.startswith("| fp32 | 4,096 |"))
    )
    grown = t[4096] - t[8]
    assert row[2] == f"{4096 * per_slot / 1e6:,.1f}"
    assert row[4] == f"{grown:+,.1f}"
    assert row[5] == f"{(4096 - 8) * per_slot / (grown / 1e3) / 1e9:,.1f}"


def test_a_step_that_failed_is_listed_and_its_tables_left_out(results):
    del results["torch"]
    results["errors"] = {"torch": "worker torch failed (exit 1)"}
    got = tables(results)
    assert got["errors"].splitlines()[2] == "| torch | worker torch failed (exit 1) |"
    assert got["torch"] is got["vs-torch"] is got["work"] is None
    assert not any("PyTorch loop" in r for r in rows(results, "targets"))


def test_the_renderer_reads_nothing_but_its_arguments(results, monkeypatch):
    """A pure function of the results: no file is opened while rendering."""
    import builtins

    def refuse(*a, **k):
        raise AssertionError(f"render opened {a[0] if a else k}")

    existing = render(results)
    monkeypatch.setattr(builtins, "open", refuse)
    monkeypatch.setattr(Path, "read_text", refuse)
    render(results)
    render(results, existing)
    readme_row(results)


def render_only(tmp_path: Path, res: dict | None, *extra: str):
    path = tmp_path / "results.json"
    if res is not None:
        schema.dump(path, res, schema.RESULTS)
    cmd = [
        sys.executable,
        "-m",
        "perf_report",
        "--render-only",
        "--results",
        str(path),
        *extra,
    ]
    env = {"PYTHONPATH": str(Path(__file__).resolve().parents[1]), "PATH": ""}
    return subprocess.run(
        cmd, check=False, cwd=tmp_path, env=env, capture_output=True, text=True
    )


def test_render_only_refuses_results_of_another_layout_naming_the_file(tmp_path):
    old = tmp_path / "results.json"
    old.write_text(
        '{"env": {}, "config": {}, "args": {}}'
    )  # written before the schema existed
    out = tmp_path / "performance.md"
    p = render_only(tmp_path, None, "--out", str(out))
    assert p.returncode == 2, p.stderr
    assert f"{old}: field `schema` is None, expected 'wint3r.perf-results'" in p.stderr
    assert not out.exists()


def test_render_only_rewrites_its_section_and_its_readme_row(tmp_path, results):
    report, readme_path = tmp_path / "performance.md", tmp_path / "README.md"
    committed, readme_text = (
        (REPO / "docs" / "performance.md").read_text(),
        (REPO / "README.md").read_text(),
    )
    report.write_text(committed)
    readme_path.write_text(readme_text)
    results["env"]["tiny_only"] = False  # a full-model run updates the README's row too
    p = render_only(
        tmp_path, results, "--out", str(report), "--readme", str(readme_path)
    )
    assert p.returncode == 0, p.stderr
    assert report.read_text() == render(results, committed)
    assert readme_path.read_text() == readme(results, readme_text)
    # The tiny model's figures stay out of the README's table.
    readme_path.write_text(readme_text)
    results["env"]["tiny_only"] = True
    p = render_only(
        tmp_path, results, "--out", str(report), "--readme", str(readme_path)
    )
    assert p.returncode == 0, p.stderr
    assert "not updated: its table quotes the full model" in p.stderr
    assert readme_path.read_text() == readme_text


def test_render_only_refuses_a_report_without_markers(tmp_path, results):
    report = tmp_path / "performance.md"
    report.write_text("# Performance\n\nthe single report of one machine\n")
    p = render_only(tmp_path, results, "--out", str(report))
    assert p.returncode == 2, p.stderr
    assert f"{report}: no <!-- perf:KEY:begin -->" in p.stderr
    assert report.read_text() == "# Performance\n\nthe single report of one machine\n"


def setup_row(res: dict, name: str) -> str | None:
    return next((cells(r)[1] for r in rows(res, "setup") if cells(r)[0] == name), None)


def test_a_run_continued_with_only_names_the_commit_of_each_step(results):
    names = list(results["steps"])
    for i, name in enumerate(names):
        results["steps"][name].update(commit=("a" if i < 2 else "b") * 40, dirty=False)
    assert setup_row(results, "measured").endswith(
        "by `make bench-report`, 2 runs (steps per run below)"
    )
    a, b = "a" * 12, "b" * 12
    assert (
        setup_row(results, "steps per run")
        == f"`{a}`: {', '.join(names[:2])}; `{b}`: {', '.join(names[2:])}"
    )
    # Two runs at one commit (a stopped run, continued): told apart by their starts.
    for i, name in enumerate(names):
        results["steps"][name].update(
            commit="a" * 40, run=f"2026-12-2{1 if i < 1 else 4}T00:00:00+00:00"
        )
    assert setup_row(results, "steps per run") == (
        f"`{a}` (started 2026-12-21T00:00:00+00:00): {names[0]}; "
        f"`{a}` (started 2026-12-24T00:00:00+00:00): {', '.join(names[1:])}"
    )
    took = sum(st["seconds"] for st in results["steps"].values())
    assert (
        setup_row(results, "report run")
        == f"{took / 60:,.0f} min (the steps' times summed)"
    )


def test_one_run_has_no_steps_per_run_and_steal_only_where_recorded(fixture):
    assert setup_row(fixture, "steps per run") is None
    assert setup_row(fixture, "measured").endswith(", one run")
    assert (
        setup_row(fixture, "CPU time stolen by the host per step (`/proc/stat` steal)")
        is None
    )
    res = copy.deepcopy(fixture)
    first = next(iter(res["steps"]))
    res["steps"][first]["steal_pct"] = 42.94
    assert (
        setup_row(res, "CPU time stolen by the host per step (`/proc/stat` steal)")
        == f"{first} 42.9%"
    )


def test_steal_is_the_hosts_share_of_cpu_time_between_two_readings():
    from perf_report.common import cpu_times, steal_pct

    assert steal_pct((10, 1000), (60, 1200)) == 25.0
    assert steal_pct((10, 1000), (10, 1000)) is None and steal_pct(None, (1, 2)) is None
    now = cpu_times()
    assert now is not None and 0 <= now[0] <= now[1]


def test_the_int8_models_row_names_each_graphs_scheme_unless_it_is_the_first_recipe():
    from perf_report.tables import FIRST_RECIPE, int8_label
    from wint3r_export.quantize import RECIPES

    assert FIRST_RECIPE == RECIPES["int8"]

    def cov(**schemes):
        return {"coverage": [{"graph": g, "scheme": s} for g, s in schemes.items()]}

    first = cov(
        encoder="dynamic",
        decoder_step="dynamic",
        point_head="fp32",
        camera_head="dynamic",
    )
    assert int8_label(first) == "dynamic int8, s8 weights per tensor"
    assert int8_label({}) == int8_label(
        first
    )  # a run from before schemes were recorded
    # A camera head kept in fp32 is said, not hidden behind the first recipe's name.
    vnni = cov(
        encoder="dynamic", decoder_step="dynamic", point_head="fp32", camera_head="fp32"
    )
    assert int8_label(vnni) == (
        "int8 per graph: encoder `dynamic`, decoder_step `dynamic`, point_head `fp32`, camera_head `fp32`"
    )


def test_the_open_step_gives_medians_and_ranges_over_its_rounds(results):
    """Step open's runs in rounds (`--open-rounds`): each figure's median with its range; one
    round (the fixture) shows bare figures; the ratio row compares a later run with the first."""
    from perf_report.steps.open_time import summarise

    assert "(" not in cells(rows(results, "first-frame")[0])[2]
    mode = next(iter(results["open"]))
    one = results["open"][mode]["first"]
    rounds = [
        dict(one, open_s=t, first_frame_s=t + 10, max_rss_kib=kib)
        for t, kib in ((3.0, 2**20), (1.0, 3 * 2**20), (2.0, 2 * 2**20))
    ]
    for name in results["open"][mode]:
        results["open"][mode][name] = summarise(
            rounds if name == "first" else [dict(results["open"][mode][name])] * 3
        )
    row = cells(
        next(r for r in rows(results, "first-frame") if "| first (cache empty) |" in r)
    )
    assert row[2] == "2.00 (1.00–3.00)"
    assert row[5] == "12.00 (11.00–13.00)"
    assert row[6] == "2.00 GiB (1.00–3.00 GiB)"
    later = results["open"][mode]["later"]["open_s"]
    ratio = cells(
        next(r for r in rows(results, "first-frame") if "**later ÷ first**" in r)
    )
    assert ratio[2] == f"{later / 2.0:.2f}×"


def test_the_weights_step_sets_int8_weights_beside_the_exported_ones(results):
    """Step weights: one row per directory with medians and ranges, the ratio row of each
    round's own ratios, and the deviation of each; nothing where the step did not run."""
    from perf_report.steps.open_time import summarise

    assert tables(results)["weights"] is None

    def rounds(open_s, per_frame, kib):
        timed = ("open_s", "first_frame_s", "stage_s_per_frame", "max_rss_kib")
        one = {
            "wall_s": 1.0,
            "load": 1.0,
            "sessions_s": 1.0,
            "how": "wait4",
            "frames": 8,
        }
        return summarise(
            [
                dict(one, open_s=open_s * f, first_frame_s=open_s * f + 5,
                     stage_s_per_frame=per_frame * f, max_rss_kib=kib * f)
                for f in (1.0, 0.5, 1.5)
            ],
            timed,
        )  # fmt: skip

    def verify(points):
        return [
            {"check": "sequence N=3 96x64", "output": "points_local", "max_abs": 1.0, "rel": points},
            {"check": "decoder_step rows=8 cols=6", "output": "state_out", "max_abs": 1.0, "rel": points / 10},
        ]  # fmt: skip

    results["weights"] = {
        "dirs": {
            "bf16": "models/full-openvino",
            "bf16_int8w": "models/full-openvino-int8-weights",
        },
        "frames": 8,
        "bytes": {"bf16": 4 * 2**30, "bf16_int8w": 2**30},
        "runs": {
            "bf16": rounds(8.0, 6.0, 8 * 2**20),
            "bf16_int8w": rounds(6.0, 6.0, 2 * 2**20),
        },
        "verify": {"bf16": {"rows": verify(0.05)}, "bf16_int8w": {"rows": verify(0.1)}},
        "room": None,
    }
    got = rows(results, "weights")
    assert got[0] == (
        "| fp32 (as exported) | 4.00 GiB | 8.00 (4.00–12.00) | 13.00 (9.00–17.00) | 6.00 (3.00–9.00) | 8.00 (4.00–12.00) |"
    )
    # Each round's own ratio, then their median: rounds 1, 0.5 and 1.5 give the same ratio.
    assert got[2] == (
        "| int8 ÷ fp32, per round | 0.25× | 0.75× (0.75–0.75) | 0.85× (0.82–0.89) | 1.00× (1.00–1.00) | 0.25× (0.25–0.25) |"
    )
    assert rows(results, "weights-verify") == [
        "| points_local (sequence) | 5.00e-02 | 1.00e-01 | 2.00× |",
        "| state_out (decoder_step) | 5.00e-03 | 1.00e-02 | 2.00× |",
    ]
    assert tables(results)["weights-room"] is None


def test_the_accurate_recipe_gets_its_ladder_and_its_target(results):
    q = results["quant"]
    e2e = q["end_to_end"]
    for r in e2e.values():
        for seq in ("room", "random"):
            r[seq]["points_confident"] = {
                "max": r[seq]["points"]["max"] / 4,
                "median": 0.0,
            }
    e2e["lead33"] = copy.deepcopy(e2e["chosen"])
    e2e["lead33"]["recipe"] = {**e2e["chosen"]["recipe"], "encoder": "dynamic+lead33"}
    rung = {"chosen": (10.0, 2.5, 6.7e-2, False), "lead33": (12.5, 2.0, 3.0e-2, True)}
    q["accurate"] = {
        "bound": 5e-2,
        "name": "lead33",
        "recipe": e2e["lead33"]["recipe"],
        "rungs": {
            n: dict(zip(("window_s", "speedup", "points", "within"), v, strict=True))
            for n, v in rung.items()
        },
    }
    ladder = rows(results, "ladder")
    assert ladder[1].startswith("| **lead33** | `dynamic+lead33` |")
    assert "| 12.50 | 2.00× | 3.0e-02 |" in ladder[1] and ladder[1].endswith("| yes |")
    assert "points max, confident half" in tables(results)["quant-sequences"]
    assert target(results, "int8 deviation")[1].endswith(
        "; `--recipe accurate`: `lead33`, 3.0e-02"
    )
    q["accurate"].update(name=None, recipe=None)
    assert target(results, "int8 deviation")[1].endswith(
        "; `--recipe accurate` finds none (closest `lead33`, 3.0e-02)"
    )
    assert not any(r.startswith("| **") for r in rows(results, "ladder"))
