"""The report's renderer, snapshot-tested from a committed results file.

fixtures/perf/results.json is a real run of the tiny model (`make bench-report` without
models/full, at a shorter soak and fewer repeats) on the AVX2 class, with step `open` added from
a later `--only open` run on the same class (`env` is the first run's); fixtures/perf/performance.md
is its rendering into a new report (the header, the other classes' placeholders and its own
section). After a deliberate change to the renderer (render.py, sections/) or to the FLOP
model, regenerate the rendering with

    PYTHONPATH=scripts .venv/bin/python -m perf_report --render-only \\
        --results scripts/tests/fixtures/perf/results.json --out scripts/tests/fixtures/perf/performance.md

(which replaces the AVX2 section of the file there; delete it first for a header or placeholder
change) and review the diff.
"""

import copy
import difflib
from pathlib import Path

import pytest
from perf_report import schema
from perf_report.render import document, header, readme, readme_row, render, section
from perf_report.splice import class_blocks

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
    """The snapshot is only as good as what it renders: every step's section is in it, a level
    below the class's heading and tagged with the class."""
    text = section(results)
    assert text.startswith("## AVX2 without AVX-512\n\n")
    for heading in (
        "### Setup — AVX2",
        "### Targets — AVX2",
        "#### Why, in numbers — AVX2",
        "### Milliseconds per stage — AVX2",
        "### GEMM reference (ONNX Runtime, Python) — AVX2",
        "### PyTorch reference — AVX2",
        "### Memory — AVX2",
        "### Time to the first frame — AVX2",
        "### Orchestration — AVX2",
        "### Lower resolution (`--size`) — AVX2",
        "### Levers measured and not kept — AVX2",
        "### int8 — AVX2",
        "### int8 recipes per stage — AVX2",
        "### Profiles — AVX2",
        "#### fp32 worst stage (time lost vs the GEMM rate per frame): `point_head` — AVX2",
        "### FLOPs per stage — AVX2",
        "### How to reproduce — AVX2",
    ):
        assert f"\n{heading}\n" in text, heading
    # No heading but the class's is left at the report's own levels; the code block of How to
    # reproduce keeps its shell comment.
    top = [line for line in text.splitlines() if line.startswith(("# ", "## "))]
    assert top == [
        "## AVX2 without AVX-512",
        "# the OpenVINO bf16 mode is measured when models/full-openvino exists: add --openvino to the export",
    ]


def test_a_new_report_has_the_header_and_every_other_class_as_a_placeholder(results):
    assert (
        "| AVX2 without AVX-512 | `avx2`, no `avx512f` | [not measured yet](#avx2-without-avx-512) |"
        in document()
    )
    text = render(results)
    head = text.removesuffix(blocks_text(text))
    assert head == header(text) + "\n"
    # The header's table links each class to its section, saying what the section is.
    assert (
        "| AMX Xeon | `amx_int8`, `amx_bf16` or any other `amx_*` | [not measured yet](#amx-xeon) |"
        in head
    )
    assert (
        "| AVX2 without AVX-512 | `avx2`, no `avx512f` | [core not recorded](#avx2-without-avx-512) |"
        in head
    )
    assert [k for k, _, _ in class_blocks(text)] == ["amx", "avx512", "avx2"]
    assert text.count("Not measured yet") == 2
    assert "## AMX Xeon\n\nNot measured yet" in text
    assert "## AVX-512 without AMX\n\nNot measured yet" in text


def blocks_text(text: str) -> str:
    """`text` from its first class block on: the report without its header."""
    return "".join(text.splitlines(keepends=True)[class_blocks(text)[0][1] :])


def block_lines(text: str, key: str) -> tuple[int, int]:
    return next((b, e) for k, b, e in class_blocks(text) if k == key)


def test_rendering_into_a_report_replaces_only_its_class(results):
    committed = (FIXTURES.parents[3] / "docs" / "performance.md").read_text()
    got = render(results, committed)
    b, e = block_lines(committed, "avx2")
    old_lines = committed.splitlines(keepends=True)
    new_lines = got.splitlines(keepends=True)
    assert new_lines[:b] == old_lines[:b]  # the header, the AMX and AVX-512 sections
    nb, ne = block_lines(got, "avx2")
    assert nb == b
    assert "".join(new_lines[nb : ne + 1]) == (
        "<!-- perf-class:avx2:begin -->\n"
        + section(results)
        + "<!-- perf-class:avx2:end -->\n"
    )
    assert new_lines[ne + 1 :] == old_lines[e + 1 :]  # the class's other cores, kept
    # A second rendering of the same results is the same file.
    assert render(results, got) == got


