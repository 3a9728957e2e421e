"""int8 variants of a model directory, chosen per stage from a few quantization schemes.

The schemes (`SCHEMES`) and what they trade:

- `dynamic`: ONNX Runtime's dynamic quantization, u8 activations (one scale per tensor, found at
  run time) × s8 weights (one scale per tensor). The fastest int8 product on every CPU class
  (VNNI/AMX where present, `vpmaddubsw` on AVX2), and the least accurate: one outlier channel of an
  activation coarsens the grid of all others.
- `dynamic-channel`: the same with one weight scale per output channel, on 7 of the 8 bits. Without
  VNNI, ONNX Runtime multiplies u8 × s8 pairs with `vpmaddubsw`, whose 16-bit sums saturate when
  both weights of a pair are near full range; per-channel scales put many more weights there (on
  a 3072×1024×1024 product on an AVX2 EPYC: max error 2.4e-1 with 8-bit per-channel weights, 5.2e-2
  with 7-bit). ONNX Runtime's own `reduce_range` is that 7-bit range.
- `nbits8-b32`, `nbits8-b128`: `MatMulNBits` with 8-bit weights in blocks of 32 or 128 along the
  reduction, `accuracy_level=4` (activations quantized per block too, int8 compute). Several times
  more accurate than `dynamic`; its speed depends on the class (on AVX2 it is no faster than fp32).
- `dynamic+lead17`, `dynamic+lead33`, `dynamic+lead50` (and the same of `dynamic-channel`): the
  base scheme with the first 17, 33 or 50% of the graph's linear layers (in graph order: its
  first blocks) kept fp32. An error made early is carried and grown by every later block, so
  the first blocks weigh most: on the full model's encoder (random weights, Zen 4, AVX-512
  without AMX) keeping its first 8 of 24 blocks fp32 cuts the deviation from fp32 by 37%, its
  last 12 by 13%. They buy accuracy with speed (`quant_study.accurate`).
- `conv-dynamic`: the point head's convolutions as `ConvInteger` (dynamic u8 activations × s8
  weights); its transposed convolutions stay fp32 (ONNX Runtime has no integer kernel for them).
- `conv-static`: the point head's convolutions in QDQ form with activation scales calibrated on
  frames (`QLinearConv` once ONNX Runtime fuses them), each kept only while the head stays within
  a budget of fp32 (`conv_static`). It needs calibration frames.

Only products with constant weights are quantized: the attention products (QKᵀ, PV) stay fp32.
A recipe names one scheme (or `fp32`) per graph; `RECIPES` holds the ones the project ships, and
the manifest records each graph's scheme (`graphs.NAME.quantization`). Which recipe is fastest at
what accuracy on which CPU class is measured by `wint3r_export.quant_study`, not assumed.
"""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import onnx

from . import conv_static
from . import manifest as manifest_mod
from .checkpoint import sha256_file
from .quant_common import declare_conv_inputs_float, point_head_feeds

# The schemes for graphs of linear layers (encoder, decoder step, camera head).
MATMUL_SCHEMES = ("dynamic", "dynamic-channel", "nbits8-b32", "nbits8-b128")
# `quantize_dynamic`'s (per_channel, reduce_range) of the dynamic schemes.
_DYNAMIC = {"dynamic": (False, False), "dynamic-channel": (True, True)}
# A base scheme with a leading share (percent) of its linear layers kept fp32: "BASE+leadP".
LEAD_BASES = tuple(_DYNAMIC)
LEADS = (17, 33, 50)


def lead_scheme(base: str, percent: int) -> str:
    return f"{base}+lead{percent}"


LEAD_SCHEMES = tuple(lead_scheme(b, p) for b in LEAD_BASES for p in LEADS)
# The schemes for the point head (convolutions).
CONV_SCHEMES = ("conv-dynamic", "conv-static")
SCHEMES = ("fp32", *MATMUL_SCHEMES, *LEAD_SCHEMES, *CONV_SCHEMES)
CALIBRATED = ("conv-static",)  # the schemes whose ranges come from calibration frames
GRAPHS = ("encoder", "decoder_step", "point_head", "camera_head")

