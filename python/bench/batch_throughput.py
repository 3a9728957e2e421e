"""`wint3r batch` on N sequences against N separate `wint3r reconstruct` runs of the same
sequences, in interleaved rounds: wall time, sequences per minute, and the model opens saved.

    python python/bench/batch_throughput.py [--n 8] [--rounds 3] [--models onnx/tiny] ...

Run by `make bench-python` (only the standard library: it runs the release binary). Not a
test: it prints figures (and a JSON line last) for docs/batch.md.
"""

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from machine import ROOT, cpu


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--binary", default=str(ROOT / "target" / "release" / "wint3r"))
    p.add_argument("--models", default=str(ROOT / "onnx" / "tiny"))
    p.add_argument("--input", default=str(ROOT / "samples" / "scene"))
    p.add_argument("--n", type=int, default=8, help="sequences")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--outputs", default="cameras,tum,depth,run")
    args = p.parse_args()
    common = ["--models", args.models, "--threads", str(args.threads)]
    common += ["--outputs", args.outputs, "--quiet"]
    work = Path(tempfile.mkdtemp(prefix="wint3r-bench-"))
    manifest = work / "manifest.csv"
    names = [f"seq{i:02d}" for i in range(args.n)]
    manifest.write_text("input,name\n" + "".join(f"{args.input},{n}\n" for n in names))

    def batch() -> tuple[float, float]:
        out = work / "batch"
        shutil.rmtree(out, ignore_errors=True)
        start = time.perf_counter()
        subprocess.run(
            [args.binary, "batch", str(manifest), "--out-root", str(out), *common],
            check=True,
            capture_output=True,
        )
        wall = time.perf_counter() - start
        record = json.loads((out / "batch.json").read_text())
        assert [s["state"] for s in record["sequences"]] == ["done"] * args.n
        return wall, record["model_open_seconds"]

    def separate() -> tuple[float, float]:
        opens = 0.0
        start = time.perf_counter()
        for n in names:
            out = work / "separate" / n
            shutil.rmtree(out, ignore_errors=True)
            subprocess.run(
                [args.binary, "reconstruct", args.input, "--out", str(out), *common],
                check=True,
                capture_output=True,
            )
            opens += json.loads((out / "run.json").read_text())["open"]["seconds"]
        return time.perf_counter() - start, opens

    load_before = os.getloadavg()
    batch()  # warm: the graph cache, the page cache
    b_wall, s_wall, b_open, s_open, ratios = [], [], [], [], []
    try:
        for i in range(args.rounds):
            pair = (batch, separate) if i % 2 == 0 else (separate, batch)
            got = {f: f() for f in pair}
            (bw, bo), (sw, so) = got[batch], got[separate]
            b_wall.append(bw)
            s_wall.append(sw)
            b_open.append(bo)
            s_open.append(so)
            ratios.append(sw / bw)
            print(
                f"round {i + 1}: batch {bw:.1f} s, separate {sw:.1f} s", file=sys.stderr
            )
    finally:
        shutil.rmtree(work, ignore_errors=True)
    load_after = os.getloadavg()
    mb, ms = statistics.median(b_wall), statistics.median(s_wall)
    result = {
        "cpu": cpu(),
        "loadavg_1min": [round(load_before[0], 2), round(load_after[0], 2)],
        "model": Path(args.models).name,
        "threads": args.threads,
        "sequences": args.n,
        "frames_per_sequence": len(list(Path(args.input).glob("*.jpg"))),
        "outputs": args.outputs,
        "rounds": args.rounds,
        "batch_seconds": round(mb, 2),
        "separate_seconds": round(ms, 2),
        "batch_sequences_per_minute": round(60 * args.n / mb, 2),
        "separate_sequences_per_minute": round(60 * args.n / ms, 2),
        "speedup": round(ms / mb, 3),
        "paired_round_speedup_range": [round(min(ratios), 3), round(max(ratios), 3)],
        "saved_seconds_per_sequence": round((ms - mb) / args.n, 3),
        "batch_model_open_seconds": round(statistics.median(b_open), 3),
        "separate_model_open_seconds_per_run": round(
            statistics.median(s_open) / args.n, 3
        ),
    }
    print(
        f"{result['cpu']}; load {load_before[0]:.1f} -> {load_after[0]:.1f}\n"
        f"{result['model']}, {args.threads} threads, {args.n} sequences of "
        f"{result['frames_per_sequence']} frames, --outputs {args.outputs}, medians of "
        f"{args.rounds} rounds:\n"
        f"  wint3r batch        {mb:7.1f} s  {result['batch_sequences_per_minute']:6.1f} seq/min "
        f"(one open: {result['batch_model_open_seconds']} s)\n"
        f"  {args.n} x reconstruct    {ms:7.1f} s  "
        f"{result['separate_sequences_per_minute']:6.1f} seq/min "
        f"(open {result['separate_model_open_seconds_per_run']} s each)\n"
        f"  speedup {result['speedup']}x (rounds {result['paired_round_speedup_range']}), "
        f"{result['saved_seconds_per_sequence']} s saved per sequence"
    )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
