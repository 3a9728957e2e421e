"""Replacing the generated parts of a file and keeping every other byte.

docs/performance.md marks what the report writes with one scheme of marker lines,
`<!-- perf:NAME:begin -->` … `<!-- perf:NAME:end -->`, where NAME is

- `index`: the table of the sections, above them;
- `KEY` (a classes.Section key: the class, or `class@core`): a whole section, its tables and the
  text written by hand around them; the sections in the order of classes.CLASSES, a class's
  cores in the order they were added;
- `KEY:TABLE`: one table of section KEY, inside that section's block.

A run rewrites the table blocks of its own section (or writes the section anew where the report
has none, or only a section kept as text) and the index. README.md holds one table between
`<!-- perf-summary:begin -->` and `<!-- perf-summary:end -->`, one row per section, told by the
link in its first cell. Markers that do not pair up, repeat, nest wrongly, name an unknown class
or come out of order are a SpliceError.
"""

from __future__ import annotations

import re
from typing import NamedTuple

from .classes import BY_KEY, CLASSES, class_of_key, section_of_anchor

ORDER = [c.key for c in CLASSES]
MARK = re.compile(r"<!-- perf:([^ :]+)(?::([^ :]+))?:(begin|end) -->")
INDEX = "index"
SUMMARY_BEGIN = "<!-- perf-summary:begin -->"
SUMMARY_END = "<!-- perf-summary:end -->"


class SpliceError(ValueError):
    """A file whose markers do not say where a generated part goes."""


class Block(NamedTuple):
    key: str  # `index` or a section's key
    table: str | None  # a table of the section, or None: the section (or index) itself
    begin: int  # 0-based line of its begin marker
    end: int  # and of its end marker


def name(key: str, table: str | None = None) -> str:
    return key if table is None else f"{key}:{table}"


def begin(key: str, table: str | None = None) -> str:
    return f"<!-- perf:{name(key, table)}:begin -->"


def end(key: str, table: str | None = None) -> str:
    return f"<!-- perf:{name(key, table)}:end -->"


def block(key: str, body: str, table: str | None = None) -> str:
    """`body` (given its last newline) between the markers of `key` (or of its `table`)."""
    body = body if body.endswith("\n") else body + "\n"
    return f"{begin(key, table)}\n{body}{end(key, table)}\n"


def rank(key: str) -> int:
    """Where a section's class comes in the report's order."""
    return ORDER.index(class_of_key(key))


def blocks(text: str, source: str = "document") -> list[Block]:
    """Every marked block of `text` in file order (a section before its tables), checked."""
    out: list[Block] = []
    open_: list[tuple[str, str | None, int]] = []
    for i, line in enumerate(text.splitlines()):
        m = MARK.fullmatch(line.strip())
        if not m:
            continue
        key, table, what = m.groups()
        where = f"{source}, line {i + 1}"
        if key != INDEX and class_of_key(key) not in BY_KEY:
            raise SpliceError(
                f"{where}: unknown CPU class {class_of_key(key)!r} in a marker "
                f"(known: {', '.join(ORDER)})"
            )
        if what == "begin":
            inside = open_[-1] if open_ else None
            fits = (
                inside is None
                if table is None
                else inside is not None and inside[:2] == (key, None)
            )
            if not fits or key == INDEX and table is not None:
                raise SpliceError(
                    f"{where}: {begin(key, table)} "
                    + (
                        f"inside the {name(*inside[:2])} block (begun on line {inside[2] + 1})"
                        if inside
                        else f"outside the block of section {key}"
                    )
                )
            if any((b.key, b.table) == (key, table) for b in out):
                raise SpliceError(f"{where}: a second {begin(key, table)}")
            open_.append((key, table, i))
            out.append(Block(key, table, i, -1))
        else:
            if not open_ or open_[-1][:2] != (key, table):
                raise SpliceError(
                    f"{where}: {end(key, table)} without its {begin(key, table)}"
                    + (f" (the {name(*open_[-1][:2])} block is open)" if open_ else "")
                )
            _, _, b = open_.pop()
            at = next(j for j, x in enumerate(out) if x.begin == b)
            out[at] = out[at]._replace(end=i)
    if open_:
        key, table, b = open_[-1]
        raise SpliceError(
            f"{source}, line {b + 1}: {begin(key, table)} without its {end(key, table)}"
        )
    keys = [b.key for b in out if b.table is None and b.key != INDEX]
    if keys != sorted(keys, key=rank):
        raise SpliceError(
            f"{source}: sections in the order {', '.join(keys)}; the report keeps them in "
            f"the order {', '.join(ORDER)}"
        )
    return out


