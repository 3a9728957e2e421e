"""The PyTorch reference loop (upstream's online inference), optionally interleaved with Rust
streams of `examples/soak` so that both sides of the speed-up ran on the same machine; in fp32
(`torch`) and, on a CPU that multiplies bf16 natively, under `torch.autocast("cpu",
dtype=torch.bfloat16)` (`torch_bf16`): the one line a PyTorch user adds. Each also compiled with
`torch.compile` (`torch_compile`, `torch_bf16_compile`), the other line a PyTorch user tries:
the report takes the fastest of the four as the strongest PyTorch baseline."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import tempfile
import time
from pathlib import Path

from .. import schema
from ..classes import native_bf16
from ..common import (
    HEIGHT,
    REPO,
    WIDTH,
    loadavg,
    ort_lib,
    quiet,
    rel,
    worker,
)


def work(params: dict) -> dict:
    """The PyTorch reference loop (upstream's online inference) on random frames."""
    import resource

    import torch
    from wint3r_export.config import get_config
    from wint3r_export.init import randomize
    from wint3r_export.model import WinT3R
    from wint3r_export.reference import run_torch, schedule

    torch.set_num_threads(params["threads"])
    torch.set_num_interop_threads(1)
    torch.set_grad_enabled(False)
    cfg = get_config(params["config"])
    t0 = time.perf_counter()
    model = randomize(WinT3R(cfg), params["seed"]).eval()
    build_s = time.perf_counter() - t0
    if params.get("compile"):
        _compile(model)
    gen = torch.Generator().manual_seed(5)
    n, h, w = params["frames"], params["height"], params["width"]
    images = torch.randn(n, 3, h, w, generator=gen)
    warm = params["warmup_frames"]
    warm_s = 0.0
    if warm:
        t0 = time.perf_counter()
        with _precision(params):
            run_torch(model, images[:warm])
        warm_s = time.perf_counter() - t0
    # Window boundaries: run_torch calls model.encode once per window, then the camera head
    # once over the whole pool. Wrapping the two (instance attributes) times every window
    # without changing the loop.
    marks: list[tuple[str, float]] = []
    # Interleaving: every `every` windows the loop pauses and the Rust streams run, so both sides
    # see the same machine; the clock stops while they run.
    inter = params.get("interleave") or {}
    paused = [0.0]
    rust: dict[str, list] = {r["mode"]: [] for r in inter.get("runs", [])}

    def clock() -> float:
        return time.perf_counter() - paused[0]

    def mark(name, fn):
        def wrapped(*a, **k):
            done = sum(1 for m, _ in marks if m == "window")
            if name == "window" and inter and done and done % inter["every"] == 0:
                t = time.perf_counter()
                for r in inter["runs"]:
                    rust[r["mode"]].append(
                        _rust_chunk(r["cmd"], r["env"], after_window=done)
                    )
                paused[0] += time.perf_counter() - t
            marks.append((name, clock()))
            return fn(*a, **k)

        return wrapped

    model.encode = mark("window", model.encode)
    model.cam_head.forward_pool = mark("pool", model.cam_head.forward_pool)
    t0 = clock()
    with _precision(params):
        run_torch(model, images)
    seconds = clock() - t0
    windows = len(schedule(n, cfg.window_size, cfg.window_stride))
    starts = [t for name, t in marks if name == "window"]
    pool_start = next(t for name, t in marks if name == "pool")
    window_s = [b - a for a, b in zip(starts, [*starts[1:], pool_start], strict=True)]
    rest = seconds - sum(window_s)
    median_based = (statistics.median(window_s) * windows + rest) / n
    variant = params.get("autocast") or params.get("compile")
    deviation = _deviation(model, images, params) if variant else None
    return {
        "torch": torch.__version__,
        "autocast": params.get("autocast"),
        "compile": COMPILE if params.get("compile") else None,
        "deviation": deviation,
        "threads": torch.get_num_threads(),
        "config": cfg.name,
        "frames": n,
        "height": h,
        "width": w,
        "windows": windows,
        "encoder_calls_frames": windows * cfg.window_size,
        "seconds": seconds,
        "seconds_per_frame_mean": seconds / n,
        "seconds_per_frame": median_based,
        "window_seconds": window_s,
        "after_windows_seconds": rest,
        "warmup_frames": warm,
        "warmup_seconds": warm_s,
        "model_build_seconds": build_s,
        "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "interleaved": rust,
        "interleave_every": inter.get("every"),
        "paused_seconds": paused[0],
    }


AUTOCAST_PATCH = (
    "none to the model; `run_torch` widens the heads' bf16 outputs with `.float()` before "
    "`.numpy()`. Upstream's loop also needs its pure-PyTorch RoPE (`RoPE2D.forward`) run "
    'inside `torch.autocast("cpu", enabled=False)`: its `torch.cat` raises '
    '"Unexpected floating ScalarType in at::autocast::prioritize" under CPU autocast'
)
# The deviation from fp32 is measured on this many of the timed frames (two runs more).
DEVIATION_FRAMES = 8
COMPILE = (
    "`torch.compile` (inductor, default mode) of `encode`, `decode_window` and `pts_head` (one "
    "shape each: a window's) and of `cam_head.forward_pool` with `dynamic=True` (the pool grows); "
    "compiled in the warm-up call, whose time is the compile time"
)


def _compile(model) -> None:
    """The loop's four calls compiled in place (the loop itself is unchanged)."""
    import torch

    for name in ("encode", "decode_window", "pts_head"):
        setattr(model, name, torch.compile(getattr(model, name)))
    head = model.cam_head
    head.forward_pool = torch.compile(head.forward_pool, dynamic=True)


def _precision(params: dict):
    """The loop's precision context: bf16 autocast where `params["autocast"]` asks for it."""
    import contextlib

    import torch

    if params.get("autocast") == "bf16":
        return torch.autocast("cpu", dtype=torch.bfloat16)
    return contextlib.nullcontext()


def _deviation(model, images, params: dict) -> list[dict]:
    """The variant's loop (autocast, compiled, or both) against the eager fp32 loop on the
    first frames, output by output, with the measures `verify` prints for the runtime's modes
    (max abs, and max abs over the fp32 output's largest magnitude), plus the poses'
    translation and rotation."""
    import numpy as np
    from wint3r_export.config import get_config
    from wint3r_export.init import randomize
    from wint3r_export.model import WinT3R
    from wint3r_export.parity import compare
    from wint3r_export.reference import run_torch

    x = images[:DEVIATION_FRAMES]
    eager = model
    if params.get("compile"):
        eager = randomize(WinT3R(get_config(params["config"])), params["seed"]).eval()
    ref = run_torch(eager, x)
    del eager
    with _precision(params):
        got = run_torch(model, x)
    what = " + ".join(
        w
        for w, on in (
            ("bf16 autocast", params.get("autocast")),
            ("torch.compile", params.get("compile")),
        )
        if on
    )
    check = f"{what} vs eager fp32 loop ({len(x)} frames)"
    rows = [
        compare(check, name, getattr(got, name), getattr(ref, name), np.inf)
        for name in ("points_world", "points_local", "conf")
    ]
    rows.append(
        compare(check, "translation", got.poses[:, :3], ref.poses[:, :3], np.inf)
    )
    dots = np.abs(np.sum(_unit(got.poses[:, 3:]) * _unit(ref.poses[:, 3:]), axis=1))
    angle = float(np.degrees(2 * np.arccos(np.clip(dots, 0, 1))).max())
    out = [{"output": r.output, "max_abs": r.max_abs, "rel": r.rel} for r in rows]
    return out + [{"output": "rotation (deg)", "max_abs": angle, "rel": None}]


def _unit(q):
    import numpy as np

    q = np.asarray(q, np.float64)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def steady_blocks(soak: dict) -> list[dict]:
    """A soak run's blocks after its first window's (the first runs of every graph)."""
    first = min(
        b["first_frame"] for b in soak["blocks"] if b["camera_head_ms_per_frame"] > 0
    )
    return [b for b in soak["blocks"] if b["first_frame"] > first]


def _rust_chunk(cmd: list, env: dict, after_window: int) -> dict:
    """One Rust stream (`examples/soak`, a block per window) between two PyTorch windows: its
    steady windows, i.e. every window after the first, in ms per new frame."""
    t = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        doc = Path(tmp) / "soak.json"
        p = subprocess.run(
            [*(str(c) for c in cmd), "--json", str(doc)],
            check=False,
            cwd=REPO,
            env={**os.environ, **env},
            capture_output=True,
            text=True,
            timeout=3600,
        )
        if p.returncode != 0:
            raise RuntimeError(
                f"{cmd[0]} failed (exit {p.returncode}): {p.stderr[-2000:]}"
            )
        out = schema.load(doc, schema.SOAK)
    steady = steady_blocks(out)
    return {
        "after_window": after_window,
        "wall_seconds": time.perf_counter() - t,
        "loadavg": loadavg(),
        "ms_per_frame": [b["ms_per_frame"] for b in steady],
    }


def measure(args, dirs, res):
    return _measure(args, dirs, res, autocast=None)


def measure_bf16(args, dirs, res):
    """The loop under bf16 autocast, on a CPU with native bf16 only (elsewhere autocast
    emulates bf16 and is slower than fp32: fp32 is the strongest PyTorch there)."""
    if not native_bf16(res["env"].get("cpu_flags", [])):
        return {
            "skipped": "no native bf16 (avx512_bf16 or amx_bf16): fp32 is the strongest"
        }
    r = _measure(args, dirs, res, autocast="bf16")
    r["patch"] = AUTOCAST_PATCH
    return r


def measure_compile(args, dirs, res):
    """The fp32 loop with its calls compiled by `torch.compile`."""
    return _measure(args, dirs, res, autocast=None, compile=True)


def measure_bf16_compile(args, dirs, res):
    """The bf16 autocast loop compiled, on a CPU with native bf16 only (as `torch_bf16`)."""
    if not native_bf16(res["env"].get("cpu_flags", [])):
        return {
            "skipped": "no native bf16 (avx512_bf16 or amx_bf16): see torch_compile"
        }
    r = _measure(args, dirs, res, autocast="bf16", compile=True)
    r["patch"] = AUTOCAST_PATCH
    return r


def _measure(args, dirs, res, autocast: str | None, compile: bool = False):
    m = json.loads((dirs["fp32"] / "manifest.json").read_text())
    src = m.get("source", {}).get("checkpoint", "random:0")
    seed = int(src.split(":", 1)[1]) if src.startswith("random:") else 0
    params = {
        "config": m["config"]["name"],
        "seed": seed,
        "frames": args.torch_frames,
        "height": HEIGHT,
        "width": WIDTH,
        "threads": args.threads,
        "warmup_frames": args.torch_warmup,
        "interleave": _interleave(args, dirs, res),
        "autocast": autocast,
        "compile": compile,
    }
    if compile and params["warmup_frames"] < m["window"]["size"]:
        # The warm-up call compiles the window's calls: it must run one.
        params["warmup_frames"] = m["window"]["size"]
    quiet(args, heavy=True)
    load0 = loadavg()
    r = worker("torch", params, 6 * 3600)
    r["load_before"], r["load_after"] = load0, loadavg()
    r["weights"] = (
        src
        if src.startswith("random:")
        else "random:0 (the export's checkpoint is not needed for timing)"
    )
    return r


def _interleave(args, dirs, res) -> dict | None:
    """The Rust streams run between the PyTorch windows (`--interleave-every`): `examples/soak`
    on 10 frames of 512×384 (4 windows, the first one not counted), one per mode in
    `--interleave-modes` that has a model directory."""
    if not args.interleave_every or res["env"]["tiny_only"]:
        return None
    runs = []
    for mode in args.interleave_modes.split(","):
        if mode not in dirs:
            continue
        lib = ort_lib(res, mode)
        cmd = [
            REPO / "target" / "release" / "examples" / "soak",
            "--models", rel(dirs[mode]), "--frames", 10, "--height", HEIGHT, "--width", WIDTH,
            "--block", 2, "--at", 10, "--every", 10, "--threads", args.threads,
        ]  # fmt: skip
        runs.append(
            {
                "mode": mode,
                "cmd": [rel(c) if isinstance(c, Path) else str(c) for c in cmd],
                "env": {"ORT_DYLIB_PATH": rel(lib)},
            }
        )
    return {"every": args.interleave_every, "runs": runs} if runs else None
