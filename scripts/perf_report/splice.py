"""Replacing one section's part of a file and keeping the rest byte for byte.

docs/performance.md holds one block per section (a CPU class and core: classes.Section), each
between two marker lines,

    <!-- perf-class:KEY:begin -->
    ...
    <!-- perf-class:KEY:end -->

(KEY: the class, or `class@core`), the classes in the order of classes.CLASSES and a class's
cores in the order they were added; README.md holds one table between `<!-- perf-summary:begin -->`
and `<!-- perf-summary:end -->`, one row per section, told by the link to its section in the
row's first cell. A run replaces its own section's block (or row), or inserts it after the last of
its class (a new class at its place in the order); everything else is kept as it is. A marker
line is a whole line; markers that do not pair up, repeat, name an unknown class or come out of
order are a SpliceError.
"""

from __future__ import annotations

import re

from .classes import BY_KEY, CLASSES, class_of_key, section_of_anchor

ORDER = [c.key for c in CLASSES]
CLASS_MARK = re.compile(r"<!-- perf-class:([^ :]+):(begin|end) -->")
SUMMARY_BEGIN = "<!-- perf-summary:begin -->"
SUMMARY_END = "<!-- perf-summary:end -->"


def rank(key: str) -> int:
    """Where a section's class comes in the report's order."""
    return ORDER.index(class_of_key(key))


def insert_after(keys: list[str], key: str) -> int | None:
    """The index in `keys` (present sections, in order, `key` not among them) after which a new
    section `key` goes: after the last of its class or of a class before it; None: first."""
    before = [i for i, k in enumerate(keys) if rank(k) <= rank(key)]
    return before[-1] if before else None


class SpliceError(ValueError):
    """A file whose markers do not say where a class's part goes."""


def begin(key: str) -> str:
    return f"<!-- perf-class:{key}:begin -->"


def end(key: str) -> str:
    return f"<!-- perf-class:{key}:end -->"


def block(key: str, body: str) -> str:
    """A class's block: its markers around `body` (which ends with a newline)."""
    if not body.endswith("\n"):
        body += "\n"
    return f"{begin(key)}\n{body}{end(key)}\n"


def class_blocks(text: str, source: str = "document") -> list[tuple[str, int, int]]:
    """The class blocks of `text`: (key, line of its begin marker, line of its end marker),
    0-based, in file order. Raises SpliceError for markers that do not pair up, a class twice,
    an unknown class or classes out of order."""
    out: list[tuple[str, int, int]] = []
    open_: tuple[str, int] | None = None
    for i, line in enumerate(text.splitlines()):
        m = CLASS_MARK.fullmatch(line.strip())
        if not m:
            continue
        key, what = m.groups()
        where = f"{source}, line {i + 1}"
        if class_of_key(key) not in BY_KEY:
            raise SpliceError(
                f"{where}: unknown CPU class {class_of_key(key)!r} in a marker "
                f"(known: {', '.join(ORDER)})"
            )
        if what == "begin":
            if open_:
                raise SpliceError(
                    f"{where}: {key} begins inside the {open_[0]} block (begun on line "
                    f"{open_[1] + 1}, no {end(open_[0])} before)"
                )
            if any(k == key for k, _, _ in out):
                raise SpliceError(f"{where}: a second {begin(key)}")
            open_ = (key, i)
        else:
            if not open_ or open_[0] != key:
                raise SpliceError(
                    f"{where}: {end(key)} without its {begin(key)}"
                    + (f" (the {open_[0]} block is open)" if open_ else "")
                )
            out.append((key, open_[1], i))
            open_ = None
    if open_:
        raise SpliceError(
            f"{source}, line {open_[1] + 1}: {begin(open_[0])} without its {end(open_[0])}"
        )
    keys = [k for k, _, _ in out]
    if keys != sorted(keys, key=rank):
        raise SpliceError(
            f"{source}: class blocks in the order {', '.join(keys)}; the report keeps them in "
            f"the order {', '.join(ORDER)}"
        )
    return out


