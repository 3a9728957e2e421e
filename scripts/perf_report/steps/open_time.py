"""Time to the first frame per mode: `wint3r reconstruct` of one window's frames, as a user's
first run (the cache of optimised graphs empty: every graph is optimised and saved), a later run
(the graphs from that cache, their weights memory-mapped) and a run without the cache, each a
fresh process. The figures are the run's own `run.json` (`open`, `first_frame_seconds`: from the
start of the run to its first frame written) and the process's peak resident memory.

An open varies from run to run (the first one's writes most: 18-33 s for the same full fp32
model in one session on a Zen 4 EPYC), so the runs go in rounds (`--open-rounds`), every mode
once per round and every round with an empty cache, and each figure is the median over the
rounds, kept with every round's value (`samples`)."""

from __future__ import annotations

import statistics
import tempfile

from ..common import STAGES, ort_lib, quiet, reconstruct_measured

# (name, extra reconstruct flags; CACHE is the run's cache folder)
RUNS = (
    ("first", ["--cache-dir", "CACHE"]),
    ("later", ["--cache-dir", "CACHE"]),
    ("no_cache", ["--no-cache"]),
)

# The figures that are medians over the rounds; the rest (what the cache gave, the hash check,
# how memory was measured) are the first round's, the same in every round.
TIMED = ("wall_s", "max_rss_kib", "load", "first_frame_s", "open_s", "sessions_s")


def one_run(d, lib, args, flags) -> dict:
    load = quiet(args)
    r = reconstruct_measured(d, lib, args.threads, flags)
    run_json, o = r["run"], r["run"].get("open") or {}
    return {
        "wall_s": r["wall_s"],
        "max_rss_kib": r["max_rss_kib"],
        "how": r["how"],
        "load": load,
        "frames": run_json["frames"],
        "first_frame_s": run_json.get("first_frame_seconds"),
        "open_s": o.get("seconds"),
        "sessions_s": o.get("sessions_seconds"),
        # The four graphs' time over the run (its stages without preprocessing and writing).
        "stages_s": sum(
            (run_json.get("stage_seconds") or {}).get(g, 0.0) for g in STAGES
        ),
        "hash": o.get("hash"),
        "graphs": {
            g: {k: v.get(k) for k in ("cache", "seconds", "written")}
            for g, v in (o.get("graphs") or {}).items()
        },
    }


def summarise(samples: list[dict], timed: tuple[str, ...] = TIMED) -> dict:
    """The first round's record with each `timed` figure the median over `samples`."""
    out = dict(samples[0])
    for k in timed:
        values = [s[k] for s in samples if s.get(k) is not None]
        out[k] = statistics.median(values) if values else None
    out["samples"] = [{k: s.get(k) for k in timed} for s in samples]
    return out


def measure(args, dirs, res):
    window = res["config"]["window_size"]
    samples = {key: {name: [] for name, _ in RUNS} for key in dirs}
    for _ in range(max(1, args.open_rounds)):
        for key, d in dirs.items():
            lib = ort_lib(res, key)
            with tempfile.TemporaryDirectory() as cache:
                for name, extra in RUNS:
                    flags = [
                        "--max-frames",
                        window,
                        *(cache if x == "CACHE" else x for x in extra),
                    ]
                    samples[key][name].append(one_run(d, lib, args, flags))
    return {
        key: {name: summarise(s) for name, s in runs.items()}
        for key, runs in samples.items()
    }
