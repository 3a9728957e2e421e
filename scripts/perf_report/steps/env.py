"""The machine, the software and the models of a run, for the report's Setup table."""

from __future__ import annotations

import datetime as dt
import importlib.metadata
import json
import os
import re
import subprocess
from pathlib import Path

from wint3r_export.cpu import flags as cpu_flags

from ..classes import BY_KEY, Section, core_name, cpu_class
from ..common import OPENVINO_LIB, ORT_LIB, REPO, rel, results_dir

# The flags the results' env records: enough to name the class again (classes.results_class).
RECORDED_FLAGS = (
    "avx2",
    "avx512f",
    "avx512_vnni",
    "avx512_bf16",
    "amx_tile",
    "amx_int8",
    "amx_bf16",
)


def section() -> Section:
    """This machine's section of the report: its class (from the flags) and its core. A CPU of
    none of the report's classes is a ValueError."""
    return Section(
        BY_KEY[cpu_class(cpu_flags())], core_name(Path("/proc/cpuinfo").read_text())
    )


GIT_STATUS = ("git", "status", "--porcelain", "--untracked-files=no", "--")


def code_paths(args) -> list[str]:
    """What `dirty` looks at: the checkout without what the report itself writes (its results,
    its sections, the README's rows), which a run with --only finds changed by the run before."""
    written = [args.out, results_dir(args.out)]
    if args.readme is not None:
        written.append(args.readme)
    inside = [Path(p).resolve() for p in written]
    return [".", *(f":(exclude){rel(p)}" for p in inside if p.is_relative_to(REPO))]


def measure(args, dirs: dict) -> dict:
    cpu = Path("/proc/cpuinfo").read_text()
    model = re.search(r"^model name\s*:\s*(.*)$", cpu, re.MULTILINE)
    flags = cpu_flags()
    here = section()
    have = [f for f in RECORDED_FLAGS if f in flags]
    mem = re.search(
        r"^MemTotal:\s*(\d+)", Path("/proc/meminfo").read_text(), re.MULTILINE
    )

    def out(cmd):
        try:
            return subprocess.run(
                cmd, check=False, cwd=REPO, capture_output=True, text=True, timeout=60
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return "?"

    def version(pkg):
        try:
            return importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            return "not installed"

    return {
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "commit": out(["git", "rev-parse", "HEAD"]),
        "dirty": bool(out([*GIT_STATUS, *code_paths(args)])),
        "cpu": model.group(1).strip() if model else "?",
        "cpu_flags": have,
        # The report's section (classes.results_section): the class, from all the flags (not
        # only those listed), and the core (vendor, family, model).
        "cpu_class": here.cls.key,
        "cpu_core": here.core,
        "cores": os.cpu_count(),
        "mem_gib": int(mem.group(1)) / 2**20 if mem else None,
        "threads": args.threads,
        "ort_lib": rel(os.environ.get("ORT_DYLIB_PATH", str(ORT_LIB))),
        "ort_lib_version": Path(
            os.environ.get("ORT_DYLIB_PATH", str(ORT_LIB))
        ).name.removeprefix("libonnxruntime.so."),
        "onnxruntime_python": version("onnxruntime"),
        "openvino_lib_version": OPENVINO_LIB.name.removeprefix("libonnxruntime.so."),
        "openvino_version": next(
            (
                f.name.removeprefix("libopenvino.so.")
                for f in sorted(OPENVINO_LIB.parent.glob("libopenvino.so.*.*"))
            ),
            "?",
        ),
        "torch": version("torch"),
        "rustc": out(["rustc", "--version"]),
        "kernel": out(["uname", "-r"]),
        "models": {k: rel(v) for k, v in dirs.items()},
        # Per mode, each graph file's sha256 (the report's load control compares them).
        "graph_sha256": {
            k: {
                g: e["sha256"]
                for g, e in json.loads((v / "manifest.json").read_text())[
                    "graphs"
                ].items()
            }
            for k, v in dirs.items()
            if (v / "manifest.json").is_file()
        },
        "tiny_only": dirs["fp32"].resolve() == (REPO / "onnx" / "tiny").resolve(),
    }
