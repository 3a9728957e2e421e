"""OpenVINO's own kernels for the decoder step: which ones its attention runs on, and how fast,
in OpenVINO 2025.4 (the one inside the `onnxruntime-openvino` wheel the OpenVINO mode loads) and
2026.4 (the one inside the `onnxruntime-ep-openvino` plugin, which offers no device on AMD CPUs
and so cannot be timed through ONNX Runtime there). Each runs from its own PyPI wheel of the
OpenVINO runtime (pinned version and sha256, unpacked under .cache/), in a fresh interpreter per
run, the runs interleaved in rounds: the opset-18 graph of the OpenVINO export in both, and the
CPU provider's opset-23 graph (`Attention`, `com.microsoft.MultiHeadAttention`,
`RotaryEmbedding`), which 2026.4's ONNX reader also takes, in 2026.4."""

from __future__ import annotations

import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

from ..classes import native_bf16
from ..common import HEIGHT, REPO, WIDTH, log, rel, run, worker
from .env import cpu_flags

# The OpenVINO runtime wheels (CPython 3.11, x86-64 Linux): version -> sha256.
RUNTIMES = {
    "2025.4.1": "c552a68c094b0d75f48b7c19cbd3482c44e4e267821897dcb7c9f7c36ba5f88b",
    "2026.4.1": "2d22b1da03f7caf74df30e9f6417d0ab2f637e4a38e08e1dcd294d2c37407aaf",
}
# (OpenVINO version, which export's graph): the EP's OpenVINO on the graph it runs today, the
# plugin's on the same graph, and the plugin's on the CPU provider's graph.
VARIANTS = (
    ("2025.4.1", "opset18"),
    ("2026.4.1", "opset18"),
    ("2026.4.1", "opset23"),
)
GRAPH = "decoder_step"
# OpenVINO's fused attention kernel for a ScaledDotProductAttention op; its CPU plugin may also
# decompose one and tokenize the chain into a `Subgraph` (Snippets) with the softmax inside.
SDPA_LAYER = "ScaledDotProductAttention"


def runtime_dir(version: str) -> Path:
    """The unpacked OpenVINO runtime wheel of `version` (importable `openvino`), fetched if missing."""
    dest = REPO / ".cache" / f"openvino-runtime-{version}"
    if (dest / "openvino" / "__init__.py").is_file():
        return dest
    log(f"fetching the OpenVINO {version} runtime wheel into {rel(dest)}")
    # Unpacked beside its destination, then renamed into place: a partial fetch leaves nothing.
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=dest.parent) as tmp:
        req = Path(tmp) / "requirements.txt"
        req.write_text(f"openvino=={version} --hash=sha256:{RUNTIMES[version]}\n")
        into = Path(tmp) / "runtime"
        cmd = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps"]
        cmd += ["--require-hashes", "--target", into, "-r", req]
        if run(cmd, 1800).returncode != 0:
            raise RuntimeError(
                f"pip could not install openvino=={version} with its pinned sha256"
            )
        into.rename(dest)
    return dest


def attention_layers(attentions: set[str], layers: list[dict]) -> dict:
    """Where the read graph's attentions (the names of one op each) went in the compiled graph.

    `layers`: each compiled layer's `name`, `type` and `fused` (the read graph's ops it holds).
    Returns the names of the layers holding an attention, and per layer type how many it holds."""
    names, types = set(), Counter()
    for layer in layers:
        held = attentions & set(layer["fused"])
        if held:
            names.add(layer["name"])
            types[layer["type"]] += len(held)
    return {"names": sorted(names), "types": dict(types)}


def time_shares(profile: list[dict], attention: set[str]) -> dict:
    """Milliseconds of one profiled run: the linear layers (`FullyConnected`), the layers holding
    an attention, and the rest by layer type."""
    out = {"linear_ms": 0.0, "attention_ms": 0.0, "other_ms": Counter()}
    for p in profile:
        if p["name"] in attention:
            out["attention_ms"] += p["ms"]
        elif p["type"] == "FullyConnected":
            out["linear_ms"] += p["ms"]
        else:
            out["other_ms"][p["type"]] += p["ms"]
    out["other_ms"] = dict(out["other_ms"].most_common())
    return out


