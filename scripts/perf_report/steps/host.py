"""The CLI's own work outside the four graphs: `wint3r reconstruct samples/scene` with every
default output (the fused cloud, the depth and confidence maps, the COLMAP model, ...), a fresh
process per run, on the mode whose steady-state frame the bench found fastest (the target's
frame) and on the tiny model (where it weighs most).

Per run: the process's wall time less the model's open and the four graphs' own time
(`run.json`), per frame; and its parts: `run.json`'s `preprocess` (decode, resize, normalise),
`filter` (the point filters and the focal fit) and `write` (the writers frame by frame, the
fused cloud included); `finish`, the time after `run.json`'s clock stopped (the files written
once at the end from every frame's points, and the process's exit); the rest is the stream's
own orchestration. `--no-edge-filter`, as the demo: random weights make every pixel a depth
edge, and the writers' cost grows with the points they are given, most of which a trained
model keeps. Medians over `--open-rounds` rounds, every round's value kept."""

from __future__ import annotations

import statistics

from ..common import REPO, STAGES, ort_lib, quiet, reconstruct_measured
from ..derived import fastest_mode

FLAGS = ["--skip-hash-check", "--no-edge-filter"]
PARTS = ("preprocess", "filter", "write")


def one_run(d, lib, args) -> dict:
    load = quiet(args)
    r = reconstruct_measured(d, lib, args.threads, FLAGS, outputs=None)
    run = r["run"]
    st, frames = run.get("stage_seconds") or {}, run["frames"]
    graphs = sum(st.get(g, 0.0) for g in STAGES)
    opened = (run.get("open") or {}).get("seconds") or 0.0
    host = r["wall_s"] - opened - graphs
    parts = {p: st.get(p, 0.0) for p in PARTS}
    parts["finish"] = r["wall_s"] - run["wall_seconds"]
    return {
        "load": load,
        "frames": frames,
        "wall_s": r["wall_s"],
        "run_json_wall_s": run["wall_seconds"],
        "open_s": opened,
        "graphs_s": graphs,
        "host_ms_per_frame": 1e3 * host / frames,
        "parts_ms_per_frame": {p: 1e3 * v / frames for p, v in parts.items()},
        "pixels": (run.get("filtered") or {}).get("pixels"),
        "points_kept": (run.get("filtered") or {}).get("kept"),
    }


def summarise(runs: list[dict]) -> dict:
    med = statistics.median
    return {
        **{k: runs[0][k] for k in ("frames", "pixels", "points_kept")},
        "graphs_ms_per_frame": med(1e3 * r["graphs_s"] / r["frames"] for r in runs),
        "host_ms_per_frame": med(r["host_ms_per_frame"] for r in runs),
        "parts_ms_per_frame": {
            p: med(r["parts_ms_per_frame"][p] for r in runs) for p in (*PARTS, "finish")
        },
        "rounds": runs,
    }


def measure(args, dirs, res):
    best = fastest_mode(res, dirs)
    if best is None:
        raise RuntimeError("step bench has no steady state: measure it first")
    runs = {best: (dirs[best], ort_lib(res, best))}
    tiny = REPO / "onnx" / "tiny"
    if dirs[best] != tiny:
        runs["tiny"] = (tiny, ort_lib(res, "fp32"))
    got = {k: [] for k in runs}
    for _ in range(max(1, args.open_rounds)):
        for k, (d, lib) in runs.items():
            got[k].append(one_run(d, lib, args))
    return {
        "fastest": best,
        "flags": FLAGS,
        "runs": {k: summarise(v) for k, v in got.items()},
    }
