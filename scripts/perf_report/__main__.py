"""`python -m perf_report` (with scripts/ on PYTHONPATH; `make bench-report`): measure, then render."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from . import __doc__ as DOC
from . import schema
from .classes import check_same_section, native_bf16, results_section
from .common import (
    OPENVINO_LIB,
    ORT_LIB,
    REPO,
    REPORT,
    WORK,
    LoadSampler,
    log,
    portable,
    rel,
    results_dir,
    results_path,
    unfinished_path,
)
from .render import readme, render
from .splice import SpliceError, sections
from .steps import ORDER, STEPS, WORKERS, coverage, env
from .steps.env import cpu_flags

# (flag, type, default, help); type None: a string, bool: a switch.
OPTIONS = (
    ("--models", Path, REPO / "models" / "full", "fp32 model directory"),
    ("--int8", Path, None, "its int8 variant (default: DIR-int8, made if missing)"),
    ("--openvino", Path, None, "its OpenVINO bf16 export (default: DIR-openvino)"),
    ("--out", Path, REPORT, "the report, whose section's tables a run rewrites"),
    ("--readme", Path, None, "the README that gets the row (default: README.md)"),
    ("--results", Path, None, "the results (default: OUT's results folder's)"),
    ("--threads", int, 2, "intra-op threads of every measurement"),
    ("--torch-frames", int, 32, "frames of the PyTorch reference run"),
    ("--torch-warmup", int, 4, "frames of its untimed warm-up call"),
    ("--interleave-every", int, 3, "PyTorch windows between Rust streams (0: none)"),
    ("--interleave-modes", None, "fp32,int8,bf16", "the modes streamed between them"),
    ("--soak-frames", int, 10000, "frames of the tiny model's soak"),
    ("--bench-secs", int, 20, "criterion measurement time, full-size benches"),
    ("--gemm-repeats", int, 11, "runs of each GEMM graph"),
    ("--quant-rounds", int, 3, "timed rounds per stage of step quant's study"),
    (
        "--open-rounds",
        int,
        3,
        "rounds of steps open, weights, host and paired and of mix's streams",
    ),
    ("--int8-recipe", None, "auto", "a missing int8 directory's recipe (or auto)"),
    ("--ov-rounds", int, 3, "rounds of step openvino"),
    (
        "--mix-tries",
        int,
        3,
        "whole mixes step mix verifies, fastest first (besides one-graph probes)",
    ),
    ("--profile-runs", int, 2, "profiled runs of each graph, after a warm-up run"),
    ("--quiet-wait-heavy", float, 300, "max s to wait for a low load: bench, PyTorch"),
    ("--quiet-wait", float, 60, "max s to wait for a low load before a step"),
    ("--quiet-load", float, 2.5, "1-min load average counted as quiet"),
    ("--only", None, None, "comma-separated steps to measure, keeping the rest"),
    ("--restart", bool, False, "discard an unfinished run of this section"),
    ("--render-only", bool, False, "rewrite the tables from the kept results"),
)


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        description=DOC, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    for flag, kind, default, what in OPTIONS:
        if kind is bool:
            ap.add_argument(flag, action="store_true", help=what)
        else:
            ap.add_argument(flag, type=kind, default=default, help=what)
    ap.epilog = f"steps (--only): {', '.join(STEPS)}"
    ap.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    ap.add_argument("--params", help=argparse.SUPPRESS)
    return ap


def main(argv=None) -> int:
    ap = parser()
    args = ap.parse_args(argv)

    if args.worker:
        out = WORKERS[args.worker](json.loads(args.params))
        Path(args.out).write_text(json.dumps(out, indent=1))
        return 0
    if args.readme is None and args.out.resolve() == REPORT:
        args.readme = REPO / "README.md"
    if args.render_only:
        try:
            return render_kept(args.out, args.readme, args.results)
        except (OSError, schema.SchemaError, SpliceError) as e:
            ap.error(str(e))
    try:
        sec = env.section()
    except ValueError as e:
        ap.error(str(e))
    results = args.results = args.results or results_path(args.out, sec.key)
    unfinished = unfinished_path(results)
    if args.restart and unfinished.is_file():
        log(f"--restart: discarding the unfinished run in {rel(unfinished)}")
        unfinished.unlink()
    try:
        old = kept_results(results, args.out, sec, args.only, unfinished)
    except (OSError, schema.SchemaError, SpliceError) as e:
        ap.error(str(e))
    log(
        f"{sec.title}: this run rewrites that section of {rel(args.out)} (key {sec.key})"
    )
    os.environ.setdefault("ORT_DYLIB_PATH", str(ORT_LIB))
    fp32 = args.models.resolve()
    tiny_only = not (fp32 / "manifest.json").is_file()
    if tiny_only:
        log(
            f"{fp32} does not exist: reporting the tiny model only. For the full-size figures export it first:\n"
            "  .venv/bin/python -m wint3r_export.cli export --random-init 0 --config full --out models/full\n"
            "(random weights, ~5 min and 8.6 GiB peak RSS on 2 cores), then rerun `make bench-report`."
        )
        fp32 = REPO / "onnx" / "tiny"
        int8 = (args.int8 or WORK / "tiny-int8").resolve()
        bf16 = (args.openvino or REPO / "onnx" / "tiny-openvino").resolve()
    else:
        int8 = (args.int8 or fp32.with_name(fp32.name + "-int8")).resolve()
        bf16 = (args.openvino or fp32.with_name(fp32.name + "-openvino")).resolve()
    dirs = {"fp32": fp32, "int8": int8}
    if not native_bf16(cpu_flags()):
        log(
            "OpenVINO bf16 mode not measured: this CPU has no bf16 instructions, and OpenVINO "
            "would emulate bf16 (the runtime refuses such a run)."
        )
    elif (bf16 / "manifest.json").is_file() and OPENVINO_LIB.is_file():
        dirs["bf16"] = bf16
    else:
        log(
            f"OpenVINO bf16 mode not measured: {bf16 if OPENVINO_LIB.is_file() else OPENVINO_LIB} is missing. "
            "`scripts/fetch-onnxruntime.sh openvino` fetches the library; `.venv/bin/python -m wint3r_export.cli "
            "export --random-init 0 --config full --out models/full --openvino` also writes models/full-openvino."
        )

    WORK.mkdir(parents=True, exist_ok=True)
    only = set(args.only.split(",")) if args.only else None
    if only and only - set(STEPS):
        ap.error(
            f"unknown steps {sorted(only - set(STEPS))}; choose from {', '.join(STEPS)}"
        )
    todo = plan(only, old)
    if not todo:
        log(f"every step is in {rel(unfinished)}: nothing left to measure")
    elif old:
        log(
            f"keeping {', '.join(old.get('steps', {})) or 'no steps'} from "
            f"{rel(unfinished if unfinished.is_file() else results)}; measuring "
            + ", ".join(step_label(n, w) for n, w in todo)
        )
    quant_runs = any(n == "quant" for n, _ in todo)
    if args.int8_recipe == "auto" and not (int8 / "manifest.json").is_file():
        if "quant" in old.get("steps", {}) and not quant_runs:
            # Continuing a run: the int8 directory its later steps measure is step quant's.
            make_int8(fp32, int8, old["quant"]["chosen"])
        elif not quant_runs:
            ap.error(
                f"{int8} is missing and --int8-recipe auto needs step quant: add it to --only"
            )
    else:
        try:
            make_int8(fp32, int8, args.int8_recipe)
        except ValueError as e:  # an unknown recipe, before anything is measured
            ap.error(f"--int8-recipe: {e}")
    res = dict(old)
    res["env"] = env.measure(args, dirs)
    res["config"] = json.loads((fp32 / "manifest.json").read_text())["config"]
    res["args"] = {
        k: (rel(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
    }
    sampler = LoadSampler()
    for name, when in todo:
        label = step_label(name, when)
        log(f"step {label}")
        t0 = sampler.start()
        try:
            if name == "gemm":
                res[name] = STEPS[name](args, dirs, res, when)
            else:
                res[name] = STEPS[name](args, dirs, res)
            if name == "quant" and not (int8 / "manifest.json").is_file():
                make_int8(fp32, int8, res["quant"]["chosen"])
                res["env"] = env.measure(args, dirs)
            # The run and commit each step ran at: a run with --only, or one continuing an
            # unfinished run, keeps the others' results.
            res.setdefault("steps", {})[label] = {
                **sampler.since(t0),
                "seconds": time.time() - t0,
                "commit": res["env"]["commit"],
                "dirty": res["env"]["dirty"],
                "run": res["env"]["date"],
            }
            res.get("errors", {}).pop(name, None)
        except (
            RuntimeError,
            subprocess.TimeoutExpired,
            OSError,
            KeyError,
            ValueError,
            schema.SchemaError,
        ) as e:
            log(f"step {name} failed: {e}")
            res.setdefault("errors", {})[name] = str(e)
        log(f"step {label} took {time.time() - t0:.0f} s")
        schema.dump(unfinished, portable(res), schema.RESULTS)
    res["coverage"] = coverage.measure(dirs)
    left = missing_steps(res)
    if not left:
        schema.dump(results, portable(res), schema.RESULTS)
        unfinished.unlink(missing_ok=True)
        log(f"kept the results in {rel(results)}")
        return write_report(res, args.out, args.readme)
    schema.dump(unfinished, portable(res), schema.RESULTS)
    if has_section(args.out, sec):
        log(
            f"steps {', '.join(left)} have not run: the {sec.title} section of {rel(args.out)} "
            f"is left as it is, and the results so far are kept in {rel(unfinished)}; "
            "`make bench-report` on this class and core measures the rest, then renders it"
        )
        return 0
    # A section the report does not have yet loses nothing by being partial.
    log(
        f"steps {', '.join(left)} have not run; kept the results so far in {rel(unfinished)}, "
        "which the next `make bench-report` on this class and core continues"
    )
    return write_report(res, args.out, args.readme)


def step_label(name: str, when: str) -> str:
    """A step's name in the results: the GEMM graphs run twice, the second time `gemm (again)`."""
    return name if when == "start" else f"{name} (again)"