def work(params: dict) -> dict:
    """One OpenVINO runtime (the first `openvino` on the path) on one graph: compile, warm up,
    time `runs` runs, and profile the last by compiled layer."""
    import time

    import numpy as np
    import openvino as ov

    core = ov.Core()
    t0 = time.perf_counter()
    model = core.read_model(params["graph"])
    # An attention in the graph OpenVINO read: a softmax of the opset-18 chain, or the
    # ScaledDotProductAttention op its reader makes of `Attention` and `MultiHeadAttention`.
    attentions = {
        op.get_friendly_name(): op.get_type_name()
        for op in model.get_ordered_ops()
        if op.get_type_name() in ("Softmax", SDPA_LAYER)
    }
    compiled = core.compile_model(
        model,
        "CPU",
        {
            "INFERENCE_PRECISION_HINT": params["precision"],
            "INFERENCE_NUM_THREADS": params["threads"],
            "NUM_STREAMS": 1,
            "PERF_COUNT": True,
        },
    )
    compile_s = time.perf_counter() - t0
    layers = []
    for op in compiled.get_runtime_model().get_ordered_ops():
        info = op.get_rt_info()
        layers.append(
            {
                "name": op.get_friendly_name(),
                "type": info["layerType"].astype(str),
                "fused": info["originalLayersNames"].astype(str).split(","),
            }
        )
    att = attention_layers(set(attentions), layers)
    rng = np.random.default_rng(0)
    w = params["window"]
    feeds = {
        "tokens": rng.standard_normal(
            (w, params["rows"], params["cols"], params["enc_dim"]), dtype=np.float32
        ),
        "state": rng.standard_normal(
            (params["state_size"], params["dec_dim"]), dtype=np.float32
        ),
    }
    req = compiled.create_infer_request()
    req.infer(feeds)
    times = []
    for _ in range(params["runs"]):
        t = time.perf_counter()
        req.infer(feeds)
        times.append(time.perf_counter() - t)
    profile = [
        {
            "name": p.node_name,
            "type": p.node_type,
            "ms": p.real_time.total_seconds() * 1e3,
        }
        for p in req.profiling_info
    ]
    return {
        "version": ov.__version__.split("-")[0],
        "capabilities": list(core.get_property("CPU", "OPTIMIZATION_CAPABILITIES")),
        "compile_s": compile_s,
        "run_s": times,
        "attentions": dict(Counter(attentions.values())),
        "attention_types": att["types"],
        "sdpa_layers": sum(1 for x in layers if x["type"] == SDPA_LAYER),
        **time_shares(profile, set(att["names"])),
    }


def measure(args, dirs, res):
    fp32 = dirs["fp32"]
    opset18 = dirs.get("bf16") or fp32.with_name(fp32.name + "-openvino")
    if not (opset18 / "manifest.json").is_file():
        raise RuntimeError(
            f"{rel(opset18)} is missing: export it with --openvino (see How to reproduce)"
        )
    graphs = {"opset18": opset18 / f"{GRAPH}.onnx", "opset23": fp32 / f"{GRAPH}.onnx"}
    precision = "bf16" if native_bf16(cpu_flags()) else "f32"
    cfg = res["config"]
    p = cfg["patch_size"]
    base = {
        "precision": precision,
        "threads": args.threads,
        "runs": 3,
        "window": cfg["window_size"],
        "rows": HEIGHT // p,
        "cols": WIDTH // p,
        "enc_dim": cfg["enc_dim"],
        "state_size": cfg["state_size"],
        "dec_dim": cfg["dec_dim"],
    }
    paths = {v: runtime_dir(v) for v, _ in VARIANTS}
    rounds: list[dict] = []
    for _ in range(max(1, args.ov_rounds)):
        one = {}
        for version, graph in VARIANTS:
            params = {**base, "graph": str(graphs[graph])}
            try:
                one[f"{version} {graph}"] = worker(
                    "ov_kernels", params, 1800, {"PYTHONPATH": str(paths[version])}
                )
            except (RuntimeError, subprocess.TimeoutExpired) as e:
                raise RuntimeError(
                    f"OpenVINO {version} on {rel(graphs[graph])}: {e}"
                ) from e
        rounds.append(one)
    return {
        "precision": precision,
        "graphs": {k: rel(v) for k, v in graphs.items()},
        "variants": [f"{v} {g}" for v, g in VARIANTS],
        "rounds": rounds,
    }
