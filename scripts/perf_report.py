#!/usr/bin/env python3
"""Measure the runtime and write docs/performance.md (`make bench-report`).

Everything in the report is measured by this script in one run, on this machine:

- the Rust criterion benches (benches/stages.rs) for the fp32 model, its int8 variant and its
  OpenVINO bf16 export: milliseconds per stage, steady state per frame, the orchestration share;
- FLOPs per stage from the manifest's dims (formulas in the report) and the achieved rates;
- the fp32, int8 and OpenVINO bf16 GEMM rates of ONNX Runtime (a MatMul graph, same threads);
- the PyTorch reference loop (wint3r_export.reference.run_torch) on the same frames size;
- peak RSS of `wint3r reconstruct` (under /usr/bin/time -v) and its run.json;
- a 10,000-frame soak of the tiny model (examples/soak.rs): RSS growth and time per frame;
- the int8 and bf16 deviation from fp32 (`wint3r_export.cli verify --quick`);
- ONNX Runtime's per-node profile of the stages that miss their targets.

Without models/full it says how to export it and reports the committed tiny model only.
Heavy measurements run in subprocesses of this script (`--worker ...`), one at a time; raw
results go to target/perf-report/results.json (`--render-only` rewrites the markdown from it).
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.metadata
import json
import math
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WORK = REPO / "target" / "perf-report"
RESULTS = WORK / "results.json"
ORT_LIB = REPO / ".cache" / "onnxruntime" / "libonnxruntime.so.1.31.1"
# `scripts/fetch-onnxruntime.sh openvino`: the unpacked onnxruntime-openvino wheel, both the
# library the Rust runtime loads and an importable `onnxruntime` for Python (PYTHONPATH).
OPENVINO_PY = REPO / ".cache" / "onnxruntime-openvino"
OPENVINO_LIB = OPENVINO_PY / "onnxruntime" / "capi" / "libonnxruntime.so.1.24.1"
# Precision modes: a model directory each (fp32 export, its int8 quantization, the OpenVINO export).
MODES = ("fp32", "int8", "bf16")
MODE_LABEL = {"fp32": "fp32", "int8": "int8", "bf16": "OpenVINO bf16"}
PY = sys.executable
HEIGHT, WIDTH = 384, 512
STAGES = ("encoder", "decoder_step", "point_head", "camera_head")
# The GEMM graphs run twice: before the bench and after the PyTorch run (the two timed
# comparisons), the rest (memory, deviation, op profiles) after.
ORDER = (
    "build",
    "gemm",
    "bench",
    "torch",
    "gemm",
    "soak",
    "rss",
    "size",
    "verify",
    "accuracy",
    "profile",
    "levers",
)
# Each step once, in run order (`--only` names them).
STEPS = tuple(dict.fromkeys(ORDER))


def log(msg: str) -> None:
    print(
        f"[perf_report {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True
    )


def loadavg() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def wait_for_quiet(max_wait: float, threshold: float) -> float:
    """Waits (up to max_wait s) for the 1-minute load average to fall below threshold."""
    t0 = time.time()
    while loadavg() > threshold and time.time() - t0 < max_wait:
        time.sleep(10)
    return loadavg()


class LoadSampler:
    """The 1-minute load average every 15 s, in a daemon thread, for the report."""

    def __init__(self, every: float = 15.0):
        import threading

        self.samples: list[tuple[float, float]] = [(time.time(), loadavg())]

        def loop():
            while True:
                time.sleep(every)
                self.samples.append((time.time(), loadavg()))

        threading.Thread(target=loop, daemon=True).start()

    def since(self, t0: float) -> dict:
        vals = [v for t, v in self.samples if t >= t0] or [loadavg()]
        vals.append(loadavg())
        return {
            "load_mean": statistics.mean(vals),
            "load_max": max(vals),
            "load_n": len(vals),
        }


def run(
    cmd: list[str], timeout: float, env: dict | None = None, **kw
) -> subprocess.CompletedProcess:
    log("$ " + " ".join(str(c) for c in cmd))
    full_env = {**os.environ, **(env or {})}
    return subprocess.run(
        [str(c) for c in cmd],
        check=False,
        cwd=REPO,
        env=full_env,
        timeout=timeout,
        text=True,
        **kw,
    )


def worker(name: str, params: dict, timeout: float, env: dict | None = None) -> dict:
    """Runs `--worker name` in a fresh interpreter and returns its JSON result."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.json"
        cmd = [
            PY,
            __file__,
            "--worker",
            name,
            "--params",
            json.dumps(params),
            "--out",
            out,
        ]
        p = run(cmd, timeout, env)
        if p.returncode != 0 or not out.is_file():
            raise RuntimeError(f"worker {name} failed (exit {p.returncode})")
        return json.loads(out.read_text())


# ----------------------------------------------------------------------------------------------
# FLOPs from the manifest's dims. 2 flops per multiply-add; linear layers, attention QK^T and AV,
# convolutions (incl. transposed). Norms, softmax, activations, RoPE, resizes, casts and
# residual adds are not counted.
# ----------------------------------------------------------------------------------------------


def flop_terms(
    cfg: dict, h: int, w: int, pool: int = 8
) -> dict[str, list[tuple[str, str, float]]]:
    """Per stage: [(term, formula, flops)]; decoder, point head and camera head per window."""
    p = cfg["patch_size"]
    rows, cols = h // p, w // p
    P = rows * cols
    E, Le, r = cfg["enc_dim"], cfg["enc_depth"], cfg["mlp_ratio"]
    D, Ld, S = cfg["dec_dim"], cfg["dec_depth"], cfg["state_size"]
    win = cfg["window_size"]
    T = win * (1 + P)
    C, I, Lc = cfg["cam_dim"], cfg["cam_iters"], cfg["cam_depth"]
    n = win
    Cp, up, R, Cl = (
        cfg["pts_proj_dim"],
        cfg["pts_upsample"],
        cfg["pts_res_blocks"],
        cfg["pts_last_conv"],
    )
    F = win
    enc = [
        ("patch embedding (p×p conv, 3→E)", "2·P·3p²·E", 2 * P * 3 * p * p * E),
        ("qkv + output projections", "L_e·2·P·E·4E", Le * 2 * P * E * 4 * E),
        ("attention QKᵀ + AV", "L_e·4·P²·E", Le * 4 * P * P * E),
        ("MLP", "L_e·2·2·P·E·rE", Le * 4 * P * E * r * E),
    ]
    dec = [
        ("decoder_embed (E→D, 4P tokens)", "2·4P·E·D", 2 * win * P * E * D),
        (
            "image: cross-attn projections (q, out on T; k, v on S)",
            "L_d·(4·T·D² + 4·S·D²)",
            Ld * (4 * T * D * D + 4 * S * D * D),
        ),
        ("image: cross-attn QKᵀ + AV (T × S)", "L_d·4·T·S·D", Ld * 4 * T * S * D),
        ("image: global self-attn projections", "L_d·8·T·D²", Ld * 8 * T * D * D),
        ("image: global self-attn QKᵀ + AV (T × T)", "L_d·4·T²·D", Ld * 4 * T * T * D),
        ("image: MLP", "L_d·4r·T·D²", Ld * 4 * r * T * D * D),
        ("image: local self-attn projections", "L_d·8·T·D²", Ld * 8 * T * D * D),
        (
            "image: local self-attn QKᵀ + AV (4 × (1+P)²)",
            "L_d·4·4·(1+P)²·D",
            Ld * 16 * (1 + P) ** 2 * D,
        ),
        ("image: MLP1", "L_d·4r·T·D²", Ld * 4 * r * T * D * D),
        ("state: self-attn projections", "L_d·8·S·D²", Ld * 8 * S * D * D),
        ("state: self-attn QKᵀ + AV (S × S)", "L_d·4·S²·D", Ld * 4 * S * S * D),
        (
            "state: cross-attn projections (q, out on S; k, v on T)",
            "L_d·(4·S·D² + 4·T·D²)",
            Ld * (4 * S * D * D + 4 * T * D * D),
        ),
        ("state: cross-attn QKᵀ + AV (S × T)", "L_d·4·S·T·D", Ld * 4 * S * T * D),
        ("state: MLP", "L_d·4r·S·D²", Ld * 4 * r * S * D * D),
    ]
    cam = [
        (
            "pose embedding + AdaLN modulation",
            "I·(2·n·7·C + 2·n·C·3C)",
            I * (2 * n * 7 * C + 2 * n * C * 3 * C),
        ),
        ("trunk qkv + output projections", "I·L_c·8·n·C²", I * Lc * 8 * n * C * C),
        (
            "trunk attention QKᵀ + AV (n × (pool+n))",
            "I·L_c·4·n·(pool+n)·C",
            I * Lc * 4 * n * (pool + n) * C,
        ),
        ("trunk MLP", "I·L_c·4r·n·C²", I * Lc * 4 * r * n * C * C),
        (
            "pose MLP (C→C/2→7)",
            "I·(2·n·C·C/2 + 2·n·C/2·7)",
            I * (n * C * C + n * C * 7),
        ),
    ]
    pts = [("1×1 projections ×2 (D→Cp)", "F·2·2·P·D·Cp", F * 4 * P * D * Cp)]
    cin = Cp
    for k, cout in enumerate(up, start=1):
        nk = (rows << k) * (cols << k)
        pts += [
            (
                f"stage {k}: ConvTranspose k2 s2 ({cin}+2→{cout}, {rows << k}×{cols << k})",
                f"F·2·n_{k}·(c_in+2)·c_{k}",
                F * 2 * nk * (cin + 2) * cout,
            ),
            (
                f"stage {k}: 3×3 conv ({cout}→{cout})",
                f"F·2·n_{k}·9·c_{k}²",
                F * 2 * nk * 9 * cout * cout,
            ),
            (
                f"stage {k}: {R} residual blocks × two 3×3 convs",
                f"F·R·2·2·n_{k}·9·c_{k}²",
                F * R * 4 * nk * 9 * cout * cout,
            ),
        ]
        cin = cout
    pts += [
        (
            f"output 3×3 conv ({cin}+2→{Cl}, {h}×{w})",
            "F·2·H·W·9·(c_3+2)·C_l",
            F * 2 * h * w * 9 * (cin + 2) * Cl,
        ),
        (f"output 1×1 conv ({Cl}→4)", "F·2·H·W·C_l·4", F * 2 * h * w * Cl * 4),
    ]
    return {"encoder": enc, "decoder_step": dec, "point_head": pts, "camera_head": cam}


def flops(cfg: dict, h: int, w: int, pool: int = 8) -> dict[str, float]:
    return {
        k: float(sum(t[2] for t in v)) for k, v in flop_terms(cfg, h, w, pool).items()
    }


def flops_per_frame(cfg: dict, h: int, w: int) -> float:
    """Steady state: one frame encoded once, half a window of everything else (stride 2)."""
    f = flops(cfg, h, w, 8)
    per_window = cfg["window_size"] // cfg["window_stride"]
    return (
        f["encoder"]
        + (f["decoder_step"] + f["point_head"] + f["camera_head"]) / per_window
    )


# ----------------------------------------------------------------------------------------------
# Workers (each in its own process)
# ----------------------------------------------------------------------------------------------


def _session(path: str, threads: int, profile_prefix: str | None = None):
    import onnxruntime as ort

    o = ort.SessionOptions()
    o.intra_op_num_threads = threads
    o.inter_op_num_threads = 1
    o.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    if profile_prefix:
        o.enable_profiling = True
        o.profile_file_prefix = profile_prefix
    return ort.InferenceSession(path, o, providers=["CPUExecutionProvider"])


def worker_gemm(params: dict) -> dict:
    """fp32 and dynamic-int8 (s8 weights) MatMul graphs through onnxruntime."""
    import numpy as np
    import onnxruntime as ort
    from onnxruntime.quantization import QuantType, quantize_dynamic

    import onnx
    from onnx import TensorProto, helper, numpy_helper

    threads, repeats = params["threads"], params["repeats"]
    modes = params.get("modes", ["fp32", "int8"])
    out = {
        "onnxruntime": ort.__version__,
        "modes": modes,
        "threads": threads,
        "repeats": repeats,
        "shapes": [],
    }
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        for m, k, n in params["shapes"]:
            b = numpy_helper.from_array(
                (rng.standard_normal((k, n)) / math.sqrt(k)).astype(np.float32), "B"
            )
            graph = helper.make_graph(
                [helper.make_node("MatMul", ["A", "B"], ["Y"])],
                "gemm",
                [helper.make_tensor_value_info("A", TensorProto.FLOAT, [m, k])],
                [helper.make_tensor_value_info("Y", TensorProto.FLOAT, [m, n])],
                [b],
            )
            model = helper.make_model(
                graph, opset_imports=[helper.make_opsetid("", 18)]
            )
            model.ir_version = 10
            fp32 = Path(tmp) / f"gemm_{m}_{k}_{n}.onnx"
            int8 = Path(tmp) / f"gemm_{m}_{k}_{n}_int8.onnx"
            onnx.save(model, str(fp32))
            quantize_dynamic(
                str(fp32),
                str(int8),
                weight_type=QuantType.QInt8,
                op_types_to_quantize=["MatMul"],
                per_channel=False,
                extra_options={"MatMulConstBOnly": True},
            )
            a = rng.standard_normal((m, k)).astype(np.float32)
            row = {"m": m, "k": k, "n": n, "flop": 2.0 * m * k * n}
            files = {"fp32": fp32, "int8": int8, "bf16": fp32}
            sessions = {
                name: (_openvino_session if name == "bf16" else _session)(
                    str(files[name]), threads
                )
                for name in modes
            }
            for sess in sessions.values():
                for _ in range(3):
                    sess.run(None, {"A": a})
            times = {name: [] for name in sessions}
            for _ in range(repeats):  # interleaved, so both see the same load
                for name, sess in sessions.items():
                    t = time.perf_counter()
                    sess.run(None, {"A": a})
                    times[name].append(time.perf_counter() - t)
            for name, ts in times.items():
                med = statistics.median(ts)
                row[name] = {
                    "median_s": med,
                    "min_s": min(ts),
                    "max_s": max(ts),
                    "gflops": row["flop"] / med / 1e9,
                    "best_gflops": row["flop"] / min(ts) / 1e9,
                }
            out["shapes"].append(row)
    if "fp32" in modes:
        out["read"] = _read_bandwidth(threads, repeats)
    return out


