"""Splicing one CPU class's block into the report, and its row into the README's table: the
class's part replaced or inserted at its place, every other byte kept, bad markers refused."""

from pathlib import Path

import pytest
from perf_report.render import SUMMARY_HEAD, header
from perf_report.splice import (
    SUMMARY_BEGIN,
    SUMMARY_END,
    SpliceError,
    begin,
    block,
    class_blocks,
    end,
    splice_class,
    splice_row,
)

REPO = Path(__file__).resolve().parents[2]


def doc(*keys: str, tail: str = "trailing text, kept\n") -> str:
    """A report with the blocks of `keys`, each with recognisable, irregular content."""
    parts = ["# Report\n\nheader text  \n\n"]
    for k in keys:
        parts.append(
            block(k, f"## {k} section\n\nold {k} body\n\n\n  indented {k}\t\n")
        )
        parts.append("\n")
    return "".join(parts) + tail


def part(text: str, key: str) -> str:
    """The lines of a class's block, its markers included."""
    (b, e) = next((b, e) for k, b, e in class_blocks(text) if k == key)
    return "".join(text.splitlines(keepends=True)[b : e + 1])


def outside(text: str, key: str) -> str:
    """Everything but the class's block."""
    return text.replace(part(text, key), "<block>")


def test_the_own_block_is_replaced_and_every_other_byte_kept():
    old = doc("amx", "avx512", "avx2")
    new = splice_class(old, "avx512", "## new avx512\n\nnew body\n")
    assert part(new, "avx512") == block("avx512", "## new avx512\n\nnew body\n")
    assert outside(new, "avx512") == outside(old, "avx512")
    for k in ("amx", "avx2"):
        assert part(new, k) == part(old, k)
    # Rendering the same section again changes nothing.
    assert splice_class(new, "avx512", "## new avx512\n\nnew body\n") == new


@pytest.mark.parametrize(
    ("present", "key", "order"),
    [
        (("amx", "avx2"), "avx512", ["amx", "avx512", "avx2"]),  # between two
        (("avx512", "avx2"), "amx", ["amx", "avx512", "avx2"]),  # before the first
        (("amx", "avx512"), "avx2", ["amx", "avx512", "avx2"]),  # after the last
        (("avx512",), "avx2", ["avx512", "avx2"]),
        (("avx2",), "amx", ["amx", "avx2"]),
    ],
)
def test_a_new_class_is_inserted_at_its_place(present, key, order):
    old = doc(*present)
    new = splice_class(old, key, f"## {key} now\n")
    assert [k for k, _, _ in class_blocks(new)] == order
    assert part(new, key) == block(key, f"## {key} now\n")
    for k in present:
        assert part(new, k) == part(old, k)
    # Taking the new block out again, with the blank line that parts it from its neighbour
    # (after the block before it, else before the block after it), gives the old text.
    after_one = order.index(key) > 0
    piece = "\n" + part(new, key) if after_one else part(new, key) + "\n"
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
    new = splice_class(old, key, f"## {key} now\n")
    keys = [k for k, _, _ in class_blocks(new)]
    assert keys == order
    assert part(new, key) == block(key, f"## {key} now\n")
    for k in present:
        assert part(new, k) == part(old, k)
    # Its own core's block, and only that one, is replaced the next time.
    again = splice_class(new, key, "## again\n")
    assert outside(again, key) == outside(new, key)


def test_a_body_without_its_last_newline_gets_one():
    new = splice_class(doc("avx2"), "avx2", "## avx2\n\nno newline at the end")
    assert (
        part(new, "avx2")
        == f"{begin('avx2')}\n## avx2\n\nno newline at the end\n{end('avx2')}\n"
    )


def test_a_file_without_a_trailing_newline_keeps_its_text():
    old = doc("amx", tail="") + block("avx2", "x\n").rstrip("\n")
    new = splice_class(old, "amx", "y\n")
    assert new.endswith(f"x\n{end('avx2')}\n")
    assert part(new, "amx") == block("amx", "y\n")


def test_markers_inside_a_line_are_text_not_markers():
    old = doc("amx").replace(
        "header text", f"the lines between `{begin('KEY')}` and `{end('avx2')}`"
    )
    assert [k for k, _, _ in class_blocks(old)] == ["amx"]
    assert [k for k, _, _ in class_blocks(splice_class(old, "avx2", "z\n"))] == [
        "amx",
        "avx2",
    ]


N1 = len(doc("amx").splitlines())  # lines of a report with one block, two blocks
N2 = len(doc("amx", "avx2").splitlines())


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            "# Performance\n\nthe old single report\n",
            "no <!-- perf-class:KEY:begin --> .* markers",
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
            "line 2: avx2 begins inside the amx block",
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
        (
            doc("avx2", "amx"),
            "in the order avx2, amx; the report keeps them in the order amx, avx512, avx2",
        ),
    ],
)
def test_markers_that_do_not_say_where_the_block_goes_are_refused(text, message):
    with pytest.raises(SpliceError, match=message):
        splice_class(text, "avx512", "new\n", "perf.md")
    with pytest.raises(SpliceError, match="^perf.md"):
        splice_class(text, "avx512", "new\n", "perf.md")


def test_the_committed_report_has_every_class_in_order_under_the_header():
    text = (REPO / "docs" / "performance.md").read_text()
    blocks = class_blocks(text)
    assert [k for k, _, _ in blocks] == [
        "amx",
        "avx512@amd-family-26-model-2",
        "avx512@amd-family-25-model-17",
        "avx2",
        "avx2@amd-family-23-model-1",
        "avx2@amd-family-25-model-1",
    ]
    # The header of these blocks, a blank line, then the first block: nothing else before it.
    first = blocks[0][1]
    body = "".join(text.splitlines(keepends=True)[first:])
    assert "".join(text.splitlines(keepends=True)[:first]) == header(body) + "\n"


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
