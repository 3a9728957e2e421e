"""Peak RSS of `wint3r reconstruct` per mode (under /usr/bin/time -v) and its run.json."""

from __future__ import annotations

from ..common import OPENVINO_LIB, ort_lib, reconstruct_measured, wait_for_quiet


def measure(args, dirs, res):
    out = {}
    for key, d in dirs.items():
        wait_for_quiet(args.quiet_wait, args.quiet_load)
        lib = OPENVINO_LIB if key == "bf16" else ort_lib(res)
        r = reconstruct_measured(d, lib, args.threads, ["--skip-hash-check"])
        size = sum(f.stat().st_size for f in d.iterdir() if f.is_file())
        out[key] = {**r, "model_bytes": size}
    return out