# "int8": the recipe of every earlier release (per-tensor dynamic, point head fp32).
# "int8-avx2": what `quant_study` chose on an AVX2-only AMD EPYC (Zen 3, 2 threads, full model at
# 512×384; docs/performance.md, its AVX2 section): per-channel weights, as fast as per-tensor
# there (9% slower in a second study on the same core) and about 8× closer to fp32; the point
# head's ConvInteger was 3.2× slower than fp32, and the camera head (0.2% of a window) buys
# nothing with its accuracy.
# "int8-vnni": its choice on an AMD EPYC with AVX-512 VNNI (Zen 5, CPU family 26, no AMX; same
# setup; docs/performance.md, its AVX-512 section): VNNI sums u8 x s8 products in 32 bits, so
# per-tensor 8-bit weights beat the 7-bit per-channel ones there (2.3e-2 against 3.7e-2 in the
# encoder) and no slower; the camera head's schemes lie within half a percent of a window's time
# (a tie), so the most accurate, 8-bit blocks of 32, takes it. A study on Zen 4 (family 25
# model 17, VNNI) chose the same encoder and decoder step and, its window being 2.3x longer,
# fp32 in the tied camera head (export/README.md). Other classes: `auto`.
# The int8 kernels (`cpu.int8_kernels`) a shipped recipe was chosen on; "int8" was not chosen by
# measuring, so it names none.
CHOSEN_ON = {"int8-avx2": "avx2", "int8-vnni": "vnni"}
RECIPES = {
    "int8": {
        "encoder": "dynamic",
        "decoder_step": "dynamic",
        "point_head": "fp32",
        "camera_head": "dynamic",
    },
    "int8-avx2": {
        "encoder": "dynamic-channel",
        "decoder_step": "dynamic-channel",
        "point_head": "fp32",
        "camera_head": "fp32",
    },
    "int8-vnni": {
        "encoder": "dynamic",
        "decoder_step": "dynamic",
        "point_head": "fp32",
        "camera_head": "nbits8-b32",
    },
}

# ONNX's shape inference does not know com.microsoft ops (MultiHeadAttention), so it cannot
# type their outputs; every tensor here is float.
_EXTRA = {"MatMulConstBOnly": True, "DefaultTensorType": onnx.TensorProto.FLOAT}


def check_scheme(graph: str, scheme: str) -> None:
    allowed = ("fp32", *(CONV_SCHEMES if graph == "point_head" else (*MATMUL_SCHEMES, *LEAD_SCHEMES)))
    if scheme not in allowed:
        raise ValueError(f"graph {graph}: scheme {scheme!r} is not one of {', '.join(allowed)}")


def split_lead(scheme: str) -> tuple[str, int]:
    """(base, percent) of a lead scheme; (scheme, 0) of any other."""
    base, _, percent = scheme.partition("+lead")
    return base, int(percent or 0)


def linear_matmuls(graph: onnx.GraphProto) -> list[onnx.NodeProto]:
    """The graph's MatMuls on constant weights (B an initializer, directly or through a
    `Transpose` of one: the linear layers), in graph order."""
    weights = {i.name for i in graph.initializer}
    made_by = {o: n for n in graph.node for o in n.output}

    def weight(b: str) -> bool:
        t = made_by.get(b)
        return b in weights or (t is not None and t.op_type == "Transpose" and t.input[0] in weights)

    return [n for n in graph.node if n.op_type == "MatMul" and weight(n.input[1])]


def leading_linear_layers(src: Path, percent: int) -> list[str]:
    """The names of the first `percent`% of the graph's linear layers, in graph order: the
    exporter writes blocks in depth order."""
    linear = linear_matmuls(onnx.load(str(src), load_external_data=False).graph)
    if any(not n.name for n in linear):
        raise ValueError(f"{src}: a MatMul on weights has no name (nodes are kept fp32 by name)")
    return [n.name for n in linear[: round(len(linear) * percent / 100)]]


def _dynamic(src: Path, dst: Path, ops: list[str], per_channel: bool, reduce_range: bool, exclude=()) -> None:
    from onnxruntime.quantization import QuantType, quantize_dynamic

    quantize_dynamic(
        str(src),
        str(dst),
        weight_type=QuantType.QInt8,
        op_types_to_quantize=ops,
        per_channel=per_channel,
        reduce_range=reduce_range,
        nodes_to_exclude=list(exclude),
        extra_options=_EXTRA,
    )


def _nbits(src: Path, dst: Path, block: int) -> None:
    from onnxruntime.quantization.matmul_nbits_quantizer import MatMulNBitsQuantizer

    # The quantizer logs one INFO line for every node it leaves alone (hundreds per graph).
    logging.getLogger("onnxruntime.quantization.matmul_nbits_quantizer").setLevel(logging.WARNING)
    q = MatMulNBitsQuantizer(
        onnx.load(str(src)), bits=8, block_size=block, is_symmetric=True, accuracy_level=4
    )
    q.process()
    q.model.save_model_to_file(str(dst), use_external_data_format=False)