def with_core(results: dict, core: str = "AMD family 23 model 1") -> dict:
    res = copy.deepcopy(results)
    res["env"]["cpu_core"] = core
    return res


def test_a_run_that_names_its_core_gets_its_own_section_beside_the_classs(results):
    """A run that names its core renders its own section: heading and tags name the core. A
    core the report lacks is added after its class's sections, which stay as they are; a core
    it has replaces that section only."""
    # A core the committed report has no section for yet (Zen 3, desktop).
    res = with_core(results, "AMD family 25 model 33")
    text = section(res)
    assert text.startswith("## AVX2 without AVX-512, AMD family 25 model 33\n\n")
    assert "\n### Setup — AVX2, AMD family 25 model 33\n" in text
    assert "on AMD EPYC, AMD family 25 model 33 (AVX2 without AVX-512: avx2)" in text
    assert "| CPU | AMD EPYC (AMD family 25 model 33), 2 cores" in text
    committed = (FIXTURES.parents[3] / "docs" / "performance.md").read_text()
    got = render(res, committed)
    key = "avx2@amd-family-25-model-33"
    assert [k for k, _, _ in class_blocks(got)] == [
        k for k, _, _ in class_blocks(committed)
    ] + [key]
    # Past the header, whose table gains the new section's link, the report is kept as it was.
    assert blocks_text(got).startswith(blocks_text(committed).rstrip("\n"))
    assert got == header(blocks_text(got)) + "\n" + blocks_text(got)
    assert (
        "(#avx2-without-avx-512-amd-family-25-model-1), "
        "[AMD family 25 model 33](#avx2-without-avx-512-amd-family-25-model-33) |"
    ) in got
    assert got.endswith(
        f"<!-- perf-class:{key}:begin -->\n{text}<!-- perf-class:{key}:end -->\n"
    )
    assert render(res, got) == got
    # The report's own core section is replaced by a run of that core, and only it.
    zen1 = "avx2@amd-family-23-model-1"
    again = render(with_core(results), got)
    b, e = block_lines(got, zen1)
    nb, ne = block_lines(again, zen1)
    old_lines, new_lines = got.splitlines(True), again.splitlines(True)
    assert (new_lines[:nb], new_lines[ne + 1 :]) == (old_lines[:b], old_lines[e + 1 :])
    assert "".join(new_lines[nb + 1 : ne]) == section(with_core(results))


def test_the_first_core_of_a_class_replaces_its_placeholder(results):
    """A class no run has measured holds a "not measured yet" block, which promises that a run
    replaces it: the first section of that class with a core takes its place."""
    res = with_core(results, "AMD family 26 model 2")
    res["env"]["cpu_class"] = "avx512"
    text = render(results)  # a new report: AMX and AVX-512 are placeholders
    got = render(res, text)
    key = "avx512@amd-family-26-model-2"
    assert [k for k, _, _ in class_blocks(got)] == ["amx", key, "avx2"]
    assert got.count("Not measured yet") == 1
    assert "\n\n\n" not in got.split("<!-- perf-class:amx:begin")[1]
    assert render(res, got) == got


def test_the_readme_row_of_a_core_links_its_section_and_keeps_the_classs():
    readme_text = (FIXTURES.parents[3] / "README.md").read_text()
    res = with_core(schema.load(FIXTURES / "results.json", schema.RESULTS))
    row = readme_row(res)
    assert row.startswith(
        "| [AVX2 without AVX-512, AMD family 23 model 1]"
        "(docs/performance.md#avx2-without-avx-512-amd-family-23-model-1) | "
    )
    got = readme(res, readme_text)
    lines = got.splitlines()
    at = next(i for i, line in enumerate(lines) if line.startswith("| [AVX2 without"))
    assert lines[at] in readme_text.splitlines()  # the class's row, kept
    assert lines[at + 1] == row  # then the core's
    assert got.count(row) == 1
    assert readme(res, got) == got


