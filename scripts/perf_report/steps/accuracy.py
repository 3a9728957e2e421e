"""What each reduced precision changes in the answer: the shared room reconstructed in every
mode, and each of int8 and bf16 scored by `wint3r eval` with fp32's own run as the ground truth
(ATE, RPE, depth Abs Rel and δ, cloud accuracy; docs/eval.md)."""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..common import REPO, WINT3R, WORK, ort_lib, rel, run

# The shared room (real frames with ground truth) beside the project, see its README.
ROOM = REPO.parent / "shared" / "data" / "room"


def room(args, models: Path, lib: str, out: Path) -> Path:
    """`wint3r reconstruct` of the shared room with `models` into `out`."""
    cmd = [
        WINT3R, "reconstruct", ROOM / "rgb", "--models", models, "--out", out,
        "--no-edge-filter", "--skip-hash-check", "--quiet", "--threads", args.threads,
        "--ort-lib", lib,
    ]  # fmt: skip
    if run(cmd, 7200).returncode != 0:
        raise RuntimeError(f"wint3r reconstruct of the room with {rel(models)} failed")
    return out


def score(run_dir: Path, fp32_run: Path, report: Path) -> dict:
    """`wint3r eval` of `run_dir` against fp32's run: the figures the report keeps."""
    cmd = [WINT3R, "eval", "--run", run_dir, "--gt", fp32_run, "--out", report]
    if run(cmd, 3600).returncode != 0:
        raise RuntimeError(f"wint3r eval of {rel(run_dir)} against fp32 failed")
    r = json.loads(Path(report).read_text())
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


def measure(args, dirs, res):
    if not (ROOM / "rgb").is_dir():
        raise RuntimeError(f"{ROOM} (the shared room) is missing")
    runs = {
        k: room(args, d, ort_lib(res, k), WORK / f"room-{k}") for k, d in dirs.items()
    }
    return {
        k: score(runs[k], runs["fp32"], WORK / f"eval-{k}.json")
        for k in ("int8", "bf16")
        if k in runs
    }


def extent(run_dir: Path) -> float:
    """Largest camera distance from frame 0 in a run (its cameras.json)."""
    frames = json.loads((run_dir / "cameras.json").read_text())["frames"]
    return max(math.dist([r[3] for r in f["c2w"][:3]], [0, 0, 0]) for f in frames)
