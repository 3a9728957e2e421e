"""A precision per graph (`wint3r-export mix`), chosen by measuring, beside the single modes.

From the bench step's stage medians of each mode, every way of taking each graph from one mode
is ranked by its predicted time per steady-state frame (the encoder once a frame, the other
graphs once a window: `derived.per_frame`); a graph whose file and precision are fp32's in
another mode's directory (int8's point head) is fp32's there, so no choice is ranked twice.
Each graph's share of the deviation is measured once, when a choice first needs it, by a probe:
the fp32 model with that one graph taken from the other mode, run through `verify --quick` (the
whole-sequence deviation from the fp32 PyTorch model). Walking the ranked choices, one whose
graphs' shares already sum past the accuracy target (`derived.POINTS_LIMIT`) is passed over
without a run of its own, so a graph choice that failed is left for the choices without it;
the others are verified whole, at most `--mix-tries` of them, and the first within the target
is the choice (a single mode's own verify run, where the verify step left one, stands for
it). The choice is then streamed (`examples/soak`, 10 frames of 512×384, the first window not
counted) in interleaved rounds with every single mode, each mode on its library: fp32 and int8
on this run's, OpenVINO bf16 and the mix on the OpenVINO build, and where the mix holds int8
graphs, int8 on the OpenVINO build too (the mix's CPU graphs run on that library's CPU kernels,
another release than the default's).

Without the OpenVINO bf16 mode the step is skipped: mixing int8 and fp32 alone is what a
`quantize` recipe already does per graph.
"""

from __future__ import annotations

import itertools
import json
import shutil
import statistics
import tempfile
from pathlib import Path

from .. import schema
from ..common import (
    HEIGHT,
    MODES,
    OPENVINO_LIB,
    REPO,
    STAGES,
    WIDTH,
    WORK,
    ort_lib,
    quiet,
    rel,
    run,
)
from ..derived import POINTS_LIMIT, per_frame, stage_times
from . import verify
from .torch_ref import steady_blocks

SOAK_FRAMES = 10
# The soak block's per-graph fields, by stage.
SOAK_STAGE = {
    "encoder": "encoder_ms_per_frame",
    "decoder_step": "decoder_step_ms_per_frame",
    "point_head": "point_head_ms_per_frame",
    "camera_head": "camera_head_ms_per_frame",
}
# A timed run besides the modes: int8 on the OpenVINO build, the library the mix runs on.
INT8_ON_OPENVINO = "int8_openvino"


def stages_of(res: dict, modes) -> dict[str, dict[str, float]]:
    """Each mode's bench median (ms) per graph: the camera head at pool 8, as the frame's."""
    out = {}
    for k in modes:
        t = stage_times(res, k)
        if any(t.get(s) is None for s in STAGES):
            raise RuntimeError(
                f"step bench has no stage times of {k}: measure it first (--only bench,mix)"
            )
        out[k] = {s: t[s] for s in STAGES}
    return out


def predicted_ms(cfg: dict, times: dict, choice: dict[str, str]) -> float:
    """ms per steady-state frame of `choice` (graph → mode), from the stage medians `times`."""
    return sum(times[choice[s]][s] * per_frame(cfg, s) for s in STAGES)


def ranked(
    cfg: dict, times: dict, same: frozenset = frozenset()
) -> list[tuple[float, dict[str, str]]]:
    """Every choice of a mode per graph, fastest predicted first (ties: the modes' order); a
    (graph, mode) in `same` holds fp32's graph, so choices with it are left to fp32's."""
    modes = list(times)
    out = []
    for pick in itertools.product(modes, repeat=len(STAGES)):
        choice = dict(zip(STAGES, pick, strict=True))
        if any((g, m) in same for g, m in choice.items()):
            continue
        out.append((predicted_ms(cfg, times, choice), choice))
    return sorted(out, key=lambda t: (t[0], [modes.index(m) for m in t[1].values()]))


def same_as_fp32(manifests: dict[str, dict]) -> frozenset:
    """The (graph, mode) pairs whose graph is fp32's own: same file (sha256), same precision,
    same provider."""

    def key(entry):
        return entry["sha256"], entry["precision"], entry.get("provider", "cpu")

    ref = manifests["fp32"]["graphs"]
    return frozenset(
        (g, m)
        for m, man in manifests.items()
        if m != "fp32"
        for g in STAGES
        if key(man["graphs"][g]) == key(ref[g])
    )


