"""int8 variants of a model directory: dynamic quantization with signed 8-bit weights.

ONNX Runtime runs u8-activation x s8-weight products on the CPU's AMX/VNNI units (about 6x the
fp32 GEMM rate on the target machine; u8 weights get no such gain). Only MatMuls with constant
weights are quantized: the attention products and the point head's convolutions stay fp32.
The deviation from fp32 is measured by `verify`, not assumed.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import onnx

from . import manifest as manifest_mod
from .checkpoint import sha256_file


def quantize_graph(src: Path, dst: Path) -> None:
    from onnxruntime.quantization import QuantType, quantize_dynamic

    tmp = dst.with_suffix(".onnx.tmp")
    quantize_dynamic(
        str(src),
        str(tmp),
        weight_type=QuantType.QInt8,
        op_types_to_quantize=["MatMul", "Gemm"],
        per_channel=False,
        # DefaultTensorType: ONNX's shape inference does not know com.microsoft ops
        # (MultiHeadAttention), so it cannot type their outputs; every tensor here is float.
        extra_options={"MatMulConstBOnly": True, "DefaultTensorType": onnx.TensorProto.FLOAT},
    )
    model = onnx.load(str(tmp))
    for p in model.metadata_props:
        if p.key == "wint3r.precision":
            p.value = "int8"
    onnx.save_model(model, str(tmp))
    tmp.replace(dst)


def quantize_dir(src: Path, dst: Path, precision: str = "int8", log=print) -> dict:
    if precision != "int8":
        raise ValueError(f"unknown precision {precision!r}")
    src, dst = Path(src), Path(dst)
    m = json.loads((src / "manifest.json").read_text())
    dst.mkdir(parents=True, exist_ok=True)
    for name, g in m["graphs"].items():
        # The point head is convolutional: no constant-weight MatMul to quantize, keep it as is.
        if name == "point_head":
            shutil.copyfile(src / g["file"], dst / g["file"])
        else:
            log(f"quantizing {name} -> {dst / g['file']}")
            quantize_graph(src / g["file"], dst / g["file"])
        g["sha256"] = sha256_file(dst / g["file"])
        g["precision"] = "fp32" if name == "point_head" else precision
    shutil.copyfile(src / m["initial_state"]["file"], dst / m["initial_state"]["file"])
    m["precision"] = precision
    m["source"]["quantized_from"] = str(src.name)
    manifest_mod.write(dst / "manifest.json", m)
    return m
