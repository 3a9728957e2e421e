"""What the int8 quantization turned into integer products, counted in the ONNX files."""

from __future__ import annotations

import json


def measure(dirs: dict) -> list[dict]:
    """Per graph of the int8 directory: matmul-like nodes quantized vs left in float."""
    from wint3r_export.quantize import linear_matmuls

    import onnx

    rows = []
    m = json.loads((dirs["int8"] / "manifest.json").read_text())
    m32 = json.loads((dirs["fp32"] / "manifest.json").read_text())
    for name, g in m["graphs"].items():
        model = onnx.load(str(dirs["int8"] / g["file"]), load_external_data=False)
        ops: dict[str, int] = {}
        for n in model.graph.node:
            ops[n.op_type] = ops.get(n.op_type, 0) + 1
        weight_mm = len(linear_matmuls(model.graph))
        rows.append(
            {
                "graph": name,
                "quantized": ops.get("MatMulInteger", 0)
                + ops.get("DynamicQuantizeMatMul", 0)
                + ops.get("MatMulNBits", 0),
                "scheme": g.get(
                    "quantization", "dynamic" if name != "point_head" else "fp32"
                ),
                "conv_int8": ops.get("ConvInteger", 0),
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