def _openvino_session(path: str, threads: int):
    """The fp32 graph on OpenVINO at bf16, set as the runtime sets it (needs the onnxruntime of
    the onnxruntime-openvino wheel on PYTHONPATH)."""
    import onnxruntime as ort

    sys.path.insert(0, str(REPO / "export"))
    from wint3r_export.reference import session_providers

    o = ort.SessionOptions()
    o.intra_op_num_threads = threads
    o.inter_op_num_threads = 1
    entry = {"file": path, "provider": "openvino", "precision": "bf16"}
    return ort.InferenceSession(path, o, providers=session_providers(entry, threads))


def _read_bandwidth(threads: int, repeats: int) -> dict:
    """Memory read rate of ONNX Runtime on this machine: ReduceSum over a 402 MB input (the
    size of a 4,096-slot camera cache's keys, full model), the floor for any graph that must
    read a tensor that large."""
    import numpy as np

    import onnx
    from onnx import TensorProto, helper

    shape = [16, 16, 4096, 96]
    graph = helper.make_graph(
        [helper.make_node("ReduceSum", ["X"], ["Y"], keepdims=0)],
        "read",
        [helper.make_tensor_value_info("X", TensorProto.FLOAT, shape)],
        [helper.make_tensor_value_info("Y", TensorProto.FLOAT, [])],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 10
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "read.onnx"
        onnx.save(model, str(path))
        sess = _session(str(path), threads)
        x = np.ones(shape, np.float32)
        for _ in range(2):
            sess.run(None, {"X": x})
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            sess.run(None, {"X": x})
            ts.append(time.perf_counter() - t)
    med = statistics.median(ts)
    return {"bytes": x.nbytes, "median_s": med, "gbps": x.nbytes / med / 1e9}


def worker_torch(params: dict) -> dict:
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
    gen = torch.Generator().manual_seed(5)
    n, h, w = params["frames"], params["height"], params["width"]
    images = torch.randn(n, 3, h, w, generator=gen)
    warm = params["warmup_frames"]
    warm_s = 0.0
    if warm:
        t0 = time.perf_counter()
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
    run_torch(model, images)
    seconds = clock() - t0
    windows = len(schedule(n, cfg.window_size, cfg.window_stride))
    starts = [t for name, t in marks if name == "window"]
    pool_start = next(t for name, t in marks if name == "pool")
    window_s = [b - a for a, b in zip(starts, [*starts[1:], pool_start], strict=True)]
    rest = seconds - sum(window_s)
    median_based = (statistics.median(window_s) * windows + rest) / n
    return {
        "torch": torch.__version__,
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


def _rust_chunk(cmd: list, env: dict, after_window: int) -> dict:
    """One Rust stream (`examples/soak`, a block per window) between two PyTorch windows: its
    steady windows, i.e. every window after the first, in ms per new frame."""
    t = time.perf_counter()
    p = subprocess.run(
        [str(c) for c in cmd],
        check=False,
        cwd=REPO,
        env={**os.environ, **env},
        capture_output=True,
        text=True,
        timeout=3600,
    )
    if p.returncode != 0:
        raise RuntimeError(f"{cmd[0]} failed (exit {p.returncode}): {p.stderr[-2000:]}")
    out = json.loads(p.stdout.strip().splitlines()[-1])
    first = min(
        b["first_frame"] for b in out["blocks"] if b["camera_head_ms_per_frame"] > 0
    )
    steady = [b for b in out["blocks"] if b["first_frame"] > first]
    return {
        "after_window": after_window,
        "wall_seconds": time.perf_counter() - t,
        "loadavg": loadavg(),
        "ms_per_frame": [b["ms_per_frame"] for b in steady],
    }


def _graph_inputs(model_dir: Path, graph: str, h: int, w: int, pool: int) -> dict:
    import numpy as np

    m = json.loads((model_dir / "manifest.json").read_text())
    c = m["config"]
    rows, cols = h // c["patch_size"], w // c["patch_size"]
    win = c["window_size"]
    rng = np.random.default_rng(3)

    def noise(*shape):
        return rng.uniform(-1, 1, shape).astype(np.float32)

    if graph == "encoder":
        return {"images": noise(1, 3, h, w)}
    if graph == "decoder_step":
        state = np.load(model_dir / m["initial_state"]["file"]).astype(np.float32)
        return {"tokens": noise(win, rows, cols, c["enc_dim"]), "state": state}
    if graph == "point_head":
        return {
            "feat_global": noise(win, rows, cols, c["dec_dim"]),
            "feat_final": noise(win, rows, cols, c["dec_dim"]),
        }
    # Schema v2: one (heads, capacity, head_dim) buffer per layer, `pool` valid slots.
    layers, heads = c["cam_iters"] * c["cam_depth"], c["cam_heads"]
    feed = {
        "camera": noise(win, c["cam_dim"]),
        "past_length": np.array([pool], np.int64),
    }
    for i in range(layers):
        kv = noise(heads, pool, c["cam_dim"] // heads)
        feed[f"past_keys.{i}"] = kv
        feed[f"past_values.{i}"] = kv
    return feed


MATMUL_OPS = (
    "MatMul",
    "FusedMatMul",
    "MatMulInteger",
    "DynamicQuantizeMatMul",
    "MatMulIntegerToFloat",
    "Gemm",
    "QGemm",
)
CONV_OPS = ("Conv", "FusedConv", "NhwcConv", "ConvInteger")


def _node_flops(op: str, ins: list, out: list) -> float:
    """FLOPs of one profiled node from the shapes the profiler records.

    The profiler leaves out weights that ONNX Runtime pre-packed (their shape is missing or
    empty), so: a matmul's K comes from B when B is recorded, else from A's last dim (A not
    transposed, as the exporter writes linear layers); a conv needs its weight; a
    ConvTranspose is counted as kernel = stride (each output pixel gets one tap of every input
    channel: 2 · outputs · C_in), which is the point head's k2 s2.
    """
    try:
        y = out[0]
        if not y:
            return 0.0
        if op in MATMUL_OPS:
            a = ins[0] if ins else []
            b = ins[1] if len(ins) > 1 else []
            if len(b) >= 2:
                k = b[-2] if b[-1] == y[-1] else b[-1]
            elif a:
                k = a[-1]
            else:
                return 0.0
            return 2.0 * math.prod(y) * k
        if op in CONV_OPS:
            wt = ins[1] if len(ins) > 1 else []
            if len(wt) == 6:  # NCHWc-blocked weight [Co/b, Ci/b, kh, kw, b, b]
                return 2.0 * math.prod(y) * wt[1] * wt[5] * wt[2] * wt[3]
            if len(wt) >= 3:
                return 2.0 * math.prod(y) * math.prod(wt[1:])
            return 0.0
        if op == "ConvTranspose":
            return 2.0 * math.prod(y) * ins[0][1]
        if op in ("Attention", "MultiHeadAttention"):
            # QKᵀ and AV; Q [B, H, Sq, D] or [B, Sq, H·D], K [.., Skv, ..], V likewise.
            q, k, v = ins[0], ins[1], ins[2]
            return 2.0 * math.prod(q[:-1]) * k[-2] * (q[-1] + v[-1])
    except (IndexError, TypeError):
        return 0.0
    return 0.0


def worker_profile(params: dict) -> dict:
    """ONNX Runtime's per-node profile of one graph; time and FLOPs aggregated per op type."""
    model_dir = Path(params["model_dir"])
    m = json.loads((model_dir / "manifest.json").read_text())
    graph, runs = params["graph"], params["runs"]
    feeds = _graph_inputs(
        model_dir, graph, params["height"], params["width"], params["pool"]
    )
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        sess = _session(
            str(model_dir / m["graphs"][graph]["file"]),
            params["threads"],
            f"{tmp}/prof",
        )
        open_s = time.perf_counter() - t0
        walls = []
        for _ in range(1 + runs):
            t = time.perf_counter()
            sess.run(None, feeds)
            walls.append(time.perf_counter() - t)
        events = json.loads(Path(sess.end_profiling()).read_text())
    model_runs = sorted(
        (e["ts"], e["ts"] + e["dur"]) for e in events if e.get("name") == "model_run"
    )
    spans = model_runs[1:]  # the first run is a warm-up
    ops: dict[str, dict] = {}
    for e in events:
        if e.get("cat") != "Node" or not e["name"].endswith("_kernel_time"):
            continue
        if not any(a <= e["ts"] <= b for a, b in spans):
            continue
        args = e.get("args", {})
        op = args.get("op_name", "?")
        ins = [next(iter(d.values())) for d in args.get("input_type_shape", [])]
        outs = [next(iter(d.values())) for d in args.get("output_type_shape", [])]
        row = ops.setdefault(op, {"us": 0.0, "nodes": 0, "flop": 0.0})
        row["us"] += e["dur"]
        row["nodes"] += 1
        row["flop"] += _node_flops(op, ins, outs)
    node_us = sum(r["us"] for r in ops.values())
    table = []
    for op, r in sorted(ops.items(), key=lambda kv: -kv[1]["us"]):
        ms = r["us"] / 1e3 / len(spans)
        table.append(
            {
                "op": op,
                "ms_per_run": ms,
                "share": r["us"] / node_us if node_us else 0.0,
                "nodes_per_run": r["nodes"] / len(spans),
                "gflop_per_run": r["flop"] / 1e9 / len(spans),
                "gflops": (r["flop"] / len(spans)) / (ms / 1e3) / 1e9
                if ms and r["flop"]
                else None,
            }
        )
    return {
        "model_dir": str(model_dir),
        "graph": graph,
        "pool": params["pool"],
        "runs": len(spans),
        "session_open_s": open_s,
        "run_wall_ms": [x * 1e3 for x in walls[1:]],
        "model_run_ms": statistics.median((b - a) / 1e3 for a, b in spans),
        "node_ms_per_run": node_us / 1e3 / len(spans),
        "ops": table,
    }


def worker_optimizer(params: dict) -> dict:
    """ONNX Runtime's transformer optimizer on one fp32 graph: the nodes it changes, and the optimized
    graph's time against the exported one (both at ORT_ENABLE_ALL, runs interleaved)."""
    import numpy as np
    from onnxruntime.transformers.fusion_options import FusionOptions
    from onnxruntime.transformers.optimizer import optimize_model

    import onnx

    src = Path(params["model_dir"]) / f"{params['graph']}.onnx"
    # opt_level 0: only the optimizer's own pattern fusions; the session applies ORT's graph
    # optimizations to both files alike.
    m = optimize_model(
        str(src),
        model_type="vit",
        optimization_options=FusionOptions("vit"),
        opt_level=0,
    )

    def op_counts(model) -> dict:
        c: dict[str, int] = {}
        for n in model.graph.node:
            c[n.op_type] = c.get(n.op_type, 0) + 1
        return c

    before = op_counts(onnx.load(str(src), load_external_data=False))
    after = op_counts(m.model)
    changed = {
        k: [before.get(k, 0), after.get(k, 0)]
        for k in sorted(set(before) | set(after))
        if before.get(k, 0) != after.get(k, 0)
    }
    with tempfile.TemporaryDirectory() as tmp:
        dst = Path(tmp) / src.name
        m.save_model_to_file(str(dst))
        del m
        sessions = {
            "exported": _session(str(src), params["threads"]),
            "optimized": _session(str(dst), params["threads"]),
        }
        feeds = {
            "images": np.random.default_rng(0)
            .standard_normal((1, 3, params["height"], params["width"]))
            .astype(np.float32)
        }
        outs = {k: s.run(None, feeds) for k, s in sessions.items()}  # also the warm-up
        diff = max(
            float(np.abs(a - b).max())
            for a, b in zip(outs["exported"], outs["optimized"])
        )
        times: dict[str, list[float]] = {k: [] for k in sessions}
        for _ in range(params["repeats"]):
            for k, s in sessions.items():
                t = time.perf_counter()
                s.run(None, feeds)
                times[k].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    return {
        "graph": params["graph"],
        "op_changes": changed,
        "max_abs_diff": diff,
        "repeats": params["repeats"],
        "median_s": med,
        "ratio": med["optimized"] / med["exported"],
    }


WORKERS = {
    "gemm": worker_gemm,
    "torch": worker_torch,
    "profile": worker_profile,
    "optimizer": worker_optimizer,
}


# ----------------------------------------------------------------------------------------------
# Measurement steps (in the parent process)
# ----------------------------------------------------------------------------------------------


def cpu_flags() -> set[str]:
    flags = re.search(
        r"^flags\s*:\s*(.*)$", Path("/proc/cpuinfo").read_text(), re.MULTILINE
    )
    return set(flags.group(1).split()) if flags else set()


def env_info(args, dirs: dict) -> dict:
    cpu = Path("/proc/cpuinfo").read_text()
    model = re.search(r"^model name\s*:\s*(.*)$", cpu, re.MULTILINE)
    wanted = (
        "avx2",
        "avx512f",
        "avx512_vnni",
        "avx512_bf16",
        "amx_tile",
        "amx_int8",
        "amx_bf16",
    )
    flags = cpu_flags()
    have = [f for f in wanted if f in flags]
    mem = re.search(
        r"^MemTotal:\s*(\d+)", Path("/proc/meminfo").read_text(), re.MULTILINE
    )

    def out(cmd):
        try:
            return subprocess.run(
                cmd, check=False, cwd=REPO, capture_output=True, text=True, timeout=60
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return "?"

    def version(pkg):
        try:
            return importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            return "not installed"

    return {
        "date": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "commit": out(["git", "rev-parse", "HEAD"]),
        "dirty": bool(out(["git", "status", "--porcelain", "--untracked-files=no"])),
        "cpu": model.group(1).strip() if model else "?",
        "cpu_flags": have,
        "cores": os.cpu_count(),
        "mem_gib": int(mem.group(1)) / 2**20 if mem else None,
        "threads": args.threads,
        "ort_lib": os.environ.get("ORT_DYLIB_PATH", str(ORT_LIB)),
        "ort_lib_version": Path(
            os.environ.get("ORT_DYLIB_PATH", str(ORT_LIB))
        ).name.removeprefix("libonnxruntime.so."),
        "onnxruntime_python": version("onnxruntime"),
        "openvino_lib_version": OPENVINO_LIB.name.removeprefix("libonnxruntime.so."),
        "openvino_version": next(
            (
                f.name.removeprefix("libopenvino.so.")
                for f in sorted(OPENVINO_LIB.parent.glob("libopenvino.so.*.*"))
            ),
            "?",
        ),
        "torch": version("torch"),
        "rustc": out(["rustc", "--version"]),
        "kernel": out(["uname", "-r"]),
        "models": {
            k: str(v.relative_to(REPO) if v.is_relative_to(REPO) else v)
            for k, v in dirs.items()
        },
        "tiny_only": dirs["fp32"].resolve() == (REPO / "onnx" / "tiny").resolve(),
    }


def step_build(args, dirs, res):
    env = {"ORT_DYLIB_PATH": res["env"]["ort_lib"]}
    for cmd in (
        ["cargo", "build", "--release", "--bin", "wint3r", "--example", "soak"],
        ["cargo", "bench", "--bench", "stages", "--no-run"],
    ):
        if run(cmd, 3600, env).returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed")
    return {"ok": True}


def step_gemm(args, dirs, res, when: str = "start"):
    c = json.loads((dirs["fp32"] / "manifest.json").read_text())["config"]
    p = (HEIGHT // c["patch_size"]) * (WIDTH // c["patch_size"])
    t = c["window_size"] * (1 + p)
    shapes = [[2048, 2048, 2048], [t, c["dec_dim"], c["mlp_ratio"] * c["dec_dim"]]]
    params = {"threads": args.threads, "repeats": args.gemm_repeats, "shapes": shapes}
    runs = res["gemm"]["runs"] if when == "end" else []
    wait_for_quiet(args.quiet_wait, args.quiet_load)
    runs.append({"when": when, "load": loadavg(), **worker("gemm", params, 1800)})
    if "bf16" in dirs:
        # A second interpreter: the onnxruntime with OpenVINO is another build (1.24.1).
        params = {**params, "modes": ["bf16"]}
        r = worker("gemm", params, 1800, {"PYTHONPATH": str(OPENVINO_PY)})
        runs.append({"when": when, "load": loadavg(), **r})
    return {"runs": runs}


def _criterion(group: str, bench: str, since: float) -> dict | None:
    f = REPO / "target" / "criterion" / group / bench / "new" / "estimates.json"
    if not f.is_file() or f.stat().st_mtime < since:
        return None
    e = json.loads(f.read_text())
    sample = f.parent / "sample.json"
    iters = None
    samples = None
    if sample.is_file():
        s = json.loads(sample.read_text())
        iters = int(sum(s.get("iters", [])))
        samples = [
            t / i / 1e6 for t, i in zip(s["times"], s["iters"], strict=True) if i
        ]
    return {
        "median_ms": e["median"]["point_estimate"] / 1e6,
        "median_ci_ms": [
            e["median"]["confidence_interval"]["lower_bound"] / 1e6,
            e["median"]["confidence_interval"]["upper_bound"] / 1e6,
        ],
        "mean_ms": e["mean"]["point_estimate"] / 1e6,
        "iterations": iters,
        "samples_ms": samples,
    }


BENCHES = {
    "encoder_frame": "encoder_frame",
    "decoder_window": "decoder_window",
    "point_head_window": "point_head_window",
    "camera_head_pool_8": "camera_head_pool/8",
    "camera_head_pool_512": "camera_head_pool/512",
    "camera_head_pool_4096": "camera_head_pool/4096",
    "steady_state_2_frames": "steady_state_2_frames",
}


def step_bench(args, dirs, res):
    extra = [dirs["fp32"]] if not res["env"]["tiny_only"] else []
    extra.append(dirs["int8"])
    env = {
        "ORT_DYLIB_PATH": res["env"]["ort_lib"],
        "WINT3R_BENCH_MODELS": os.pathsep.join(str(d) for d in extra),
        "WINT3R_BENCH_THREADS": str(args.threads),
        "WINT3R_BENCH_SECS": str(args.bench_secs),
    }
    load0 = wait_for_quiet(args.quiet_wait_heavy, args.quiet_load)
    since = time.time()
    WORK.mkdir(parents=True, exist_ok=True)
    p = run(
        ["cargo", "bench", "--bench", "stages"], 4 * 3600, env, stdout=subprocess.PIPE
    )
    (WORK / "bench.stdout").write_text(p.stdout)
    if p.returncode != 0:
        raise RuntimeError("cargo bench --bench stages failed")
    stdout = p.stdout
    if "bf16" in dirs:
        # One ONNX Runtime library per process: the OpenVINO one (1.24.1) in a second run, which
        # skips the tiny group (measured above on the default library).
        env = {
            **env,
            "ORT_DYLIB_PATH": str(OPENVINO_LIB),
            "WINT3R_BENCH_MODELS": str(dirs["bf16"]),
            "WINT3R_BENCH_TINY": "0",
        }
        p = run(
            ["cargo", "bench", "--bench", "stages"],
            4 * 3600,
            env,
            stdout=subprocess.PIPE,
        )
        (WORK / "bench-openvino.stdout").write_text(p.stdout)
        if p.returncode != 0:
            raise RuntimeError("cargo bench --bench stages (OpenVINO) failed")
        stdout += p.stdout
    shares = {}
    for m in re.finditer(
        r"^(\S+)/orchestration_share: (-?[\d.]+)% .*?\((\d+) frames, ([\d.]+) s\)",
        stdout,
        re.MULTILINE,
    ):
        shares[m.group(1)] = {
            "percent": float(m.group(2)),
            "frames": int(m.group(3)),
            "seconds": float(m.group(4)),
        }
    groups = {"tiny": "tiny", **{k: d.name for k, d in dirs.items()}}
    if res["env"]["tiny_only"]:
        groups["fp32"] = "tiny"
    out = {
        "groups": groups,
        "load_before": load0,
        "load_after": loadavg(),
        "seconds": time.time() - since,
    }
    for key, group in groups.items():
        out[key] = {
            "benches": {k: _criterion(group, b, since) for k, b in BENCHES.items()},
            "orchestration": shares.get(group),
        }
    return out


def step_levers(args, dirs, res):
    """Levers measured here rather than kept: the transformer optimizer on the fp32 encoder."""
    wait_for_quiet(args.quiet_wait, args.quiet_load)
    params = {
        "model_dir": str(dirs["fp32"]),
        "graph": "encoder",
        "threads": args.threads,
        "repeats": 5,
        "height": HEIGHT,
        "width": WIDTH,
    }
    return {"optimizer": {"load": loadavg(), **worker("optimizer", params, 1800)}}


def step_soak(args, dirs, res):
    wait_for_quiet(args.quiet_wait, args.quiet_load)
    cmd = [
        REPO / "target" / "release" / "examples" / "soak",
        "--models", REPO / "onnx" / "tiny",
        "--frames", args.soak_frames, "--height", 64, "--width", 96, "--at", 100,
        "--threads", args.threads,
    ]  # fmt: skip
    p = run(
        cmd, 7200, {"ORT_DYLIB_PATH": res["env"]["ort_lib"]}, stdout=subprocess.PIPE
    )
    if p.returncode != 0:
        raise RuntimeError("soak failed")
    return json.loads(p.stdout.strip().splitlines()[-1])


def _max_rss_child(
    cmd: list, env: dict, timeout: float
) -> tuple[int, float, float, str]:
    """(exit code, peak RSS KiB, wall s, how measured); /usr/bin/time -v where it exists."""
    timer = Path("/usr/bin/time")
    t0 = time.time()
    if timer.is_file():
        p = run(
            [timer, "-v", *cmd],
            timeout,
            env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
        sys.stderr.write(p.stderr[-2000:])
        return (
            p.returncode,
            float(m.group(1)) if m else float("nan"),
            time.time() - t0,
            "/usr/bin/time -v",
        )
    log("$ " + " ".join(map(str, cmd)))
    proc = subprocess.Popen([str(c) for c in cmd], cwd=REPO, env={**os.environ, **env})
    _, status, usage = os.wait4(proc.pid, 0)
    return (
        os.waitstatus_to_exitcode(status),
        float(usage.ru_maxrss),
        time.time() - t0,
        "wait4 rusage",
    )


def step_rss(args, dirs, res):
    out = {}
    for key, d in dirs.items():
        wait_for_quiet(args.quiet_wait, args.quiet_load)
        lib = OPENVINO_LIB if key == "bf16" else res["env"]["ort_lib"]
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [
                REPO / "target" / "release" / "wint3r", "reconstruct", REPO / "samples" / "scene",
                "--models", d, "--out", tmp, "--skip-hash-check", "--outputs", "run", "--quiet",
                "--threads", args.threads, "--ort-lib", lib,
            ]  # fmt: skip
            code, rss, wall, how = _max_rss_child(cmd, {}, 7200)
            if code != 0:
                raise RuntimeError(f"wint3r reconstruct with {d} failed (exit {code})")
            run_json = json.loads((Path(tmp) / "run.json").read_text())
        size = sum(f.stat().st_size for f in d.iterdir() if f.is_file())
        out[key] = {
            "max_rss_kib": rss,
            "wall_s": wall,
            "how": how,
            "run": run_json,
            "model_bytes": size,
        }
    return out


# `wint3r reconstruct --size`: the long edges measured, upstream's 512 first.
SIZES = (512, 384, 256)


def step_size(args, dirs, res):
    """The lower-resolution option: the same 8-frame reconstruct at each of SIZES, one mode after
    the other (fp32, and OpenVINO bf16 when measured), the sizes of a mode back to back."""
    out = {}
    for key in [k for k in ("fp32", "bf16") if k in dirs]:
        lib = OPENVINO_LIB if key == "bf16" else res["env"]["ort_lib"]
        runs = []
        for size in SIZES:
            wait_for_quiet(args.quiet_wait, args.quiet_load)
            with tempfile.TemporaryDirectory() as tmp:
                cmd = [
                    REPO / "target" / "release" / "wint3r", "reconstruct", REPO / "samples" / "scene",
                    "--models", dirs[key], "--out", tmp, "--skip-hash-check", "--outputs", "run,cameras",
                    "--quiet", "--threads", args.threads, "--ort-lib", lib, "--size", size,
                ]  # fmt: skip
                p = run(cmd, 7200, stdout=subprocess.PIPE)
                if p.returncode != 0:
                    raise RuntimeError(
                        f"wint3r reconstruct --size {size} with {dirs[key]} failed"
                    )
                run_json = json.loads((Path(tmp) / "run.json").read_text())
                cams = json.loads((Path(tmp) / "cameras.json").read_text())
            st = run_json["stage_seconds"]
            mi = cams["frames"][0]["model_intrinsics"]
            runs.append(
                {
                    "size": size,
                    "load": loadavg(),
                    "frames": run_json["frames"],
                    "graph_seconds": sum(st.get(g, 0.0) for g in STAGES),
                    "stage_seconds": st,
                    "wall_seconds": run_json["wall_seconds"],
                    "model_size": [mi["width"], mi["height"]],
                }
            )
        out[key] = runs
    return out


def step_torch(args, dirs, res):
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
    }
    wait_for_quiet(args.quiet_wait_heavy, args.quiet_load)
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
        lib = OPENVINO_LIB if mode == "bf16" else res["env"]["ort_lib"]
        cmd = [
            REPO / "target" / "release" / "examples" / "soak",
            "--models", dirs[mode], "--frames", 10, "--height", HEIGHT, "--width", WIDTH,
            "--block", 2, "--at", 10, "--every", 10, "--threads", args.threads,
        ]  # fmt: skip
        runs.append(
            {
                "mode": mode,
                "cmd": [str(c) for c in cmd],
                "env": {"ORT_DYLIB_PATH": str(lib)},
            }
        )
    return {"every": args.interleave_every, "runs": runs} if runs else None


ROW = re.compile(
    r"^(?P<check>.*?\S)\s+(?P<output>\S+)\s+max_abs\s+(?P<abs>\S+)\s+rel\s+(?P<rel>\S+)\s+\(tol (?P<tol>\S+)\)\s+(?P<flag>ok|FAIL)$"
)


def step_verify(args, dirs, res):
    """Each reduced-precision mode against the fp32 PyTorch model (`verify --quick`)."""
    return {k: _verify(args, dirs[k], k) for k in ("int8", "bf16") if k in dirs}


def _verify(args, model_dir: Path, key: str) -> dict:
    wait_for_quiet(args.quiet_wait, args.quiet_load)
    t0 = time.time()
    cmd = [
        PY,
        "-m",
        "wint3r_export.cli",
        "verify",
        model_dir,
        "--quick",
        "--threads",
        args.threads,
    ]
    env = {"PYTHONPATH": str(OPENVINO_PY)} if key == "bf16" else None
    p = run(cmd, 4 * 3600, env, stdout=subprocess.PIPE)
    (WORK / f"verify-{key}.stdout").write_text(p.stdout)
    if p.returncode != 0:
        raise RuntimeError(f"verify {model_dir} failed")
    rows = []
    for line in p.stdout.splitlines():
        mt = ROW.match(line.strip())
        if mt:
            rows.append(
                {
                    "check": mt["check"],
                    "output": mt["output"],
                    "max_abs": float(mt["abs"]),
                    "rel": float(mt["rel"]),
                }
            )
    return {
        "command": " ".join(
            str(c.relative_to(REPO) if isinstance(c, Path) else c) for c in cmd[2:]
        ),
        "pythonpath": str(OPENVINO_PY.relative_to(REPO)) if env else None,
        "seconds": time.time() - t0,
        "rows": rows,
    }


# The shared room (real frames with ground truth) beside the project, see its README.
ROOM = REPO.parent / "shared" / "data" / "room"


def step_accuracy(args, dirs, res):
    """Each reduced-precision mode scored by `wint3r eval` against fp32's own output on the room:
    how far the mode moves the poses and depth a user sees."""
    if not (ROOM / "rgb").is_dir():
        raise RuntimeError(f"{ROOM} (the shared room) is missing")
    exe = REPO / "target" / "release" / "wint3r"
    runs = {}
    for key, d in dirs.items():
        lib = OPENVINO_LIB if key == "bf16" else res["env"]["ort_lib"]
        out = WORK / f"room-{key}"
        cmd = [
            exe, "reconstruct", ROOM / "rgb", "--models", d, "--out", out, "--no-edge-filter",
            "--skip-hash-check", "--quiet", "--threads", args.threads, "--ort-lib", lib,
        ]  # fmt: skip
        if run(cmd, 7200).returncode != 0:
            raise RuntimeError(f"wint3r reconstruct of the room with {d} failed")
        runs[key] = out
    scores = {}
    for key in (k for k in ("int8", "bf16") if k in runs):
        report = WORK / f"eval-{key}.json"
        cmd = [exe, "eval", "--run", runs[key], "--gt", runs["fp32"], "--out", report]
        if run(cmd, 3600).returncode != 0:
            raise RuntimeError(f"wint3r eval of {key} against fp32 failed")
        r = json.loads(report.read_text())
        t, dep = r["trajectory"]["sim3"], r["depth"] or {}
        scores[key] = {
            "ate_rmse": t["ate"]["rmse"],
            "scale": t["scale"],
            "rpe_trans_rmse": t["rpe_translation"]["rmse"],
            "rpe_rot_deg_rmse": t["rpe_rotation_deg"]["rmse"],
            "depth": dep.get("per_sequence_median"),
            "accuracy": (r["point_cloud"] or {}).get("accuracy_mean"),
            # The size of fp32's trajectory, to read the ATE against.
            "extent": _extent(runs["fp32"]),
        }
    return scores


def _extent(run_dir: Path) -> float:
    """Largest camera distance from frame 0 in a run (its cameras.json)."""
    frames = json.loads((run_dir / "cameras.json").read_text())["frames"]
    return max(math.dist([r[3] for r in f["c2w"][:3]], [0, 0, 0]) for f in frames)


def accuracy_section(res: dict) -> list[str]:
    """The table of step_accuracy: each mode's output scored against fp32's."""
    acc, env = res.get("accuracy"), res["env"]
    if not acc:
        return []
    out = [
        "## What the reduced precisions change in the answer",
        "",
        (
            f"`wint3r eval --run room-MODE --gt room-fp32` on the shared room (8 frames, `--no-edge-filter`), on "
            f"{env['cpu']} ({', '.join(env['cpu_flags'])}): each mode's reconstruction scored against fp32's own, "
            "the metrics of the README's *Scoring a run* (Sim(3) alignment; depth after one per-sequence median "
            "scale). Zero would be fp32's answer exactly."
        ),
        "",
        "| mode | ATE rmse | (fp32 extent) | Sim(3) scale | RPE trans rmse | RPE rot rmse (deg) | depth Abs Rel | δ < 1.25 | cloud accuracy |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for key, a in acc.items():
        dep = a["depth"] or {}
        out.append(
            f"| {MODE_LABEL[key]} | {a['ate_rmse']:.3g} | {a['extent']:.3g} | {a['scale']:.4f} | {a['rpe_trans_rmse']:.3g} | "
            f"{a['rpe_rot_deg_rmse']:.3g} | {dep.get('abs_rel', float('nan')):.3g} | {dep.get('delta_1_25', float('nan')):.4f} | "
            f"{a['accuracy'] if a['accuracy'] is None else format(a['accuracy'], '.3g')} |"
        )
    out.append("")
    return out


# ----------------------------------------------------------------------------------------------
# Derived numbers
# ----------------------------------------------------------------------------------------------


def gemm_rate(res: dict, precision: str, shape_index: int = 0) -> float | None:
    runs = res.get("gemm", {}).get("runs", [])
    vals = [
        r["shapes"][shape_index][precision]["gflops"]
        for r in runs
        if len(r["shapes"]) > shape_index and precision in r["shapes"][shape_index]
    ]
    return statistics.median(vals) if vals else None


def stage_times(res: dict, key: str) -> dict[str, float | None]:
    b = res.get("bench", {}).get(key, {}).get("benches", {})

    def ms(name):
        return b.get(name)["median_ms"] if b.get(name) else None

    ss = ms("steady_state_2_frames")
    return {
        "encoder": ms("encoder_frame"),
        "decoder_step": ms("decoder_window"),
        "point_head": ms("point_head_window"),
        "camera_head": ms("camera_head_pool_8"),
        "camera_head_512": ms("camera_head_pool_512"),
        "camera_head_4096": ms("camera_head_pool_4096"),
        "frame": ss / 2 if ss else None,
    }


def derived(res: dict) -> dict:
    cfg = res["config"]
    f = flops(cfg, HEIGHT, WIDTH, 8)
    f512 = flops(cfg, HEIGHT, WIDTH, 512)["camera_head"]
    f4096 = flops(cfg, HEIGHT, WIDTH, 4096)["camera_head"]
    per_window = cfg["window_size"] // cfg["window_stride"]
    d = {
        "flops": f,
        "flops_cam": {8: f["camera_head"], 512: f512, 4096: f4096},
        "flops_frame": flops_per_frame(cfg, HEIGHT, WIDTH),
    }
    d["gemm"] = {p: gemm_rate(res, p) for p in MODES}
    d["times"] = {k: stage_times(res, k) for k in MODES}
    lost = {}
    t32 = d["times"]["fp32"]
    g32 = d["gemm"]["fp32"]
    if g32 and all(t32.get(s) for s in STAGES):
        for s in STAGES:
            share = 1 if s == "encoder" else 1 / per_window
            lost[s] = t32[s] * share - f[s] * share / (g32 * 1e9) * 1e3
    d["lost_ms_per_frame_fp32"] = lost
    return d


def ratio(a, b):
    return a / b if a is not None and b else None


def interleaved(res: dict) -> dict[str, dict]:
    """Per mode, the Rust steady windows streamed between the PyTorch windows: the median ms per
    new frame and how many windows it is the median of."""
    runs = (res.get("torch") or {}).get("interleaved") or {}
    out = {}
    for mode, chunks in runs.items():
        ms = [x for c in chunks for x in c["ms_per_frame"]]
        if ms:
            out[mode] = {"ms": statistics.median(ms), "windows": len(ms)}
    return out


def rust_frame_ms(res: dict, d: dict, mode: str) -> tuple[float | None, str]:
    """A mode's ms per frame for the comparison with PyTorch: interleaved with the PyTorch run
    where measured (both saw the same machine), else the criterion steady state."""
    il = interleaved(res).get(mode)
    if il:
        return il["ms"], f"streamed between its windows, median of {il['windows']}"
    return d["times"][mode].get("frame"), "criterion steady state"


# ----------------------------------------------------------------------------------------------
# Profiles: the stages that miss, chosen from the bench results
# ----------------------------------------------------------------------------------------------


def step_profile(args, dirs, res):
    d = derived(res)
    plan = []
    if d["lost_ms_per_frame_fp32"]:
        worst = max(d["lost_ms_per_frame_fp32"], key=d["lost_ms_per_frame_fp32"].get)
        plan.append(
            (
                "fp32 worst stage (time lost vs the GEMM rate per frame)",
                "fp32",
                worst,
                8,
            )
        )
        t8 = d["times"]["int8"]
        if all(t8.get(s) for s in STAGES):
            share = {s: (1 if s == "encoder" else 0.5) * t8[s] for s in STAGES}
            plan.append(
                ("int8 slowest stage per frame", "int8", max(share, key=share.get), 8)
            )
    for key in ("fp32", "int8"):
        t = d["times"][key]
        if (
            t.get("camera_head")
            and t.get("camera_head_4096")
            and t["camera_head_4096"] > 1.1 * t["camera_head"]
        ):
            plan.append(
                (
                    f"{key} camera head (target: pool 4096 within 10%)",
                    key,
                    "camera_head",
                    8,
                )
            )
            plan.append(
                (
                    f"{key} camera head (target: pool 4096 within 10%)",
                    key,
                    "camera_head",
                    4096,
                )
            )
            break
    out = []
    for why, key, graph, pool in plan:
        wait_for_quiet(args.quiet_wait, args.quiet_load)
        params = {
            "model_dir": str(dirs[key]),
            "graph": graph,
            "pool": pool,
            "runs": args.profile_runs,
            "threads": args.threads,
            "height": HEIGHT,
            "width": WIDTH,
        }
        r = worker("profile", params, 3 * 3600)
        r["why"], r["precision"] = why, key
        out.append(r)
    return {"profiles": out}


def quant_coverage(dirs: dict) -> list[dict]:
    """Per graph of the int8 directory: matmul-like nodes quantized vs left in float."""
    import onnx

    rows = []
    m = json.loads((dirs["int8"] / "manifest.json").read_text())
    m32 = json.loads((dirs["fp32"] / "manifest.json").read_text())
    for name, g in m["graphs"].items():
        model = onnx.load(str(dirs["int8"] / g["file"]), load_external_data=False)
        inits = {i.name for i in model.graph.initializer}
        producers = {o: n for n in model.graph.node for o in n.output}
        ops: dict[str, int] = {}
        weight_mm = 0
        for n in model.graph.node:
            ops[n.op_type] = ops.get(n.op_type, 0) + 1
            if n.op_type == "MatMul" and len(n.input) > 1:
                src = producers.get(n.input[1])
                if n.input[1] in inits or (
                    src is not None
                    and src.op_type == "Transpose"
                    and src.input[0] in inits
                ):
                    weight_mm += 1
        rows.append(
            {
                "graph": name,
                "quantized": ops.get("MatMulInteger", 0)
                + ops.get("DynamicQuantizeMatMul", 0),
                "float_matmul": ops.get("MatMul", 0),
                "float_matmul_on_weights": weight_mm,
                "conv": ops.get("Conv", 0) + ops.get("ConvTranspose", 0),
                "bytes_int8": (dirs["int8"] / g["file"]).stat().st_size,
                "bytes_fp32": (dirs["fp32"] / m32["graphs"][name]["file"])
                .stat()
                .st_size,
            }
        )
    return rows


# ----------------------------------------------------------------------------------------------
# The report
# ----------------------------------------------------------------------------------------------


def f1(x, nd=1, unit=""):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:,.{nd}f}{unit}"


def size(b: float) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if b >= scale:
            return f"{b / scale:,.2f} {unit}"
    return f"{b:.0f} B"


def pct(x, nd=1):
    return "n/a" if x is None else f"{100 * x:.{nd}f}%"


def verdict(ok: bool | None, by: str) -> str:
    """`by`: the margin when met, the shortfall when missed."""
    if ok is None:
        return "not measured"
    return f"**met**, margin {by}" if ok else f"**missed** by {by}"


def speed_by(sp: float, target: float) -> str:
    if sp >= target:
        return f"{sp / target:.2f}×"
    return f"{target / sp:.2f}× ({sp:.2f}× of {target:g}× reached)"


def render(res: dict, dirs: dict) -> str:
    env, cfg = res["env"], res["config"]
    d = derived(res)
    t32, t8 = d["times"]["fp32"], d["times"]["int8"]
    g32, g8 = d["gemm"]["fp32"], d["gemm"]["int8"]
    f = d["flops"]
    per_window = cfg["window_size"] // cfg["window_stride"]
    name32, name8 = env["models"]["fp32"], env["models"]["int8"]
    L: list[str] = []
    add = L.append
    add("# Performance")
    add("")
    add(
        f"Generated by `make bench-report` (`scripts/perf_report.py`) on {env['date']}; every figure below was "
        "measured by that one run on the machine described here. Do not edit by hand."
    )
    add("")
    add(
        "Figures are **medians** (criterion's median over ≥ 10 samples for the Rust stages, the median of "
        f"{res.get('gemm', {}).get('runs', [{}])[0].get('repeats', '?')} runs for the GEMM graphs); **ratios "
        "compare numbers from this one run**. The machine is shared and noisy: the 1-minute load average is "
        "recorded next to each measurement."
    )
    add("")
    busy = {
        k: v["load_mean"]
        for k, v in res.get("steps", {}).items()
        if k in ("bench", "torch", "gemm", "gemm (again)")
        and v.get("load_mean", 0) > env["cores"] + 0.5
    }
    if busy:
        add(
            "> **Measured on a busy machine**: the mean 1-minute load average was "
            + ", ".join(f"{v:.1f} during `{k}`" for k, v in busy.items())
            + f" on {env['cores']} cores (other work shared the CPUs). Absolute times are pessimistic; ratios "
            "between steps that ran under different loads (Rust vs PyTorch, stage vs GEMM, fp32 vs int8) carry "
            "the difference: see the per-step load under Setup and the load control under the stage table."
        )
        add("")
    if env["tiny_only"]:
        add(
            "> **Tiny model only**: `models/full` does not exist. Export it (random weights, ~5 min, 8.6 GiB "
            "peak RSS) with `.venv/bin/python -m wint3r_export.cli export --random-init 0 --config full --out "
            "models/full` and rerun `make bench-report` for the full-size figures; the targets below are stated "
            "for the full model."
        )
        add("")
    add("## Setup")
    add("")
    add("| | |")
    add("| --- | --- |")
    add(
        f"| CPU | {env['cpu']}, {env['cores']} cores, {f1(env['mem_gib'], 0)} GiB; {' '.join(env['cpu_flags'])} |"
    )
    add(
        f"| threads | {env['threads']} intra-op (ONNX Runtime, Rust and Python), 1 inter-op; `torch.set_num_threads({env['threads']})` |"
    )
    add(
        f"| ONNX Runtime | {env['ort_lib_version']} (Rust, `{Path(env['ort_lib']).name}`); Python onnxruntime {env['onnxruntime_python']}"
        + (
            f"; OpenVINO mode: {env['openvino_lib_version']} with OpenVINO {env.get('openvino_version', '?')} "
            "(`onnxruntime-openvino` wheel)"
            if "bf16" in env["models"]
            else ""
        )
        + " |"
    )
    add(f"| PyTorch | {env['torch']} |")
    add(f"| Rust | {env['rustc']} |")
    add(
        f"| commit | `{env['commit'][:12]}`{' + uncommitted changes' if env['dirty'] else ''} |"
    )
    add(
        f"| models | `{name32}` (config `{cfg['name']}`, fp32), `{name8}` (dynamic int8, s8 weights)"
        + (
            f", `{env['models']['bf16']}` (OpenVINO execution provider at bf16)"
            if "bf16" in env["models"]
            else ""
        )
        + " |"
    )
    add(
        f"| resolution | {WIDTH}×{HEIGHT} (the 4:3 bucket), window {cfg['window_size']}, stride {cfg['window_stride']} |"
    )
    add(f"| kernel | {env['kernel']} |")
    steps = res.get("steps", {})
    load_txt = ", ".join(
        f"{k} {v['load_mean']:.1f} (max {v['load_max']:.1f})"
        for k, v in steps.items()
        if "load_mean" in v
    )
    add(f"| report run | {f1(res.get('wall_s', 0) / 60, 0)} min in all |")
    add(f"| 1-min load average per step, mean (max) | {load_txt or 'n/a'} |")
    add("")

    # ---------------------------------------------------------------- targets
    add("## Targets")
    add("")
    add("| target | measured | verdict |")
    add("| --- | --- | --- |")
    targets = []
    frame32 = t32.get("frame")
    rate32 = d["flops_frame"] / (frame32 / 1e3) / 1e9 if frame32 else None
    frac = ratio(rate32, g32)
    if frac is not None:
        targets.append(
            (
                "fp32 per-frame pipeline ≥ 85% of the fp32 GEMM rate",
                (
                    f"{f1(d['flops_frame'] / 1e9, 0)} GFLOP/frame in {f1(frame32 / 1e3, 2)} s = "
                    f"{f1(rate32)} GFLOPS = {pct(frac)} of {f1(g32)} GFLOPS"
                ),
                verdict(
                    frac >= 0.85,
                    f"{abs(100 * (frac - 0.85)):.1f} points"
                    + (f": needs {0.85 / frac:.2f}× the speed" if frac < 0.85 else ""),
                ),
            )
        )
    torch_r = res.get("torch")
    tpf = torch_r["seconds_per_frame"] if torch_r else None
    vs32, how32 = rust_frame_ms(res, d, "fp32")
    if tpf and vs32:
        sp = tpf / (vs32 / 1e3)
        other = (
            f"; the criterion steady state gives {f1(tpf / (frame32 / 1e3), 2)}×"
            if frame32 and how32 != "criterion steady state"
            else ""
        )
        targets.append(
            (
                "≥ 1.3× faster per frame than the PyTorch reference",
                (
                    f"PyTorch {f1(tpf, 2)} s/frame, Rust fp32 {f1(vs32 / 1e3, 2)} s/frame ({how32}): "
                    f"{f1(sp, 2)}×{other}"
                ),
                verdict(sp >= 1.3, speed_by(sp, 1.3)),
            )
        )
    # Every mode as the PyTorch comparison measured it (interleaved where it was).
    modes = {k: rust_frame_ms(res, d, k)[0] for k in MODES if k in d["times"]}
    modes = {k: v for k, v in modes.items() if v}
    if tpf and modes:
        best = min(modes, key=modes.get)
        dev = deviation_summary(res, best)
        best_ms, best_how = rust_frame_ms(res, d, best)
        sp = tpf / (best_ms / 1e3)
        dev_txt = (
            "; deviation from fp32: "
            + ", ".join(f"{k} {v:.1e}" for k, v in dev.items())
            if dev
            else "; deviation not measured"
        )
        targets.append(
            (
                "fastest mode ≥ 5× faster than PyTorch fp32, deviation measured",
                f"fastest: {MODE_LABEL[best]}, {f1(best_ms / 1e3, 2)} s/frame ({best_how}) = {f1(sp, 2)}× "
                f"PyTorch{dev_txt} (max rel, sequences)"
                + "".join(
                    f"; {MODE_LABEL[k]} {f1(modes[k] / 1e3, 2)} s/frame = {f1(tpf / (modes[k] / 1e3), 2)}×"
                    for k in modes
                    if k not in (best, "fp32")
                ),
                verdict(sp >= 5, speed_by(sp, 5)),
            )
        )
    orch = {k: res.get("bench", {}).get(k, {}).get("orchestration") for k in MODES}
    orch = {k: v for k, v in orch.items() if v}
    if orch:
        worst = max(v["percent"] for v in orch.values())
        targets.append(
            (
                "orchestration ≤ 1% of wall time",
                ", ".join(
                    f"{k} {v['percent']:.3f}% ({v['frames']} frames, {v['seconds']:.1f} s)"
                    for k, v in orch.items()
                ),
                verdict(
                    worst <= 1.0, f"{abs(worst - 1.0):.3f} points (worst {worst:.3f}%)"
                ),
            )
        )
    cam = []
    for k in MODES:
        t = d["times"][k]
        if t.get("camera_head") and t.get("camera_head_4096"):
            cam.append((k, t["camera_head_4096"] / t["camera_head"] - 1))
    if cam:
        worst = max(c[1] for c in cam)
        targets.append(
            (
                "camera head at pool 4096 within 10% of pool 8",
                ", ".join(f"{k} {pct(x)} slower" for k, x in cam),
                verdict(
                    worst <= 0.10,
                    f"{abs(100 * (worst - 0.10)):.1f} points (worst +{pct(worst)})",
                ),
            )
        )
    soak = res.get("soak")
    if soak and soak.get("rss_at_kib"):
        growth = (
            (soak["rss_end_kib"] - soak["rss_at_kib"])
            * 1024
            / 1e6
            / (soak["frames"] - soak["at"])
        )
        targets.append(
            (
                f"RSS growth ≤ 0.5 MB/frame over {soak['frames']:,} frames (tiny)",
                f"{growth:.4f} MB/frame (frames {soak['at']}→{soak['frames']}, {soak['width']}×{soak['height']})",
                verdict(
                    growth <= 0.5,
                    f"{0.5 - growth:.3f} MB/frame: {growth / 0.5:.1%} of the limit",
                ),
            )
        )
    for t in targets:
        add(f"| {t[0]} | {t[1]} | {t[2]} |")
    add("")
    add(why_section(res, d))

    # ---------------------------------------------------------------- stages
    add("## Milliseconds per stage")
    add("")
    add(
        f"Rust criterion benches (`benches/stages.rs`, {env['threads']} threads, {WIDTH}×{HEIGHT}); medians. "
        "GFLOPS = FLOPs (below) ÷ median time; “of GEMM” = that rate ÷ the same precision's 2048³ GEMM rate "
        f"measured in this run (fp32 {f1(g32)} GFLOPS, int8 {f1(g8)} GOPS, OpenVINO bf16 {f1(d['gemm']['bf16'])} "
        "GFLOPS)."
    )
    add("")
    tb, gb = d["times"]["bf16"], d["gemm"]["bf16"]
    add(
        "| stage | GFLOP | fp32 ms | fp32 GFLOPS | of fp32 GEMM | int8 ms | int8 GFLOPS | of int8 GEMM | int8 speed-up "
        "| bf16 ms | bf16 GFLOPS | of bf16 GEMM | bf16 speed-up |"
    )
    add(
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )
    rows = [
        ("encoder, per frame", "encoder", f["encoder"]),
        ("decoder step, per window", "decoder_step", f["decoder_step"]),
        (
            f"point head, per window ({cfg['window_size']} frames)",
            "point_head",
            f["point_head"],
        ),
        ("camera head, pool 8", "camera_head", d["flops_cam"][8]),
        ("camera head, pool 512", "camera_head_512", d["flops_cam"][512]),
        ("camera head, pool 4096", "camera_head_4096", d["flops_cam"][4096]),
        ("**steady state, per new frame**", "frame", d["flops_frame"]),
    ]
    for label, key, fl in rows:
        a, b, c = t32.get(key), t8.get(key), tb.get(key)
        ra = fl / (a / 1e3) / 1e9 if a else None
        rb = fl / (b / 1e3) / 1e9 if b else None
        rc = fl / (c / 1e3) / 1e9 if c else None
        add(
            f"| {label} | {f1(fl / 1e9, 1)} | {f1(a, 1)} | {f1(ra)} | {pct(ratio(ra, g32))} | {f1(b, 1)} | {f1(rb)} | "
            f"{pct(ratio(rb, g8))} | {f1(ratio(a, b), 2)}× | {f1(c, 1)} | {f1(rc)} | {pct(ratio(rc, gb))} | "
            f"{f1(ratio(a, c), 2)}× |"
        )
    add("")
    add(
        f"Steady state = `steady_state_2_frames` ÷ 2: a running stream pushes the {per_window} new frames of one "
        "window (encoder for the new frames, decoder, point head, camera head against the growing cache, merge). "
        "Its FLOPs: one encoder frame + ½ × (decoder + point head + camera head at pool 8)."
    )
    add("")
    control = load_control(res, dirs)
    if control:
        add(control)
        add("")
    bench = res.get("bench", {})
    if bench:
        add(
            f"Bench run: {f1(bench.get('seconds', 0) / 60, 1)} min, load average {f1(bench.get('load_before'), 2)} before, "
            f"{f1(bench.get('load_after'), 2)} after; criterion measurement time {res['args']['bench_secs']} s per "
            "full-size bench (`WINT3R_BENCH_SECS`), 10 samples minimum."
        )
        add("")
        add(
            "<details><summary>criterion medians with 95% confidence intervals and iteration counts</summary>"
        )
        add("")
        add("| model | bench | median ms | 95% CI ms | iterations |")
        add("| --- | --- | ---: | --- | ---: |")
        for key in (*MODES, "tiny"):
            group = bench.get("groups", {}).get(key)
            if key == "tiny" and group == bench.get("groups", {}).get("fp32"):
                continue
            for bname, b in bench.get(key, {}).get("benches", {}).items():
                if b:
                    ci = (
                        f"{f1(b['median_ci_ms'][0], 2)} – {f1(b['median_ci_ms'][1], 2)}"
                    )
                    add(
                        f"| {group} | {BENCHES[bname]} | {f1(b['median_ms'], 2)} | {ci} | {b['iterations'] or 'n/a'} |"
                    )
        add("")
        add("</details>")
        add("")

    # ---------------------------------------------------------------- GEMM
    add("## GEMM reference (ONNX Runtime, Python)")
    add("")
    add(
        f"A single `MatMul` graph (A [M,K] input × B [K,N] constant), fp32, and the same quantized by "
        "`onnxruntime.quantization.quantize_dynamic` with s8 weights (`QInt8`, per tensor, `MatMulConstBOnly`: "
        f"the project's int8 recipe, u8 activations quantized per call), `intra_op_num_threads={env['threads']}`, "
        "3 warm-up runs each, then fp32 and int8 runs interleaved (so both see the same load) and the median "
        "of each; “best” is the fastest run. The bf16 column is the fp32 graph on the OpenVINO execution "
        "provider at bf16, measured right after in a second interpreter (its onnxruntime is another build). "
        "Measured before the bench and again after the PyTorch run; the rate used above is the median of the "
        "two measurements."
    )
    add("")
    add(
        "| when | load | M×K×N | fp32 ms | fp32 GFLOPS (best) | int8 ms | int8 GOPS (best) | int8 ÷ fp32 "
        "| bf16 ms | bf16 GFLOPS (best) | bf16 ÷ fp32 |"
    )
    add("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    merged: dict[str, list[dict]] = {}
    loads: dict[str, float] = {}
    for r in res.get("gemm", {}).get("runs", []):
        rows_ = merged.setdefault(r["when"], [])
        loads.setdefault(r["when"], r["load"])
        for i, shape in enumerate(r["shapes"]):
            if i == len(rows_):
                rows_.append({})
            rows_[i].update(shape)

    def cell(x: dict | None) -> str:
        if not x:
            return "n/a | n/a"
        return f"{f1(x['median_s'] * 1e3, 1)} | {f1(x['gflops'])} ({f1(x.get('best_gflops'))})"

    for when, shapes in merged.items():
        for sh in shapes:
            a, b, c = sh.get("fp32"), sh.get("int8"), sh.get("bf16")
            add(
                f"| {GEMM_WHEN.get(when, when)} | {f1(loads[when], 2)} | {sh['m']}×{sh['k']}×{sh['n']} | "
                f"{cell(a)} | {cell(b)} | {f1(ratio(b and b['gflops'], a and a['gflops']), 2)}× | "
                f"{cell(c)} | {f1(ratio(c and c['gflops'], a and a['gflops']), 2)}× |"
            )
    add("")
    if res.get("gemm", {}).get("runs"):
        s1 = res["gemm"]["runs"][0]["shapes"]
        if len(s1) > 1:
            add(
                f"The second shape is the decoder's MLP `fc1` ({s1[1]['m']} window tokens × {s1[1]['k']} → {s1[1]['n']}), "
                "for how the model's own shapes compare with the square GEMM."
            )
            add("")

    # ---------------------------------------------------------------- PyTorch
    add("## PyTorch reference")
    add("")
    if torch_r:
        add(
            f"`wint3r_export.reference.run_torch` (upstream's online loop: every window re-encodes its "
            f"{cfg['window_size']} frames and the camera head re-runs over the whole pool) with "
            f"`randomize(WinT3R({cfg['name'].upper()}), {torch_r['weights'].split(':')[-1].split()[0]})`, PyTorch "
            f"{torch_r['torch']}, {torch_r['threads']} threads, on {torch_r['frames']} random frames of "
            f"{torch_r['width']}×{torch_r['height']} ({torch_r['windows']} windows, "
            f"{torch_r['encoder_calls_frames']} frame encodings), after a {torch_r['warmup_frames']}-frame warm-up "
            f"call ({f1(torch_r['warmup_seconds'], 1)} s). Load average {f1(torch_r['load_before'], 2)} before, "
            f"{f1(torch_r['load_after'], 2)} after. Peak RSS {f1(torch_r['peak_rss_gib'], 1)} GiB."
        )
        ws = torch_r.get("window_seconds")
        if ws:
            add("")
            add(
                f"Seconds per frame = (median window × {torch_r['windows']} windows + the final pool pass and merge, "
                f"{torch_r['after_windows_seconds']:.1f} s) ÷ {torch_r['frames']} frames, the median keeping load "
                f"bursts out as criterion's median does for the Rust side; the plain mean (wall ÷ frames) is "
                f"{torch_r['seconds_per_frame_mean']:.2f} s/frame. Windows took {min(ws):.1f} / "
                f"{statistics.median(ws):.1f} / {max(ws):.1f} s (min / median / max)."
            )
        chunks = torch_r.get("interleaved") or {}
        if any(chunks.values()):
            add("")
            add(
                f"**Interleaved:** after every {torch_r['interleave_every']} PyTorch windows the loop pauses "
                f"(its clock stopped: {f1(torch_r['paused_seconds'], 0)} s in all) and the Rust runtime streams "
                "10 frames of the same size in each mode listed (`examples/soak`, a fresh process: 4 windows, "
                "the first one, which encodes 4 frames, not counted), so that the two sides of each ratio ran "
                "minutes apart on the same machine. Seconds per new frame of the steady windows, per pause:"
            )
            add("")
            add(
                "| after PyTorch window | load | "
                + " | ".join(MODE_LABEL[k] for k in chunks)
                + " |"
            )
            add("| ---: | ---: | " + " | ".join("---" for _ in chunks) + " |")
            # Every pause streams each mode once, so the pauses line up across modes.
            for pause in zip(*chunks.values(), strict=True):
                cells = [
                    " / ".join(f"{x / 1e3:.2f}" for x in c["ms_per_frame"])
                    for c in pause
                ]
                add(
                    f"| {pause[0]['after_window']} | {pause[0]['loadavg']:.2f} | "
                    + " | ".join(cells)
                    + " |"
                )
        if torch_r["frames"] < 32:
            add("")
            add(
                f"> Measured on {torch_r['frames']} frames, fewer than the 32 of the target, to bound the run time."
            )
        add("")
        add("| | s/frame | vs PyTorch |")
        add("| --- | ---: | ---: |")
        add(
            f"| PyTorch reference ({torch_r['frames']} frames, {f1(torch_r['seconds'], 0)} s) | {f1(tpf, 2)} | 1.00× |"
        )
        il = interleaved(res)
        for k in MODES:
            if k in il:
                fr = il[k]["ms"]
                add(
                    f"| Rust {MODE_LABEL[k]}, streamed between the PyTorch windows (median of {il[k]['windows']} "
                    f"steady windows) | {f1(fr / 1e3, 2)} | {f1(tpf / (fr / 1e3), 2)}× |"
                )
        for k in MODES:
            fr = d["times"][k].get("frame")
            if fr:
                add(
                    f"| Rust {MODE_LABEL[k]} (criterion steady state, bench step) | {f1(fr / 1e3, 2)} | {f1(tpf / (fr / 1e3), 2)}× |"
                )
        for k in MODES:
            r = res.get("rss", {}).get(k)
            if r:
                w = r["run"]["wall_seconds"]
                n = r["run"]["frames"]
                add(
                    f"| Rust {MODE_LABEL[k]} `wint3r reconstruct`, {n} frames incl. load and end padding ({f1(w, 0)} s) | {f1(w / n, 2)} | {f1(tpf / (w / n), 2)}× |"
                )
        add("")
    else:
        add("Not measured in this run.")
        add("")

    # ---------------------------------------------------------------- memory
    add("## Memory")
    add("")
    rss = res.get("rss", {})
    if rss:
        add(
            f"`target/release/wint3r reconstruct samples/scene --models DIR --skip-hash-check --outputs run` "
            f"({env['threads']} threads), peak resident set from {rss['fp32']['how']}:"
        )
        add("")
        add(
            "| model | files | peak RSS | frames | windows | wall s | encoder s | decoder s | point head s | camera head s | other stages |"
        )
        add(
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"
        )
        for k in MODES:
            r = rss.get(k)
            if not r:
                continue
            run_ = r["run"]
            st = run_["stage_seconds"]
            other = ", ".join(f"{n} {v:.2f}" for n, v in st.items() if n not in STAGES)
            add(
                f"| {env['models'][k]} | {size(r['model_bytes'])} | {size(r['max_rss_kib'] * 1024)} | "
                f"{run_['frames']} | {run_['windows']} | {f1(run_['wall_seconds'], 1)} | {f1(st.get('encoder'), 2)} | "
                f"{f1(st.get('decoder_step'), 2)} | {f1(st.get('point_head'), 2)} | {f1(st.get('camera_head'), 2)} | {other or '–'} |"
            )
        add("")
        add(
            "Stage seconds are from the run's `run.json` (time inside `Session::run` per graph, and the CLI's own stages)."
        )
        add("")
    if soak:
        c = json.loads((REPO / "onnx" / "tiny" / "manifest.json").read_text())["config"]
        layers, heads, hd = (
            c["cam_iters"] * c["cam_depth"],
            c["cam_heads"],
            c["cam_dim"] // c["cam_heads"],
        )
        per_slot = 2 * layers * heads * hd * 4
        growth_kib = (soak["rss_end_kib"] - soak["rss_at_kib"]) / (
            soak["frames"] - soak["at"]
        )
        cache_per_frame = 2 * per_slot
        add(
            f"Soak (`examples/soak.rs`): {soak['frames']:,} generated frames of {soak['width']}×{soak['height']} "
            f"streamed through `onnx/tiny`, results dropped, VmRSS from `/proc/self/status` "
            f"({f1(soak['wall_seconds'], 0)} s):"
        )
        add("")
        add("| | |")
        add("| --- | --- |")
        add(
            f"| VmRSS at frame {soak['at']} / {soak['frames']} | {soak['rss_at_kib'] / 1024:.1f} MiB / {soak['rss_end_kib'] / 1024:.1f} MiB |"
        )
        add(
            f"| growth | {growth_kib:.1f} KiB/frame = {growth_kib * 1024 / 1e6:.4f} MB/frame |"
        )
        add(
            f"| camera cache, documented | 2 × {layers} layers × {heads} heads × {hd} head_dim × 4 B = {per_slot:,} B/slot "
            f"(Rust reports {soak['cache_bytes_per_slot']:,}), 2 slots/frame = {cache_per_frame / 1024:.1f} KiB/frame |"
        )
        add(
            f"| camera cache share of the growth | {pct(cache_per_frame / 1024 / growth_kib if growth_kib > 0 else None)} |"
        )
        add(
            f"| cache at the end | {soak['cache_slots']:,} slots, {soak['cache_bytes'] / 2**20:.1f} MiB allocated (capacity grows by a quarter) |"
        )
        add("")
        pts = ", ".join(
            f"{s['frames']}: {s['rss_kib'] / 1024:.1f}"
            for s in soak["samples"][:: max(1, len(soak["samples"]) // 10)]
        )
        add(f"VmRSS (MiB) by frame: {pts}.")
        add("")
        blocks = soak.get("blocks") or []
        if len(blocks) >= 2:
            add(soak_blocks(blocks, per_slot))
            add("")

    # ---------------------------------------------------------------- orchestration
    if orch:
        add("## Orchestration")
        add("")
        add(
            "Printed by the bench (`<model>/orchestration_share`): one fresh stream of 8 frames (3 windows incl. "
            "the end), wall time minus time inside `Session::run`, ÷ wall time. It counts everything the runtime "
            "does around the graphs: stacking window inputs, copying outputs out of ONNX Runtime, the camera "
            "cache append, the merge."
        )
        add("")
        for k, v in orch.items():
            add(f"- {env['models'][k]}: {v['percent']:.3f}% of {v['seconds']:.1f} s")
        for k in MODES:
            r = rss.get(k)
            if r:
                st = r["run"]["stage_seconds"]
                inside = sum(st.get(s, 0.0) for s in STAGES)
                add(
                    f"- `wint3r reconstruct` {env['models'][k]}: {inside:.1f} s inside the graphs of "
                    f"{r['run']['wall_seconds']:.1f} s wall ({pct(1 - inside / r['run']['wall_seconds'], 2)} outside, "
                    "incl. model load, image decoding and writing)"
                )
        add("")

    # ---------------------------------------------------------------- --size
    sized = res.get("size") or {}
    if sized:
        add("## Lower resolution (`--size`)")
        add("")
        add(
            "`wint3r reconstruct samples/scene --size N` (8 frames of 640×480; the buckets scale with the long "
            "edge): time inside the four graphs from run.json ÷ 8 frames (the first window and the end "
            "included), the sizes of a mode run back to back. Wall time adds the model load (the OpenVINO "
            "compilation included) and the image decoding."
        )
        add("")
        add(
            "| mode | `--size` | model image | pixels | graph time per frame | speed-up vs 512 | wall | load |"
        )
        add("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |")
        for key, runs in sized.items():
            base = next((r for r in runs if r["size"] == 512), None)
            for r in runs:
                w, h = r["model_size"]
                per = r["graph_seconds"] / max(r["frames"], 1)
                sp = base["graph_seconds"] / r["graph_seconds"] if base else None
                add(
                    f"| {MODE_LABEL[key]} | {r['size']} | {w}×{h} | {w * h:,} | {per:.2f} s | "
                    f"{f1(sp, 2, '×') if sp else '–'} | {r['wall_seconds']:.1f} s | {r['load']:.1f} |"
                )
        add("")
        for key, runs in sized.items():
            base = next((r for r in runs if r["size"] == 512), None)
            if not base:
                continue
            per_stage = "; ".join(
                f"{r['size']}: "
                + ", ".join(
                    f"{g} {base['stage_seconds'][g] / r['stage_seconds'][g]:.2f}×"
                    for g in STAGES
                    if r["stage_seconds"].get(g) and base["stage_seconds"].get(g)
                )
                for r in runs
                if r is not base
            )
            add(f"- {MODE_LABEL[key]}, speed-up per stage vs 512: {per_stage}.")
        add("")
        add(
            f"The state tokens ({cfg['state_size']:,}) do not shrink with the image, and the camera head "
            "sees one token per frame whatever the size. The quality side of the trade cannot be measured "
            "here: these weights are random, and the released checkpoint was trained at 512 (upstream's "
            "only size with a checkpoint), so its accuracy at a lower size is unknown until checked on real "
            "frames with the real weights."
        )
        add("")

    # ---------------------------------------------------------------- levers
    opt = res.get("levers", {}).get("optimizer")
    levers: list[str] = []
    if opt:
        changes = ", ".join(f"{k} {a} → {b}" for k, (a, b) in opt["op_changes"].items())
        med = opt["median_s"]
        gain = "no gain" if opt["ratio"] > 0.98 else f"{1 / opt['ratio']:.2f}× faster"
        levers.append(
            f"- **ONNX Runtime's transformer optimizer** (`onnxruntime.transformers.optimizer`, `vit`, its "
            f"own fusions only) on the fp32 `{opt['graph']}`: the nodes it changed: {changes or 'none'}. "
            "That is bias + GELU, which ONNX Runtime's session optimizer fuses itself at load; the graph "
            "already has the opset-23 `Attention` op and `LayerNormalization` (the optimizer's statistics "
            "count those as its fusions too). Both files, each in a session at `ORT_ENABLE_ALL`, "
            f"{opt['repeats']} interleaved runs at load {opt['load']:.1f}: {med['exported'] * 1e3:,.0f} ms "
            f"exported, {med['optimized'] * 1e3:,.0f} ms optimized ({opt['ratio']:.3f}×), max |difference| "
            f"{opt['max_abs_diff']:.1e}. Not kept: {gain}."
        )
    if orch:
        worst = max(orch.values(), key=lambda v: v["percent"])
        levers.append(
            "- **Preallocated, reused output buffers** (ONNX Runtime I/O binding): every output copy is inside "
            f"the orchestration share above, at most {worst['percent']:.2f}% of wall time, so reused buffers "
            "could save no more than that. Not done."
        )
    lost = d["lost_ms_per_frame_fp32"]
    if lost and t32.get("frame"):
        # Overlapping stages on the same two cores only splits them; it can win back at most the
        # time the stages spend below the GEMM rate.
        below = {s: v for s, v in lost.items() if v > 0}
        levers.append(
            "- **Encoding the next frames while the decoder runs**: every fp32 stage already keeps both "
            "cores busy, and running two at once only splits them between the two. What overlap could win "
            "back is at most the time stages spend below the GEMM rate (Why, in numbers): "
            + (", ".join(f"{s} {v:,.0f} ms" for s, v in below.items()) or "none")
            + f" per frame, {pct(sum(below.values()) / t32['frame'], 1)} of the {t32['frame'] / 1e3:.2f} s "
            "steady state. Not done."
        )
    if levers:
        add("## Levers measured and not kept")
        add("")
        L.extend(levers)
        add("")

    # ---------------------------------------------------------------- int8
    add("## int8")
    add("")
    cov = res.get("coverage")
    if cov:
        add(
            "What the dynamic quantization (`wint3r_export.quantize`) turned into integer products, per graph of "
            f"`{name8}` (counted in the ONNX files):"
        )
        add("")
        add(
            "| graph | quantized MatMuls | float MatMuls | of them on constant weights | convs (float) | file int8 / fp32 |"
        )
        add("| --- | ---: | ---: | ---: | ---: | ---: |")
        for r in cov:
            add(
                f"| {r['graph']} | {r['quantized']} | {r['float_matmul']} | {r['float_matmul_on_weights']} | {r['conv']} | "
                f"{r['bytes_int8'] / 2**20:,.0f} / {r['bytes_fp32'] / 2**20:,.0f} MiB |"
            )
        add("")
        add(
            "“On constant weights” are float MatMuls whose B input is a weight (directly or through a `Transpose` of "
            "one): linear layers that stayed fp32. The rest are the attention products (activations × activations)."
        )
        add("")
    L.extend(deviation_section(res.get("verify", {}).get("int8"), "int8"))

    # ---------------------------------------------------------------- OpenVINO
    if "bf16" in env["models"]:
        add("## OpenVINO bf16")
        add("")
        add(
            f"`{env['models']['bf16']}` is the same model exported with `--openvino`: opset 18 graphs (OpenVINO "
            "2025.4 reads no `Attention` op and fuses the attention chains itself), fp32 weights in the files, run "
            "by ONNX Runtime's OpenVINO execution provider with the CPU plugin's `INFERENCE_PRECISION_HINT` = "
            "`bf16`, so every product runs on AMX-BF16 with fp32 accumulation. The Rust runtime loads "
            f"`{OPENVINO_LIB.relative_to(REPO)}` (ONNX Runtime {env.get('openvino_lib_version', '?')} from the "
            "`onnxruntime-openvino` wheel, `scripts/fetch-onnxruntime.sh openvino`) for it; the manifest's "
            "`provider` and `precision` say so, and a library without the provider is refused, never replaced."
        )
        add("")
        gb = d["gemm"]["bf16"]
        if gb:
            add(
                f"The same 2048³ `MatMul` graph on it runs at {f1(gb)} GFLOPS ({f1(ratio(gb, g32), 2)}× the fp32 CPU "
                "provider's): the bf16 GEMM rate used in the stage table."
            )
            add("")
        L.extend(deviation_section(res.get("verify", {}).get("bf16"), "bf16"))
    L.extend(accuracy_section(res))

    # ---------------------------------------------------------------- profiles
    profs = res.get("profile", {}).get("profiles", [])
    if profs:
        add("## Profiles")
        add("")
        add(
            "ONNX Runtime's per-node profiler (`SessionOptions.enable_profiling`, Python onnxruntime, same graph file, "
            f"{env['threads']} threads, {WIDTH}×{HEIGHT} inputs), one warm-up run then "
            f"{profs[0]['runs']} profiled runs; kernel time per op type per run. GFLOPS from the node shapes "
            "(matmul-like ops and convolutions only)."
        )
        add("")
        for p in profs:
            add(f"### {p['why']}: `{p['graph']}`{pool_label(p, ' (pool {})')}")
            add("")
            add(
                f"`{Path(p['model_dir']).name}/{p['graph']}`: {f1(p['model_run_ms'], 1)} ms per run under the profiler "
                f"({f1(p['node_ms_per_run'], 1)} ms in kernels). FLOPs of its matmul, attention and conv nodes from their "
                f"profiled shapes: {f1(sum(o['gflop_per_run'] for o in p['ops']), 1)} GFLOP per run; the formulas "
                f"below give {f1(flops(cfg, HEIGHT, WIDTH, p['pool'])[p['graph']] / 1e9, 1)}."
            )
            add("")
            add("| op type | ms/run | share | nodes/run | GFLOP/run | GFLOPS |")
            add("| --- | ---: | ---: | ---: | ---: | ---: |")
            for o in p["ops"][:12]:
                add(
                    f"| {o['op']} | {f1(o['ms_per_run'], 1)} | {pct(o['share'])} | {f1(o['nodes_per_run'], 0)} | "
                    f"{f1(o['gflop_per_run'], 1) if o['gflop_per_run'] else '–'} | {f1(o['gflops']) if o['gflops'] else '–'} |"
                )
            rest = p["ops"][12:]
            if rest:
                add(
                    f"| {len(rest)} other op types | {f1(sum(o['ms_per_run'] for o in rest), 1)} | {pct(sum(o['share'] for o in rest))} | | | |"
                )
            add("")

    # ---------------------------------------------------------------- FLOPs
    add("## FLOPs per stage")
    add("")
    add(
        "Counted from the manifest's dims, 2 flops per multiply-add: linear layers, attention QKᵀ and AV, "
        "convolutions including the transposed ones. **Not counted**: LayerNorm/GroupNorm, softmax, GELU/ReLU/SiLU, "
        "RoPE and its float16 casts, the bilinear resize, exp, residual adds and other elementwise work."
    )
    add("")
    p = cfg["patch_size"]
    P = (HEIGHT // p) * (WIDTH // p)
    add(
        f"Symbols: P = (H/{p})(W/{p}) = {P} tokens per frame; E = enc_dim = {cfg['enc_dim']}, L_e = enc_depth = "
        f"{cfg['enc_depth']}; D = dec_dim = {cfg['dec_dim']}, L_d = dec_depth = {cfg['dec_depth']}, S = state_size = "
        f"{cfg['state_size']}, T = 4(1+P) = {4 * (1 + P)} window tokens; r = mlp_ratio = {cfg['mlp_ratio']}; "
        f"C = cam_dim = {cfg['cam_dim']}, I = cam_iters = {cfg['cam_iters']}, L_c = cam_depth = {cfg['cam_depth']}, "
        f"n = 4 new camera tokens; Cp = pts_proj_dim = {cfg['pts_proj_dim']}, c_k = pts_upsample = "
        f"{cfg['pts_upsample']}, n_k = (2ᵏ·H/{p})(2ᵏ·W/{p}) pixels at stage k, R = pts_res_blocks = "
        f"{cfg['pts_res_blocks']}, C_l = pts_last_conv = {cfg['pts_last_conv']}, F = 4 frames, H×W = {HEIGHT}×{WIDTH}."
    )
    add("")
    terms = flop_terms(cfg, HEIGHT, WIDTH, 8)
    titles = {
        "encoder": "encoder (per frame)",
        "decoder_step": "decoder step (per window: image branch + state branch per layer)",
        "point_head": "point head (per window of 4 frames)",
        "camera_head": "camera head (per window, pool = 8 past slots; 512: "
        f"{d['flops_cam'][512] / 1e9:.2f}, 4096: {d['flops_cam'][4096] / 1e9:.2f} GFLOP)",
    }
    for s in STAGES:
        add(f"**{titles[s]}** — {f[s] / 1e9:,.1f} GFLOP")
        add("")
        add("| term | formula | GFLOP |")
        add("| --- | --- | ---: |")
        for label, formula, v in terms[s]:
            add(f"| {label} | {formula} | {v / 1e9:,.2f} |")
        add("")
    add(
        f"Per new frame in steady state: encoder + (decoder + point head + camera head) / {per_window} = "
        f"**{d['flops_frame'] / 1e9:,.1f} GFLOP**. (The PyTorch reference encodes every frame twice — "
        "each window re-encodes its overlap — so it does more work per frame than this.)"
    )
    add("")

    # ---------------------------------------------------------------- reproduce
    add("## How to reproduce")
    add("")
    add("```sh")
    add(
        ".venv/bin/python -m wint3r_export.cli export --random-init 0 --config full --out models/full  # once, ~5 min"
    )
    add(
        "make bench-report        # quantizes models/full-int8 if missing, measures everything, writes this file"
    )
    add(
        "# the OpenVINO bf16 mode is measured when models/full-openvino exists: add --openvino to the export"
    )
    add("```")
    add("")
    add(
        "`make bench-report` runs `scripts/perf_report.py`: it builds the release binary, the benches and "
        "`examples/soak.rs`; measures the GEMM graphs; runs `WINT3R_BENCH_MODELS=models/full:models/full-int8 "
        f"WINT3R_BENCH_SECS={res['args']['bench_secs']} cargo bench --bench stages` (and for models/full-openvino "
        "a second time with `ORT_DYLIB_PATH` naming the OpenVINO library and `WINT3R_BENCH_TINY=0`) and reads "
        "`target/criterion/<model>/<bench>/new/estimates.json` (`median.point_estimate`); runs the soak, "
        "`wint3r reconstruct` under `/usr/bin/time -v`, the PyTorch reference, `wint3r_export.cli verify "
        "models/full-int8 --quick` (and models/full-openvino, with `PYTHONPATH=.cache/onnxruntime-openvino`) and "
        "the profiles; then writes this file. Raw results are kept in "
        "`target/perf-report/results.json`; `scripts/perf_report.py --render-only` rewrites the markdown from "
        "them and `--only STEP,...` re-measures some steps (`--help` lists them and the knobs: threads, PyTorch "
        "frames, soak frames, criterion time)."
    )
    add("")
    add(
        "Individual pieces: `make bench` (tiny benches only); `cargo run --release --example soak -- --frames 10000`; "
        "`target/release/wint3r reconstruct samples/scene --models models/full --out /tmp/o --skip-hash-check "
        "--outputs run`."
    )
    add("")
    return "\n".join(L)


GEMM_WHEN = {"start": "before the bench", "end": "after the PyTorch run"}


def load_control(res: dict, dirs: dict) -> str | None:
    """The point head is the same file in both directories: its time ratio is load drift."""
    try:
        m32 = json.loads((dirs["fp32"] / "manifest.json").read_text())["graphs"]
        m8 = json.loads((dirs["int8"] / "manifest.json").read_text())["graphs"]
    except OSError:
        return None
    if m32["point_head"]["sha256"] != m8["point_head"]["sha256"]:
        return None
    a = stage_times(res, "fp32").get("point_head")
    b = stage_times(res, "int8").get("point_head")
    if not a or not b:
        return None
    return (
        f"**Load control:** the point head is the same file in both directories (same sha256), so its "
        f"fp32 ÷ int8 time ratio, {a / b:.2f}×, measures how much the machine's load changed between "
        "the two halves of the bench run (1.00× = none); int8 speed-ups above are off by about that factor."
    )


def pool_label(p: dict, fmt: str) -> str:
    return fmt.format(p["pool"]) if p["graph"] == "camera_head" else ""


def deviation_table(rows: list[dict]) -> dict[str, tuple[float, str]]:
    """Max relative error per output, sequences and single graphs apart."""
    out: dict[str, tuple[float, str]] = {}
    for r in rows:
        if r["output"] == "slots":
            continue
        seq = r["check"].startswith("sequence")
        key = f"{r['output']} ({'sequence' if seq else r['check'].split()[0]})"
        if key not in out or r["rel"] > out[key][0]:
            out[key] = (r["rel"], r["check"])
    return dict(
        sorted(out.items(), key=lambda kv: (not kv[0].endswith("(sequence)"), kv[0]))
    )


def deviation_section(ver: dict | None, key: str) -> list[str]:
    """The verify table of one reduced-precision mode."""
    if not ver:
        return []
    env = f"PYTHONPATH={ver['pythonpath']} " if ver.get("pythonpath") else ""
    out = [
        (
            f"Deviation from the fp32 PyTorch model: `{env}.venv/bin/python -m {ver['command']}` "
            f"({f1(ver['seconds'] / 60, 1)} min):"
        ),
        "",
        "| output | max relative error (max \\|Δ\\| / max \\|ref\\|) | where |",
        "| --- | ---: | --- |",
    ]
    for out_name, (rel, where) in deviation_table(ver["rows"]).items():
        out.append(f"| {out_name} | {rel:.2e} | {where} |")
    out += [
        "",
        (
            f"Sequences are the streaming loop over the {MODE_LABEL[key]} ONNX graphs against the fp32 "
            "PyTorch oracle (random weights, 96×64 frames, N = 1…8); graph rows are single graphs at small "
            "shapes."
        ),
        "",
    ]
    return out


def deviation_summary(res: dict, key: str) -> dict[str, float]:
    rows = res.get("verify", {}).get(key, {}).get("rows", [])
    out: dict[str, float] = {}
    for r in rows:
        if r["check"].startswith("sequence") and r["output"] in (
            "points_local",
            "conf",
            "poses",
        ):
            name = "points" if r["output"] == "points_local" else r["output"]
            out[name] = max(out.get(name, 0.0), r["rel"])
    return out


def soak_blocks(blocks: list[dict], per_slot: int) -> str:
    """Time per frame along the soak, per block, and first block against last."""
    intro = (
        f"Time per frame along the stream, per block of {blocks[0]['frames']:,} frames (wall time of "
        "`push`, split into the camera head, the other three graphs and the time outside the graphs):"
    )
    L = [
        intro,
        "",
        "| frames | ms/frame | camera head | other graphs | outside graphs | cache slots at the end |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for b in blocks:
        L.append(
            f"| {b['first_frame']:,}–{b['first_frame'] + b['frames']:,} | {b['ms_per_frame']:.2f} | "
            f"{b['camera_head_ms_per_frame']:.2f} | {b['other_graphs_ms_per_frame']:.2f} | "
            f"{b['outside_graphs_ms_per_frame']:.3f} | {b['cache_slots']:,} |"
        )
    a, z = blocks[0], blocks[-1]

    def change(k: str) -> str:
        if not a[k]:
            return "–"
        return f"{a[k]:.2f} → {z[k]:.2f} ms ({z[k] / a[k]:.2f}×)"

    # Camera head ms/frame against the mean number of cached slots over each block.
    slots = [
        b["cache_slots"] - b["frames"] for b in blocks
    ]  # two slots per frame: the mean
    cam = [b["camera_head_ms_per_frame"] for b in blocks]
    slope = (cam[-1] - cam[0]) / max(slots[-1] - slots[0], 1) * 1000
    other = z["other_graphs_ms_per_frame"] / a["other_graphs_ms_per_frame"]
    other_txt = (
        "stay flat (within 5%)"
        if other <= 1.05
        else f"took {other:.2f}× as long in the last block (machine load; their inputs do not change)"
    )
    summary = (
        f"First block against last: per frame {change('ms_per_frame')}; the encoder, decoder step "
        f"and point head {change('other_graphs_ms_per_frame')}, which {other_txt}; outside the graphs "
        f"{change('outside_graphs_ms_per_frame')}; the camera head {change('camera_head_ms_per_frame')}, "
        f"about {slope:.2f} ms per frame more for every 1,000 cached slots. The camera head is the model's "
        "attention over every earlier window (block-causal, two slots per frame): its cost is its fixed "
        f"work plus one read of the cache ({per_slot:,} B per slot), which grows with the stream by design."
    )
    L += ["", summary]
    return "\n".join(L)


def speedup_line(d: dict, key: str, tail: str) -> str:
    """Each stage's speed-up of mode `key` over fp32, and its GEMM graph's."""
    t32, t = d["times"]["fp32"], d["times"][key]
    sp = ", ".join(f"{s} {f1(ratio(t32.get(s), t.get(s)), 2)}×" for s in STAGES)
    gemm = f1(ratio(d["gemm"][key], d["gemm"]["fp32"]), 2)
    return f"- {MODE_LABEL[key]} speed-up per stage: {sp}; the {key} GEMM graph is {gemm}× the fp32 one. {tail}"


def why_section(res: dict, d: dict) -> str:
    """Where targets are missed: the numbers that say why."""
    L = []
    g32 = d["gemm"]["fp32"]
    t32, t8 = d["times"]["fp32"], d["times"]["int8"]
    f = d["flops"]
    lost = d["lost_ms_per_frame_fp32"]
    frame = t32.get("frame")
    if g32 and frame and lost:
        per_window = res["config"]["window_size"] // res["config"]["window_stride"]
        ideal = d["flops_frame"] / (g32 * 1e9) * 1e3
        L.append("### Why, in numbers")
        L.append("")
        L.append(
            f"At the fp32 GEMM rate ({g32:.1f} GFLOPS) a frame's {d['flops_frame'] / 1e9:,.0f} GFLOP would take "
            f"{ideal / 1e3:.2f} s; it takes {frame / 1e3:.2f} s. Time per frame beyond the GEMM rate, by stage "
            "(stage time × its share per frame − its FLOPs ÷ the GEMM rate):"
        )
        L.append("")
        L.append("| stage | ms per frame | at GEMM rate | beyond | fp32 rate ÷ GEMM |")
        L.append("| --- | ---: | ---: | ---: | ---: |")
        for s in STAGES:
            share = 1 if s == "encoder" else 1 / per_window
            t = t32[s] * share
            L.append(
                f"| {s} | {t:,.0f} | {f[s] * share / (g32 * 1e9) * 1e3:,.0f} | {lost[s]:,.0f} | "
                f"{pct(f[s] / (t32[s] / 1e3) / 1e9 / g32)} |"
            )
        rest = frame - sum(
            t32[s] * (1 if s == "encoder" else 1 / per_window) for s in STAGES
        )
        L.append(
            f"| steady state − sum of the stages (orchestration, cache growth, noise) | {rest:,.0f} | | | |"
        )
        L.append("")
        torch_r = res.get("torch")
        if torch_r and torch_r.get("seconds_per_frame"):
            # Upstream's loop: every window encodes its 4 frames; the camera head (< 1%) left out.
            win = res["config"]["window_size"]
            torch_work = (
                torch_r["windows"]
                * (win * f["encoder"] + f["decoder_step"] + f["point_head"])
                / torch_r["frames"]
            )
            work = torch_work / d["flops_frame"]
            ms32, how32 = rust_frame_ms(res, d, "fp32")
            tpf = torch_r["seconds_per_frame"]
            speed = tpf / (ms32 / 1e3)
            L.append(
                f"The PyTorch loop does {torch_work / 1e9:,.0f} GFLOP per frame ({torch_r['windows']} windows of "
                f"{win} encoder frames, decoder and point head, over {torch_r['frames']} frames), this runtime "
                f"{d['flops_frame'] / 1e9:,.0f}: {work:.2f}× less work, the only source of a speed-up when both "
                f"run their products at the GEMM rate; the measured speed-up is {speed:.2f}× ({how32}). "
                f"PyTorch's rate: {torch_work / 1e9 / tpf:,.1f} GFLOPS, this runtime's "
                f"{d['flops_frame'] / 1e9 / (ms32 / 1e3):,.1f}."
            )
            L.append("")
    profs = res.get("profile", {}).get("profiles", [])
    g = {"fp32": g32, "int8": d["gemm"]["int8"]}
    for p in profs:
        ops = p["ops"]
        if not ops:
            continue
        mm = [o for o in ops if o["gflops"]]
        mm_ms = sum(o["ms_per_run"] for o in mm)
        mm_gf = sum(o["gflop_per_run"] for o in mm)
        other = [o for o in ops if not o["gflops"]][:4]
        rate = mm_gf / (mm_ms / 1e3) if mm_ms else None
        L.append(
            f"- **{p['why']}, `{p['graph']}`{pool_label(p, ' pool {}')}** "
            f"({p['model_run_ms']:,.0f} ms/run profiled): matmul/attention/conv kernels take {pct(sum(o['share'] for o in mm))} "
            f"of kernel time at {f1(rate)} GFLOPS ({pct(ratio(rate, g[p['precision']]))} of the {p['precision']} GEMM "
            f"rate); the top op types without FLOPs: "
            + ", ".join(f"{o['op']} {pct(o['share'])}" for o in other)
            + "."
        )
    cam = [p for p in profs if p["graph"] == "camera_head" and "target" in p["why"]]
    if len(cam) == 2:
        a = {o["op"]: o["ms_per_run"] for o in cam[0]["ops"]}
        b = {o["op"]: o["ms_per_run"] for o in cam[1]["ops"]}
        delta = sorted(
            ((b.get(k, 0) - a.get(k, 0), k) for k in set(a) | set(b)), reverse=True
        )[:5]
        L.append(
            f"- camera head pool {cam[0]['pool']} → {cam[1]['pool']}: {cam[0]['model_run_ms']:,.0f} → "
            f"{cam[1]['model_run_ms']:,.0f} ms; the growth by op type: "
            + ", ".join(f"{k} +{v:,.1f} ms" for v, k in delta)
            + "."
        )
        c = res["config"]
        kv = cam[1]["pool"] * c["cam_iters"] * c["cam_depth"] * c["cam_dim"] * 4 * 2
        reads = [
            g["read"]["gbps"]
            for g in res.get("gemm", {}).get("runs", [])
            if g.get("read")
        ]
        t32 = d["times"]["fp32"]
        if reads and t32.get("camera_head"):
            bw = statistics.median(reads)
            floor = kv / (bw * 1e9) * 1e3
            L.append(
                f"  The pool-{cam[1]['pool']} cache is {kv / 1e6:,.0f} MB of keys and values (f32), read in place "
                f"once per window. At this machine's read rate measured in this run ({bw:.1f} GB/s, ONNX Runtime "
                f"`ReduceSum` over 402 MB, {res['args']['threads']} threads) that read alone takes {floor:,.0f} ms "
                f"= {pct(floor / t32['camera_head'])} of the pool-8 camera head ({t32['camera_head']:,.0f} ms, "
                "itself bound by reading its 486 MB of weights once per refinement iteration): the floor of any "
                "exact fp32 cache, so the 10% target cannot be met at 4,096 slots without storing the cache in "
                "fewer bits, which changes the poses."
            )
        else:
            L.append(
                f"  The pool-{cam[1]['pool']} cache is {kv / 1e6:,.0f} MB of keys and values (f32), read in "
                "place once per window."
            )
    cov = res.get("coverage") or []
    if cov and t8.get("frame"):
        left = [
            r
            for r in cov
            if r["float_matmul_on_weights"]
            and r["float_matmul_on_weights"] >= r["quantized"]
        ]
        for r in left:
            L.append(
                f"- int8: `{r['graph']}` kept {r['float_matmul_on_weights']} of its weight MatMuls in float "
                f"({r['quantized']} quantized): its linear layers read each weight through a `Transpose` of the "
                "initializer (each used by all refinement iterations), which `quantize_dynamic` with "
                "`MatMulConstBOnly` skips; so int8 cannot speed it up, and its measured ratio "
                f"({f1(ratio(t32.get('camera_head'), t8.get('camera_head')), 2)}× at pool 8) is load drift "
                "(see the load control below)."
                if r["graph"] == "camera_head"
                else f"- int8: `{r['graph']}` kept {r['float_matmul_on_weights']} weight MatMuls in float."
            )
        L.append(
            speedup_line(
                d,
                "int8",
                "The attention products, the point head's convolutions and everything elementwise stay fp32.",
            )
        )
    if t32.get("frame") and d["times"]["bf16"].get("frame"):
        L.append(
            speedup_line(
                d,
                "bf16",
                "Every product runs in bf16, the attention ones and the convolutions included.",
            )
        )
    if L:
        L.append("")
    return "\n".join(L)


# ----------------------------------------------------------------------------------------------


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--models",
        type=Path,
        default=REPO / "models" / "full",
        help="fp32 model directory",
    )
    ap.add_argument(
        "--int8",
        type=Path,
        help="its int8 variant (default: DIR-int8, quantized if missing)",
    )
    ap.add_argument(
        "--openvino",
        type=Path,
        help="its OpenVINO bf16 export (default: DIR-openvino, measured if present)",
    )
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "performance.md")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--torch-frames",
        type=int,
        default=32,
        help="frames of the PyTorch reference run",
    )
    ap.add_argument(
        "--torch-warmup", type=int, default=4, help="frames of its untimed warm-up call"
    )
    ap.add_argument(
        "--interleave-every",
        type=int,
        default=3,
        help="PyTorch windows between two interleaved Rust streams (0: none)",
    )
    ap.add_argument(
        "--interleave-modes",
        default="fp32,int8,bf16",
        help="the modes streamed between the PyTorch windows (those without a model directory are left out)",
    )
    ap.add_argument("--soak-frames", type=int, default=10000)
    ap.add_argument(
        "--bench-secs",
        type=int,
        default=20,
        help="criterion measurement time, full-size benches",
    )
    ap.add_argument("--gemm-repeats", type=int, default=11)
    ap.add_argument("--profile-runs", type=int, default=2)
    ap.add_argument(
        "--quiet-wait-heavy",
        type=float,
        default=300,
        help="max s to wait for a low load before the bench and the PyTorch run",
    )
    ap.add_argument(
        "--quiet-wait",
        type=float,
        default=60,
        help="max s to wait for a low load before a step",
    )
    ap.add_argument(
        "--quiet-load",
        type=float,
        default=2.5,
        help="1-min load average counted as quiet",
    )
    ap.add_argument(
        "--only",
        help=f"comma-separated steps to (re)measure, the rest from results.json: {','.join(STEPS)}",
    )
    ap.add_argument(
        "--render-only",
        action="store_true",
        help="rewrite the markdown from results.json",
    )
    ap.add_argument("--worker", choices=sorted(WORKERS), help=argparse.SUPPRESS)
    ap.add_argument("--params", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.worker:
        out = WORKERS[args.worker](json.loads(args.params))
        Path(args.out).write_text(json.dumps(out, indent=1))
        return 0

    os.environ.setdefault("ORT_DYLIB_PATH", str(ORT_LIB))
    fp32 = args.models.resolve()
    tiny_only = not (fp32 / "manifest.json").is_file()
    if tiny_only:
        log(
            f"{fp32} does not exist: reporting the tiny model only. For the full-size figures export it first:\n"
            "  .venv/bin/python -m wint3r_export.cli export --random-init 0 --config full --out models/full\n"
            "(random weights, ~5 min and 8.6 GiB peak RSS on 2 cores), then rerun `make bench-report`."
        )
        fp32 = REPO / "onnx" / "tiny"
        int8 = (args.int8 or WORK / "tiny-int8").resolve()
        bf16 = (args.openvino or REPO / "onnx" / "tiny-openvino").resolve()
    else:
        int8 = (args.int8 or fp32.with_name(fp32.name + "-int8")).resolve()
        bf16 = (args.openvino or fp32.with_name(fp32.name + "-openvino")).resolve()
    dirs = {"fp32": fp32, "int8": int8}
    native_bf16 = "avx512_bf16" in cpu_flags()
    if not native_bf16:
        log(
            "OpenVINO bf16 mode not measured: this CPU has no avx512_bf16, and OpenVINO would "
            "emulate bf16 (the runtime refuses such a run)."
        )
    elif (bf16 / "manifest.json").is_file() and OPENVINO_LIB.is_file():
        dirs["bf16"] = bf16
    else:
        log(
            f"OpenVINO bf16 mode not measured: {bf16 if OPENVINO_LIB.is_file() else OPENVINO_LIB} is missing. "
            "`scripts/fetch-onnxruntime.sh openvino` fetches the library; `.venv/bin/python -m wint3r_export.cli "
            "export --random-init 0 --config full --out models/full --openvino` also writes models/full-openvino."
        )

    WORK.mkdir(parents=True, exist_ok=True)
    old = (
        json.loads(RESULTS.read_text())
        if RESULTS.is_file() and (args.only or args.render_only)
        else {}
    )
    if args.render_only:
        res = old
    else:
        only = set(args.only.split(",")) if args.only else set(STEPS)
        if only - set(STEPS):
            ap.error(
                f"unknown steps {sorted(only - set(STEPS))}; choose from {', '.join(STEPS)}"
            )
        if not (int8 / "manifest.json").is_file():
            log(f"quantizing {fp32} -> {int8} (dynamic int8, s8 weights)")
            from wint3r_export.quantize import quantize_dir

            quantize_dir(fp32, int8)
        t_start = time.time()
        res = dict(old)
        res["env"] = env_info(args, dirs)
        res["config"] = json.loads((fp32 / "manifest.json").read_text())["config"]
        res["args"] = {
            k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()
        }
        steps = {
            "build": step_build,
            "gemm": step_gemm,
            "bench": step_bench,
            "soak": step_soak,
            "rss": step_rss,
            "torch": step_torch,
            "verify": step_verify,
            "accuracy": step_accuracy,
            "profile": step_profile,
            "levers": step_levers,
            "size": step_size,
        }
        sampler = LoadSampler()
        seen = set()
        for name in ORDER:
            if name not in only or (name in seen and len(only) == 1):
                continue
            when = "end" if name in seen else "start"
            seen.add(name)
            log(f"step {name}{' (again)' if when == 'end' else ''}")
            t0 = time.time()
            try:
                if name == "gemm":
                    res[name] = step_gemm(args, dirs, res, when)
                else:
                    res[name] = steps[name](args, dirs, res)
                label = name if when == "start" else f"{name} (again)"
                res.setdefault("steps", {})[label] = {
                    **sampler.since(t0),
                    "seconds": time.time() - t0,
                }
                res.get("errors", {}).pop(name, None)
            except (
                RuntimeError,
                subprocess.TimeoutExpired,
                OSError,
                KeyError,
                ValueError,
            ) as e:
                log(f"step {name} failed: {e}")
                res.setdefault("errors", {})[name] = str(e)
            log(f"step {name} took {time.time() - t0:.0f} s")
            RESULTS.write_text(json.dumps(res, indent=1))
        res["coverage"] = quant_coverage(dirs)
        res["wall_s"] = (
            time.time() - t_start + (old.get("wall_s", 0) if args.only else 0)
        )
        RESULTS.write_text(json.dumps(res, indent=1))
    text = render(res, dirs)
    if res.get("errors"):
        text += (
            "\n## Not measured\n\n"
            + "\n".join(f"- {k}: {v}" for k, v in res["errors"].items())
            + "\n"
        )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_suffix(".md.tmp")
    tmp.write_text(text)
    tmp.replace(args.out)
    log(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