def quantize_graph(src: Path, dst: Path, scheme: str = "dynamic", calibration=None) -> None:
    """Writes `src` quantized with `scheme` to `dst` (atomically); `fp32` copies it.
    `calibration`: the graph's inputs, one sample each, for `conv-static` (or a function that
    returns them, called only where needed)."""
    # Absolute: ONNX Runtime's quantizer writes and reads a shape-inferred copy beside `src`, and
    # loses a relative path on the way.
    src, dst = Path(src).resolve(), Path(dst).resolve()
    tmp = dst.with_suffix(".onnx.tmp")
    if scheme == "fp32":
        shutil.copyfile(src, tmp)
        tmp.replace(dst)
        return
    base, percent = split_lead(scheme)
    if base in _DYNAMIC and (percent == 0 or scheme in LEAD_SCHEMES):
        keep = leading_linear_layers(src, percent) if percent else []
        _dynamic(src, tmp, ["MatMul", "Gemm"], *_DYNAMIC[base], exclude=keep)
    elif scheme.startswith("nbits8-b"):
        _nbits(src, tmp, int(scheme.removeprefix("nbits8-b")))
    elif scheme == "conv-static":
        if calibration is None:
            raise ValueError("conv-static calibrates the point head's activations: give calibration frames")
        feeds = calibration() if callable(calibration) else calibration
        conv_static.quantize(src, dst, feeds)
        return
    elif scheme == "conv-dynamic":
        typed = dst.with_suffix(".typed.onnx")
        try:
            declare_conv_inputs_float(src, typed)
            _dynamic(typed, tmp, ["Conv"], per_channel=False, reduce_range=False)
        finally:
            typed.unlink(missing_ok=True)
    else:
        raise ValueError(f"unknown quantization scheme {scheme!r}; choose from {', '.join(SCHEMES)}")
    model = onnx.load(str(tmp))
    for p in model.metadata_props:
        if p.key == "wint3r.precision":
            p.value = "int8"
    onnx.save_model(model, str(tmp))
    tmp.replace(dst)


def quantize_dir(
    src: Path,
    dst: Path,
    recipe: str | dict = "int8",
    log=print,
    graph_file=None,
    calibration=None,
    chosen_on: str | None = None,
) -> dict:
    """Writes the int8 model directory `dst` from the fp32 one `src`: each graph with its scheme
    in `recipe` (a name from `RECIPES` or a graph → scheme mapping). `graph_file(name, scheme)`,
    when given, returns an already quantized file to copy instead of quantizing again.
    `calibration`: frames (N, 3, H, W) for the schemes that calibrate (`conv-static`).
    `chosen_on`: the int8 kernels (`cpu.int8_kernels`) the recipe was measured on, recorded as
    the manifest's `source.int8_chosen_on` (a shipped recipe's own by default), so that the
    runtime can say when it runs on others."""
    schemes = RECIPES[recipe] if isinstance(recipe, str) and recipe in RECIPES else recipe
    if not isinstance(schemes, dict):
        raise ValueError(f"unknown recipe {recipe!r}; choose from {', '.join(RECIPES)}")
    if set(schemes) != set(GRAPHS):
        raise ValueError(f"a recipe names a scheme for each of {', '.join(GRAPHS)}; got {sorted(schemes)}")
    for name, scheme in schemes.items():
        check_scheme(name, scheme)
        if scheme == "conv-static" and calibration is None and graph_file is None:
            raise ValueError(f"graph {name}: conv-static calibrates its activations: give calibration frames")
    src, dst = Path(src), Path(dst)
    m = json.loads((src / "manifest.json").read_text())
    dst.mkdir(parents=True, exist_ok=True)
    for name, g in m["graphs"].items():
        scheme = schemes[name]
        done = graph_file(name, scheme) if graph_file else None
        if done is not None:
            shutil.copyfile(done, dst / g["file"])
        else:
            log(f"quantizing {name} ({scheme}) -> {dst / g['file']}")
            quantize_graph(src / g["file"], dst / g["file"], scheme, _calibration(src, calibration))
        g["sha256"] = sha256_file(dst / g["file"])
        g.pop("data", None)  # the quantized graph holds its weights inline
        g["precision"] = "fp32" if scheme == "fp32" else "int8"
        g["quantization"] = scheme
    shutil.copyfile(src / m["initial_state"]["file"], dst / m["initial_state"]["file"])
    m["precision"] = "int8"
    m["source"]["quantized_from"] = str(src.name)
    m["source"]["quantization_recipe"] = recipe if isinstance(recipe, str) else "custom"
    chosen_on = chosen_on or (CHOSEN_ON.get(recipe) if isinstance(recipe, str) else None)
    if chosen_on:
        m["source"]["int8_chosen_on"] = chosen_on
    manifest_mod.write(dst / "manifest.json", m)
    return m


def _calibration(fp32_dir: Path, images):
    """The point head's calibration inputs from `images`, computed when first asked for."""
    if images is None:
        return None

    def feeds():
        return point_head_feeds(fp32_dir, images)

    return feeds
