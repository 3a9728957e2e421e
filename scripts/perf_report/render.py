"""docs/performance.md, one CPU class's section at a time, from a results document
(`wint3r.perf-results`): pure functions of the results and of the file's present text.

The file: a common header (HEADER: what the report is, how to regenerate it, the policy), then one
block per section, a CPU class and core (classes.Section; the classes in the order of
classes.CLASSES), each between its marker lines (splice.py). `render(res, existing)` replaces the
block of the results' section in `existing` and keeps every other byte; with no file yet it
starts from the header and every class's placeholder. `readme(res, existing)` does the same for
the section's row of README.md's Performance table.

A section's block is `section(res)`: its heading, then the sections of SECTIONS in order (Setup,
Targets with Why in numbers, Milliseconds per stage, GEMM reference, PyTorch reference, Memory,
Orchestration, Lower resolution, Levers, int8, OpenVINO bf16, its int8 weights, accuracy, Profiles, FLOPs per
stage, How to reproduce, Not measured). A section function takes the View and returns its
lines, headings at `##` and `###`, and nothing when its step's results (`res[name]`) are
missing; `section` demotes every heading one level and tags it with the class (and core), so no
two sections share an anchor. A new section is one such function, listed in SECTIONS at its
place. scripts/tests/fixtures/perf/ holds a results file and its rendering (the snapshot test).
"""

from __future__ import annotations

import json
import math
import re
import statistics
from pathlib import Path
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
from .common import HEIGHT, MODE_LABEL, MODES, OPENVINO_LIB, REPO, STAGES, WIDTH
from .common import rel as repo_relative
from .derived import derived, interleaved, ratio, rust_frame_ms, stage_times
from .flops import flop_terms, flops
from .render_ov_kernels import section as ov_kernels_section
from .schema import BENCHES
from .splice import block, class_blocks, splice_class, splice_row

# wint3r_export.quantize.RECIPES["int8"] (the renderer imports nothing; a test keeps them equal):
# per-tensor `dynamic` in every graph but the point head.
FIRST_RECIPE = {
    "encoder": "dynamic",
    "decoder_step": "dynamic",
    "point_head": "fp32",
    "camera_head": "dynamic",
}


def _int8_label(res: dict) -> str:
    """The int8 directory's schemes per graph, as its manifest recorded them (coverage)."""
    cov = res.get("coverage") or []
    schemes = {r["graph"]: r.get("scheme") for r in cov}
    # Runs from before the manifest recorded schemes have none.
    if not cov or set(schemes.values()) == {None} or schemes == FIRST_RECIPE:
        return "dynamic int8, s8 weights per tensor"
    return "int8 per graph: " + ", ".join(f"{g} `{sch}`" for g, sch in schemes.items())


def f1(x, nd=1, unit=""):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:,.{nd}f}{unit}"


def size(b: float) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if b >= scale:
            return f"{b / scale:,.2f} {unit}"
    return f"{b:.0f} B"


def pct(x, nd=1):
    return "n/a" if x is None else f"{100 * x:.{nd}f}%"


def verdict(ok: bool | None, by: str) -> str:
    """`by`: the margin when met, the shortfall when missed."""
    if ok is None:
        return "not measured"
    return f"**met**, margin {by}" if ok else f"**missed** by {by}"


def speed_by(sp: float, target: float) -> str:
    if sp >= target:
        return f"{sp / target:.2f}×"
    return f"{target / sp:.2f}× ({sp:.2f}× of {target:g}× reached)"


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
`PYTHONPATH=scripts .venv/bin/python -m perf_report --render-only` re-renders a section from the
results a run kept (`target/perf-report/results.json`). Do not edit the sections by hand; one
that is out of date may be deleted whole (markers included) with its README row.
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


def step_commits(res: dict) -> dict[str, list[str]]:
    """The steps of the results by the commit they ran at (12 digits, `+` for uncommitted
    changes), in step order; steps recorded before the commit was kept count as the env's."""
    out: dict[str, list[str]] = {}
    for name, st in res.get("steps", {}).items():
        at = st if "commit" in st else res["env"]
        c = at["commit"][:12] + ("+" if at.get("dirty") else "")
        out.setdefault(c, []).append(name)
    return out


def _setup(v: View) -> list[str]:
    res = v.res
    env = v.env
    cfg = v.cfg
    name32 = v.name32
    name8 = v.name8
    L: list[str] = []
    add = L.append
    at = step_commits(res)
    add(
        f"Generated by `make bench-report` (`scripts/perf_report/`) on {env['date']}, commit "
        f"`{env['commit'][:12]}`{' + uncommitted changes' if env['dirty'] else ''}, on {env['cpu']}"
        f"{f', {v.sec.core}' if v.sec.core else ''} ({v.cls.title}: {' '.join(env['cpu_flags']) or 'none of the listed flags'}); every figure below "
        + (
            "was measured by that one run on the machine described here."
            if len(at) < 2
            else f"was measured on the machine described here, by runs at {len(at)} commits "
            "(`--only`: each run measures some steps and keeps the others'; Setup lists "
            "which step ran at which)."
        )
    )
    add("")
    add(
        "Figures are **medians** (criterion's median over ≥ 10 samples for the Rust stages, the median of "
        f"{res.get('gemm', {}).get('runs', [{}])[0].get('repeats', '?')} runs for the GEMM graphs); **ratios "
        "compare numbers from this one run**. The machine is shared and noisy: the 1-minute load average is "
        "recorded next to each measurement."
    )
    add("")
    busy = {
        k: v["load_mean"]
        for k, v in res.get("steps", {}).items()
        if k in ("bench", "torch", "gemm", "gemm (again)")
        and v.get("load_mean", 0) > env["cores"] + 0.5
    }
    if busy:
        add(
            "> **Measured on a busy machine**: the mean 1-minute load average was "
            + ", ".join(f"{v:.1f} during `{k}`" for k, v in busy.items())
            + f" on {env['cores']} cores (other work shared the CPUs). Absolute times are pessimistic; ratios "
            "between steps that ran under different loads (Rust vs PyTorch, stage vs GEMM, fp32 vs int8) carry "
            "the difference: see the per-step load under Setup and the load control under the stage table."
        )
        add("")
    if env["tiny_only"]:
        add(
            "> **Tiny model only**: `models/full` does not exist. Export it (random weights, ~5 min, 8.6 GiB "
            "peak RSS) with `.venv/bin/python -m wint3r_export.cli export --random-init 0 --config full --out "
            "models/full` and rerun `make bench-report` for the full-size figures; the targets below are stated "
            "for the full model."
        )
        add("")
    add("## Setup")
    add("")
    add("| | |")
    add("| --- | --- |")
    add(
        f"| CPU | {env['cpu']}{f' ({v.sec.core})' if v.sec.core else ''}, {env['cores']} cores, {f1(env['mem_gib'], 0)} GiB; {' '.join(env['cpu_flags'])} |"
    )
    add(
        f"| threads | {env['threads']} intra-op (ONNX Runtime, Rust and Python), 1 inter-op; `torch.set_num_threads({env['threads']})` |"
    )
    add(
        f"| ONNX Runtime | {env['ort_lib_version']} (Rust, `{Path(env['ort_lib']).name}`); Python onnxruntime {env['onnxruntime_python']}"
        + (
            f"; OpenVINO mode: {env['openvino_lib_version']} with OpenVINO {env.get('openvino_version', '?')} "
            "(`onnxruntime-openvino` wheel)"
            if "bf16" in env["models"]
            else ""
        )
        + " |"
    )
    add(f"| PyTorch | {env['torch']} |")
    add(f"| Rust | {env['rustc']} |")
    add(
        f"| commit | `{env['commit'][:12]}`{' + uncommitted changes' if env['dirty'] else ''} |"
    )
    if len(at) > 1:
        add(
            "| steps per commit | "
            + "; ".join(f"`{c}`: {', '.join(names)}" for c, names in at.items())
            + " |"
        )
    add(
        f"| models | `{name32}` (config `{cfg['name']}`, fp32), `{name8}` ({_int8_label(v.res)})"
        + (
            f", `{env['models']['bf16']}` (OpenVINO execution provider at bf16)"
            if "bf16" in env["models"]
            else ""
        )
        + " |"
    )
    add(
        f"| resolution | {WIDTH}×{HEIGHT} (the 4:3 bucket), window {cfg['window_size']}, stride {cfg['window_stride']} |"
    )
    add(f"| kernel | {env['kernel']} |")
    steps = res.get("steps", {})
    load_txt = ", ".join(
        f"{k} {v['load_mean']:.1f} (max {v['load_max']:.1f})"
        for k, v in steps.items()
        if "load_mean" in v
    )
    # The steps' own times: a run that was stopped and continued with --only has no one wall time.
    took = sum(st.get("seconds", 0) for st in steps.values())
    add(f"| report run | {f1(took / 60, 0)} min (the steps' times summed) |")
    add(f"| 1-min load average per step, mean (max) | {load_txt or 'n/a'} |")
    steal = {
        k: v["steal_pct"] for k, v in steps.items() if v.get("steal_pct") is not None
    }
    if steal:
        # Recorded by runs since the report kept it; a step measured before shows none.
        add(
            "| CPU time stolen by the host per step (`/proc/stat` steal) | "
            + ", ".join(f"{k} {v:.1f}%" for k, v in steal.items())
            + " |"
        )
    add("")

    return L


