"""docs/performance.md, one CPU class's section at a time, from a results document
(`wint3r.perf-results`): pure functions of the results and of the file's present text.

The file: a common header (HEADER: what the report is, how to regenerate it, the policy), then one
block per section, a CPU class and core (classes.Section; the classes in the order of
classes.CLASSES), each between its marker lines (splice.py). `render(res, existing)` replaces the
block of the results' section in `existing` and keeps every other byte; with no file yet it
starts from the header and every class's placeholder. `readme(res, existing)` does the same for
the section's row of README.md's Performance table.

A section's block is `section(res)`: its heading, then the parts of sections.SECTIONS in order
(Setup, Targets with Why in numbers, Milliseconds per stage, GEMM reference, PyTorch reference,
Memory, Orchestration, Lower resolution, Levers, int8, OpenVINO bf16, its int8 weights, its
kernels, accuracy, Profiles, FLOPs per stage, How to reproduce, Not measured), one module per
topic in sections/. A part takes the View and returns its lines, headings at `##` and `###`, and
nothing when its step's results (`res[name]`) are missing; `section` demotes every heading one
level and tags it with the class (and core), so no two sections share an anchor.
scripts/tests/fixtures/perf/ holds a results file and its rendering (the snapshot test).
"""

from __future__ import annotations

import re
from typing import NamedTuple

from .classes import (
    BY_KEY,
    CLASSES,
    CpuClass,
    Section,
    anchor,
    class_of_key,
    results_section,
)
from .common import MODES
from .derived import derived, rust_frame_ms
from .sections import SECTIONS
from .splice import block, class_blocks, splice_class, splice_row


class View(NamedTuple):
    """What several sections read, computed once from the results."""

    res: dict
    sec: Section
    cls: CpuClass
    env: dict
    cfg: dict
    d: dict
    t32: dict
    t8: dict
    g32: float | None
    g8: float | None
    f: dict
    per_window: int
    name32: str
    name8: str
    torch_r: dict | None
    tpf: float | None
    orch: dict
    soak: dict | None
    rss: dict
    open: dict


def view(res: dict) -> View:
    env, cfg = res["env"], res["config"]
    d = derived(res)
    torch_r = res.get("torch")
    orch = {k: res.get("bench", {}).get(k, {}).get("orchestration") for k in MODES}
    sec = results_section(res)
    return View(
        res=res,
        sec=sec,
        cls=sec.cls,
        env=env,
        cfg=cfg,
        d=d,
        t32=d["times"]["fp32"],
        t8=d["times"]["int8"],
        g32=d["gemm"]["fp32"],
        g8=d["gemm"]["int8"],
        f=d["flops"],
        per_window=cfg["window_size"] // cfg["window_stride"],
        name32=env["models"]["fp32"],
        name8=env["models"]["int8"],
        torch_r=torch_r,
        tpf=torch_r["seconds_per_frame"] if torch_r else None,
        orch={k: o for k, o in orch.items() if o},
        soak=res.get("soak"),
        rss=res.get("rss", {}),
        open=res.get("open", {}),
    )


HEADER = """# Performance

The runtime's speed, memory and deviation from fp32, measured by `make bench-report`
(`scripts/perf_report/`): the full model with random weights at 512×384, 2 threads, against the
PyTorch reference loop on the same machine. The CPU decides which kernels run (int8 and bf16 on
AMX tiles; int8 on AVX-512 VNNI and bf16 on AVX512-BF16 without them; or AVX2 alone), so the
report keeps sections per CPU class, told apart by the flags in `/proc/cpuinfo`:

{classes}

Within a class the core sets the pace (two AVX2 EPYCs measured here differ 1.8× in fp32 GEMM
rate, and int8 gains 1.65× on one and nothing on the other), so a section is one class on one
core: its heading names the core as `/proc/cpuinfo` does (vendor, CPU family, model). A heading
without a core is a run from before the report recorded it.

**Figures are per section, ratios are within one run.** Each section is one run on one machine,
and names its CPU, flags, date and commit; a ratio divides two numbers of the same run (the
Rust runtime streamed between the PyTorch windows, where the run interleaved them), never
numbers of two sections or two runs. Figures are medians; the 1-minute load average is
recorded next to each measurement.

To regenerate a section, run `make bench-report` on a machine of its class and core (with
`models/full` exported: see *How to reproduce* in a section). A run rewrites only its own
section, the lines between `<!-- perf-class:KEY:begin -->` and `<!-- perf-class:KEY:end -->` (KEY:
the class, then `@` and the core), and its row of the README's Performance table; a core the report
does not have yet gets a new section after its class's others. It keeps the other sections of both
files byte for byte, and writes the table above anew from the sections there are.
Each section's results are kept beside this file, in `docs/performance-results/KEY.json`: a run
with `--only STEP,...` measures those steps and keeps the others' figures from there, and
`PYTHONPATH=scripts .venv/bin/python -m perf_report --render-only` re-renders every section that
has them; a section without that file (those measured before the results were kept) is
refreshed by a whole run only. A run that stops (a machine lost, a ^C) keeps the steps it
finished in `docs/performance-results/unfinished/KEY.json`, and leaves the section as it was;
the next `make bench-report` on the same class and core measures only the other steps (one run
need not fit in one sitting), rewrites the section once all have run, and Setup says which step
ran in which run (`--restart` starts over). Do not edit the sections by hand; one that is out of
date may be deleted whole (markers included) with its README row and its results.
"""


