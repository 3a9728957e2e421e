"""The soak of the tiny model (examples/soak.rs): RSS growth and time per frame along a long
stream, from its results document (schema `wint3r.soak`)."""

from __future__ import annotations

import subprocess

from .. import schema
from ..common import REPO, WORK, ort_lib, quiet, run


def measure(args, dirs, res):
    quiet(args)
    WORK.mkdir(parents=True, exist_ok=True)
    out = WORK / "soak.json"
    out.unlink(missing_ok=True)
    cmd = [
        REPO / "target" / "release" / "examples" / "soak",
        "--models", "onnx/tiny",
        "--frames", args.soak_frames, "--height", 64, "--width", 96, "--at", 100,
        "--threads", args.threads, "--json", out,
    ]  # fmt: skip
    # stdout carries the same document; the file is what is read.
    p = run(cmd, 7200, {"ORT_DYLIB_PATH": ort_lib(res)}, stdout=subprocess.DEVNULL)
    if p.returncode != 0:
        raise RuntimeError("soak failed")
    return schema.load(out, schema.SOAK)
