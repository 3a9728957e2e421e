"""The CPU classes the report keeps sections for, which class a machine's flags name, and which
core within the class a machine is.

The class decides which kernels run (int8 and bf16 on AMX tiles, int8 on AVX-512 VNNI, or AVX2
alone) and the targets; the core decides how fast they run (two AVX2 EPYCs measured here differ
1.8× in fp32 GEMM rate, and int8 gains 1.65× on one, nothing on the other). So docs/performance.md
keeps one section per class and core (a Section), in the order of CLASSES, and a run rewrites only
its own (splice.py): a run on another core of the same class adds a section beside it.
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


def native_bf16(flags: Iterable[str]) -> bool:
    """Whether the CPU multiplies bf16 itself (AVX512-BF16 or AMX-BF16); elsewhere OpenVINO
    would emulate it, and the runtime refuses such a run."""
    return bool({"avx512_bf16", "amx_bf16"} & set(flags))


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


class Section(NamedTuple):
    """One section of the report: a class and the core that measured it. `core` is None for a
    run from before the results recorded the core: the class's first section."""

    cls: CpuClass
    core: str | None  # core_name(): "AMD family 23 model 1"

    @property
    def key(self) -> str:
        """The markers' name: the class key, then `@` and the core's anchor."""
        return (
            self.cls.key if self.core is None else f"{self.cls.key}@{anchor(self.core)}"
        )

    @property
    def title(self) -> str:
        return self.cls.title if self.core is None else f"{self.cls.title}, {self.core}"

    @property
    def tag(self) -> str:
        return self.cls.tag if self.core is None else f"{self.cls.tag}, {self.core}"


VENDORS = {"AuthenticAMD": "AMD", "GenuineIntel": "Intel"}


def core_name(cpuinfo: str) -> str | None:
    """The core of a machine from its /proc/cpuinfo (the first processor's vendor, CPU family and
    model, as the kernel prints them): e.g. "AMD family 23 model 1" (a first-generation EPYC).
    None when the file does not say (not an x86 kernel's format)."""
    got = {}
    for field in ("vendor_id", "cpu family", "model"):
        m = re.search(rf"^{field}\s*:\s*(\S+)\s*$", cpuinfo, re.MULTILINE)
        if not m:
            return None
        got[field] = m.group(1)
    vendor = VENDORS.get(got["vendor_id"], got["vendor_id"])
    return f"{vendor} family {got['cpu family']} model {got['model']}"


def class_of_key(key: str) -> str:
    """The class part of a section's key (`avx2@amd-family-23-model-1` → `avx2`)."""
    return key.split("@", 1)[0]


def section_of_anchor(target: str) -> str | None:
    """The key of the section a heading anchor names, or None: a class's own anchor, or the
    class's anchor, `-` and a core's (anchor(Section.title) for a core section)."""
    for c in CLASSES:
        own = anchor(c.title)
        if target == own:
            return c.key
        if target.startswith(own + "-") and len(target) > len(own) + 1:
            return f"{c.key}@{target[len(own) + 1 :]}"
    return None


def results_section(res: dict) -> Section:
    """The section of a results document: its class (results_class) and its env's `cpu_core`
    (absent in results written before the core was recorded)."""
    return Section(results_class(res), res["env"].get("cpu_core"))


def check_same_section(res: dict, here: Section) -> None:
    """Refuses to merge kept results (a run with --only) measured on another class or core than
    `here`: their figures would land in this machine's section. Results that do not name their
    core (written before it was recorded) are taken to be this core's."""
    there = results_section(res)
    if there.cls != here.cls or (there.core is not None and there.core != here.core):
        raise SchemaError(
            f"the kept results were measured on {there.title}, this machine is {here.title}: "
            "their figures cannot share a section; measure every step here (no --only), or "
            "point --results at another file"
        )


def anchor(title: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation other than `-` and `_`
    dropped, each space a `-`."""
    return re.sub(r"[^\w\- ]", "", title.lower()).replace(" ", "-")
