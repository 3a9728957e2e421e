"""GEMM reference: fp32, dynamic-int8 and OpenVINO bf16 MatMul graphs through onnxruntime, and
the memory read rate (a ReduceSum): the rates the stage times are set against."""

from __future__ import annotations

import json
import math
import statistics
import tempfile
import time
from pathlib import Path

from ..common import (
    HEIGHT,
    OPENVINO_PY,
    WIDTH,
    loadavg,
    ort_session,
    quiet,
    worker,
)


def work(params: dict) -> dict:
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
            if "int8" in modes:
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
                name: (_openvino_session if name == "bf16" else ort_session)(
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
        sess = ort_session(str(path), threads)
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


def measure(args, dirs, res, when: str = "start"):
    c = json.loads((dirs["fp32"] / "manifest.json").read_text())["config"]
    p = (HEIGHT // c["patch_size"]) * (WIDTH // c["patch_size"])
    t = c["window_size"] * (1 + p)
    shapes = [[2048, 2048, 2048], [t, c["dec_dim"], c["mlp_ratio"] * c["dec_dim"]]]
    params = {"threads": args.threads, "repeats": args.gemm_repeats, "shapes": shapes}
    runs = res["gemm"]["runs"] if when == "end" else []
    quiet(args)
    runs.append({"when": when, "load": loadavg(), **worker("gemm", params, 1800)})
    if "bf16" in dirs:
        # A second interpreter: the onnxruntime with OpenVINO is another build (1.24.1).
        params = {**params, "modes": ["bf16"]}
        r = worker("gemm", params, 1800, {"PYTHONPATH": str(OPENVINO_PY)})
        runs.append({"when": when, "load": loadavg(), **r})
    return {"runs": runs}
