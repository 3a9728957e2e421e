"""Command line: `export`, `verify`, `fixtures` (python -m wint3r_export.cli or `wint3r-export`)."""

from __future__ import annotations

import argparse
import json
import resource
import sys
import time
from pathlib import Path

import torch

from .checkpoint import CheckpointError, load_strict, sha256_file
from .config import CONFIGS, get_config
from .init import randomize
from .model import WinT3R
from .quantize import RECIPES

REPO = Path(__file__).resolve().parents[2]


def _peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20


def build_model(config: str, checkpoint: Path | None, seed: int | None) -> tuple[WinT3R, str]:
    model = WinT3R(get_config(config))
    if checkpoint is not None:
        return model.eval(), f"sha256:{load_strict(model, checkpoint)}"
    return randomize(model, seed).eval(), f"random:{seed}"


def cmd_export(args) -> int:
    t0 = time.time()
    model, source = build_model(args.config, args.checkpoint, args.random_init)
    from .export import export_model

    export_model(model, args.out, source)
    if args.quantize:
        from .quantize import quantize_dir

        quantize_dir(args.out, args.out.with_name(args.out.name + f"-{args.quantize}"), args.quantize)
    if args.openvino:
        ov_dir = args.out.with_name(args.out.name + "-openvino")
        export_model(model, ov_dir, source, openvino=True)
    print(
        f"exported {args.config} ({source}) to {args.out} in {time.time() - t0:.0f} s, "
        f"peak RSS {_peak_rss_gb():.1f} GiB"
    )
    return 0


def cmd_quantize(args) -> int:
    from . import cpu, quant_study
    from .quantize import quantize_dir

    work = args.work or args.out.with_name(args.out.name + ".study")
    try:
        calibration = _calibration_frames(args.calibration) if args.calibration else None
    except FileNotFoundError as e:
        print(e, file=sys.stderr)
        return 2
    if args.recipe in ("auto", "accurate"):
        try:
            res = quant_study.study(args.models, work, args.threads, args.rounds, frames=calibration)
        except (ValueError, FileNotFoundError) as e:
            print(f"--recipe {args.recipe}: {e}", file=sys.stderr)
            return 2
        recipe = quant_study.choose(res)
        res["chosen"] = recipe
        if args.recipe == "accurate":
            recipe = _accurate(args, res, work, calibration)
        res["recipe"] = recipe
        work.mkdir(parents=True, exist_ok=True)
        (work / "study.json").write_text(json.dumps(res, indent=1))
        if recipe is None:
            a = res["accurate"]
            closest = min(a["rungs"], key=lambda n: a["rungs"][n]["points"])
            print(
                f"--recipe accurate: no recipe keeps the points within {a['bound']:g} of fp32 on this "
                f"model (closest: {res['ladder'][closest]}, {a['rungs'][closest]['points']:.2e}; "
                f"figures in {work / 'study.json'}); the fp32 directory is exact, `auto` the fastest int8",
                file=sys.stderr,
            )
            return 2
        print(f"chosen on this CPU: {recipe} (figures in {work / 'study.json'})")
    elif args.recipe in RECIPES:
        recipe = args.recipe
    else:
        path = Path(args.recipe)
        if not path.is_file():
            print(
                f"--recipe {args.recipe}: not one of auto, accurate, {', '.join(RECIPES)}, nor a JSON file",
                file=sys.stderr,
            )
            return 2
        data = json.loads(path.read_text())
        # a study's output (the recipe it wrote), or a bare graph -> scheme mapping
        recipe = data.get("recipe", data.get("chosen", data))

    done = quant_study.made_graphs(work, json.loads((args.models / "manifest.json").read_text()))
    # A recipe measured here (auto, accurate) holds for this CPU's int8 kernels.
    chosen_on = cpu.int8_kernels() if args.recipe in ("auto", "accurate") else None
    try:
        quantize_dir(
            args.models, args.out, recipe, graph_file=done, calibration=calibration, chosen_on=chosen_on
        )
    except ValueError as e:
        print(f"--recipe {args.recipe}: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}")
    return 0


def _accurate(args, res: dict, work: Path, frames):
    """`accurate`'s recipe: the study's ladder run end to end (on `frames`, the room's if None),
    the fastest rung within bound."""
    from . import quant_study

    res["ladder"] = quant_study.ladder(res, res["chosen"])
    res["end_to_end"] = quant_study.end_to_end(args.models, res["ladder"], work, args.threads, real=frames)
    res["accurate"] = quant_study.accurate(res)
    return res["accurate"]["recipe"]