def with_class(results: dict, key: str) -> dict:
    res = copy.deepcopy(results)
    res["env"]["cpu_class"] = key
    return res


def targets(text: str) -> list[str]:
    part = text.split("### Targets")[1].split("#### Why")[0]
    return [
        line
        for line in part.splitlines()
        if line.startswith("| ") and "---" not in line
    ][1:]


def test_the_fastest_mode_target_is_the_classs(results):
    avx2 = [t for t in targets(section(results)) if t.startswith("| fastest mode")]
    assert avx2 and avx2[0].startswith(
        "| fastest mode ≥ 2.5× faster per frame than the PyTorch loop (AVX2 without AVX-512) |"
    )
    # The fixture's fastest mode reaches 7.17×: above 5×, below the AMX stretch of 8×.
    assert avx2[0].endswith("| **met**, margin 2.87× |")
    amx = [
        t
        for t in targets(section(with_class(results, "amx")))
        if t.startswith("| fastest mode")
    ]
    assert amx[0].startswith(
        "| fastest mode ≥ 5× faster per frame than the PyTorch loop (AMX Xeon, stretch 8×) |"
    )
    assert amx[0].endswith("| **met**, margin 1.43×; stretch 8×: 90% of it reached |")
    avx512 = section(with_class(results, "avx512"))
    assert avx512.startswith("## AVX-512 without AMX\n")
    assert "(AVX-512 without AMX) |" in avx512 and "### Setup — AVX-512\n" in avx512


def test_the_targets_of_the_issue_and_the_kept_ones(results):
    rows = [t.split(" | ")[0] for t in targets(section(results))]
    assert rows == [
        "| fp32 per-frame pipeline ≥ 85% of the fp32 GEMM rate",
        "| fp32 ≥ 1.2× faster per frame than the PyTorch loop",
        "| fastest mode ≥ 2.5× faster per frame than the PyTorch loop (AVX2 without AVX-512)",
        "| int8 deviation from fp32 on points ≤ 5e-02 max relative",
        "| orchestration ≤ 1% of wall time",
        (
            "| camera head growth with the cache (reported: the pool is exact and block-causal, "
            "so the head reads all of it once per window)"
        ),
        "| RSS growth ≤ 0.5 MB/frame over 2,000 frames (tiny)",
    ]
    text = section(results)
    assert "within 10% of pool 8" not in text.split("#### Why")[0]
    # The fixture's int8 points deviate by 9.34e-1 (points_world): missed, and why is said.
    assert "| 9.34e-01 (points_world, sequence N=8 96x64; " in text
    assert "**missed** by 18.68× (why: below)" in text
    assert (
        "- int8 points deviation 9.34e-01 (points_world, sequence N=8 96x64), 18.68× the"
        in text
    )


def test_the_camera_head_growth_is_the_cache_read_against_the_read_rate(results):
    cfg = results["config"]
    per_slot = 2 * cfg["cam_iters"] * cfg["cam_depth"] * cfg["cam_dim"] * 4
    row = next(
        t for t in targets(section(results)) if t.startswith("| camera head growth")
    )
    assert f"{4096 * per_slot / 1e6:,.1f} MB (f32 keys and values)" in row
    t = {
        b: results["bench"]["fp32"]["benches"][b]["median_ms"]
        for b in ("camera_head_pool_8", "camera_head_pool_4096")
    }
    grown = t["camera_head_pool_4096"] - t["camera_head_pool_8"]
    rate = (4096 - 8) * per_slot / (grown / 1e3) / 1e9
    assert "fp32: pool 512 " in row
    assert (
        f"pool 4,096 +{grown:,.1f} ms for +{(4096 - 8) * per_slot / 1e6:,.0f} MB = {rate:,.1f} GB/s"
        in row
    )
    assert row.endswith("| reported |")


def test_a_step_that_failed_is_listed_and_its_section_left_out(results):
    res = copy.deepcopy(results)
    del res["torch"]
    res["errors"] = {"torch": "worker torch failed (exit 1)"}
    text = section(res)
    assert "### PyTorch reference — AVX2\n\nNot measured in this run." in text
    assert text.endswith(
        "### Not measured — AVX2\n\n- torch: worker torch failed (exit 1)\n"
    )
    assert "faster per frame than the PyTorch loop" not in text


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
        f"{tpf / fr['fp32']:.2f}×* / {tpf / fr['int8']:.2f}×* / – | {tpf:.2f} s | 2026-12-18 |"
    )
    res = copy.deepcopy(results)
    res["torch"]["interleaved"] = {"int8": [{"ms_per_frame": [400.0, 500.0, 600.0]}]}
    assert f" / {tpf / 0.5:.2f}× / – | " in readme_row(res)