def plan(only: set[str] | None, old: dict) -> list[tuple[str, str]]:
    """The steps a run measures, in ORDER, each with `start` or `end` (its second time): those
    named by --only (a single `gemm` once), else those not yet in `old`'s steps."""
    out, seen = [], set()
    for name in ORDER:
        when = "end" if name in seen else "start"
        seen.add(name)
        if only is not None:
            if name in only and not (when == "end" and len(only) == 1):
                out.append((name, when))
        elif step_label(name, when) not in old.get("steps", {}):
            out.append((name, when))
    return out


def missing_steps(res: dict) -> list[str]:
    """The steps of a whole run that neither ran nor failed in `res`, by name, once each."""
    ran, failed = res.get("steps", {}), res.get("errors", {})
    left = [
        n for n, w in plan(None, {}) if step_label(n, w) not in ran and n not in failed
    ]
    return list(dict.fromkeys(left))


def has_section(out: Path, sec) -> bool:
    return out.is_file() and any(
        b.key == sec.key for b in sections(out.read_text(), str(out))
    )


def make_int8(fp32: Path, int8: Path, recipe: str | dict) -> None:
    """Writes the int8 directory the report measures, reusing step quant's quantized graphs."""
    if (int8 / "manifest.json").is_file():
        return
    from wint3r_export.quant_study import made_graphs
    from wint3r_export.quantize import quantize_dir

    from .steps.quant import GRAPHS

    log(f"quantizing {fp32} -> {int8} (recipe {recipe})")
    manifest = json.loads((fp32 / "manifest.json").read_text())
    quantize_dir(fp32, int8, recipe, log=log, graph_file=made_graphs(GRAPHS, manifest))