def _calibration_frames(folder: Path, n: int = 6):
    """The first `n` frames of `folder` (by name), preprocessed at the report's 512×384."""
    import numpy as np

    from . import preprocess
    from .quant_study import TARGET

    paths = sorted(p for p in Path(folder).iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg"))[:n]
    if not paths:
        raise FileNotFoundError(f"--calibration {folder}: no .png or .jpg frames there")
    return np.stack([preprocess.load(p, TARGET)[0] for p in paths])


def _write_variant(command: str, write, args) -> int:
    """Runs `write(models, out)` of a command that derives one model directory from another."""
    try:
        write(args.models, args.out)
    except (ValueError, FileNotFoundError) as e:
        print(f"{command}: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}")
    return 0


def cmd_int8_weights(args) -> int:
    from .int8_weights import int8_weights_dir

    return _write_variant("int8-weights", int8_weights_dir, args)


def cmd_half_cache(args) -> int:
    from .half_cache import half_cache_dir

    return _write_variant("half-cache", half_cache_dir, args)


def cmd_mix(args) -> int:
    from .mix import GRAPHS, mix_dir

    given = {g: getattr(args, g) for g in GRAPHS}
    sources = {g: d or args.base for g, d in given.items() if d or args.base}
    try:
        mix_dir(sources, args.out)
    except (ValueError, FileNotFoundError) as e:
        print(f"mix: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}")
    return 0


def cmd_verify(args) -> int:
    from . import parity
    from .reference import OnnxGraphs

    manifest = json.loads((args.model_dir / "manifest.json").read_text())
    cfg_name = manifest["config"]["name"]
    source = manifest["source"]["checkpoint"]
    if source.startswith("random:"):
        model, _ = build_model(cfg_name, None, int(source.split(":", 1)[1]))
    else:
        if args.checkpoint is None:
            print(f"{args.model_dir} was exported from {source}: pass --checkpoint FILE", file=sys.stderr)
            return 2
        digest = sha256_file(args.checkpoint)
        if f"sha256:{digest}" != source:
            print(f"{args.checkpoint}: sha256 {digest} is not the exported one ({source})", file=sys.stderr)
            return 2
        model, _ = build_model(cfg_name, args.checkpoint, None)
    precision = manifest.get("precision", "fp32")
    tol = args.tolerance or {"tiny": 1e-4, "full": 1e-3}.get(cfg_name, 1e-3)
    if precision != "fp32":
        tol = args.tolerance or 1.0  # quantised graphs: the deviation is reported, not judged
    graphs = OnnxGraphs(args.model_dir, threads=args.threads)
    quick = args.quick or cfg_name == "full"
    rows = []
    rows += parity.graph_parity(
        model, graphs, tol, parity.QUICK_GRAPH_SHAPES if quick else parity.GRAPH_SHAPES
    )
    rows += parity.camera_incremental_vs_pool(model, graphs, tol)
    rows += parity.sequence_parity(model, graphs, tol)
    for r in rows:
        print(r)
    bad = [r for r in rows if not r.ok]
    if precision != "fp32":
        # Quantized graphs are not expected to match fp32; the table above is their deviation.
        print(f"{precision}: deviation from the fp32 PyTorch model above ({len(bad)} rows over tolerance)")
        return 0
    print(f"{len(rows) - len(bad)} passed, {len(bad)} failed ({precision}, tolerance {tol:.0e} relative)")
    return 1 if bad else 0


def cmd_fixtures(args) -> int:
    from . import fixtures

    if args.check:
        problems = fixtures.check(args.root, args.room)
        for p in problems:
            print(f"out of sync: {p}", file=sys.stderr)
        if problems:
            print("regenerate with: make fixtures", file=sys.stderr)
            return 1
        print("fixtures in sync")
        return 0
    fixtures.generate(args.root, args.room)
    return 0


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="wint3r-export", description=__doc__)
    sub = p.add_subparsers(dest="cmd", required=True)

    e = sub.add_parser("export", help="export the four graphs, the initial state and manifest.json")
    src = e.add_mutually_exclusive_group(required=True)
    src.add_argument("--checkpoint", type=Path, help="pytorch_model.bin or .safetensors (loaded strictly)")
    src.add_argument("--random-init", type=int, metavar="SEED", help="seeded random weights instead")
    e.add_argument("--config", choices=sorted(CONFIGS), default="full")
    e.add_argument("--out", type=Path, required=True, help="model directory to write")
    e.add_argument(
        "--quantize",
        choices=sorted(RECIPES),
        help="also write DIR-<recipe>: int8 by that recipe (see the quantize command)",
    )
    e.add_argument(
        "--openvino",
        action="store_true",
        help="also write DIR-openvino: graphs for the OpenVINO execution provider at bf16",
    )
    e.set_defaults(fn=cmd_export)

    q = sub.add_parser("quantize", help="write an int8 variant of a model directory, a scheme per graph")
    q.add_argument("models", type=Path, help="the fp32 model directory")
    q.add_argument("--out", type=Path, required=True, help="the int8 model directory to write")
    q.add_argument(
        "--recipe",
        default="int8",
        help="a named recipe (int8: per-tensor dynamic, as every earlier release), `auto` (measure every "
        "scheme on this CPU and keep per graph the fastest no less accurate than int8's), `accurate` "
        "(auto's study, then whole sequences through recipes that keep a growing share of the "
        "encoder's and decoder's first layers fp32: the fastest whose points stay within 5e-2 of "
        "fp32), or a JSON file (a graph -> scheme mapping, or an `auto` or `accurate` run's study.json)",
    )
    q.add_argument(
        "--calibration",
        type=Path,
        help="a folder of frames like the ones the model will see (its first 6 are used): the "
        "activation ranges of a recipe's conv-static point head, and the real frames `auto` measures "
        "on (default: the shared room's)",
    )
    q.add_argument("--work", type=Path, help="where `auto` keeps its quantized graphs (default: OUT.study)")
    q.add_argument("--threads", type=int, default=2)
    q.add_argument("--rounds", type=int, default=3, help="timed rounds of `auto`")
    q.set_defaults(fn=cmd_quantize)

    h = sub.add_parser(
        "half-cache",
        help="write a variant of a model directory whose camera head reads a float16 key/value cache "
        "(half the memory a long stream grows by; other files hard-linked)",
    )
    h.add_argument("models", type=Path, help="the model directory (any precision)")
    h.add_argument("--out", type=Path, required=True, help="the model directory to write")
    h.set_defaults(fn=cmd_half_cache)

    w = sub.add_parser(
        "int8-weights",
        help="write a variant of an OpenVINO model directory whose linear layers keep int8 weights, one "
        "scale per output column (a quarter of the bytes; the products stay in its precision)",
    )
    w.add_argument("models", type=Path, help="the OpenVINO model directory (exported with --openvino)")
    w.add_argument("--out", type=Path, required=True, help="the model directory to write")
    w.set_defaults(fn=cmd_int8_weights)

    x = sub.add_parser(
        "mix",
        help="write a model directory whose graphs come from several directories of one export (a "
        "precision and provider per graph, e.g. an int8 encoder beside an OpenVINO bf16 point head; "
        "files hard-linked)",
    )
    x.add_argument("--out", type=Path, required=True, help="the model directory to write")
    x.add_argument("--base", type=Path, help="the directory of every graph not named below")
    for graph in ("encoder", "decoder_step", "point_head", "camera_head"):
        x.add_argument(
            f"--{graph.replace('_', '-')}",
            dest=graph,
            type=Path,
            metavar="DIR",
            help=f"the {graph}'s directory",
        )
    x.set_defaults(fn=cmd_mix)

    v = sub.add_parser("verify", help="check a model directory against PyTorch")
    v.add_argument("model_dir", type=Path)
    v.add_argument("--checkpoint", type=Path, help="the checkpoint it was exported from")
    v.add_argument("--threads", type=int, default=2)
    v.add_argument("--quick", action="store_true", help="small shapes only")
    v.add_argument("--tolerance", type=float, help="override the relative tolerance")
    v.set_defaults(fn=cmd_verify)

    f = sub.add_parser("fixtures", help="regenerate (or --check) every committed fixture")
    f.add_argument("--root", type=Path, default=REPO)
    f.add_argument("--room", type=Path, default=REPO.parent / "shared" / "data" / "room" / "rgb")
    f.add_argument("--check", action="store_true")
    f.set_defaults(fn=cmd_fixtures)

    args = p.parse_args(argv)
    torch.set_grad_enabled(False)
    try:
        return args.fn(args)
    except CheckpointError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
