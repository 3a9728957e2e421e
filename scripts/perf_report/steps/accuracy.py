"""What each reduced precision changes in the answer: the shared room reconstructed in every
mode, and each of int8 and bf16 scored by `wint3r eval` with fp32's own run as the ground truth
(ATE, RPE, depth Abs Rel and δ, cloud accuracy; README "Scoring a run")."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..common import OPENVINO_LIB, REPO, WORK, ort_lib, run

# The shared room (real frames with ground truth) beside the project, see its README.
ROOM = REPO.parent / "shared" / "data" / "room"


def measure(args, dirs, res):
    if not (ROOM / "rgb").is_dir():
        raise RuntimeError(f"{ROOM} (the shared room) is missing")
    exe = REPO / "target" / "release" / "wint3r"
    runs = {}
    for key, d in dirs.items():
        lib = OPENVINO_LIB if key == "bf16" else ort_lib(res)
        out = WORK / f"room-{key}"
        cmd = [
            exe, "reconstruct", ROOM / "rgb", "--models", d, "--out", out, "--no-edge-filter",
            "--skip-hash-check", "--quiet", "--threads", args.threads, "--ort-lib", lib,
        ]  # fmt: skip
        if run(cmd, 7200).returncode != 0:
            raise RuntimeError(f"wint3r reconstruct of the room with {d} failed")
        runs[key] = out
    scores = {}
    for key in (k for k in ("int8", "bf16") if k in runs):
        report = WORK / f"eval-{key}.json"
        cmd = [exe, "eval", "--run", runs[key], "--gt", runs["fp32"], "--out", report]
        if run(cmd, 3600).returncode != 0:
            raise RuntimeError(f"wint3r eval of {key} against fp32 failed")
        scores[key] = scores_of(json.loads(report.read_text()), runs["fp32"])
    return scores


def scores_of(r: dict, fp32_run: Path) -> dict:
    """The figures the report keeps of a `wint3r eval` report against fp32's run."""
    t = r["trajectory"]["sim3"]
    return {
        "ate_rmse": t["ate"]["rmse"],
        "scale": t["scale"],
        "rpe_trans_rmse": t["rpe_translation"]["rmse"],
        "rpe_rot_deg_rmse": t["rpe_rotation_deg"]["rmse"],
        "depth": (r["depth"] or {}).get("per_sequence_median"),
        "accuracy": (r["point_cloud"] or {}).get("accuracy_mean"),
        # The size of fp32's trajectory, to read the ATE against.
        "extent": extent(fp32_run),
    }


def extent(run_dir: Path) -> float:
    """Largest camera distance from frame 0 in a run (its cameras.json)."""
    frames = json.loads((run_dir / "cameras.json").read_text())["frames"]
    return max(math.dist([r[3] for r in f["c2w"][:3]], [0, 0, 0]) for f in frames)
