"""Splicing the report's generated parts: a section (a CPU class and core) replaced or inserted
at its place, its tables filled, the index rewritten, a row put in the README's table; every
other byte kept, bad markers refused."""

from pathlib import Path

import pytest
from perf_report.render import index
from perf_report.splice import (
    INDEX,
    SUMMARY_BEGIN,
    SUMMARY_END,
    SpliceError,
    begin,
    block,
    end,
    sections,
    splice_index,
    splice_row,
    splice_section,
    splice_tables,
    tables_of,
)

REPO = Path(__file__).resolve().parents[2]
SUMMARY_HEAD = (
    "| CPU class | steady state per new frame: fp32 / int8 / OpenVINO bf16 "
    "| vs PyTorch fp32: fp32 / int8 / OpenVINO bf16 | vs the strongest PyTorch measured "
    "| PyTorch loop per frame: fp32 / bf16 autocast / compiled / bf16 compiled | measured |\n"
    "| --- | --- | --- | --- | ---: | --- |\n"
)


def doc(*keys: str, tail: str = "trailing text, kept\n") -> str:
    """A report: a header, the index, then the sections of `keys`, each with a table block
    between irregular text written by hand."""
    parts = ["# Report\n\nheader text  \n\n", block(INDEX, "old index\n"), "\n"]
    for k in keys:
        table = block(k, "| old |\n", "stages")
        parts.append(block(k, f"## {k} section\n\nby hand {k}\t\n\n{table}\n  after\n"))
        parts.append("\n")
    return "".join(parts) + tail


def keys(text: str) -> list[str]:
    return [b.key for b in sections(text)]


def part(text: str, key: str) -> str:
    """The lines of a section's block, its markers included."""
    b = next(b for b in sections(text) if b.key == key)
    return "".join(text.splitlines(keepends=True)[b.begin : b.end + 1])


def outside(text: str, key: str) -> str:
    return text.replace(part(text, key), "<block>")


def test_the_own_section_is_replaced_and_every_other_byte_kept():
    old = doc("amx", "avx512", "avx2")
    new = splice_section(old, "avx512", "## new avx512\n\nnew body\n")
    assert part(new, "avx512") == block("avx512", "## new avx512\n\nnew body\n")
    assert outside(new, "avx512") == outside(old, "avx512")
    assert splice_section(new, "avx512", "## new avx512\n\nnew body\n") == new


def test_a_sections_tables_are_filled_and_its_text_kept():
    old = doc("amx", "avx2")
    new = splice_tables(old, "avx2", {"stages": "| new |\n", "gemm": "| unused |\n"})
    assert new == old.replace(
        block("avx2", "| old |\n", "stages"), block("avx2", "| new |\n", "stages")
    )
    assert part(new, "amx") == part(old, "amx"), "another section's table is its own"
    assert tables_of(new, "avx2") == ["stages"]
    with pytest.raises(
        SpliceError, match="line 26: <!-- perf:avx2:stages:begin --> names no table"
    ):
        splice_tables(old, "avx2", {"gemm": "x\n"})


def test_the_index_is_rewritten_and_a_text_without_one_kept():
    old = doc("amx")
    new = splice_index(old, "| new index |\n")
    assert new == old.replace(
        block(INDEX, "old index\n"), block(INDEX, "| new index |\n")
    )
    text = "no index here\n"
    assert splice_index(text, "x\n") == text


@pytest.mark.parametrize(
    ("present", "key", "order"),
    [
        (("amx", "avx2"), "avx512", ["amx", "avx512", "avx2"]),  # between two
        (("avx512", "avx2"), "amx", ["amx", "avx512", "avx2"]),  # before the first
        (("amx", "avx512"), "avx2", ["amx", "avx512", "avx2"]),  # after the last
        ((), "avx2", ["avx2"]),  # after the index
    ],
)
def test_a_new_class_is_inserted_at_its_place(present, key, order):
    old = doc(*present)
    new = splice_section(old, key, f"## {key} now\n")
    assert keys(new) == order
    assert part(new, key) == block(key, f"## {key} now\n")
    # Taking the new block out again, with the blank line that parts it from its neighbour
    # (after the block before it, else before the block after it), gives the old text.
    piece = (
        "\n" + part(new, key)
        if order.index(key) > 0 or not present
        else part(new, key) + "\n"
    )
    assert new.count(piece) == 1
    assert new.replace(piece, "") == old


ZEN1, ZEN3 = "avx2@amd-family-23-model-1", "avx2@amd-family-25-model-1"
SKYLAKE = "avx512@intel-family-6-model-85"


