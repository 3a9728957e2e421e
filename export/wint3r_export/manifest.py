"""manifest.json: the contract between a model directory and the runtime.

The runtime refuses a schema version it does not know, a file whose sha256 differs, and
inputs/outputs other than those declared here.
"""

from __future__ import annotations

import json
from pathlib import Path

from .config import Config
from .graphs import GraphSpec

SCHEMA = "wint3r-onnx"
# 2: the camera head reads its cache in place (per-layer buffers, past_length, capacity).
SCHEMA_VERSION = 2
# 23: attention exports as the fused ONNX Attention op (and fp32 RoPE as RotaryEmbedding),
# 1.18x faster than opset 18's MatMul/Softmax/Transpose chains on the full decoder step; the
# decoder's window and state attention then becomes com.microsoft.MultiHeadAttention (mha.py).
OPSET = 23
# OpenVINO's ONNX reader has no Attention op; it fuses opset 18's attention chains itself.
OPENVINO_OPSET = 18
# Execution providers a graph may name (`provider`; absent means "cpu"): "openvino" graphs are
# fp32 files that OpenVINO runs at their `precision` ("bf16": AMX-BF16 products).
PROVIDERS = ("cpu", "openvino")

PREPROCESS = {
    "long_edge": 512,
    "patch_size": 16,
    "mean": [0.485, 0.456, 0.406],
    "std": [0.229, 0.224, 0.225],
    # (width, height) of the landscape buckets; portrait images use the transposes.
    "buckets": [[512, 384], [512, 336], [512, 288], [512, 256], [512, 224]],
    "resample": {"shrink": "lanczos", "enlarge": "bicubic"},
}

# Fields that change with every commit or machine and are excluded from fixture sync checks.
VOLATILE = ("exporter_commit",)


def tensor_entry(t) -> dict:
    return {"name": t.name, "dtype": t.dtype, "shape": list(t.shape)}


def graph_entry(
    spec: GraphSpec,
    sha256: str,
    precision: str,
    opset: int = OPSET,
    provider: str = "cpu",
    data: dict | None = None,
) -> dict:
    """`data`: the graph's external weights (`file` beside it and its `sha256`), where the graph
    keeps them outside its own file; absent, they are inline."""
    if provider not in PROVIDERS:
        raise ValueError(f"unknown execution provider {provider!r}")
    entry = {
        "file": spec.file,
        "sha256": sha256,
        **({"data": data} if data else {}),
        "opset": opset,
        "precision": precision,
        "inputs": [tensor_entry(t) for t in spec.inputs],
        "outputs": [tensor_entry(t) for t in spec.outputs],
    }
    if provider != "cpu":
        entry["provider"] = provider
    return entry


def build(cfg: Config, graphs: dict, initial_state: dict, source: dict, precision: str) -> dict:
    return {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "config": cfg.to_dict(),
        "window": {"size": cfg.window_size, "stride": cfg.window_stride},
        "preprocess": PREPROCESS,
        "precision": precision,
        "initial_state": initial_state,
        "graphs": graphs,
        "source": source,
    }


def graph_files(entry: dict) -> tuple[str, ...]:
    """A graph entry's files in its directory: the graph, then its weights file where it has one."""
    return (entry["file"], *((entry["data"]["file"],) if "data" in entry else ()))


def write(path: Path, manifest: dict) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(manifest, indent=2) + "\n")
    tmp.replace(path)


def read(path: Path) -> dict:
    m = json.loads(Path(path).read_text())
    if m.get("schema") != SCHEMA or m.get("schema_version") != SCHEMA_VERSION:
        raise ValueError(
            f"{path}: schema {m.get('schema')!r} version {m.get('schema_version')!r}; "
            f"this exporter reads {SCHEMA!r} version {SCHEMA_VERSION}"
        )
    return m
