"""Time to the first frame per mode: `wint3r reconstruct` of one window's frames, as a user's
first run (the cache of optimised graphs empty: every graph is optimised and saved), a later run
(the graphs from that cache, their weights memory-mapped) and a run without the cache, each a
fresh process. The figures are the run's own `run.json` (`open`, `first_frame_seconds`: from the
start of the run to its first frame written) and the process's peak resident memory."""

from __future__ import annotations

import tempfile

from ..common import OPENVINO_LIB, ort_lib, reconstruct_measured, wait_for_quiet

# (name, extra reconstruct flags; CACHE is the run's cache folder)
RUNS = (
    ("first", ["--cache-dir", "CACHE"]),
    ("later", ["--cache-dir", "CACHE"]),
    ("no_cache", ["--no-cache"]),
)


def measure(args, dirs, res):
    window = res["config"]["window_size"]
    out = {}
    for key, d in dirs.items():
        lib = OPENVINO_LIB if key == "bf16" else ort_lib(res)
        runs = {}
        with tempfile.TemporaryDirectory() as cache:
            for name, extra in RUNS:
                load = wait_for_quiet(args.quiet_wait, args.quiet_load)
                flags = [
                    "--max-frames",
                    window,
                    *(cache if x == "CACHE" else x for x in extra),
                ]
                r = reconstruct_measured(d, lib, args.threads, flags)
                run_json, o = r["run"], r["run"].get("open") or {}
                runs[name] = {
                    "wall_s": r["wall_s"],
                    "max_rss_kib": r["max_rss_kib"],
                    "how": r["how"],
                    "load": load,
                    "frames": run_json["frames"],
                    "first_frame_s": run_json.get("first_frame_seconds"),
                    "open_s": o.get("seconds"),
                    "sessions_s": o.get("sessions_seconds"),
                    "hash": o.get("hash"),
                    "graphs": {
                        g: {k: v.get(k) for k in ("cache", "seconds", "written")}
                        for g, v in (o.get("graphs") or {}).items()
                    },
                }
        out[key] = runs
    return out