def _targets(v: View) -> list[str]:
    res = v.res
    d = v.d
    t32 = v.t32
    g32 = v.g32
    tpf = v.tpf
    orch = v.orch
    soak = v.soak
    cls = v.cls
    L: list[str] = []
    add = L.append
    add("## Targets")
    add("")
    add("| target | measured | verdict |")
    add("| --- | --- | --- |")
    targets = []
    frame32 = t32.get("frame")
    rate32 = d["flops_frame"] / (frame32 / 1e3) / 1e9 if frame32 else None
    frac = ratio(rate32, g32)
    if frac is not None:
        targets.append(
            (
                "fp32 per-frame pipeline ≥ 85% of the fp32 GEMM rate",
                (
                    f"{f1(d['flops_frame'] / 1e9, 0)} GFLOP/frame in {f1(frame32 / 1e3, 2)} s = "
                    f"{f1(rate32)} GFLOPS = {pct(frac)} of {f1(g32)} GFLOPS"
                ),
                verdict(
                    frac >= 0.85,
                    f"{abs(100 * (frac - 0.85)):.1f} points"
                    + (f": needs {0.85 / frac:.2f}× the speed" if frac < 0.85 else ""),
                ),
            )
        )
    vs32, how32 = rust_frame_ms(res, d, "fp32")
    if tpf and vs32:
        sp = tpf / (vs32 / 1e3)
        other = (
            f"; the criterion steady state gives {f1(tpf / (frame32 / 1e3), 2)}×"
            if frame32 and how32 != "criterion steady state"
            else ""
        )
        tw = torch_work(res, d)
        bound = (
            f"; the work ratio, {tw / d['flops_frame']:.2f}×, is its bound at equal rates, plus what "
            "the kernels gain over PyTorch's"
            if tw
            else ""
        )
        targets.append(
            (
                "fp32 ≥ 1.2× faster per frame than the PyTorch loop",
                (
                    f"PyTorch {f1(tpf, 2)} s/frame, Rust fp32 {f1(vs32 / 1e3, 2)} s/frame ({how32}): "
                    f"{f1(sp, 2)}×{other}{bound}"
                ),
                verdict(sp >= 1.2, speed_by(sp, 1.2)),
            )
        )
    # Every mode as the PyTorch comparison measured it (interleaved where it was).
    modes = {k: rust_frame_ms(res, d, k)[0] for k in MODES if k in d["times"]}
    modes = {k: v for k, v in modes.items() if v}
    if tpf and modes:
        best = min(modes, key=modes.get)
        dev = deviation_summary(res, best)
        best_ms, best_how = rust_frame_ms(res, d, best)
        sp = tpf / (best_ms / 1e3)
        dev_txt = (
            "; deviation from fp32: "
            + ", ".join(f"{k} {v:.1e}" for k, v in dev.items())
            + " (max rel, sequences)"
            if dev
            else ""
        )
        stretch = ""
        if cls.stretch:
            stretch = f"; stretch {cls.stretch:g}×: " + (
                "**met**"
                if sp >= cls.stretch
                else f"{sp / cls.stretch:.0%} of it reached"
            )
        targets.append(
            (
                (
                    f"fastest mode ≥ {cls.fastest:g}× faster per frame than the PyTorch loop "
                    f"({cls.title}{f', stretch {cls.stretch:g}×' if cls.stretch else ''})"
                ),
                f"fastest: {MODE_LABEL[best]}, {f1(best_ms / 1e3, 2)} s/frame ({best_how}) = {f1(sp, 2)}× "
                f"PyTorch{dev_txt}"
                + "".join(
                    f"; {MODE_LABEL[k]} {f1(modes[k] / 1e3, 2)} s/frame = {f1(tpf / (modes[k] / 1e3), 2)}×"
                    for k in modes
                    if k not in (best, "fp32")
                ),
                verdict(sp >= cls.fastest, speed_by(sp, cls.fastest)) + stretch,
            )
        )
    pts = points_deviation(res, "int8")
    if pts:
        rel, where = pts
        targets.append(
            (
                f"int8 deviation from fp32 on points ≤ {POINTS_LIMIT:.0e} max relative",
                f"{rel:.2e} ({where}; the sequences of `verify --quick`)",
                verdict(
                    rel <= POINTS_LIMIT,
                    f"{POINTS_LIMIT / rel:.2f}×"
                    if rel <= POINTS_LIMIT
                    else f"{rel / POINTS_LIMIT:.2f}× (why: below)",
                ),
            )
        )
    if orch:
        worst = max(v["percent"] for v in orch.values())
        targets.append(
            (
                "orchestration ≤ 1% of wall time",
                ", ".join(
                    f"{k} {v['percent']:.3f}% ({v['frames']} frames, {v['seconds']:.1f} s)"
                    for k, v in orch.items()
                ),
                verdict(
                    worst <= 1.0, f"{abs(worst - 1.0):.3f} points (worst {worst:.3f}%)"
                ),
            )
        )
    growth = cache_growth(res, d)
    if growth:
        bw = read_rate(res)
        per_mode = []
        for k, rows in growth.items():
            cells = []
            for pool, extra_ms, extra_bytes in rows:
                rate = extra_bytes / (extra_ms / 1e3) / 1e9 if extra_ms > 0 else None
                cells.append(
                    f"pool {pool:,} +{extra_ms:,.1f} ms for +{extra_bytes / 1e6:,.0f} MB"
                    + (
                        f" = {rate:,.1f} GB/s"
                        + (f" ({pct(rate / bw, 0)})" if bw else "")
                        if rate
                        else " (no growth measured)"
                    )
                )
            per_mode.append(f"{MODE_LABEL[k]}: " + ", ".join(cells))
        kv = {p: cache_bytes(res["config"], p) for p in CAM_POOLS}
        targets.append(
            (
                (
                    "camera head growth with the cache (reported: the pool is exact and "
                    "block-causal, so the head reads all of it once per window)"
                ),
                "cache read per window at pool "
                + " / ".join(f"{p:,}" for p in kv)
                + ": "
                + " / ".join(f"{b / 1e6:,.1f}" for b in kv.values())
                + " MB (f32 keys and values); the head's growth over pool 8, and the cache bytes over "
                "pool 8 ÷ that time"
                + (
                    f" (in brackets: of the memory read rate measured in this run, {bw:.1f} GB/s)"
                    if bw
                    else " (the memory read rate was not measured)"
                )
                + ": "
                + "; ".join(per_mode),
                "reported",
            )
        )
    if soak and soak.get("rss_at_kib"):
        growth = (
            (soak["rss_end_kib"] - soak["rss_at_kib"])
            * 1024
            / 1e6
            / (soak["frames"] - soak["at"])
        )
        targets.append(
            (
                f"RSS growth ≤ 0.5 MB/frame over {soak['frames']:,} frames (tiny)",
                f"{growth:.4f} MB/frame (frames {soak['at']}→{soak['frames']}, {soak['width']}×{soak['height']})",
                verdict(
                    growth <= 0.5,
                    f"{0.5 - growth:.3f} MB/frame: {growth / 0.5:.1%} of the limit",
                ),
            )
        )
    for t in targets:
        add(f"| {t[0]} | {t[1]} | {t[2]} |")
    add("")
    add(why_section(res, d))

    return L


def _stages(v: View) -> list[str]:
    res = v.res
    env = v.env
    cfg = v.cfg
    d = v.d
    t32 = v.t32
    t8 = v.t8
    g32 = v.g32
    g8 = v.g8
    f = v.f
    per_window = v.per_window
    L: list[str] = []
    add = L.append
    add("## Milliseconds per stage")
    add("")
    add(
        f"Rust criterion benches (`benches/stages.rs`, {env['threads']} threads, {WIDTH}×{HEIGHT}); medians. "
        "GFLOPS = FLOPs (below) ÷ median time; “of GEMM” = that rate ÷ the same precision's 2048³ GEMM rate "
        f"measured in this run (fp32 {f1(g32)} GFLOPS, int8 {f1(g8)} GOPS, OpenVINO bf16 {f1(d['gemm']['bf16'])} "
        "GFLOPS)."
    )
    add("")
    tb, gb = d["times"]["bf16"], d["gemm"]["bf16"]
    add(
        "| stage | GFLOP | fp32 ms | fp32 GFLOPS | of fp32 GEMM | int8 ms | int8 GFLOPS | of int8 GEMM | int8 speed-up "
        "| bf16 ms | bf16 GFLOPS | of bf16 GEMM | bf16 speed-up |"
    )
    add(
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )
    rows = [
        ("encoder, per frame", "encoder", f["encoder"]),
        ("decoder step, per window", "decoder_step", f["decoder_step"]),
        (
            f"point head, per window ({cfg['window_size']} frames)",
            "point_head",
            f["point_head"],
        ),
        ("camera head, pool 8", "camera_head", d["flops_cam"][8]),
        ("camera head, pool 512", "camera_head_512", d["flops_cam"][512]),
        ("camera head, pool 4096", "camera_head_4096", d["flops_cam"][4096]),
        ("**steady state, per new frame**", "frame", d["flops_frame"]),
    ]
    for label, key, fl in rows:
        a, b, c = t32.get(key), t8.get(key), tb.get(key)
        ra = fl / (a / 1e3) / 1e9 if a else None
        rb = fl / (b / 1e3) / 1e9 if b else None
        rc = fl / (c / 1e3) / 1e9 if c else None
        add(
            f"| {label} | {f1(fl / 1e9, 1)} | {f1(a, 1)} | {f1(ra)} | {pct(ratio(ra, g32))} | {f1(b, 1)} | {f1(rb)} | "
            f"{pct(ratio(rb, g8))} | {f1(ratio(a, b), 2)}× | {f1(c, 1)} | {f1(rc)} | {pct(ratio(rc, gb))} | "
            f"{f1(ratio(a, c), 2)}× |"
        )
    add("")
    add(
        f"Steady state = `steady_state_2_frames` ÷ 2: a running stream pushes the {per_window} new frames of one "
        "window (encoder for the new frames, decoder, point head, camera head against the growing cache, merge). "
        "Its FLOPs: one encoder frame + ½ × (decoder + point head + camera head at pool 8)."
    )
    add("")
    control = load_control(res)
    if control:
        add(control)
        add("")
    bench = res.get("bench", {})
    if bench:
        add(
            f"Bench run: {f1(bench.get('seconds', 0) / 60, 1)} min, load average {f1(bench.get('load_before'), 2)} before, "
            f"{f1(bench.get('load_after'), 2)} after; criterion measurement time {res['args']['bench_secs']} s per "
            "full-size bench (`WINT3R_BENCH_SECS`), 10 samples minimum."
        )
        add("")
        add(
            "<details><summary>criterion medians with 95% confidence intervals and iteration counts</summary>"
        )
        add("")
        add("| model | bench | median ms | 95% CI ms | iterations |")
        add("| --- | --- | ---: | --- | ---: |")
        for key in (*MODES, "tiny"):
            group = bench.get("groups", {}).get(key)
            if key == "tiny" and group == bench.get("groups", {}).get("fp32"):
                continue
            for bname, b in bench.get(key, {}).get("benches", {}).items():
                if b:
                    ci = (
                        f"{f1(b['median_ci_ms'][0], 2)} – {f1(b['median_ci_ms'][1], 2)}"
                    )
                    add(
                        f"| {group} | {BENCHES[bname]} | {f1(b['median_ms'], 2)} | {ci} | {b['iterations'] or 'n/a'} |"
                    )
        add("")
        add("</details>")
        add("")

    return L


