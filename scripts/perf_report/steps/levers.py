"""Levers measured rather than kept: ONNX Runtime's transformer optimizer on the fp32 encoder."""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

from ..common import HEIGHT, WIDTH, loadavg, ort_session, quiet, worker


def work(params: dict) -> dict:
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
            "exported": ort_session(str(src), params["threads"]),
            "optimized": ort_session(str(dst), params["threads"]),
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


def measure(args, dirs, res):
    """Levers measured here rather than kept: the transformer optimizer on the fp32 encoder."""
    quiet(args)
    params = {
        "model_dir": str(dirs["fp32"]),
        "graph": "encoder",
        "threads": args.threads,
        "repeats": 5,
        "height": HEIGHT,
        "width": WIDTH,
    }
    return {"optimizer": {"load": loadavg(), **worker("optimizer", params, 1800)}}
