"""Peak RSS of `wint3r reconstruct` per mode (under /usr/bin/time -v) and its run.json."""

from __future__ import annotations

from ..common import ort_lib, quiet, reconstruct_measured


def measure(args, dirs, res):
    out = {}
    for key, d in dirs.items():
        quiet(args)
        r = reconstruct_measured(
            d, ort_lib(res, key), args.threads, ["--skip-hash-check"]
        )
        size = sum(f.stat().st_size for f in d.iterdir() if f.is_file())
        out[key] = {**r, "model_bytes": size}
    return out