def test_the_readme_gets_the_row_of_its_class_only():
    readme_text = (FIXTURES.parents[3] / "README.md").read_text()
    res = schema.load(FIXTURES / "results.json", schema.RESULTS)
    got = readme(res, readme_text)
    row = readme_row(res)
    before = [
        line
        for line in readme_text.splitlines()
        if line.startswith(("| [AMX Xeon]", "| [AVX-512 without AMX"))
    ][-1]
    # Its row replaces the class's row where the README has one, else follows the rows of the
    # classes before it.
    without = "".join(
        line
        for line in readme_text.splitlines(keepends=True)
        if not line.startswith("| [AVX2 without AVX-512]")
    )
    assert got == without.replace(before + "\n", before + "\n" + row + "\n")
    assert readme(res, got) == got


def test_the_renderer_reads_nothing_but_its_argument(results, monkeypatch):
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


def render_only(tmp_path: Path, res: dict, *extra: str):
    import subprocess
    import sys

    path = tmp_path / "results.json"
    schema.dump(path, res, schema.RESULTS)
    return subprocess.run(
        [
            sys.executable,
            "-m",
            "perf_report",
            "--render-only",
            "--results",
            str(path),
            *extra,
        ],
        check=False,
        cwd=tmp_path,
        env={"PYTHONPATH": str(Path(__file__).resolve().parents[1]), "PATH": ""},
        capture_output=True,
        text=True,
    )


def test_render_only_rewrites_its_class_in_the_report_and_the_readme(tmp_path, results):
    repo = FIXTURES.parents[3]
    report, readme_path = tmp_path / "performance.md", tmp_path / "README.md"
    report.write_text((repo / "docs" / "performance.md").read_text())
    readme_path.write_text((repo / "README.md").read_text())
    full = copy.deepcopy(results)
    full["env"]["tiny_only"] = False  # a full-model run updates the README's row too
    p = render_only(tmp_path, full, "--out", str(report), "--readme", str(readme_path))
    assert p.returncode == 0, p.stderr
    assert report.read_text() == render(
        full, (repo / "docs" / "performance.md").read_text()
    )
    assert readme_path.read_text() == readme(full, (repo / "README.md").read_text())
    # The tiny model's figures stay out of the README's table.
    readme_path.write_text((repo / "README.md").read_text())
    p = render_only(
        tmp_path, results, "--out", str(report), "--readme", str(readme_path)
    )
    assert p.returncode == 0, p.stderr
    assert "not updated: its table quotes the full model" in p.stderr
    assert readme_path.read_text() == (repo / "README.md").read_text()


def test_render_only_refuses_a_report_without_class_markers(tmp_path, results):
    report = tmp_path / "performance.md"
    report.write_text("# Performance\n\nthe single report of one machine\n")
    p = render_only(tmp_path, results, "--out", str(report))
    assert p.returncode == 2, p.stderr
    assert f"{report}: no <!-- perf-class:KEY:begin -->" in p.stderr
    assert report.read_text() == "# Performance\n\nthe single report of one machine\n"


def test_a_run_continued_with_only_names_the_commit_of_each_step(results):
    res = copy.deepcopy(results)
    names = list(res["steps"])
    assert len(names) >= 3
    for i, name in enumerate(names):
        res["steps"][name]["commit"] = ("a" if i < 2 else "b") * 40
        res["steps"][name]["dirty"] = False
    text = section(res)
    assert "by 2 runs" in text
    assert (
        f"| steps per run | `{'a' * 12}`: {', '.join(names[:2])}; "
        f"`{'b' * 12}`: {', '.join(names[2:])} |"
    ) in text
    # Two runs at one commit (a stopped run, continued): told apart by their starts.
    for i, name in enumerate(names):
        res["steps"][name]["commit"] = "a" * 40
        res["steps"][name]["run"] = f"2026-12-2{1 if i < 1 else 4}T00:00:00+00:00"
    text = section(res)
    assert "by 2 runs" in text
    assert (
        f"| steps per run | `{'a' * 12}` (started 2026-12-21T00:00:00+00:00): {names[0]}; "
        f"`{'a' * 12}` (started 2026-12-24T00:00:00+00:00): {', '.join(names[1:])} |"
    ) in text
    took = sum(st["seconds"] for st in res["steps"].values())
    assert f"| report run | {took / 60:,.0f} min (the steps' times summed) |" in text
    # One commit (or steps from before it was kept): one run, no such row.
    assert "steps per run" not in section(results)
    assert "was measured by that one run" in section(results)