def single(choice: dict[str, str]) -> str | None:
    """The mode of a choice that takes every graph from one mode, else None."""
    modes = set(choice.values())
    return modes.pop() if len(modes) == 1 else None


def name(choice: dict[str, str]) -> str:
    return "-".join(choice[s] for s in STAGES)


def points(rows: list[dict]) -> tuple[float, str] | None:
    """The largest deviation on points over a verify run's sequences, and where."""
    rows = [
        r
        for r in rows
        if r["check"].startswith("sequence")
        and r["output"] in ("points_local", "points_world")
    ]
    if not rows:
        return None
    r = max(rows, key=lambda r: r["rel"])
    return r["rel"], f"{r['output']}, {r['check']}"


def probe(g: str, m: str) -> dict[str, str]:
    """The fp32 model with graph `g` taken from mode `m`: that graph's share of a deviation."""
    return {s: m if s == g else "fp32" for s in STAGES}


def choose(
    cfg, times, deviation_of, tries: int, same: frozenset = frozenset()
) -> tuple[dict | None, list[dict]]:
    """The fastest choice (by prediction) whose points stay within POINTS_LIMIT.

    `deviation_of(choice)` measures one ((rel, where) or None: unreadable, counted as missing).
    A choice's predicted deviation is the sum of its graphs' shares, each measured by a probe
    when first needed (a graph of fp32, or in `same`, adds nothing); a choice whose shares pass
    the limit is passed over, the others are verified whole in ranked order, at most `tries`.
    Returns the choice (None: none held) and every run, probes included, in the order run:
    each with its role (`probe` or `candidate`), predicted time and deviation, and measured
    deviation."""
    measured: dict[str, tuple | None] = {}
    runs: list[dict] = []

    def run(choice, role, predicted):
        key = name(choice)
        if key not in measured:
            measured[key] = dev = deviation_of(choice)
            runs.append(
                {
                    "choice": choice,
                    "role": role,
                    "predicted_ms": predicted_ms(cfg, times, choice),
                    "predicted_points": predicted,
                    "points": dev[0] if dev else None,
                    "where": dev[1] if dev else None,
                    "within": dev is not None and dev[0] <= POINTS_LIMIT,
                }
            )
        elif role == "candidate":
            # A probe that is also the next candidate: it was verified whole already.
            r = next(r for r in runs if name(r["choice"]) == key)
            r["role"], r["predicted_points"] = "candidate", predicted
        return measured[key]

    def share(g, m):
        if m == "fp32" or (g, m) in same:
            return 0.0
        dev = run(probe(g, m), "probe", None)
        return dev[0] if dev else float("inf")

    verified = 0
    for _, choice in ranked(cfg, times, same):
        if verified >= max(1, tries):
            break
        predicted = 0.0
        for g, m in choice.items():
            predicted += share(g, m)
            if predicted > POINTS_LIMIT:
                break
        if predicted > POINTS_LIMIT:
            continue
        verified += 1
        dev = run(choice, "candidate", predicted)
        if dev is not None and dev[0] <= POINTS_LIMIT:
            return choice, runs
    return None, runs


def mixed_dir(dirs: dict, choice: dict[str, str], root: Path) -> Path:
    """The model directory of `choice` under `root`, written if missing (the graphs copied)."""
    from wint3r_export.mix import mix_dir

    out = root / name(choice)
    if not (out / "manifest.json").is_file():
        mix_dir({g: dirs[m] for g, m in choice.items()}, out, log=lambda *_: None)
    return out


