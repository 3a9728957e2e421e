"""ONNX Runtime's per-node profile of the stages that miss their targets, and of the camera head's
growth with its cache, chosen from the bench results; time and FLOPs (from the profiled shapes,
flops.node_flops) per op type."""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

from ..common import HEIGHT, STAGES, WIDTH, ort_session, quiet, rel, worker
from ..derived import derived
from ..flops import node_flops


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


def work(params: dict) -> dict:
    """ONNX Runtime's per-node profile of one graph; time and FLOPs aggregated per op type."""
    model_dir = Path(params["model_dir"])
    m = json.loads((model_dir / "manifest.json").read_text())
    graph, runs = params["graph"], params["runs"]
    feeds = _graph_inputs(
        model_dir, graph, params["height"], params["width"], params["pool"]
    )
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        sess = ort_session(
            str(model_dir / m["graphs"][graph]["file"]),
            params["threads"],
            f"{tmp}/prof",
            layout=params.get("layout", True),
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
        row["flop"] += node_flops(op, ins, outs)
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
        "model_dir": rel(model_dir),
        "graph": graph,
        "pool": params["pool"],
        "runs": len(spans),
        "session_open_s": open_s,
        "run_wall_ms": [x * 1e3 for x in walls[1:]],
        "model_run_ms": statistics.median((b - a) / 1e3 for a, b in spans),
        "node_ms_per_run": node_us / 1e3 / len(spans),
        "ops": table,
    }


def measure(args, dirs, res):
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
    # The camera head at pool 8 and 4096, for its growth with the cache (the report's
    # reported figure): the first mode with both benches.
    for key in ("fp32", "int8"):
        t = d["times"][key]
        if t.get("camera_head") and t.get("camera_head_4096"):
            for pool in (8, 4096):
                plan.append((f"{key} camera head growth", key, "camera_head", pool))
            break
    out = []
    for why, key, graph, pool in plan:
        quiet(args)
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