def header(text: str = "") -> str:
    """The report's head, its table linking each class to the sections `text` has of it."""
    rows = []
    for c in CLASSES:
        links = [
            f"[{label}](#{anchor(title)})"
            for key, title, label in sections_of(text)
            if class_of_key(key) == c.key
        ]
        rows.append(f"| {c.title} | {c.flags} | {', '.join(links) or '–'} |")
    table = "| class | flags | sections |\n| --- | --- | --- |\n" + "\n".join(rows)
    return HEADER.format(classes=table)


def sections_of(text: str) -> list[tuple[str, str, str]]:
    """(key, heading, link label) of each block of `text`: the label is the core, or what the
    block is when its heading names none."""
    lines = text.splitlines()
    out = []
    for key, first, _ in class_blocks(text):
        title = lines[first + 1].removeprefix("## ")
        cls_title = BY_KEY[class_of_key(key)].title
        if "@" in key:
            label = title.removeprefix(cls_title + ", ")
        elif lines[first + 3].startswith("Not measured yet"):
            label = "not measured yet"
        else:
            label = "core not recorded"
        out.append((key, title, label))
    return out


def with_header(text: str) -> str:
    """`text` with everything above its first block replaced by the header of its blocks."""
    first = class_blocks(text)[0][1]
    body = "".join(text.splitlines(keepends=True)[first:])
    return header(body) + "\n" + body


def placeholder(cls: CpuClass) -> str:
    """The block of a class no run has measured yet."""
    return (
        f"## {cls.title}\n\n"
        "Not measured yet: no `make bench-report` run on a CPU of this class (flags: "
        f"{cls.flags}) has filled this section. A run on one replaces this text with its "
        "figures, in the same sections as the others.\n"
    )


def document() -> str:
    """A report no run has written to yet: the header and every class's placeholder."""
    return with_header("\n".join(block(c.key, placeholder(c)) for c in CLASSES))


HEADING = re.compile(r"(#{1,5}) (.*)")


def demote(text: str, tag: str) -> str:
    """Every markdown heading of `text` (outside code fences) one level down and ending in
    ` — TAG`; the other lines as they are."""
    out, fence = [], False
    for line in text.split("\n"):
        if line.startswith(("```", "~~~")):
            fence = not fence
        m = None if fence else HEADING.fullmatch(line)
        out.append(f"#{m[1]} {m[2]} — {tag}" if m else line)
    return "\n".join(out)


def section(res: dict) -> str:
    """The block of the results' section: its heading, then the sections of SECTIONS."""
    v = view(res)
    body = "\n".join(line for s in SECTIONS for line in s(v))
    return f"## {v.sec.title}\n\n{demote(body, v.sec.tag)}"


def render(
    res: dict, existing: str | None = None, source: str = "docs/performance.md"
) -> str:
    """docs/performance.md: `existing` (its present text; `source` names it in errors) with the
    block of the results' section replaced, or inserted at its place; a new document when
    there is none yet."""
    sec = results_section(res)
    text = splice_class(
        document() if existing is None else existing, sec.key, section(res), source
    )
    return with_header(drop_placeholder(text, sec.cls))


def drop_placeholder(text: str, cls: CpuClass) -> str:
    """`text` without the "not measured yet" block of `cls` and the blank line after it (a new
    section goes after its class's blocks, a blank line between): the placeholder promises that
    a run replaces it, and a run that names its core writes a block of its own."""
    return text.replace(block(cls.key, placeholder(cls)) + "\n", "", 1)


# The head of README.md's Performance table, whose rows readme_row writes.
SUMMARY_HEAD = (
    "| CPU class | steady state per new frame: fp32 / int8 / OpenVINO bf16 "
    "| vs the PyTorch loop: fp32 / int8 / OpenVINO bf16 | PyTorch loop per frame | measured |\n"
    "| --- | --- | --- | ---: | --- |\n"
)


def readme_row(res: dict) -> str:
    """The results' row of README.md's Performance table: per mode the criterion steady state
    per new frame and the ratio to the PyTorch loop (interleaved where the run streamed the
    mode between PyTorch's windows, else marked *), the PyTorch loop's s/frame, the date."""
    v = view(res)
    link = f"[{v.sec.title}](docs/performance.md#{anchor(v.sec.title)})"
    steady = " / ".join(
        f"{ms / 1e3:.2f} s" if (ms := v.d["times"][k].get("frame")) else "–"
        for k in MODES
    )
    ratios = []
    for k in MODES:
        ms, how = rust_frame_ms(v.res, v.d, k)
        sp = v.tpf / (ms / 1e3) if v.tpf and ms else None
        ratios.append(
            "–"
            if sp is None
            else f"{sp:.2f}×" + ("*" if how == "criterion steady state" else "")
        )
    torch = f"{v.tpf:.2f} s" if v.tpf else "–"
    return (
        f"| {link} | {steady} | {' / '.join(ratios)} | {torch} | {v.env['date'][:10]} |"
    )


def readme(res: dict, existing: str, source: str = "README.md") -> str:
    """README.md with the results' section's row of its Performance table replaced (or
    inserted at its place)."""
    return splice_row(existing, results_section(res).key, readme_row(res), source)