def test_the_int8_models_row_names_each_graphs_scheme_unless_it_is_the_first_recipe():
    from perf_report.sections.setup import FIRST_RECIPE, _int8_label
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
    assert _int8_label(first) == "dynamic int8, s8 weights per tensor"
    assert _int8_label({}) == _int8_label(
        first
    )  # a run from before schemes were recorded
    # A camera head kept in fp32 is said, not hidden behind the first recipe's name.
    vnni = cov(
        encoder="dynamic", decoder_step="dynamic", point_head="fp32", camera_head="fp32"
    )
    assert _int8_label(vnni) == (
        "int8 per graph: encoder `dynamic`, decoder_step `dynamic`, point_head `fp32`, camera_head `fp32`"
    )


def test_the_open_step_gives_medians_and_ranges_over_its_rounds(results):
    """Step open's runs in rounds (`--open-rounds`): the table shows each figure's median with its
    range, the text says how many rounds; one round (the committed results) shows bare figures."""
    from perf_report.steps.open_time import summarise

    res = copy.deepcopy(results)
    mode, run = next(iter(res["open"])), "first"
    one = res["open"][mode][run]
    rounds = [
        dict(one, open_s=t, first_frame_s=t + 10, max_rss_kib=kib)
        for t, kib in ((3.0, 2**20), (1.0, 3 * 2**20), (2.0, 2 * 2**20))
    ]
    for name in res["open"][mode]:
        res["open"][mode][name] = summarise(
            [dict(res["open"][mode][name]) for _ in range(3)] if name != run else rounds
        )
    text = section(res)
    assert "Each figure is the median of 3 rounds" in text
    row = next(line for line in text.splitlines() if "| first (cache empty) |" in line)
    assert "| 2.00 (1.00–3.00) |" in row, row
    assert "| 12.00 (11.00–13.00) |" in row, row
    assert "| 2.00 GiB (1.00–3.00 GiB) |" in row, row
    assert "Each figure is the median" not in section(results)


def test_the_weights_step_sets_int8_weights_beside_the_exported_ones(results):
    """Step weights: one row per directory with medians and ranges, the ratio row, the
    deviation of each, and nothing at all when the step did not run."""
    from perf_report.steps.open_time import summarise

    assert "with int8 weights" not in section(results)

    def rounds(open_s, per_frame, kib):
        return summarise(
            [
                {
                    "open_s": open_s * f,
                    "first_frame_s": open_s * f + 5,
                    "stage_s_per_frame": per_frame * f,
                    "max_rss_kib": kib * f,
                    "wall_s": 1.0,
                    "load": 1.0,
                    "sessions_s": 1.0,
                    "how": "wait4",
                    "frames": 8,
                }
                for f in (1.0, 0.5, 1.5)
            ],
            ("open_s", "first_frame_s", "stage_s_per_frame", "max_rss_kib"),
        )

    def rows(points):
        return [
            {
                "check": "sequence N=3 96x64",
                "output": "points_local",
                "max_abs": 1.0,
                "rel": points,
            },
            {
                "check": "decoder_step rows=8 cols=6",
                "output": "state_out",
                "max_abs": 1.0,
                "rel": points / 10,
            },
        ]

    res = copy.deepcopy(results)
    res["weights"] = {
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
        "verify": {"bf16": {"rows": rows(0.05)}, "bf16_int8w": {"rows": rows(0.1)}},
        "room": None,
    }
    text = section(res)
    assert "medians of 3 interleaved rounds" in text
    lines = text.splitlines()
    exported = next(line for line in lines if line.startswith("| fp32 (as exported) |"))
    assert (
        exported
        == "| fp32 (as exported) | 4.00 GiB | 8.00 (4.00–12.00) | 13.00 (9.00–17.00) | 6.00 (3.00–9.00) | 8.00 (4.00–12.00) |"
    )
    # Each round's own ratio, then their median: rounds 1, 0.5 and 1.5 give the same ratio.
    assert (
        "| int8 ÷ fp32, per round | 0.25× | 0.75× (0.75–0.75) | 0.85× (0.82–0.89) | 1.00× (1.00–1.00) | 0.25× (0.25–0.25) |"
        in lines
    )
    assert "| points_local (sequence) | 5.00e-02 | 1.00e-01 | 2.00× |" in lines
    assert "| state_out (decoder_step) | 5.00e-03 | 1.00e-02 | 2.00× |" in lines
    assert "shared room" not in text.split("with int8 weights", 1)[1].split("## ", 1)[0]