def load_results(path: Path) -> dict:
    return schema.load(path, schema.RESULTS)


def kept_results(
    results: Path, out: Path, sec, only: str | None, unfinished: Path | None = None
) -> dict:
    """The results a run keeps: an unfinished run's (which it continues), else with --only those
    of this machine's section, else none. A partial run renders the whole section from them, so
    it is refused where the report already has the section and its results are not there: the
    steps not run would be lost."""
    if unfinished is not None and unfinished.is_file():
        old = load_results(unfinished)
        check_same_section(old, sec)
        return old
    if not only:
        return {}
    if results.is_file():
        old = load_results(results)
        check_same_section(old, sec)
        return old
    if has_section(out, sec):
        raise schema.SchemaError(
            f"--only {only}: {rel(out)} has a section {sec.title} ({sec.key}) but its results "
            f"{rel(results)} are missing, and that section would be rendered from these steps "
            "alone, dropping the others' figures. Measure every step (no --only), or point "
            "--results at the results the section was rendered from"
        )
    return {}


def render_kept(out: Path, readme_path: Path | None, results: Path | None) -> int:
    """--render-only: the section of `results`, or of every file in `out`'s results folder, each
    of which must hold the section its name says."""
    if results is not None:
        return write_report(load_results(results), out, readme_path)
    files = sorted(results_dir(out).glob("*.json"))
    if not files:
        raise schema.SchemaError(
            f"{rel(results_dir(out))} holds no section's results (KEY.json): nothing to render"
        )
    for f in files:
        res = load_results(f)
        key = results_section(res).key
        if key != f.stem:
            raise schema.SchemaError(
                f"{rel(f)} holds the results of section {key}, not {f.stem}: rename it to {key}.json"
            )
        write_report(res, out, readme_path)
    return 0


def write_report(res: dict, out: Path, readme_path: Path | None = None) -> int:
    """Replaces the results' section of `out` (a new report if it does not exist) and, for a
    full-model run, that section's row of `readme_path`'s Performance table. Both texts are
    made before either file is written: a file whose markers are wrong leaves both as they are."""
    out = Path(out)
    sec = results_section(res)
    existing = out.read_text() if out.is_file() else None
    report = render(res, existing, str(out))
    text = None
    if readme_path is not None and res["env"]["tiny_only"]:
        log(
            f"{readme_path} not updated: its table quotes the full model, this run is the tiny one"
        )
    elif readme_path is not None:
        text = readme(res, Path(readme_path).read_text(), str(readme_path))
    schema.write_text(out, report)
    log(f"wrote the {sec.title} section of {out}")
    if text is not None:
        schema.write_text(readme_path, text)
        log(f"wrote the {sec.title} row of {readme_path}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except (schema.SchemaError, SpliceError) as e:
        log(str(e))
        sys.exit(2)