def _gemm(v: View) -> list[str]:
    res = v.res
    env = v.env
    L: list[str] = []
    add = L.append
    add("## GEMM reference (ONNX Runtime, Python)")
    add("")
    add(
        f"A single `MatMul` graph (A [M,K] input × B [K,N] constant), fp32, and the same quantized by "
        "`onnxruntime.quantization.quantize_dynamic` with s8 weights (`QInt8`, per tensor, `MatMulConstBOnly`: "
        f"the project's int8 recipe, u8 activations quantized per call), `intra_op_num_threads={env['threads']}`, "
        "3 warm-up runs each, then fp32 and int8 runs interleaved (so both see the same load) and the median "
        "of each; “best” is the fastest run. The bf16 column is the fp32 graph on the OpenVINO execution "
        "provider at bf16, measured right after in a second interpreter (its onnxruntime is another build). "
        "Measured before the bench and again after the PyTorch run; the rate used above is the median of the "
        "two measurements."
    )
    add("")
    add(
        "| when | load | M×K×N | fp32 ms | fp32 GFLOPS (best) | int8 ms | int8 GOPS (best) | int8 ÷ fp32 "
        "| bf16 ms | bf16 GFLOPS (best) | bf16 ÷ fp32 |"
    )
    add("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    merged: dict[str, list[dict]] = {}
    loads: dict[str, float] = {}
    for r in res.get("gemm", {}).get("runs", []):
        rows_ = merged.setdefault(r["when"], [])
        loads.setdefault(r["when"], r["load"])
        for i, shape in enumerate(r["shapes"]):
            if i == len(rows_):
                rows_.append({})
            rows_[i].update(shape)

    def cell(x: dict | None) -> str:
        if not x:
            return "n/a | n/a"
        return f"{f1(x['median_s'] * 1e3, 1)} | {f1(x['gflops'])} ({f1(x.get('best_gflops'))})"

    for when, shapes in merged.items():
        for sh in shapes:
            a, b, c = sh.get("fp32"), sh.get("int8"), sh.get("bf16")
            add(
                f"| {GEMM_WHEN.get(when, when)} | {f1(loads[when], 2)} | {sh['m']}×{sh['k']}×{sh['n']} | "
                f"{cell(a)} | {cell(b)} | {f1(ratio(b and b['gflops'], a and a['gflops']), 2)}× | "
                f"{cell(c)} | {f1(ratio(c and c['gflops'], a and a['gflops']), 2)}× |"
            )
    add("")
    if res.get("gemm", {}).get("runs"):
        s1 = res["gemm"]["runs"][0]["shapes"]
        if len(s1) > 1:
            add(
                f"The second shape is the decoder's MLP `fc1` ({s1[1]['m']} window tokens × {s1[1]['k']} → {s1[1]['n']}), "
                "for how the model's own shapes compare with the square GEMM."
            )
            add("")

    return L


def _pytorch(v: View) -> list[str]:
    res = v.res
    cfg = v.cfg
    d = v.d
    torch_r = v.torch_r
    tpf = v.tpf
    L: list[str] = []
    add = L.append
    add("## PyTorch reference")
    add("")
    if torch_r:
        add(
            f"`wint3r_export.reference.run_torch` (upstream's online loop: every window re-encodes its "
            f"{cfg['window_size']} frames and the camera head re-runs over the whole pool) with "
            f"`randomize(WinT3R({cfg['name'].upper()}), {torch_r['weights'].split(':')[-1].split()[0]})`, PyTorch "
            f"{torch_r['torch']}, {torch_r['threads']} threads, on {torch_r['frames']} random frames of "
            f"{torch_r['width']}×{torch_r['height']} ({torch_r['windows']} windows, "
            f"{torch_r['encoder_calls_frames']} frame encodings), after a {torch_r['warmup_frames']}-frame warm-up "
            f"call ({f1(torch_r['warmup_seconds'], 1)} s). Load average {f1(torch_r['load_before'], 2)} before, "
            f"{f1(torch_r['load_after'], 2)} after. Peak RSS {f1(torch_r['peak_rss_gib'], 1)} GiB."
        )
        ws = torch_r.get("window_seconds")
        if ws:
            add("")
            add(
                f"Seconds per frame = (median window × {torch_r['windows']} windows + the final pool pass and merge, "
                f"{torch_r['after_windows_seconds']:.1f} s) ÷ {torch_r['frames']} frames, the median keeping load "
                f"bursts out as criterion's median does for the Rust side; the plain mean (wall ÷ frames) is "
                f"{torch_r['seconds_per_frame_mean']:.2f} s/frame. Windows took {min(ws):.1f} / "
                f"{statistics.median(ws):.1f} / {max(ws):.1f} s (min / median / max)."
            )
        chunks = torch_r.get("interleaved") or {}
        if any(chunks.values()):
            add("")
            add(
                f"**Interleaved:** after every {torch_r['interleave_every']} PyTorch windows the loop pauses "
                f"(its clock stopped: {f1(torch_r['paused_seconds'], 0)} s in all) and the Rust runtime streams "
                "10 frames of the same size in each mode listed (`examples/soak`, a fresh process: 4 windows, "
                "the first one, which encodes 4 frames, not counted), so that the two sides of each ratio ran "
                "minutes apart on the same machine. Seconds per new frame of the steady windows, per pause:"
            )
            add("")
            add(
                "| after PyTorch window | load | "
                + " | ".join(MODE_LABEL[k] for k in chunks)
                + " |"
            )
            add("| ---: | ---: | " + " | ".join("---" for _ in chunks) + " |")
            # Every pause streams each mode once, so the pauses line up across modes.
            for pause in zip(*chunks.values(), strict=True):
                cells = [
                    " / ".join(f"{x / 1e3:.2f}" for x in c["ms_per_frame"])
                    for c in pause
                ]
                add(
                    f"| {pause[0]['after_window']} | {pause[0]['loadavg']:.2f} | "
                    + " | ".join(cells)
                    + " |"
                )
        if torch_r["frames"] < 32:
            add("")
            add(
                f"> Measured on {torch_r['frames']} frames, fewer than the 32 of the target, to bound the run time."
            )
        add("")
        add("| | s/frame | vs PyTorch |")
        add("| --- | ---: | ---: |")
        add(
            f"| PyTorch reference ({torch_r['frames']} frames, {f1(torch_r['seconds'], 0)} s) | {f1(tpf, 2)} | 1.00× |"
        )
        il = interleaved(res)
        for k in MODES:
            if k in il:
                fr = il[k]["ms"]
                add(
                    f"| Rust {MODE_LABEL[k]}, streamed between the PyTorch windows (median of {il[k]['windows']} "
                    f"steady windows) | {f1(fr / 1e3, 2)} | {f1(tpf / (fr / 1e3), 2)}× |"
                )
        for k in MODES:
            fr = d["times"][k].get("frame")
            if fr:
                add(
                    f"| Rust {MODE_LABEL[k]} (criterion steady state, bench step) | {f1(fr / 1e3, 2)} | {f1(tpf / (fr / 1e3), 2)}× |"
                )
        for k in MODES:
            r = res.get("rss", {}).get(k)
            if r:
                w = r["run"]["wall_seconds"]
                n = r["run"]["frames"]
                add(
                    f"| Rust {MODE_LABEL[k]} `wint3r reconstruct`, {n} frames incl. load and end padding ({f1(w, 0)} s) | {f1(w / n, 2)} | {f1(tpf / (w / n), 2)}× |"
                )
        add("")
    else:
        add("Not measured in this run.")
        add("")

    return L


def _memory(v: View) -> list[str]:
    env = v.env
    soak = v.soak
    rss = v.rss
    L: list[str] = []
    add = L.append
    add("## Memory")
    add("")
    if rss:
        add(
            f"`target/release/wint3r reconstruct samples/scene --models DIR --skip-hash-check --outputs run` "
            f"({env['threads']} threads), peak resident set from {rss['fp32']['how']}:"
        )
        add("")
        add(
            "| model | files | peak RSS | frames | windows | wall s | encoder s | decoder s | point head s | camera head s | other stages |"
        )
        add(
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"
        )
        for k in MODES:
            r = rss.get(k)
            if not r:
                continue
            run_ = r["run"]
            st = run_["stage_seconds"]
            other = ", ".join(f"{n} {v:.2f}" for n, v in st.items() if n not in STAGES)
            add(
                f"| {env['models'][k]} | {size(r['model_bytes'])} | {size(r['max_rss_kib'] * 1024)} | "
                f"{run_['frames']} | {run_['windows']} | {f1(run_['wall_seconds'], 1)} | {f1(st.get('encoder'), 2)} | "
                f"{f1(st.get('decoder_step'), 2)} | {f1(st.get('point_head'), 2)} | {f1(st.get('camera_head'), 2)} | {other or '–'} |"
            )
        add("")
        add(
            "Stage seconds are from the run's `run.json` (time inside `Session::run` per graph, and the CLI's own stages)."
        )
        add("")
    if soak:
        layers, heads, hd = cache_layout(soak)
        per_slot = 2 * layers * heads * hd * 4
        growth_kib = (soak["rss_end_kib"] - soak["rss_at_kib"]) / (
            soak["frames"] - soak["at"]
        )
        cache_per_frame = 2 * per_slot
        add(
            f"Soak (`examples/soak.rs`): {soak['frames']:,} generated frames of {soak['width']}×{soak['height']} "
            f"streamed through `onnx/tiny`, results dropped, VmRSS from `/proc/self/status` "
            f"({f1(soak['wall_seconds'], 0)} s):"
        )
        add("")
        add("| | |")
        add("| --- | --- |")
        add(
            f"| VmRSS at frame {soak['at']} / {soak['frames']} | {soak['rss_at_kib'] / 1024:.1f} MiB / {soak['rss_end_kib'] / 1024:.1f} MiB |"
        )
        add(
            f"| growth | {growth_kib:.1f} KiB/frame = {growth_kib * 1024 / 1e6:.4f} MB/frame |"
        )
        add(
            f"| camera cache, documented | 2 × {layers} layers × {heads} heads × {hd} head_dim × 4 B = {per_slot:,} B/slot "
            f"(Rust reports {soak['cache_bytes_per_slot']:,}), 2 slots/frame = {cache_per_frame / 1024:.1f} KiB/frame |"
        )
        add(
            f"| camera cache share of the growth | {pct(cache_per_frame / 1024 / growth_kib if growth_kib > 0 else None)} |"
        )
        add(
            f"| cache at the end | {soak['cache_slots']:,} slots, {soak['cache_bytes'] / 2**20:.1f} MiB allocated (capacity grows by a quarter) |"
        )
        add("")
        pts = ", ".join(
            f"{s['frames']}: {s['rss_kib'] / 1024:.1f}"
            for s in soak["samples"][:: max(1, len(soak["samples"]) // 10)]
        )
        add(f"VmRSS (MiB) by frame: {pts}.")
        add("")
        blocks = soak.get("blocks") or []
        if len(blocks) >= 2:
            add(soak_blocks(blocks, per_slot))
            add("")

    return L


# The runs of step `open`, in order, and what each is.
OPEN_RUNS = (
    ("first", "first (cache empty)"),
    ("later", "later (from the cache)"),
    ("no_cache", "`--no-cache`"),
)


def median_range(x: dict, k: str, show) -> str:
    """A record's median of `k` (`open_time.summarise`), with the range over its rounds where
    there were several, each value through `show`."""
    got = [s[k] for s in x.get("samples") or [] if s.get(k) is not None]
    if len(got) < 2:
        return show(x[k])
    low, high = show(min(got)), show(max(got))
    unit = high.rpartition(" ")[2] if " " in high else None
    if unit and low.endswith(" " + unit):
        low = low.removesuffix(" " + unit)  # one unit for the range: 4.69–5.00 GiB
    return f"{show(x[k])} ({low}–{high})"


def _first_frame(v: View) -> list[str]:
    runs = v.open
    if not runs:
        return []
    env = v.env
    first = next(iter(runs.values()))
    rounds = len(first["first"].get("samples") or [None])
    window = v.cfg["window_size"]

    def secs(t):
        return f1(t, 2)

    def rss(kib):
        return size(kib * 1024)

    L: list[str] = []
    add = L.append
    add("## Time to the first frame")
    add("")
    add(
        f"`target/release/wint3r reconstruct samples/scene --models DIR --max-frames {window} --outputs run` "
        f"({env['threads']} threads), each run a fresh process: a user's first run, whose cache of optimised "
        "graphs is empty (every graph is optimised and saved, then opened from what was saved), a later run "
        "(the graphs from that cache, their weights memory-mapped) and one without the cache. From each "
        "run's `run.json`: the model's open (the sessions, built at once where every graph comes from the "
        "cache, is saved to it or keeps its weights in a file beside it, else one after another, and the "
        "files' sha256 check) and the time from the run's start "
        f"to its first frame written; peak RSS from {first['first']['how']}."
        + (
            f" Each figure is the median of {rounds} rounds (every mode's three runs once per round, "
            "each round with an empty cache), its range in brackets."
            if rounds > 1
            else ""
        )
    )
    add("")
    add(
        "| model | run | open s | sessions s | sha256 check | first frame s | peak RSS | graphs from the cache |"
    )
    add("| --- | --- | ---: | ---: | --- | ---: | ---: | --- |")
    for k in MODES:
        r = runs.get(k)
        if not r:
            continue
        for name, label in OPEN_RUNS:
            x = r.get(name)
            if not x:
                continue
            h = x.get("hash") or {}
            check = (
                f"{h.get('mode', '?').replace('_', ' ')}: {h.get('hashed', 0)} hashed, "
                f"{h.get('remembered', 0)} remembered"
            )
            graphs = x.get("graphs") or {}
            hits = sum(g.get("cache") == "hit" for g in graphs.values())
            saved = sum(bool(g.get("written")) for g in graphs.values())
            ov = sum(g.get("cache") == "openvino" for g in graphs.values())
            cached = f"{hits} of {len(graphs)}" + (f", {saved} saved" if saved else "")
            if ov:
                cached = f"OpenVINO's own, {ov} of {len(graphs)}"
            elif k == "bf16":
                cached = "none: OpenVINO compiles each graph at open"
            add(
                f"| {env['models'][k]} | {label} | {median_range(x, 'open_s', secs)} | {median_range(x, 'sessions_s', secs)} | "
                f"{check} | {median_range(x, 'first_frame_s', secs)} | {median_range(x, 'max_rss_kib', rss)} | {cached} |"
            )
    add("")
    ratios = [
        f"{env['models'][k]} {f1(r['later']['open_s'] / r['first']['open_s'], 2)}×"
        for k, r in runs.items()
        if r.get("first", {}).get("open_s")
        and r.get("later", {}).get("open_s") is not None
    ]
    if ratios:
        add(f"A later open takes, of the first one's time: {', '.join(ratios)}.")
        add("")
    return L


def _orchestration(v: View) -> list[str]:
    env = v.env
    orch = v.orch
    rss = v.rss
    L: list[str] = []
    add = L.append
    if orch:
        add("## Orchestration")
        add("")
        add(
            "Printed by the bench (`<model>/orchestration_share`): one fresh stream of 8 frames (3 windows incl. "
            "the end), wall time minus time inside `Session::run`, ÷ wall time. It counts everything the runtime "
            "does around the graphs: stacking window inputs, copying outputs out of ONNX Runtime, the camera "
            "cache append, the merge."
        )
        add("")
        for k, o in orch.items():
            add(f"- {env['models'][k]}: {o['percent']:.3f}% of {o['seconds']:.1f} s")
        for k in MODES:
            r = rss.get(k)
            if r:
                st = r["run"]["stage_seconds"]
                inside = sum(st.get(s, 0.0) for s in STAGES)
                add(
                    f"- `wint3r reconstruct` {env['models'][k]}: {inside:.1f} s inside the graphs of "
                    f"{r['run']['wall_seconds']:.1f} s wall ({pct(1 - inside / r['run']['wall_seconds'], 2)} outside, "
                    "incl. model load, image decoding and writing)"
                )
        add("")

    return L


def _size(v: View) -> list[str]:
    res = v.res
    cfg = v.cfg
    L: list[str] = []
    add = L.append
    sized = res.get("size") or {}
    if sized:
        add("## Lower resolution (`--size`)")
        add("")
        add(
            "`wint3r reconstruct samples/scene --size N` (8 frames of 640×480; the buckets scale with the long "
            "edge): time inside the four graphs from run.json ÷ 8 frames (the first window and the end "
            "included), the sizes of a mode run back to back. Wall time adds the model load (the OpenVINO "
            "compilation included) and the image decoding."
        )
        add("")
        add(
            "| mode | `--size` | model image | pixels | graph time per frame | speed-up vs 512 | wall | load |"
        )
        add("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |")
        for key, runs in sized.items():
            base = next((r for r in runs if r["size"] == 512), None)
            for r in runs:
                w, h = r["model_size"]
                per = r["graph_seconds"] / max(r["frames"], 1)
                sp = base["graph_seconds"] / r["graph_seconds"] if base else None
                add(
                    f"| {MODE_LABEL[key]} | {r['size']} | {w}×{h} | {w * h:,} | {per:.2f} s | "
                    f"{f1(sp, 2, '×') if sp else '–'} | {r['wall_seconds']:.1f} s | {r['load']:.1f} |"
                )
        add("")
        for key, runs in sized.items():
            base = next((r for r in runs if r["size"] == 512), None)
            if not base:
                continue
            per_stage = "; ".join(
                f"{r['size']}: "
                + ", ".join(
                    f"{g} {base['stage_seconds'][g] / r['stage_seconds'][g]:.2f}×"
                    for g in STAGES
                    if r["stage_seconds"].get(g) and base["stage_seconds"].get(g)
                )
                for r in runs
                if r is not base
            )
            add(f"- {MODE_LABEL[key]}, speed-up per stage vs 512: {per_stage}.")
        add("")
        add(
            f"The state tokens ({cfg['state_size']:,}) do not shrink with the image, and the camera head "
            "sees one token per frame whatever the size. The quality side of the trade cannot be measured "
            "here: these weights are random, and the released checkpoint was trained at 512 (upstream's "
            "only size with a checkpoint), so its accuracy at a lower size is unknown until checked on real "
            "frames with the real weights."
        )
        add("")

    return L


def _levers(v: View) -> list[str]:
    res = v.res
    d = v.d
    t32 = v.t32
    orch = v.orch
    L: list[str] = []
    add = L.append
    opt = res.get("levers", {}).get("optimizer")
    levers: list[str] = []
    if opt:
        changes = ", ".join(f"{k} {a} → {b}" for k, (a, b) in opt["op_changes"].items())
        med = opt["median_s"]
        gain = "no gain" if opt["ratio"] > 0.98 else f"{1 / opt['ratio']:.2f}× faster"
        levers.append(
            f"- **ONNX Runtime's transformer optimizer** (`onnxruntime.transformers.optimizer`, `vit`, its "
            f"own fusions only) on the fp32 `{opt['graph']}`: the nodes it changed: {changes or 'none'}. "
            "That is bias + GELU, which ONNX Runtime's session optimizer fuses itself at load; the graph "
            "already has the opset-23 `Attention` op and `LayerNormalization` (the optimizer's statistics "
            "count those as its fusions too). Both files, each in a session at `ORT_ENABLE_ALL`, "
            f"{opt['repeats']} interleaved runs at load {opt['load']:.1f}: {med['exported'] * 1e3:,.0f} ms "
            f"exported, {med['optimized'] * 1e3:,.0f} ms optimized ({opt['ratio']:.3f}×), max |difference| "
            f"{opt['max_abs_diff']:.1e}. Not kept: {gain}."
        )
    if orch:
        worst = max(orch.values(), key=lambda v: v["percent"])
        levers.append(
            "- **Preallocated, reused output buffers** (ONNX Runtime I/O binding): every output copy is inside "
            f"the orchestration share above, at most {worst['percent']:.2f}% of wall time, so reused buffers "
            "could save no more than that. Not done."
        )
    lost = d["lost_ms_per_frame_fp32"]
    if lost and t32.get("frame"):
        # Overlapping stages on the same two cores only splits them; it can win back at most the
        # time the stages spend below the GEMM rate.
        below = {s: v for s, v in lost.items() if v > 0}
        levers.append(
            "- **Encoding the next frames while the decoder runs**: every fp32 stage already keeps both "
            "cores busy, and running two at once only splits them between the two. What overlap could win "
            "back is at most the time stages spend below the GEMM rate (Why, in numbers): "
            + (", ".join(f"{s} {v:,.0f} ms" for s, v in below.items()) or "none")
            + f" per frame, {pct(sum(below.values()) / t32['frame'], 1)} of the {t32['frame'] / 1e3:.2f} s "
            "steady state. Not done."
        )
    if levers:
        add("## Levers measured and not kept")
        add("")
        L.extend(levers)
        add("")

    return L


def _int8(v: View) -> list[str]:
    res = v.res
    name8 = v.name8
    L: list[str] = []
    add = L.append
    add("## int8")
    add("")
    cov = res.get("coverage")
    if cov:
        add(
            "What the quantization (`wint3r_export.quantize`) turned into integer products, per graph of "
            f"`{name8}` (counted in the ONNX files):"
        )
        add("")
        add(
            "| graph | scheme | quantized MatMuls | float MatMuls | of them on constant weights | convs int8 / float | file int8 / fp32 |"
        )
        add("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
        for r in cov:
            add(
                f"| {r['graph']} | `{r.get('scheme', 'fp32' if r['graph'] == 'point_head' else 'dynamic')}` | {r['quantized']} | {r['float_matmul']} | "
                f"{r['float_matmul_on_weights']} | {r.get('conv_int8', 0)} / {r['conv']} | "
                f"{r['bytes_int8'] / 2**20:,.0f} / {r['bytes_fp32'] / 2**20:,.0f} MiB |"
            )
        add("")
        add(
            "“On constant weights” are float MatMuls whose B input is a weight (directly or through a `Transpose` of "
            "one): linear layers that stayed fp32. The rest are the attention products (activations × activations)."
        )
        add("")
    L.extend(deviation_section(res.get("verify", {}).get("int8"), "int8"))

    return L


# The outputs each stage is judged by (wint3r_export.quant_study.JUDGED).
QUANT_JUDGED = {
    "encoder": ("tokens",),
    "decoder_step": ("state_out", "feat_final", "feat_global", "camera"),
    "point_head": ("points", "conf"),
    "camera_head": ("poses", "present_keys", "present_values"),
}


def _quant_worst(row: dict, graph: str, seq: str, key: str) -> float:
    return max(
        d[key] for o, d in row["deviation"][seq].items() if o in QUANT_JUDGED[graph]
    )


def _quant(v: View) -> list[str]:
    q = v.res.get("quant")
    if not q:
        return []
    L: list[str] = []
    add = L.append
    add("## int8 recipes per stage")
    add("")
    add(
        "Every quantization scheme of `wint3r_export.quantize` on every stage (`wint3r_export.quant_study`, "
        f"step `quant`): the stage's inputs from the fp32 pipeline's second window at {q['resolution'][0]}×"
        f"{q['resolution'][1]}, for the shared room's real frames and for random frames; time = median of "
        f"{q['rounds']} interleaved rounds on the room input, {q['threads']} threads (ONNX Runtime from Python, "
        "the same library as the Rust runtime). Deviation from fp32 = max |q − fp32| / max |fp32| over the "
        "outputs the next stages read (the worst of them; median: the median element's relative error)."
    )
    add("")
    add(
        "| stage | scheme | ms | speed-up | max rel, room | max rel, random | median rel, room | file MiB | kept |"
    )
    add("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    chosen = q.get("chosen", {})
    for graph, st in q["stages"].items():
        rows = st["schemes"]
        base = rows["fp32"]["median_s"]
        for scheme, r in rows.items():
            add(
                f"| {graph} ({st['calls']}) | `{scheme}` | {f1(r['median_s'] * 1e3)} | "
                f"{f1(base / r['median_s'], 2)}× | {_quant_worst(r, graph, 'room', 'max'):.1e} | "
                f"{_quant_worst(r, graph, 'random', 'max'):.1e} | {_quant_worst(r, graph, 'room', 'median'):.1e} | "
                f"{r['bytes'] / 2**20:,.0f} | {'**kept**' if chosen.get(graph) == scheme else ''} |"
            )
    add("")
    conv = (
        "a convolution scheme (`conv-dynamic`; `conv-static`, calibrated on the room's frames, so its random "
        "column is the check on frames it did not see)"
        if "conv-static" in q["stages"].get("point_head", {}).get("schemes", {})
        else "`conv-dynamic`"
    )
    add(
        "The rule (`quant_study.choose`): per stage, the fastest scheme whose deviation (room and random) is no "
        "worse than `dynamic`'s, the per-tensor scheme of every earlier int8 release; schemes within 5% of the "
        "fastest, or within 0.5% of a whole window's fp32 time, are tied and the most accurate wins; a scheme "
        "within 25% of the fastest with at most half the winner's deviation wins instead. The point "
        f"head (fp32 in those releases) takes {conv} only where it is no worse than the worst stage kept "
        "before it. `wint3r-export quantize DIR --out DIR-int8 --recipe auto` applies the same rule on the CPU "
        "it runs on."
    )
    add("")
    e2e = q.get("end_to_end")
    if e2e:
        add(
            "Whole sequences through each recipe against fp32 (the project's streaming loop over the ONNX "
            f"graphs: {next(iter(e2e.values())).get('frames', 8)} frames each; points in world coordinates):"
        )
        add("")
        add(
            "| recipe | sequence | points max / median | confidence max / median | poses max / median | same slots |"
        )
        add("| --- | --- | --- | --- | --- | --- |")
        for name, r in e2e.items():
            for seq in ("room", "random"):
                d = r[seq]
                cells = " | ".join(
                    f"{d[k]['max']:.1e} / {d[k]['median']:.1e}"
                    for k in ("points", "conf", "poses")
                )
                add(
                    f"| {name} | {seq} | {cells} | {'yes' if d['same_slots'] else 'no'} |"
                )
        add("")
        recipe = ", ".join(
            f"{g} `{s}`" for g, s in e2e.get("chosen", {}).get("recipe", {}).items()
        )
        if recipe:
            add(f"`chosen` is {recipe}; `int8` is the earlier per-tensor recipe.")
            add("")
    att = q.get("attention")
    if att:
        add(
            "The attention products, which no recipe quantizes: one attention in int8 against ONNX Runtime's "
            "fp32 kernels, at the decoder's two self-attention sizes (random q, k, v; deviation from an exact "
            "float64 attention):"
        )
        add("")
        add(
            "| attention | variant | ms | vs fp32 MultiHeadAttention | max rel | median rel |"
        )
        add("| --- | --- | ---: | ---: | ---: | ---: |")
        for label, a in att.items():
            rows = a["variants"]
            base = rows["fp32 MultiHeadAttention"]["median_s"]
            for name, r in rows.items():
                add(
                    f"| {label}: {a['batch']} × {a['tokens']} tokens, {a['heads']} heads | {name} | "
                    f"{f1(r['median_s'] * 1e3)} | {f1(base / r['median_s'], 2)}× | "
                    f"{r['deviation']['max']:.1e} | {r['deviation']['median']:.1e} |"
                )
        add("")
    return L


def _openvino(v: View) -> list[str]:
    res = v.res
    env = v.env
    d = v.d
    g32 = v.g32
    L: list[str] = []
    add = L.append
    if "bf16" in env["models"]:
        # The bf16 units this CPU has: AMX tiles, or AVX512-BF16's dot product (AMD Zen 4 on).
        units = "AMX-BF16" if "amx_bf16" in env["cpu_flags"] else "AVX512-BF16"
        add("## OpenVINO bf16")
        add("")
        add(
            f"`{env['models']['bf16']}` is the same model exported with `--openvino`: opset 18 graphs (OpenVINO "
            "2025.4 reads no `Attention` op and fuses the attention chains itself), fp32 weights in the files, run "
            "by ONNX Runtime's OpenVINO execution provider with the CPU plugin's `INFERENCE_PRECISION_HINT` = "
            f"`bf16`, so every product runs on {units} with fp32 accumulation. The Rust runtime loads "
            f"`{repo_relative(OPENVINO_LIB)}` (ONNX Runtime {env.get('openvino_lib_version', '?')} from the "
            "`onnxruntime-openvino` wheel, `scripts/fetch-onnxruntime.sh openvino`) for it; the manifest's "
            "`provider` and `precision` say so, and a library without the provider is refused, never replaced."
        )
        add("")
        gb = d["gemm"]["bf16"]
        if gb:
            add(
                f"The same 2048³ `MatMul` graph on it runs at {f1(gb)} GFLOPS ({f1(ratio(gb, g32), 2)}× the fp32 CPU "
                "provider's): the bf16 GEMM rate used in the stage table."
            )
            add("")
        L.extend(deviation_section(res.get("verify", {}).get("bf16"), "bf16"))

    return L


def _weights(v: View) -> list[str]:
    """The weights step: the OpenVINO mode with the export's fp32 weights and with int8 ones."""
    w, env = v.res.get("weights"), v.env
    if not w:
        return []
    runs = w["runs"]
    rounds = len(runs["bf16"].get("samples") or [None])

    def secs(t):
        return f1(t, 2)

    def gib(kib):
        return f1(kib / 2**20, 2)

    labels = {"bf16": "fp32 (as exported)", "bf16_int8w": "int8, a scale per column"}
    L = [
        "## OpenVINO bf16 with int8 weights",
        "",
        (
            f"`{w['dirs']['bf16_int8w']}` is `{w['dirs']['bf16']}` rewritten by `wint3r-export int8-weights`: each "
            "`MatMul` on a constant weight of the encoder, the decoder step and the camera head reads s8 values with one "
            "scale per output column through `DequantizeLinear`; the point head (convolutions) keeps its fp32 weights. "
            "The products still run in bf16. In one run, "
            f"`target/release/wint3r reconstruct samples/scene --max-frames {w['frames']} --no-cache --outputs run` "
            f"({env['threads']} threads, a fresh process each): the open and the first frame from `run.json`, the "
            "graphs' time (its `stage_seconds`) per frame — a run that writes no point map runs no point head, whose "
            f"weights are the same fp32 in both — and peak RSS from {runs['bf16']['how']}"
            + (
                f"; medians of {rounds} interleaved rounds, the range in brackets."
                if rounds > 1
                else "."
            )
        ),
        "",
        "| weights | files | open s | first frame s | graphs s per frame | peak RSS GiB |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for k in ("bf16", "bf16_int8w"):
        x = runs[k]
        L.append(
            f"| {labels[k]} | {size(w['bytes'][k])} | {median_range(x, 'open_s', secs)} | {median_range(x, 'first_frame_s', secs)} | "
            f"{median_range(x, 'stage_s_per_frame', secs)} | {median_range(x, 'max_rss_kib', gib)} |"
        )

    def paired(k: str) -> str:
        """The median of the rounds' own ratios: both directories ran in each round, one after
        the other, so a round's ratio is free of the machine's drift between rounds."""
        pairs = zip(
            runs["bf16"].get("samples") or [runs["bf16"]],
            runs["bf16_int8w"].get("samples") or [runs["bf16_int8w"]],
        )
        got = [ratio(y[k], x[k]) for x, y in pairs if x.get(k) and y.get(k) is not None]
        if not got:
            return "n/a"
        if len(got) < 2:
            return f"{f1(got[0], 2)}×"
        return f"{f1(statistics.median(got), 2)}× ({f1(min(got), 2)}–{f1(max(got), 2)})"

    L.append(
        f"| int8 ÷ fp32{', per round' if rounds > 1 else ''} | {f1(w['bytes']['bf16_int8w'] / w['bytes']['bf16'], 2)}× | "
        f"{paired('open_s')} | {paired('first_frame_s')} | {paired('stage_s_per_frame')} | {paired('max_rss_kib')} |"
    )
    L.append("")
    if rounds > 1:
        L += [
            (
                "The ratios are the median of each round's own (both directories ran in every round, one after "
                "the other), the range in brackets."
            ),
            "",
        ]
    ver = w.get("verify") or {}
    if ver.get("bf16") and ver.get("bf16_int8w"):
        fp, q = (
            deviation_table(ver["bf16"]["rows"]),
            deviation_table(ver["bf16_int8w"]["rows"]),
        )
        L += [
            (
                "Deviation from the fp32 PyTorch model, each directory's `verify --quick` in this run (max |Δ| / max "
                "|ref|, the worst row; sequences: the streaming loop at 96×64, N = 1…8):"
            ),
            "",
            "| output | fp32 weights | int8 weights | int8 ÷ fp32 |",
            "| --- | ---: | ---: | ---: |",
        ]
        for name in (n for n in q if n in fp):
            L.append(
                f"| {name} | {fp[name][0]:.2e} | {q[name][0]:.2e} | {f1(ratio(q[name][0], fp[name][0]), 2)}× |"
            )
        L.append("")
    room, acc = w.get("room"), v.res.get("accuracy", {}).get("bf16")
    if room:
        L += [
            (
                "The shared room (8 frames, `--no-edge-filter`) in the OpenVINO mode with each kind of weights, "
                "scored by `wint3r eval` against the fp32 CPU mode's run of the accuracy step (as in *What the "
                "reduced precisions change in the answer*):"
            ),
            "",
            "| weights | ATE rmse | Sim(3) scale | RPE trans rmse | RPE rot rmse (deg) | depth Abs Rel | cloud accuracy |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        for label, x in (
            (f"fp32 (`{w['dirs']['bf16']}`, the accuracy step's run)", acc),
            (f"int8 (`{w['dirs']['bf16_int8w']}`)", room),
        ):
            if not x:
                continue
            dep = x["depth"] or {}
            cloud = "–" if x["accuracy"] is None else f"{x['accuracy']:.3g}"
            L.append(
                f"| {label} | {x['ate_rmse']:.3g} | {x['scale']:.4f} | {x['rpe_trans_rmse']:.3g} | "
                f"{x['rpe_rot_deg_rmse']:.3g} | {dep.get('abs_rel', float('nan')):.3g} | {cloud} |"
            )
        L.append("")
    return L


def _ov_kernels(v: View) -> list[str]:
    return ov_kernels_section(v.res)


def _accuracy(v: View) -> list[str]:
    """The accuracy step: each reduced precision's output scored against fp32's."""
    acc, env = v.res.get("accuracy"), v.env
    if not acc:
        return []
    out = [
        "## What the reduced precisions change in the answer",
        "",
        (
            f"`wint3r eval --run room-MODE --gt room-fp32` on the shared room (8 frames, `--no-edge-filter`), on "
            f"{env['cpu']} ({', '.join(env['cpu_flags'])}): each mode's reconstruction scored against fp32's own, "
            "the metrics of the README's *Scoring a run* (Sim(3) alignment; depth after one per-sequence median "
            "scale). Zero would be fp32's answer exactly."
        ),
        "",
        "| mode | ATE rmse | (fp32 extent) | Sim(3) scale | RPE trans rmse | RPE rot rmse (deg) | depth Abs Rel | δ < 1.25 | cloud accuracy |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for key, a in acc.items():
        dep = a["depth"] or {}
        cloud = "–" if a["accuracy"] is None else f"{a['accuracy']:.3g}"
        out.append(
            f"| {MODE_LABEL[key]} | {a['ate_rmse']:.3g} | {a['extent']:.3g} | {a['scale']:.4f} | "
            f"{a['rpe_trans_rmse']:.3g} | {a['rpe_rot_deg_rmse']:.3g} | {dep.get('abs_rel', float('nan')):.3g} | "
            f"{dep.get('delta_1_25', float('nan')):.4f} | {cloud} |"
        )
    out.append("")
    return out


def _profiles(v: View) -> list[str]:
    res = v.res
    env = v.env
    cfg = v.cfg
    L: list[str] = []
    add = L.append
    profs = res.get("profile", {}).get("profiles", [])
    if profs:
        add("## Profiles")
        add("")
        add(
            "ONNX Runtime's per-node profiler (`SessionOptions.enable_profiling`, Python onnxruntime, same graph file, "
            f"{env['threads']} threads, {WIDTH}×{HEIGHT} inputs), one warm-up run then "
            f"{profs[0]['runs']} profiled runs; kernel time per op type per run. GFLOPS from the node shapes "
            "(matmul-like ops and convolutions only)."
        )
        add("")
        for p in profs:
            add(f"### {p['why']}: `{p['graph']}`{pool_label(p, ' (pool {})')}")
            add("")
            add(
                f"`{Path(p['model_dir']).name}/{p['graph']}`: {f1(p['model_run_ms'], 1)} ms per run under the profiler "
                f"({f1(p['node_ms_per_run'], 1)} ms in kernels). FLOPs of its matmul, attention and conv nodes from their "
                f"profiled shapes: {f1(sum(o['gflop_per_run'] for o in p['ops']), 1)} GFLOP per run; the formulas "
                f"below give {f1(flops(cfg, HEIGHT, WIDTH, p['pool'])[p['graph']] / 1e9, 1)}."
            )
            add("")
            add("| op type | ms/run | share | nodes/run | GFLOP/run | GFLOPS |")
            add("| --- | ---: | ---: | ---: | ---: | ---: |")
            for o in p["ops"][:12]:
                add(
                    f"| {o['op']} | {f1(o['ms_per_run'], 1)} | {pct(o['share'])} | {f1(o['nodes_per_run'], 0)} | "
                    f"{f1(o['gflop_per_run'], 1) if o['gflop_per_run'] else '–'} | {f1(o['gflops']) if o['gflops'] else '–'} |"
                )
            rest = p["ops"][12:]
            if rest:
                add(
                    f"| {len(rest)} other op types | {f1(sum(o['ms_per_run'] for o in rest), 1)} | {pct(sum(o['share'] for o in rest))} | | | |"
                )
            add("")

    return L


def _flops(v: View) -> list[str]:
    cfg = v.cfg
    d = v.d
    f = v.f
    per_window = v.per_window
    L: list[str] = []
    add = L.append
    add("## FLOPs per stage")
    add("")
    add(
        "Counted from the manifest's dims, 2 flops per multiply-add: linear layers, attention QKᵀ and AV, "
        "convolutions including the transposed ones. **Not counted**: LayerNorm/GroupNorm, softmax, GELU/ReLU/SiLU, "
        "RoPE and its float16 casts, the bilinear resize, exp, residual adds and other elementwise work."
    )
    add("")
    p = cfg["patch_size"]
    P = (HEIGHT // p) * (WIDTH // p)
    add(
        f"Symbols: P = (H/{p})(W/{p}) = {P} tokens per frame; E = enc_dim = {cfg['enc_dim']}, L_e = enc_depth = "
        f"{cfg['enc_depth']}; D = dec_dim = {cfg['dec_dim']}, L_d = dec_depth = {cfg['dec_depth']}, S = state_size = "
        f"{cfg['state_size']}, T = 4(1+P) = {4 * (1 + P)} window tokens; r = mlp_ratio = {cfg['mlp_ratio']}; "
        f"C = cam_dim = {cfg['cam_dim']}, I = cam_iters = {cfg['cam_iters']}, L_c = cam_depth = {cfg['cam_depth']}, "
        f"n = 4 new camera tokens; Cp = pts_proj_dim = {cfg['pts_proj_dim']}, c_k = pts_upsample = "
        f"{cfg['pts_upsample']}, n_k = (2ᵏ·H/{p})(2ᵏ·W/{p}) pixels at stage k, R = pts_res_blocks = "
        f"{cfg['pts_res_blocks']}, C_l = pts_last_conv = {cfg['pts_last_conv']}, F = 4 frames, H×W = {HEIGHT}×{WIDTH}."
    )
    add("")
    terms = flop_terms(cfg, HEIGHT, WIDTH, 8)
    titles = {
        "encoder": "encoder (per frame)",
        "decoder_step": "decoder step (per window: image branch + state branch per layer)",
        "point_head": "point head (per window of 4 frames)",
        "camera_head": "camera head (per window, pool = 8 past slots; 512: "
        f"{d['flops_cam'][512] / 1e9:.2f}, 4096: {d['flops_cam'][4096] / 1e9:.2f} GFLOP)",
    }
    for s in STAGES:
        add(f"**{titles[s]}** — {f[s] / 1e9:,.1f} GFLOP")
        add("")
        add("| term | formula | GFLOP |")
        add("| --- | --- | ---: |")
        for label, formula, flop in terms[s]:
            add(f"| {label} | {formula} | {flop / 1e9:,.2f} |")
        add("")
    add(
        f"Per new frame in steady state: encoder + (decoder + point head + camera head) / {per_window} = "
        f"**{d['flops_frame'] / 1e9:,.1f} GFLOP**. (The PyTorch reference encodes every frame twice — "
        "each window re-encodes its overlap — so it does more work per frame than this.)"
    )
    add("")

    return L


def _reproduce(v: View) -> list[str]:
    res = v.res
    L: list[str] = []
    add = L.append
    add("## How to reproduce")
    add("")
    add("```sh")
    add(
        ".venv/bin/python -m wint3r_export.cli export --random-init 0 --config full --out models/full  # once, ~5 min"
    )
    add(
        "make bench-report        # quantizes models/full-int8 if missing, measures everything, rewrites this section"
    )
    add(
        "# the OpenVINO bf16 mode is measured when models/full-openvino exists: add --openvino to the export"
    )
    add("```")
    add("")
    add(
        "`make bench-report` runs `python -m perf_report` (`scripts/perf_report/`): it builds the release binary, the benches and "
        "`examples/soak.rs`; measures the GEMM graphs; runs `WINT3R_BENCH_MODELS=models/full:models/full-int8 "
        f"WINT3R_BENCH_SECS={res['args']['bench_secs']} cargo bench --bench stages` (and for models/full-openvino "
        "a second time with `ORT_DYLIB_PATH` naming the OpenVINO library and `WINT3R_BENCH_TINY=0`), reads the "
        "bench's results document (`WINT3R_BENCH_JSON`) and each bench's "
        "`target/criterion/<model>/<bench>/new/estimates.json` (`median.point_estimate`); runs the soak (`--json`), "
        "`wint3r reconstruct` under `/usr/bin/time -v`, the PyTorch reference, `wint3r_export.cli verify "
        "models/full-int8 --quick` (and models/full-openvino, with `PYTHONPATH=.cache/onnxruntime-openvino`) and "
        "the profiles; then rewrites this CPU class's section of docs/performance.md (and, for the full "
        "model, its row of the README's Performance table), keeping the other classes'. Raw results are kept in "
        "`target/perf-report/results.json` (a versioned `wint3r.perf-results` document); `--render-only` rewrites the markdown from "
        "them and `--only STEP,...` re-measures some steps (`--help` lists them and the knobs: threads, PyTorch "
        "frames, soak frames, criterion time)."
    )
    add("")
    add(
        "Individual pieces: `make bench` (tiny benches only); `cargo run --release --example soak -- --frames 10000`; "
        "`target/release/wint3r reconstruct samples/scene --models models/full --out /tmp/o --skip-hash-check "
        "--outputs run`."
    )
    add("")
    return L


def _not_measured(v: View) -> list[str]:
    errors = v.res.get("errors")
    if not errors:
        return []
    return ["## Not measured", "", *(f"- {k}: {e}" for k, e in errors.items()), ""]


# A class section's parts, in order. Each takes the View and returns its lines (nothing when its
# step's results are missing); a new one, such as a section from a new results key, is one
# function listed here at its place (`section` demotes and tags its headings).
SECTIONS = (
    _setup,
    _targets,
    _stages,
    _gemm,
    _pytorch,
    _memory,
    _first_frame,
    _orchestration,
    _size,
    _levers,
    _int8,
    _quant,
    _openvino,
    _weights,
    _ov_kernels,
    _accuracy,
    _profiles,
    _flops,
    _reproduce,
    _not_measured,
)


def cache_layout(soak: dict) -> tuple[int, int, int]:
    """The camera cache's (layers, heads, head_dim) the soak ran with; results written before
    the soak recorded them (it streamed onnx/tiny) take them from that manifest."""
    if "cache_layers" in soak:
        return soak["cache_layers"], soak["cache_heads"], soak["cache_head_dim"]
    c = json.loads((REPO / "onnx" / "tiny" / "manifest.json").read_text())["config"]
    return (
        c["cam_iters"] * c["cam_depth"],
        c["cam_heads"],
        c["cam_dim"] // c["cam_heads"],
    )


GEMM_WHEN = {"start": "before the bench", "end": "after the PyTorch run"}


def load_control(res: dict) -> str | None:
    """The point head is the same file in both directories: its time ratio is load drift."""
    sha = res["env"].get("graph_sha256", {})
    a, b = sha.get("fp32", {}).get("point_head"), sha.get("int8", {}).get("point_head")
    if a is None or a != b:
        return None
    a = stage_times(res, "fp32").get("point_head")
    b = stage_times(res, "int8").get("point_head")
    if not a or not b:
        return None
    return (
        f"**Load control:** the point head is the same file in both directories (same sha256), so its "
        f"fp32 ÷ int8 time ratio, {a / b:.2f}×, measures how much the machine's load changed between "
        "the two halves of the bench run (1.00× = none); int8 speed-ups above are off by about that factor."
    )


def pool_label(p: dict, fmt: str) -> str:
    return fmt.format(p["pool"]) if p["graph"] == "camera_head" else ""


def deviation_table(rows: list[dict]) -> dict[str, tuple[float, str]]:
    """Max relative error per output, sequences and single graphs apart."""
    out: dict[str, tuple[float, str]] = {}
    for r in rows:
        if r["output"] == "slots":
            continue
        seq = r["check"].startswith("sequence")
        key = f"{r['output']} ({'sequence' if seq else r['check'].split()[0]})"
        if key not in out or r["rel"] > out[key][0]:
            out[key] = (r["rel"], r["check"])
    return dict(
        sorted(out.items(), key=lambda kv: (not kv[0].endswith("(sequence)"), kv[0]))
    )


def deviation_section(ver: dict | None, key: str) -> list[str]:
    """The verify table of one reduced-precision mode."""
    if not ver:
        return []
    env = f"PYTHONPATH={ver['pythonpath']} " if ver.get("pythonpath") else ""
    out = [
        (
            f"Deviation from the fp32 PyTorch model: `{env}.venv/bin/python -m {ver['command']}` "
            f"({f1(ver['seconds'] / 60, 1)} min):"
        ),
        "",
        "| output | max relative error (max \\|Δ\\| / max \\|ref\\|) | where |",
        "| --- | ---: | --- |",
    ]
    for out_name, (rel, where) in deviation_table(ver["rows"]).items():
        out.append(f"| {out_name} | {rel:.2e} | {where} |")
    out += [
        "",
        (
            f"Sequences are the streaming loop over the {MODE_LABEL[key]} ONNX graphs against the fp32 "
            "PyTorch oracle (random weights, 96×64 frames, N = 1…8); graph rows are single graphs at small "
            "shapes."
        ),
        "",
    ]
    return out


def deviation_summary(res: dict, key: str) -> dict[str, float]:
    rows = res.get("verify", {}).get(key, {}).get("rows", [])
    out: dict[str, float] = {}
    for r in rows:
        if r["check"].startswith("sequence") and r["output"] in (
            "points_local",
            "conf",
            "poses",
        ):
            name = "points" if r["output"] == "points_local" else r["output"]
            out[name] = max(out.get(name, 0.0), r["rel"])
    return out


POINTS_LIMIT = 5e-2  # target: int8's max relative deviation from fp32 on points
CAM_POOLS = (8, 512, 4096)  # the camera head benches' cached slots
CAM_KEYS = {8: "camera_head", 512: "camera_head_512", 4096: "camera_head_4096"}


def points_deviation(res: dict, key: str) -> tuple[float, str] | None:
    """A mode's largest max relative deviation from fp32 on points over the sequences of its
    verify run, and where (output, check)."""
    rows = [
        r
        for r in res.get("verify", {}).get(key, {}).get("rows", [])
        if r["check"].startswith("sequence")
        and r["output"] in ("points_local", "points_world")
    ]
    if not rows:
        return None
    r = max(rows, key=lambda r: r["rel"])
    return r["rel"], f"{r['output']}, {r['check']}"


def torch_work(res: dict, d: dict) -> float | None:
    """FLOPs per frame of the PyTorch loop: every window encodes its frames, then the decoder
    and the point head (its camera head, < 1%, left out)."""
    torch_r = res.get("torch")
    if not torch_r or not torch_r.get("frames"):
        return None
    f = d["flops"]
    win = res["config"]["window_size"]
    return (
        torch_r["windows"]
        * (win * f["encoder"] + f["decoder_step"] + f["point_head"])
        / torch_r["frames"]
    )


def cache_bytes(cfg: dict, pool: int) -> int:
    """The camera cache at `pool` slots: keys and values, f32, of every layer of every
    refinement iteration; the camera head reads all of it once per window."""
    return pool * 2 * cfg["cam_iters"] * cfg["cam_depth"] * cfg["cam_dim"] * 4


def read_rate(res: dict) -> float | None:
    """The memory read rate measured with the GEMM graphs (GB/s, median of the runs)."""
    reads = [
        g["read"]["gbps"] for g in res.get("gemm", {}).get("runs", []) if g.get("read")
    ]
    return statistics.median(reads) if reads else None


def cache_growth(res: dict, d: dict) -> dict[str, list[tuple[int, float, int]]]:
    """Per mode, for each pool above 8 measured: (pool, ms over pool 8, cache bytes over pool 8)."""
    out = {}
    for k in MODES:
        t = d["times"][k]
        rows = [
            (
                p,
                t[CAM_KEYS[p]] - t["camera_head"],
                cache_bytes(res["config"], p) - cache_bytes(res["config"], 8),
            )
            for p in CAM_POOLS[1:]
            if t.get(CAM_KEYS[p]) and t.get("camera_head")
        ]
        if rows:
            out[k] = rows
    return out


def soak_blocks(blocks: list[dict], per_slot: int) -> str:
    """Time per frame along the soak, per block, and first block against last."""
    intro = (
        f"Time per frame along the stream, per block of {blocks[0]['frames']:,} frames (wall time of "
        "`push`, split into the camera head, the other three graphs and the time outside the graphs):"
    )
    L = [
        intro,
        "",
        "| frames | ms/frame | camera head | other graphs | outside graphs | cache slots at the end |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for b in blocks:
        L.append(
            f"| {b['first_frame']:,}–{b['first_frame'] + b['frames']:,} | {b['ms_per_frame']:.2f} | "
            f"{b['camera_head_ms_per_frame']:.2f} | {b['other_graphs_ms_per_frame']:.2f} | "
            f"{b['outside_graphs_ms_per_frame']:.3f} | {b['cache_slots']:,} |"
        )
    a, z = blocks[0], blocks[-1]

    def change(k: str) -> str:
        if not a[k]:
            return "–"
        return f"{a[k]:.2f} → {z[k]:.2f} ms ({z[k] / a[k]:.2f}×)"

    # Camera head ms/frame against the mean number of cached slots over each block.
    slots = [
        b["cache_slots"] - b["frames"] for b in blocks
    ]  # two slots per frame: the mean
    cam = [b["camera_head_ms_per_frame"] for b in blocks]
    slope = (cam[-1] - cam[0]) / max(slots[-1] - slots[0], 1) * 1000
    other = z["other_graphs_ms_per_frame"] / a["other_graphs_ms_per_frame"]
    other_txt = (
        "stay flat (within 5%)"
        if other <= 1.05
        else f"took {other:.2f}× as long in the last block (machine load; their inputs do not change)"
    )
    summary = (
        f"First block against last: per frame {change('ms_per_frame')}; the encoder, decoder step "
        f"and point head {change('other_graphs_ms_per_frame')}, which {other_txt}; outside the graphs "
        f"{change('outside_graphs_ms_per_frame')}; the camera head {change('camera_head_ms_per_frame')}, "
        f"about {slope:.2f} ms per frame more for every 1,000 cached slots. The camera head is the model's "
        "attention over every earlier window (block-causal, two slots per frame): its cost is its fixed "
        f"work plus one read of the cache ({per_slot:,} B per slot), which grows with the stream by design."
    )
    L += ["", summary]
    return "\n".join(L)


def speedup_line(d: dict, key: str, tail: str) -> str:
    """Each stage's speed-up of mode `key` over fp32, and its GEMM graph's."""
    t32, t = d["times"]["fp32"], d["times"][key]
    sp = ", ".join(f"{s} {f1(ratio(t32.get(s), t.get(s)), 2)}×" for s in STAGES)
    gemm = f1(ratio(d["gemm"][key], d["gemm"]["fp32"]), 2)
    return f"- {MODE_LABEL[key]} speed-up per stage: {sp}; the {key} GEMM graph is {gemm}× the fp32 one. {tail}"


def why_section(res: dict, d: dict) -> str:
    """Where targets are missed: the numbers that say why."""
    L = []
    g32 = d["gemm"]["fp32"]
    t32, t8 = d["times"]["fp32"], d["times"]["int8"]
    f = d["flops"]
    lost = d["lost_ms_per_frame_fp32"]
    frame = t32.get("frame")
    if g32 and frame and lost:
        per_window = res["config"]["window_size"] // res["config"]["window_stride"]
        ideal = d["flops_frame"] / (g32 * 1e9) * 1e3
        L.append("### Why, in numbers")
        L.append("")
        L.append(
            f"At the fp32 GEMM rate ({g32:.1f} GFLOPS) a frame's {d['flops_frame'] / 1e9:,.0f} GFLOP would take "
            f"{ideal / 1e3:.2f} s; it takes {frame / 1e3:.2f} s. Time per frame beyond the GEMM rate, by stage "
            "(stage time × its share per frame − its FLOPs ÷ the GEMM rate):"
        )
        L.append("")
        L.append("| stage | ms per frame | at GEMM rate | beyond | fp32 rate ÷ GEMM |")
        L.append("| --- | ---: | ---: | ---: | ---: |")
        for s in STAGES:
            share = 1 if s == "encoder" else 1 / per_window
            t = t32[s] * share
            L.append(
                f"| {s} | {t:,.0f} | {f[s] * share / (g32 * 1e9) * 1e3:,.0f} | {lost[s]:,.0f} | "
                f"{pct(f[s] / (t32[s] / 1e3) / 1e9 / g32)} |"
            )
        rest = frame - sum(
            t32[s] * (1 if s == "encoder" else 1 / per_window) for s in STAGES
        )
        L.append(
            f"| steady state − sum of the stages (orchestration, cache growth, noise) | {rest:,.0f} | | | |"
        )
        L.append("")
        torch_r = res.get("torch")
        tw = torch_work(res, d)
        if tw and torch_r.get("seconds_per_frame"):
            work = tw / d["flops_frame"]
            ms32, how32 = rust_frame_ms(res, d, "fp32")
            tpf = torch_r["seconds_per_frame"]
            speed = tpf / (ms32 / 1e3)
            L.append(
                f"The PyTorch loop does {tw / 1e9:,.0f} GFLOP per frame ({torch_r['windows']} windows of "
                f"{res['config']['window_size']} encoder frames, decoder and point head, over {torch_r['frames']} "
                f"frames), this runtime {d['flops_frame'] / 1e9:,.0f}: {work:.2f}× less work, the only source of "
                f"a speed-up when both run their products at the GEMM rate; the measured speed-up is {speed:.2f}× "
                f"({how32}). PyTorch's rate: {tw / 1e9 / tpf:,.1f} GFLOPS, this runtime's "
                f"{d['flops_frame'] / 1e9 / (ms32 / 1e3):,.1f}."
            )
            L.append("")
    profs = res.get("profile", {}).get("profiles", [])
    g = {"fp32": g32, "int8": d["gemm"]["int8"]}
    for p in profs:
        ops = p["ops"]
        if not ops:
            continue
        mm = [o for o in ops if o["gflops"]]
        mm_ms = sum(o["ms_per_run"] for o in mm)
        mm_gf = sum(o["gflop_per_run"] for o in mm)
        other = [o for o in ops if not o["gflops"]][:4]
        rate = mm_gf / (mm_ms / 1e3) if mm_ms else None
        L.append(
            f"- **{p['why']}, `{p['graph']}`{pool_label(p, ' pool {}')}** "
            f"({p['model_run_ms']:,.0f} ms/run profiled): matmul/attention/conv kernels take {pct(sum(o['share'] for o in mm))} "
            f"of kernel time at {f1(rate)} GFLOPS ({pct(ratio(rate, g[p['precision']]))} of the {p['precision']} GEMM "
            f"rate); the top op types without FLOPs: "
            + ", ".join(f"{o['op']} {pct(o['share'])}" for o in other)
            + "."
        )
    # The camera head at two pools (labelled "... camera head growth", earlier "... camera head
    # (target: ...)"; the worst-stage profile of the camera head is labelled otherwise).
    cam = [
        p for p in profs if p["graph"] == "camera_head" and "camera head" in p["why"]
    ]
    if len(cam) == 2:
        a = {o["op"]: o["ms_per_run"] for o in cam[0]["ops"]}
        b = {o["op"]: o["ms_per_run"] for o in cam[1]["ops"]}
        delta = sorted(
            ((b.get(k, 0) - a.get(k, 0), k) for k in set(a) | set(b)), reverse=True
        )[:5]
        L.append(
            f"- camera head pool {cam[0]['pool']} → {cam[1]['pool']}: {cam[0]['model_run_ms']:,.0f} → "
            f"{cam[1]['model_run_ms']:,.0f} ms; the growth by op type: "
            + ", ".join(f"{k} +{v:,.1f} ms" for v, k in delta)
            + "."
        )
        pool = cam[1]["pool"]
        kv = cache_bytes(res["config"], pool)
        bw = read_rate(res)
        t32 = d["times"]["fp32"]
        grown = next(
            (ms for p_, ms, _ in cache_growth(res, d).get("fp32", []) if p_ == pool),
            None,
        )
        weights = next(
            (
                r["bytes_fp32"]
                for r in res.get("coverage") or []
                if r["graph"] == "camera_head"
            ),
            None,
        )
        text = (
            f"  The growth is the read of the cache: at pool {pool:,} it is {kv / 1e6:,.0f} MB of keys and "
            "values (f32), read in place once per window"
        )
        if bw and t32.get("camera_head"):
            floor = kv / (bw * 1e9) * 1e3
            text += (
                f"; at the memory read rate measured in this run ({bw:.1f} GB/s, ONNX Runtime `ReduceSum` "
                f"over 402 MB, {res['args']['threads']} threads) that read alone takes {floor:,.0f} ms"
                + (
                    f", against the {grown:,.0f} ms the fp32 head grew from pool 8"
                    if grown
                    else ""
                )
                + f" and the {t32['camera_head']:,.0f} ms of the pool-8 head itself"
                + (
                    f" (which reads its {weights / 1e6:,.0f} MB of weights once per refinement iteration)"
                    if weights
                    else ""
                )
            )
        L.append(
            text
            + ". An exact block-causal pool reads all of its cache every window: this growth is "
            "by design, and only a cache in fewer bits, which changes the poses, would shrink it."
        )
    pts = points_deviation(res, "int8")
    if pts and pts[0] > POINTS_LIMIT:
        graphs: dict[str, float] = {}
        for r in res["verify"]["int8"]["rows"]:
            if not r["check"].startswith("sequence") and r["output"] != "slots":
                g_ = r["check"].split()[0]
                graphs[g_] = max(graphs.get(g_, 0.0), r["rel"])
        worst = max(graphs.values(), default=None)
        L.append(
            f"- int8 points deviation {pts[0]:.2e} ({pts[1]}), {pts[0] / POINTS_LIMIT:.2f}× the "
            f"{POINTS_LIMIT:.0e} limit"
            + (
                ": single graphs at small shapes deviate by at most "
                + ", ".join(f"{k} {x:.1e}" for k, x in graphs.items())
                + f"; the sequence, {pts[0] / worst:.1f}× the worst of them, carries each window's "
                "error into the next through the decoder's state and the camera cache, and the points "
                "are read off the decoder's features"
                if worst
                else ""
            )
            + "."
        )
    cov = res.get("coverage") or []
    if cov and t8.get("frame"):
        left = [
            r
            for r in cov
            if r["float_matmul_on_weights"]
            and r["float_matmul_on_weights"] >= r["quantized"]
        ]
        for r in left:
            L.append(
                f"- int8: `{r['graph']}` kept {r['float_matmul_on_weights']} of its weight MatMuls in float "
                f"({r['quantized']} quantized): its linear layers read each weight through a `Transpose` of the "
                "initializer (each used by all refinement iterations), which `quantize_dynamic` with "
                "`MatMulConstBOnly` skips; so int8 cannot speed it up, and its measured ratio "
                f"({f1(ratio(t32.get('camera_head'), t8.get('camera_head')), 2)}× at pool 8) is load drift "
                "(see the load control below)."
                if r["graph"] == "camera_head" and r.get("scheme", "dynamic") != "fp32"
                else f"- int8: `{r['graph']}` stays fp32 in this int8 directory (its recipe's choice "
                "for this CPU class), so its int8 ratio "
                f"({f1(ratio(t32.get(r['graph']), t8.get(r['graph'])), 2)}× at pool 8) is load drift "
                "(see the load control below)."
                if r["graph"] == "camera_head"
                else f"- int8: `{r['graph']}` kept {r['float_matmul_on_weights']} weight MatMuls in float."
            )
        L.append(
            speedup_line(
                d,
                "int8",
                "The attention products, the point head's convolutions and everything elementwise stay fp32.",
            )
        )
    if t32.get("frame") and d["times"]["bf16"].get("frame"):
        L.append(
            speedup_line(
                d,
                "bf16",
                "Every product runs in bf16, the attention ones and the convolutions included.",
            )
        )
    if L:
        L.append("")
    return "\n".join(L)