def test_the_setup_table_shows_steal_time_where_a_step_recorded_it(results):
    from perf_report.common import cpu_times, steal_pct

    assert "stolen by the host" not in section(results)
    res = copy.deepcopy(results)
    first = next(iter(res["steps"]))
    res["steps"][first]["steal_pct"] = 42.94
    row = next(
        line for line in section(res).splitlines() if "stolen by the host" in line
    )
    assert row.endswith(f"| {first} 42.9% |"), row
    # From /proc/stat's counters: steal over all the time that passed between two readings.
    assert steal_pct((10, 1000), (60, 1200)) == 25.0
    assert steal_pct((10, 1000), (10, 1000)) is None and steal_pct(None, (1, 2)) is None
    now = cpu_times()
    assert now is not None and 0 <= now[0] <= now[1]


def test_the_quant_rule_names_conv_static_where_the_study_measured_it(results):
    rule = "takes a convolution scheme (`conv-dynamic`; `conv-static`, calibrated"
    assert rule not in section(results)
    res = copy.deepcopy(results)
    schemes = res["quant"]["stages"]["point_head"]["schemes"]
    schemes["conv-static"] = copy.deepcopy(schemes["conv-dynamic"])
    text = section(res)
    assert rule in text
    assert "| point_head (one window of 4 frames) | `conv-static` |" in text


def test_the_accurate_recipe_gets_its_ladder_and_its_target_verdict(results):
    res = copy.deepcopy(results)
    q = res["quant"]
    e2e = q["end_to_end"]
    for seq in ("room", "random"):
        for r in e2e.values():
            r[seq]["points_confident"] = {
                "max": r[seq]["points"]["max"] / 4,
                "median": 0.0,
            }
    e2e["lead33"] = copy.deepcopy(e2e["chosen"])
    e2e["lead33"]["recipe"] = {**e2e["chosen"]["recipe"], "encoder": "dynamic+lead33"}
    q["ladder"] = {n: e2e[n]["recipe"] for n in ("chosen", "lead33")}
    q["accurate"] = {
        "bound": 5e-2,
        "name": "lead33",
        "recipe": e2e["lead33"]["recipe"],
        "rungs": {
            "chosen": {
                "window_s": 10.0,
                "speedup": 2.5,
                "points": 6.7e-2,
                "within": False,
            },
            "lead33": {
                "window_s": 12.5,
                "speedup": 2.0,
                "points": 3.0e-2,
                "within": True,
            },
        },
    }
    text = section(res)
    assert "#### The accurate recipe (`--recipe accurate`)" in text
    assert (
        "| **lead33** | `dynamic+lead33` |" in text
        and "| 12.50 | 2.00× | 3.0e-02 |" in text
    )
    assert (
        "`--recipe accurate` takes `lead33`, the fastest rung within the bound: points 3.0e-02 at 2.00×"
        in text
    )
    assert "**met** by `--recipe accurate` at 2.00× fp32's window" in text
    assert "points max, confident half" in text
    # The why bullet of the fixture's int8, which misses the bound: the confident half at a quarter.
    assert "over the confident half (made by the least confident points)" in text
    q["accurate"].update(name=None, recipe=None)
    text = section(res)
    assert "No rung keeps the points within 5e-02" in text
    assert (
        "`--recipe accurate` finds no recipe within it (closest `lead33`, 3.0e-02)"
        in text
    )
