"""The Rust criterion benches (benches/stages.rs): per model the criterion estimates of each
bench and the orchestration share, from the bench's results document (schema `wint3r.bench`)."""

from __future__ import annotations

import json
import os
import subprocess
import time

from .. import schema
from ..common import REPO, WORK, loadavg, ort_lib, quiet, run

# A file's mtime comes from the kernel's coarse clock, which may lag time.time() by a tick: a file
# written just after `since` can carry an mtime a few ms before it.
MTIME_SLACK_S = 1.0


def _criterion(bench_id: str, since: float) -> dict | None:
    """Criterion's estimates of one bench (`<model>/<bench>`), None unless written since `since`."""
    f = REPO / "target" / "criterion" / bench_id / "new" / "estimates.json"
    if not f.is_file() or f.stat().st_mtime < since - MTIME_SLACK_S:
        return None
    e = json.loads(f.read_text())
    sample = f.parent / "sample.json"
    iters = None
    samples = None
    if sample.is_file():
        s = json.loads(sample.read_text())
        iters = int(sum(s.get("iters", [])))
        samples = [
            t / i / 1e6 for t, i in zip(s["times"], s["iters"], strict=True) if i
        ]
    return {
        "median_ms": e["median"]["point_estimate"] / 1e6,
        "median_ci_ms": [
            e["median"]["confidence_interval"]["lower_bound"] / 1e6,
            e["median"]["confidence_interval"]["upper_bound"] / 1e6,
        ],
        "mean_ms": e["mean"]["point_estimate"] / 1e6,
        "iterations": iters,
        "samples_ms": samples,
    }


def measure(args, dirs, res):
    models = [dirs["fp32"]] if not res["env"]["tiny_only"] else []
    # One ONNX Runtime library per process: the OpenVINO one (1.24.1) in a second run, which
    # skips the tiny group (measured in the first on the default library).
    runs = [("bench", ort_lib(res), [*models, dirs["int8"]], "1")]
    if "bf16" in dirs:
        runs.append(("bench-openvino", ort_lib(res, "bf16"), [dirs["bf16"]], "0"))
    load0 = quiet(args, heavy=True)
    since = time.time()
    WORK.mkdir(parents=True, exist_ok=True)
    docs = []
    for name, lib, group, tiny in runs:
        doc = WORK / f"{name}.json"
        doc.unlink(missing_ok=True)
        env = {
            "ORT_DYLIB_PATH": lib,
            "WINT3R_BENCH_MODELS": os.pathsep.join(str(d) for d in group),
            "WINT3R_BENCH_THREADS": str(args.threads),
            "WINT3R_BENCH_SECS": str(args.bench_secs),
            "WINT3R_BENCH_JSON": str(doc),
            "WINT3R_BENCH_TINY": tiny,
        }
        cmd = ["cargo", "bench", "--bench", "stages"]
        p = run(cmd, 4 * 3600, env, stdout=subprocess.PIPE)
        (WORK / f"{name}.stdout").write_text(p.stdout)
        if p.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} ({name}) failed")
        docs.append(schema.load(doc, schema.BENCH))
    measured = {m["group"]: m for doc in docs for m in doc["models"]}
    groups = {"tiny": "tiny", **{k: d.name for k, d in dirs.items()}}
    if res["env"]["tiny_only"]:
        groups["fp32"] = "tiny"
    out = {
        "groups": groups,
        "load_before": load0,
        "load_after": loadavg(),
        "seconds": time.time() - since,
        # The step's own (a later run that measures other steps may pass another).
        "bench_secs": args.bench_secs,
    }
    for key, group in groups.items():
        m = measured.get(group)
        ids = set(m["benches"]) if m else set()
        out[key] = {
            "benches": {
                k: _criterion(f"{group}/{b}", since) if f"{group}/{b}" in ids else None
                for k, b in schema.BENCHES.items()
            },
            "orchestration": m["orchestration"] if m else None,
        }
    return out
