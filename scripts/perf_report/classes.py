"""The CPU classes the report keeps one section for, and which class a machine's flags name.

The class decides which kernels run (int8 and bf16 on AMX tiles, int8 on AVX-512 VNNI, or AVX2
alone), so docs/performance.md keeps one section per class, in the order of CLASSES, and a run
rewrites only its own class's section (splice.py).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import NamedTuple

from .schema import SchemaError


class CpuClass(NamedTuple):
    key: str  # the markers' name: <!-- perf-class:KEY:begin -->
    title: str  # the section's heading
    tag: str  # appended to the headings inside the section, so no two sections share an anchor
    flags: str  # how /proc/cpuinfo tells it, for the reader
    fastest: (
        float  # target: the fastest mode's speed-up over the PyTorch loop per frame
    )
    stretch: float | None  # and its stretch goal


CLASSES = (
    CpuClass(
        "amx",
        "AMX Xeon",
        "AMX",
        "`amx_int8`, `amx_bf16` or any other `amx_*`",
        5.0,
        8.0,
    ),
    CpuClass(
        "avx512", "AVX-512 without AMX", "AVX-512", "`avx512f`, no `amx_*`", 2.5, None
    ),
    CpuClass("avx2", "AVX2 without AVX-512", "AVX2", "`avx2`, no `avx512f`", 2.5, None),
)
BY_KEY = {c.key: c for c in CLASSES}


def cpu_class(flags: Iterable[str]) -> str:
    """The class key of a CPU from its /proc/cpuinfo flags (all of them, or only the ones the
    results' env records): `amx` with any `amx_*` flag, else `avx512` with `avx512f`, else
    `avx2` with `avx2`. A CPU without AVX2 is none of the report's classes: ValueError."""
    flags = set(flags)
    if any(f.startswith("amx_") for f in flags):
        return "amx"
    if "avx512f" in flags:
        return "avx512"
    if "avx2" in flags:
        return "avx2"
    raise ValueError(
        "this CPU has no avx2 flag: it is none of the report's CPU classes "
        f"({', '.join(c.title for c in CLASSES)})"
    )


def results_class(res: dict) -> CpuClass:
    """The class of the machine a results document was measured on: its env's `cpu_class`, or
    (results written before it was recorded) the class of its recorded `cpu_flags`. A class
    this report does not know is a SchemaError."""
    env = res["env"]
    try:
        key = env.get("cpu_class") or cpu_class(env.get("cpu_flags", []))
    except ValueError as e:
        raise SchemaError(f"the results' env: {e}") from e
    if key not in BY_KEY:
        raise SchemaError(
            f"the results' env names CPU class {key!r}; known: {', '.join(BY_KEY)}"
        )
    return BY_KEY[key]


def anchor(title: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation other than `-` and `_`
    dropped, each space a `-`."""
    return re.sub(r"[^\w\- ]", "", title.lower()).replace(" ", "-")
