"""Builds the release binary, the soak example and the benches."""

from __future__ import annotations

from ..common import ort_lib, run


def measure(args, dirs, res):
    env = {"ORT_DYLIB_PATH": ort_lib(res)}
    for cmd in (
        ["cargo", "build", "--release", "--bin", "wint3r", "--example", "soak"],
        ["cargo", "bench", "--bench", "stages", "--no-run"],
    ):
        if run(cmd, 3600, env).returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed")
    return {"ok": True}