def soak_run(model: Path, lib, threads: int) -> dict:
    """One stream of SOAK_FRAMES frames at 512×384 (`examples/soak`, a block per window): its
    steady windows' ms per new frame, whole and per graph."""
    with tempfile.TemporaryDirectory() as tmp:
        doc = Path(tmp) / "soak.json"
        cmd = [
            REPO / "target" / "release" / "examples" / "soak",
            "--models", model, "--frames", SOAK_FRAMES, "--height", HEIGHT, "--width", WIDTH,
            "--block", 2, "--at", SOAK_FRAMES, "--every", SOAK_FRAMES, "--threads", threads,
            "--json", doc,
        ]  # fmt: skip
        p = run(cmd, 3600, {"ORT_DYLIB_PATH": str(lib)}, capture_output=True)
        if p.returncode != 0:
            raise RuntimeError(
                f"soak of {rel(model)} failed (exit {p.returncode}): {p.stderr[-2000:]}"
            )
        out = schema.load(doc, schema.SOAK)
    # The first window's block (its first runs) is left out, as the PyTorch step's streams do.
    steady = steady_blocks(out)
    return {
        "ms_per_frame": [b["ms_per_frame"] for b in steady],
        "stages_ms_per_frame": {
            s: [b.get(f) for b in steady] for s, f in SOAK_STAGE.items()
        },
    }


def interleaved(
    runs: dict[str, tuple[Path, str]], rounds: int, threads: int, args=None
) -> dict:
    """`runs` (key → model directory, library) streamed in interleaved rounds: per key the
    median ms per new frame over every steady window of every round, per graph too, and each
    round's windows."""
    samples = {k: [] for k in runs}
    loads = []
    for _ in range(max(1, rounds)):
        for k, (model, lib) in runs.items():
            loads.append(quiet(args) if args is not None else None)
            samples[k].append(soak_run(model, lib, threads))
    out = {}
    for k, rs in samples.items():
        ms = [x for r in rs for x in r["ms_per_frame"]]
        out[k] = {
            "dir": rel(runs[k][0]),
            "lib": rel(runs[k][1]),
            "ms_per_frame": statistics.median(ms),
            "range_ms": [min(ms), max(ms)],
            "windows": len(ms),
            "stages_ms_per_frame": {
                s: statistics.median(v)
                for s in STAGES
                if (
                    v := [
                        x
                        for r in rs
                        for x in r["stages_ms_per_frame"][s]
                        if x is not None
                    ]
                )
            },
            "rounds": [r["ms_per_frame"] for r in rs],
        }
    out["loads"] = loads
    return out


def measure(args, dirs, res):
    if "bf16" not in dirs:
        return {
            "skipped": "no OpenVINO bf16 mode on this run (see the log): int8 and fp32 alone "
            "mix per graph in a `quantize` recipe"
        }
    modes = [k for k in MODES if k in dirs]
    cfg = res["config"]
    times = stages_of(res, modes)
    root = WORK / "mixed"
    root.mkdir(parents=True, exist_ok=True)
    verified = {}

    def deviation_of(choice):
        k = single(choice)
        if k and (res.get("verify") or {}).get(k):
            return points(res["verify"][k]["rows"])
        d = dirs[k] if k else mixed_dir(dirs, choice, root)
        openvino = any(c == "bf16" for c in choice.values())
        try:
            verified[name(choice)] = verify.run_verify(
                args, d, f"mix-{name(choice)}", openvino=openvino
            )
        finally:
            if not k:
                # Its graphs are copies (2–3 GB each for the full model, a dozen runs would
                # fill a disk); the chosen one is written again for its streams.
                shutil.rmtree(d, ignore_errors=True)
        return points(verified[name(choice)]["rows"])

    manifests = {k: json.loads((dirs[k] / "manifest.json").read_text()) for k in modes}
    same = same_as_fp32(manifests)
    chosen, tried = choose(cfg, times, deviation_of, args.mix_tries, same)
    out = {
        "stages_ms": times,
        "same_as_fp32": sorted(f"{g}:{m}" for g, m in same),
        "limit": POINTS_LIMIT,
        "tries": tried,
        "verify": verified,
        "chosen": chosen,
        "dir": None,
        "streams": None,
    }
    if chosen is None:
        return out
    mixed = dirs[single(chosen)] if single(chosen) else mixed_dir(dirs, chosen, root)
    out["dir"] = rel(mixed)
    runs = {k: (dirs[k], ort_lib(res, k)) for k in modes}
    if "int8" in chosen.values():
        runs[INT8_ON_OPENVINO] = (dirs["int8"], OPENVINO_LIB)
    runs["mixed"] = (mixed, OPENVINO_LIB)
    out["streams"] = interleaved(runs, args.open_rounds, args.threads, args)
    out["manifest_precision"] = json.loads((mixed / "manifest.json").read_text())[
        "precision"
    ]
    return out