@pytest.mark.parametrize(
    ("present", "key", "order"),
    [
        # A core the report lacks goes after its class's last section, whatever its name.
        (("amx", "avx2"), ZEN1, ["amx", "avx2", ZEN1]),
        (("amx", "avx2", ZEN3), ZEN1, ["amx", "avx2", ZEN3, ZEN1]),
        ((SKYLAKE, "avx2"), ZEN1, [SKYLAKE, "avx2", ZEN1]),
        # The class's section without a core is one more section of the class.
        (("amx", SKYLAKE, "avx2"), "avx512", ["amx", SKYLAKE, "avx512", "avx2"]),
        ((ZEN3,), "amx", ["amx", ZEN3]),
    ],
)
def test_a_new_core_is_inserted_after_its_class_and_no_other_core_replaced(
    present, key, order
):
    old = doc(*present)
    new = splice_section(old, key, f"## {key} now\n")
    assert keys(new) == order
    for k in present:
        assert part(new, k) == part(old, k)
    again = splice_section(new, key, "## again\n")
    assert outside(again, key) == outside(new, key)


def test_a_body_without_its_last_newline_gets_one_and_so_does_the_file():
    new = splice_section(doc("avx2"), "avx2", "## avx2\n\nno newline at the end")
    assert (
        part(new, "avx2")
        == f"{begin('avx2')}\n## avx2\n\nno newline at the end\n{end('avx2')}\n"
    )
    old = doc("amx", tail="") + block("avx2", "x\n").rstrip("\n")
    assert splice_section(old, "amx", "y\n").endswith(f"x\n{end('avx2')}\n")


def test_markers_inside_a_line_are_text_not_markers():
    old = doc("amx").replace(
        "header text", f"the lines between `{begin('KEY')}` and `{end('avx2')}`"
    )
    assert keys(old) == ["amx"]
    assert keys(splice_section(old, "avx2", "z\n")) == ["amx", "avx2"]


N1 = len(doc("amx").splitlines())  # lines of a report with one section, two sections
N2 = len(doc("amx", "avx2").splitlines())


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "# Performance\n\nthe old single report\n",
            "no <!-- perf:KEY:begin --> .* section and no",
        ),
        (
            doc("amx") + begin("avx2") + "\nno end\n",
            f"line {N1 + 1}: {begin('avx2')} without its",
        ),
        (
            doc("amx") + "stray\n" + end("avx2") + "\n",
            f"line {N1 + 2}: {end('avx2')} without its",
        ),
        (
            f"{begin('amx')}\n{begin('avx2')}\n{end('avx2')}\n{end('amx')}\n",
            r"line 2: <!-- perf:avx2:begin --> inside the amx block \(begun on line 1\)",
        ),
        (
            f"{begin('amx')}\n{end('avx2')}\n",
            r"avx2:end --> without its .*\(the amx block is open\)",
        ),
        (
            doc("amx", "avx2") + block("amx", "again\n"),
            f"line {N2 + 1}: a second {begin('amx')}",
        ),
        (doc("amx") + block("sse", "x\n"), "unknown CPU class 'sse'"),
        (
            doc("amx") + block("sse@amd-family-23-model-1", "x\n"),
            "unknown CPU class 'sse'",
        ),
        (
            doc(ZEN1, "amx"),
            f"in the order {ZEN1}, amx; the report keeps them in the order amx, avx512, avx2",
        ),
        (doc("avx2", ZEN1, ZEN1), f"a second {begin(ZEN1)}"),
        # A table outside its section, in another's, or in a table.
        (
            doc("amx") + block("avx2", "x\n", "stages"),
            "perf:avx2:stages:begin --> outside the block of section avx2",
        ),
        (
            block("amx", block("avx2", "x\n", "stages")),
            "avx2:stages:begin --> inside the amx block",
        ),
        (
            block("amx", block("amx", block("amx", "x\n", "b"), "a")),
            "amx:b:begin --> inside the amx:a block",
        ),
        (
            block(INDEX, block(INDEX, "x\n", "t")),
            "index:t:begin --> inside the index block",
        ),
    ],
)
def test_markers_that_do_not_say_where_a_part_goes_are_refused(text, message):
    with pytest.raises(SpliceError, match=message):
        splice_section(text, "avx512", "new\n", "perf.md")
    with pytest.raises(SpliceError, match="^perf.md"):
        splice_section(text, "avx512", "new\n", "perf.md")


def test_the_committed_report_has_every_class_in_order_and_its_index():
    text = (REPO / "docs" / "performance.md").read_text()
    assert keys(text) == [
        "amx",
        "avx512@amd-family-26-model-2",
        "avx512@amd-family-25-model-17",
        "avx2",
        "avx2@amd-family-23-model-1",
        "avx2@amd-family-25-model-1",
    ]
    # The index says which sections are kept as text: those without a table.
    assert splice_index(text, index(text)) == text
    assert [k for k in keys(text) if tables_of(text, k)] == [
        "avx512@amd-family-26-model-2",
        "avx2@amd-family-25-model-1",
    ]
    assert index(text).count("(as text)") == 4


