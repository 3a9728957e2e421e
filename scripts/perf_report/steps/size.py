"""The lower-resolution option (`wint3r reconstruct --size N`): graph time per frame by size."""

from __future__ import annotations

import json
import subprocess
import tempfile
from pathlib import Path

from ..common import REPO, STAGES, WINT3R, loadavg, ort_lib, quiet, run

# `wint3r reconstruct --size`: the long edges measured, upstream's 512 first.
SIZES = (512, 384, 256)


def measure(args, dirs, res):
    """The lower-resolution option: the same 8-frame reconstruct at each of SIZES, one mode after
    the other (fp32, and OpenVINO bf16 when measured), the sizes of a mode back to back."""
    out = {}
    for key in [k for k in ("fp32", "bf16") if k in dirs]:
        lib = ort_lib(res, key)
        runs = []
        for size in SIZES:
            quiet(args)
            with tempfile.TemporaryDirectory() as tmp:
                cmd = [
                    WINT3R, "reconstruct", REPO / "samples" / "scene",
                    "--models", dirs[key], "--out", tmp, "--skip-hash-check", "--outputs", "run,cameras",
                    "--quiet", "--threads", args.threads, "--ort-lib", lib, "--size", size,
                ]  # fmt: skip
                p = run(cmd, 7200, stdout=subprocess.PIPE)
                if p.returncode != 0:
                    raise RuntimeError(
                        f"wint3r reconstruct --size {size} with {dirs[key]} failed"
                    )
                run_json = json.loads((Path(tmp) / "run.json").read_text())
                cams = json.loads((Path(tmp) / "cameras.json").read_text())
            st = run_json["stage_seconds"]
            mi = cams["frames"][0]["model_intrinsics"]
            runs.append(
                {
                    "size": size,
                    "load": loadavg(),
                    "frames": run_json["frames"],
                    "graph_seconds": sum(st.get(g, 0.0) for g in STAGES),
                    "stage_seconds": st,
                    "wall_seconds": run_json["wall_seconds"],
                    "model_size": [mi["width"], mi["height"]],
                }
            )
        out[key] = runs
    return out
