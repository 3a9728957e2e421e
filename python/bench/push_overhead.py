"""Python's overhead per pushed frame: the same decoded frames through `wint3r.Model.stream()`
and through the crate's stream (python/examples/push_bench.rs), on one ONNX Runtime library
(the onnxruntime wheel's), the same threads, in interleaved rounds; medians.

    python python/bench/push_overhead.py [--models onnx/tiny] [--rounds 7] ...

Run by `make bench-python` in a venv with the wheel installed. Not a test: it prints figures
(and a JSON line last) for docs/python.md.
"""

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import wint3r
from machine import ROOT, cpu


def ort_lib() -> str:
    spec = importlib.util.find_spec("onnxruntime")
    assert spec and spec.submodule_search_locations
    return str(
        Path(spec.submodule_search_locations[0]) / "capi" / "libonnxruntime.so.1.31.1"
    )


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--models", default=str(ROOT / "onnx" / "tiny"))
    p.add_argument(
        "--rust",
        default=str(ROOT / "target" / "release" / "examples" / "push_bench"),
    )
    p.add_argument("--frames", nargs="+", default=None)
    p.add_argument("--length", type=int, default=24, help="frames per sequence")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--sequences", type=int, default=2, help="per side and round")
    args = p.parse_args()
    frames = args.frames or sorted(
        str(f) for f in (ROOT / "samples" / "scene").glob("*.jpg")
    )
    frames = (frames * (args.length // len(frames) + 1))[: args.length]
    model = wint3r.Model(args.models, threads=args.threads)
    arrays = [wint3r.decode(f) for f in frames]
    env = dict(os.environ, ORT_DYLIB_PATH=ort_lib())
    rust_cmd = [args.rust, args.models, str(args.threads), str(args.sequences), *frames]

    def python_side() -> list[float]:
        per_frame = []
        for _ in range(args.sequences):
            start = time.perf_counter()
            stream = model.stream()
            n = 0
            for a in arrays:
                n += len(stream.push(a))
            n += len(stream.finish())
            assert n == len(arrays)
            per_frame.append((time.perf_counter() - start) / n)
        return per_frame

    def rust_side() -> list[float]:
        out = subprocess.run(
            rust_cmd, env=env, check=True, capture_output=True, text=True
        ).stdout
        runs = [json.loads(line) for line in out.splitlines() if line.startswith("{")]
        assert all(r["frames"] == len(arrays) for r in runs), runs
        return [r["seconds"] / r["frames"] for r in runs]

    load_before = os.getloadavg()
    python_side()  # warm: the first sequence pays one-off allocations on both sides
    py, rs, ratios = [], [], []
    for i in range(args.rounds):
        # Alternate which side goes first, so that a drift in the machine's load is shared.
        pair = (rust_side, python_side) if i % 2 == 0 else (python_side, rust_side)
        got = {f: f() for f in pair}
        r, q = got[rust_side], got[python_side]
        rs += r
        py += q
        ratios.append(statistics.median(q) / statistics.median(r))
        print(
            f"round {i + 1}: rust {statistics.median(r) * 1e3:.2f} ms/frame, "
            f"python {statistics.median(q) * 1e3:.2f} ms/frame",
            file=sys.stderr,
        )
    load_after = os.getloadavg()
    m_py, m_rs = statistics.median(py), statistics.median(rs)
    result = {
        "cpu": cpu(),
        "loadavg_1min": [round(load_before[0], 2), round(load_after[0], 2)],
        "model": Path(args.models).name,
        "threads": args.threads,
        "frames_per_sequence": len(arrays),
        "frame_size": list(arrays[0].shape),
        "sequences_per_side": len(py),
        "rust_ms_per_frame": round(m_rs * 1e3, 3),
        "python_ms_per_frame": round(m_py * 1e3, 3),
        "overhead_ms_per_frame": round((m_py - m_rs) * 1e3, 3),
        "overhead_percent": round((m_py / m_rs - 1) * 100, 2),
        "paired_round_ratio_median": round(statistics.median(ratios), 4),
        "paired_round_ratio_range": [round(min(ratios), 4), round(max(ratios), 4)],
    }
    print(
        f"{result['cpu']}; load {load_before[0]:.1f} -> {load_after[0]:.1f}\n"
        f"{result['model']}, {args.threads} threads, {len(arrays)} frames of "
        f"{arrays[0].shape[1]}x{arrays[0].shape[0]} a sequence, {len(py)} sequences a side:\n"
        f"  rust   {m_rs * 1e3:8.2f} ms/frame (median)\n"
        f"  python {m_py * 1e3:8.2f} ms/frame (median)\n"
        f"  overhead {result['overhead_ms_per_frame']:+.2f} ms/frame "
        f"({result['overhead_percent']:+.2f} %); paired rounds: python/rust median "
        f"{result['paired_round_ratio_median']}, range {result['paired_round_ratio_range']}"
    )
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
