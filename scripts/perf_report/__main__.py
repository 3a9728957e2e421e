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
from .classes import check_same_section, results_section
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
from .splice import SpliceError, class_blocks
from .steps import ORDER, STEPS, WORKERS, coverage, env
from .steps.env import cpu_flags


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=DOC, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--models",
        type=Path,
        default=REPO / "models" / "full",
        help="fp32 model directory",
    )
    ap.add_argument(
        "--int8",
        type=Path,
        help="its int8 variant (default: DIR-int8, quantized if missing)",
    )
    ap.add_argument(
        "--openvino",
        type=Path,
        help="its OpenVINO bf16 export (default: DIR-openvino, measured if present)",
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=REPORT,
        help="the report: its CPU class's section is replaced, the rest kept (a new file if missing)",
    )
    ap.add_argument(
        "--readme",
        type=Path,
        help="the README whose Performance table gets the class's row (default: README.md when "
        "--out is docs/performance.md, else none)",
    )
    ap.add_argument(
        "--results",
        type=Path,
        help="the results document written by the steps and read by --only and --render-only "
        "(default: this machine's section's file in OUT's results folder, e.g. "
        "docs/performance-results/KEY.json; --render-only without it renders every file there)",
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--torch-frames",
        type=int,
        default=32,
        help="frames of the PyTorch reference run",
    )
    ap.add_argument(
        "--torch-warmup", type=int, default=4, help="frames of its untimed warm-up call"
    )
    ap.add_argument(
        "--interleave-every",
        type=int,
        default=3,
        help="PyTorch windows between two interleaved Rust streams (0: none)",
    )
    ap.add_argument(
        "--interleave-modes",
        default="fp32,int8,bf16",
        help="the modes streamed between the PyTorch windows (those without a model directory are left out)",
    )
    ap.add_argument("--soak-frames", type=int, default=10000)
    ap.add_argument(
        "--bench-secs",
        type=int,
        default=20,
        help="criterion measurement time, full-size benches",
    )
    ap.add_argument("--gemm-repeats", type=int, default=11)
    ap.add_argument(
        "--quant-rounds",
        type=int,
        default=3,
        help="timed rounds per stage of the int8 scheme study (step quant)",
    )
    ap.add_argument(
        "--open-rounds",
        type=int,
        default=3,
        help="rounds of step open (each mode's first, later and uncached run once per round, "
        "every round with an empty cache); the report gives medians and ranges",
    )
    ap.add_argument(
        "--int8-recipe",
        default="auto",
        help="the recipe of a missing int8 directory: auto (step quant's choice for this CPU), "
        "or a name of wint3r_export.quantize.RECIPES",
    )
    ap.add_argument(
        "--ov-rounds",
        type=int,
        default=3,
        help="rounds of step openvino (each OpenVINO runtime and graph once per round, a fresh "
        "process each)",
    )
    ap.add_argument("--profile-runs", type=int, default=2)
    ap.add_argument(
        "--quiet-wait-heavy",
        type=float,
        default=300,
        help="max s to wait for a low load before the bench and the PyTorch run",
    )
    ap.add_argument(
        "--quiet-wait",
        type=float,
        default=60,
        help="max s to wait for a low load before a step",
    )
    ap.add_argument(
        "--quiet-load",
        type=float,
        default=2.5,
        help="1-min load average counted as quiet",
    )
    ap.add_argument(
        "--only",
        help=f"comma-separated steps to (re)measure, the rest from the section's results: {','.join(STEPS)}",
    )
    ap.add_argument(
        "--restart",
        action="store_true",
        help="discard the steps of an unfinished run of this section (kept in the results "
        "folder's unfinished/) instead of continuing it",
    )
    ap.add_argument(
        "--render-only",
        action="store_true",
        help="rewrite the markdown from the kept results, measuring nothing",
    )
    ap.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    ap.add_argument("--params", help=argparse.SUPPRESS)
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
    native_bf16 = "avx512_bf16" in cpu_flags()
    if not native_bf16:
        log(
            "OpenVINO bf16 mode not measured: this CPU has no avx512_bf16, and OpenVINO would "
            "emulate bf16 (the runtime refuses such a run)."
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
        k == sec.key for k, _, _ in class_blocks(out.read_text(), str(out))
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