def table(*rows: str) -> str:
    return (
        "## Performance\n\nintro\n\n"
        + SUMMARY_BEGIN
        + "\n"
        + SUMMARY_HEAD
        + "".join(r + "\n" for r in rows)
        + SUMMARY_END
        + "\n\nafter the table\n"
    )


ROW = {
    "amx": "| [AMX Xeon](docs/performance.md#amx-xeon) | 8.44 s | 1.50× | 12.65 s | 2026-12-15 |",
    "avx512": "| [AVX-512 without AMX](docs/performance.md#avx-512-without-amx) | 9 s | 1.1× | 10 s | 2026-12-16 |",
    "avx2": "| [AVX2 without AVX-512](docs/performance.md#avx2-without-avx-512) | 10 s | 1.2× | 12 s | 2026-12-17 |",
}
NEW = "| [AVX2 without AVX-512](docs/performance.md#avx2-without-avx-512) | 7 s | 2.0× | 14 s | 2026-12-19 |"
ZEN1_ROW = (
    "| [AVX2 without AVX-512, AMD family 23 model 1]"
    "(docs/performance.md#avx2-without-avx-512-amd-family-23-model-1) | 28 s | 1.4× | 41 s | 2026-12-18 |"
)


def test_the_own_row_is_replaced_and_the_others_kept():
    old = table(ROW["amx"], ROW["avx512"], ROW["avx2"])
    new = splice_row(old, "avx2", NEW)
    assert new == old.replace(ROW["avx2"], NEW)
    new = splice_row(old, "amx", ROW["amx"].replace("8.44", "8.00"))
    assert new == old.replace("8.44", "8.00")


@pytest.mark.parametrize(
    ("present", "key", "want"),
    [
        (("amx",), "avx2", ("amx", "avx2")),
        (("amx", "avx2"), "avx512", ("amx", "avx512", "avx2")),
        (("avx2",), "amx", ("amx", "avx2")),
        ((), "avx2", ("avx2",)),
    ],
)
def test_a_new_row_is_inserted_at_its_place(present, key, want):
    old = table(*(ROW[k] for k in present))
    assert splice_row(old, key, ROW[key]) == table(*(ROW[k] for k in want))


def test_a_core_gets_its_own_row_after_its_class():
    old = table(ROW["amx"], ROW["avx2"])
    new = splice_row(old, ZEN1, ZEN1_ROW)
    assert new == table(ROW["amx"], ROW["avx2"], ZEN1_ROW)
    # The class's row without a core is never the core's: each is replaced by its own.
    assert splice_row(new, ZEN1, ZEN1_ROW.replace("28 s", "27 s")) == table(
        ROW["amx"], ROW["avx2"], ZEN1_ROW.replace("28 s", "27 s")
    )
    assert splice_row(new, "avx2", NEW) == table(ROW["amx"], NEW, ZEN1_ROW)
    assert splice_row(table(ZEN1_ROW), "amx", ROW["amx"]) == table(ROW["amx"], ZEN1_ROW)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("## Performance\n\nno table\n", "no `<!-- perf-summary:begin -->` line"),
        (
            table(ROW["amx"]).replace(SUMMARY_END, "end"),
            "no `<!-- perf-summary:end -->` line",
        ),
        (
            table(ROW["amx"]) + SUMMARY_BEGIN + "\n",
            r"`<!-- perf-summary:begin -->` on 2 lines \(5, 12\)",
        ),
        (table(ROW["amx"], ROW["amx"]), "line 9: a second row for amx"),
        (
            table(ROW["amx"], "| an AVX2 row without its link | 1 s |"),
            "line 9: a summary row whose first cell",
        ),
        (table(ROW["avx2"], ROW["amx"]), "summary rows in the order avx2, amx"),
        (table(ZEN1_ROW, ROW["amx"]), f"summary rows in the order {ZEN1}, amx"),
        (table(ZEN1_ROW, ZEN1_ROW), f"line 9: a second row for {ZEN1}"),
        (table().replace(SUMMARY_HEAD, ""), "expected one table"),
    ],
)
def test_a_readme_without_one_clear_place_for_the_row_is_refused(text, message):
    with pytest.raises(SpliceError, match=message):
        splice_row(text, "avx512", ROW["avx512"], "README")


def test_the_committed_readme_has_the_table_the_renderer_writes_rows_for():
    text = (REPO / "README.md").read_text()
    lines = text.splitlines(keepends=True)
    at = lines.index(SUMMARY_BEGIN + "\n")
    assert "".join(lines[at + 1 : at + 3]) == SUMMARY_HEAD
    assert lines.index(SUMMARY_END + "\n") > at
    # It takes a row: replacing the AMX row with itself leaves the README as it is.
    amx = next(line for line in lines if line.startswith("| [AMX Xeon]"))
    assert splice_row(text, "amx", amx) == text