def sections(text: str, source: str = "document") -> list[Block]:
    """The section blocks of `text`, in file order."""
    return [b for b in blocks(text, source) if b.table is None and b.key != INDEX]


def tables_of(text: str, key: str, source: str = "document") -> list[str]:
    """The names of section `key`'s table blocks, in file order."""
    return [b.table for b in blocks(text, source) if b.key == key and b.table]


def _lines(text: str) -> list[str]:
    lines = text.splitlines(keepends=True)
    if lines and not lines[-1].endswith("\n"):
        lines[-1] += "\n"
    return lines


def splice_tables(
    text: str, key: str, bodies: dict[str, str], source: str = "document"
) -> str:
    """`text` with each table block of section `key` holding its body in `bodies`; a table
    block `bodies` does not name is a SpliceError (the report writes no such table)."""
    lines = _lines(text)
    found = [b for b in blocks(text, source) if b.key == key and b.table]
    for b in reversed(found):
        if b.table not in bodies:
            raise SpliceError(
                f"{source}, line {b.begin + 1}: {begin(key, b.table)} names no table the "
                f"report writes (its tables: {', '.join(bodies)})"
            )
        new = block(key, bodies[b.table], b.table).splitlines(keepends=True)
        lines[b.begin : b.end + 1] = new
    return "".join(lines)


def splice_section(text: str, key: str, body: str, source: str = "document") -> str:
    """`text` with the block of section `key` replaced by `body`, or inserted after the last
    section of its class (at its class's place when it has none; after the index when there is
    no section yet), a blank line from its neighbour; every other byte kept. A text with neither
    a section nor the index is a SpliceError: nothing says where the section goes."""
    found = blocks(text, source)
    lines = _lines(text)
    new = block(key, body).splitlines(keepends=True)
    secs = [b for b in found if b.table is None and b.key != INDEX]
    for b in secs:
        if b.key == key:
            return "".join(lines[: b.begin] + new + lines[b.end + 1 :])
    before = [b for b in secs if rank(b.key) <= rank(key)]
    index = [b for b in found if b.key == INDEX]
    if before or (index and not secs):
        at = (before or index)[-1].end + 1
        return "".join(lines[:at] + ["\n"] + new + lines[at:])
    if secs:
        at = secs[0].begin
        return "".join(lines[:at] + new + ["\n"] + lines[at:])
    raise SpliceError(
        f"{source}: no {begin('KEY')} … {end('KEY')} section and no {begin(INDEX)}: not "
        f"the per-class report (classes: {', '.join(ORDER)})"
    )


def splice_index(text: str, body: str, source: str = "document") -> str:
    """`text` with its index block holding `body` (a text without one is kept as it is)."""
    lines = _lines(text)
    for b in blocks(text, source):
        if b.key == INDEX:
            lines[b.begin : b.end + 1] = block(INDEX, body).splitlines(keepends=True)
    return "".join(lines)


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
                f"{source}: no `{m}` line: nowhere to put the section's row"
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
    rows: list[tuple[str, int]] = []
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
    before = [i for k, i in rows if rank(k) <= rank(key)]
    at = before[-1] + 1 if before else table[1] + 1
    return "".join(lines[:at] + [new] + lines[at:])
