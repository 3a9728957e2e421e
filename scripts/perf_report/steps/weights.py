"""OpenVINO bf16 with int8 weights (`wint3r-export int8-weights`) against the same mode with the
fp32 weights of the export, in one run: the files' size, and `wint3r reconstruct samples/scene`
(8 frames, without the cache, a fresh process each) for the open, the first frame, the stages'
time per frame and the peak RSS, in interleaved rounds (`--open-rounds`, medians); then each
directory's deviation from the fp32 PyTorch model (`verify --quick`) and, where the accuracy step
left fp32's run of the shared room, the int8-weights run of the room scored against it."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

from ..common import OPENVINO_LIB, WORK, rel
from . import accuracy, open_time, verify

FRAMES = 8


def int8_weights_dir(bf16):
    """The int8-weights variant of the OpenVINO directory, written if missing."""
    out = bf16.with_name(bf16.name + "-int8-weights")
    if not (out / "manifest.json").is_file():
        from wint3r_export.int8_weights import int8_weights_dir as write

        write(bf16, out)
    return out


def measure(args, dirs, res):
    if "bf16" not in dirs:
        raise RuntimeError(
            "the OpenVINO bf16 directory is not measured on this CPU (see the log)"
        )
    models = {"bf16": dirs["bf16"], "bf16_int8w": int8_weights_dir(dirs["bf16"])}
    out = {
        "dirs": {k: rel(d) for k, d in models.items()},
        "frames": FRAMES,
        "bytes": {},
        "runs": {},
    }
    from wint3r_export.manifest import graph_files

    for k, d in models.items():
        m = json.loads((d / "manifest.json").read_text())
        out["bytes"][k] = sum(
            (d / f).stat().st_size for g in m["graphs"].values() for f in graph_files(g)
        )
    samples = {k: [] for k in models}
    for _ in range(max(1, args.open_rounds)):
        for k, d in models.items():
            r = open_time.one_run(
                d, OPENVINO_LIB, args, ["--no-cache", "--max-frames", FRAMES]
            )
            r["stage_s_per_frame"] = r["stages_s"] / r["frames"]
            samples[k].append(r)
    timed = (*open_time.TIMED, "stage_s_per_frame")
    out["runs"] = {k: open_time.summarise(s, timed) for k, s in samples.items()}
    out["verify"] = {
        k: verify.run_verify(args, d, f"weights-{k}", openvino=True)
        for k, d in models.items()
    }
    fp32_room = WORK / "room-fp32"
    if (fp32_room / "run.json").is_file():
        with tempfile.TemporaryDirectory() as tmp:
            lib = str(OPENVINO_LIB)
            ran = accuracy.room(args, models["bf16_int8w"], lib, Path(tmp) / "run")
            out["room"] = accuracy.score(ran, fp32_room, Path(tmp) / "eval.json")
    else:
        out["room"] = None
    return out
