"""docs/performance.md and README.md's summary row from a results document: pure functions of
the results and of the files' present text.

`render(res, existing)` fills the table blocks of the results' section (splice.py) with the
tables of tables.TABLES and keeps every other byte, the text written by hand around them
included; a table the section lacks is added at its end. A section the report does not have, or
has only as text (measured before its results were kept), is written anew: its heading, then
each table under its own heading, for the text to be written around. The index above the
sections is written anew from the sections there are. With no file yet, the report starts as a
header and the index.
"""

from __future__ import annotations

from .classes import CLASSES, anchor, class_of_key, native_bf16, results_section
from .common import MODES
from .derived import TORCH_LOOPS, derived, rust_frame_ms, strongest_torch, torch_loops
from .splice import (
    INDEX,
    block,
    sections,
    splice_index,
    splice_row,
    splice_section,
    splice_tables,
    tables_of,
)
from .tables import TABLES, render_tables

HEADINGS = {name: heading for name, heading, _ in TABLES}

NEW_REPORT = f"""# Performance

Measured by `make bench-report` (`scripts/perf_report/`): one section per CPU class and core,
its tables rendered from its results in `performance-results/KEY.json`.

{block(INDEX, "")}"""

NOT_MEASURED = "*Not measured in this run.*\n"


def index(text: str) -> str:
    """The table of the sections `text` has, per class: a link to each, named by its core."""
    lines, rows = text.splitlines(), []
    found = sections(text)
    for c in CLASSES:
        links = []
        for b in (b for b in found if class_of_key(b.key) == c.key):
            title = lines[b.begin + 1].removeprefix("## ")
            label = (
                title.removeprefix(c.title + ", ")
                if "@" in b.key
                else "core not recorded"
            )
            kept = "" if tables_of(text, b.key) else " (as text)"
            links.append(f"[{label}](#{anchor(title)}){kept}")
        rows.append(
            f"| {c.title} | {c.flags} | {', '.join(links) or 'not measured yet'} |"
        )
    return (
        "| class | flags | sections |\n| --- | --- | --- |\n" + "\n".join(rows) + "\n"
    )


def new_section(res: dict, tables: dict[str, str | None]) -> str:
    """A section the report does not have yet: its heading, each table under its own."""
    sec = results_section(res)
    intro = (
        f"Rendered from `performance-results/{sec.key}.json`: write what the tables "
    )
    parts = [
        f"## {sec.title}\n\n{intro}mean around them; a run rewrites the tables only.\n"
    ]
    for name, body in tables.items():
        if body is not None:
            parts.append(
                f"### {HEADINGS[name]} — {sec.tag}\n\n{block(sec.key, body, name)}"
            )
    return "\n".join(parts)


def render(
    res: dict, existing: str | None = None, source: str = "docs/performance.md"
) -> str:
    """docs/performance.md: `existing` (its present text; `source` names it in errors) with the
    results' section's tables filled, or the section written anew; a new report when there is
    no text yet."""
    sec = results_section(res)
    key = sec.key
    text = NEW_REPORT if existing is None else existing
    tables = render_tables(res, derived(res))
    have = tables_of(text, key, source)
    if not have:
        text = splice_section(text, key, new_section(res, tables), source)
    else:
        text = splice_tables(
            text, key, {n: b or NOT_MEASURED for n, b in tables.items()}, source
        )
        missing = {n: b for n, b in tables.items() if b is not None and n not in have}
        if missing:
            text = _append(text, sec, missing, source)
    return splice_index(text, index(text), source)


def _append(text: str, sec, tables: dict[str, str], source: str) -> str:
    """Section `sec` of `text` with `tables` added at its end, each under its heading."""
    at = next(b.end for b in sections(text, source) if b.key == sec.key)
    lines = text.splitlines(keepends=True)
    lines[at:at] = [
        f"\n### {HEADINGS[n]} — {sec.tag}\n\n{block(sec.key, b, n)}"
        for n, b in tables.items()
    ]
    return "".join(lines)


def readme_row(res: dict) -> str:
    """The results' row of README.md's Performance table: per mode the criterion steady state
    per new frame and the ratio to PyTorch fp32 and to the strongest PyTorch loop measured
    (interleaved where the run streamed the mode between that loop's windows, else marked *),
    named: bf16 autocast where the CPU multiplies bf16 natively, each loop also compiled; the
    loops' s/frame, the date."""
    sec, d = results_section(res), derived(res)
    loops = torch_loops(res)
    steady = " / ".join(
        f"{ms / 1e3:.2f} s" if (ms := d["times"][k].get("frame")) else "–"
        for k in MODES
    )

    def ratios(loop: str) -> str:
        tpl, out = loops.get(loop), []
        for k in MODES:
            ms, how = rust_frame_ms(res, d, k, loop)
            star = "*" if how == "criterion steady state" else ""
            out.append(f"{tpl / (ms / 1e3):.2f}×{star}" if tpl and ms else "–")
        return " / ".join(out)

    strongest = strongest_torch(res)
    bf16 = native_bf16(res["env"].get("cpu_flags", []))
    if strongest and strongest != "torch":
        vs_best = f"{ratios(strongest)} ({TORCH_LOOPS[strongest]})"
    elif len(loops) > 1:
        vs_best = "PyTorch fp32 is the strongest measured"
    elif bf16:
        vs_best = "not measured"
    else:
        vs_best = "compiled: not measured (no native bf16)"
    link = f"[{sec.title}](docs/performance.md#{anchor(sec.title)})"
    torch = " / ".join(f"{loops[k]:.2f} s" if k in loops else "–" for k in TORCH_LOOPS)
    cells = (link, steady, ratios("torch"), vs_best, torch, res["env"]["date"][:10])
    return "| " + " | ".join(cells) + " |"


def readme(res: dict, existing: str, source: str = "README.md") -> str:
    """README.md with the results' section's row of its Performance table replaced (or
    inserted at its place)."""
    return splice_row(existing, results_section(res).key, readme_row(res), source)