def splice_class(text: str, key: str, body: str, source: str = "document") -> str:
    """`text` with the block of section `key` replaced by `body` (between its markers), or
    inserted after the last section of its class (at its class's place in the order when it has
    none; a blank line from its neighbour); every other byte kept. A text with no class block
    at all is a SpliceError: it is not a per-class report, and nothing says where the block
    goes."""
    blocks = class_blocks(text, source)
    if not blocks:
        raise SpliceError(
            f"{source}: no {begin('KEY')} … {end('KEY')} markers: not a per-class report "
            f"(classes: {', '.join(ORDER)})"
        )
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines[-1] += "\n"
    new = block(key, body).splitlines(keepends=True)
    for k, b, e in blocks:
        if k == key:
            return "".join(lines[:b] + new + lines[e + 1 :])
    after = insert_after([k for k, _, _ in blocks], key)
    if after is not None:
        at = blocks[after][2] + 1
        return "".join(lines[:at] + ["\n"] + new + lines[at:])
    at = blocks[0][1]
    return "".join(lines[:at] + new + ["\n"] + lines[at:])


LINK = re.compile(r"\(docs/performance\.md#([^)\s]+)\)")


def row_key(row: str) -> str | None:
    """The section of a summary table row: the one its first cell links to."""
    first = row.strip().strip("|").split("|")[0]
    hits = LINK.findall(first)
    return section_of_anchor(hits[0]) if len(hits) == 1 else None


def splice_row(text: str, key: str, row: str, source: str = "README") -> str:
    """`text` with the summary table's row of section `key` replaced by `row`, or inserted
    after the last row of its class (at its class's place when it has none); every other byte
    kept. The table is the lines between SUMMARY_BEGIN and SUMMARY_END: a header row, its `---`
    row, then the rows."""
    lines = text.splitlines(keepends=True)
    marks = {
        m: [i for i, line in enumerate(lines) if line.strip() == m]
        for m in (SUMMARY_BEGIN, SUMMARY_END)
    }
    for m, at in marks.items():
        if not at:
            raise SpliceError(
                f"{source}: no `{m}` line: nowhere to put the CPU class's row"
            )
        if len(at) > 1:
            raise SpliceError(
                f"{source}: `{m}` on {len(at)} lines "
                f"({', '.join(str(i + 1) for i in at)}); expected one"
            )
    b, e = marks[SUMMARY_BEGIN][0], marks[SUMMARY_END][0]
    if e < b:
        raise SpliceError(
            f"{source}: `{SUMMARY_END}` (line {e + 1}) before `{SUMMARY_BEGIN}`"
        )
    table = [i for i in range(b + 1, e) if lines[i].lstrip().startswith("|")]
    if len(table) < 2 or table != list(range(table[0], table[0] + len(table))):
        raise SpliceError(
            f"{source}, lines {b + 1}–{e + 1}: expected one table (a header row and its `---` "
            "row, then one row per section) between the summary markers"
        )
    rows = []
    for i in table[2:]:
        k = row_key(lines[i])
        if k is None:
            raise SpliceError(
                f"{source}, line {i + 1}: a summary row whose first cell links to no one CPU "
                "class's section"
            )
        if any(k == r for r, _ in rows):
            raise SpliceError(f"{source}, line {i + 1}: a second row for {k}")
        rows.append((k, i))
    keys = [k for k, _ in rows]
    if keys != sorted(keys, key=rank):
        raise SpliceError(
            f"{source}: summary rows in the order {', '.join(keys)}; expected {', '.join(ORDER)}"
        )
    new = row.rstrip("\n") + "\n"
    for k, i in rows:
        if k == key:
            return "".join(lines[:i] + [new] + lines[i + 1 :])
    after = insert_after(keys, key)
    at = rows[after][1] + 1 if after is not None else table[1] + 1
    return "".join(lines[:at] + [new] + lines[at:])
