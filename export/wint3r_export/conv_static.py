"""The point head's convolutions in int8 with calibrated activation scales (scheme `conv-static`).

ONNX Runtime's `ConvInteger` (`conv-dynamic`) has no fast kernel: it ran the full point head 3-4×
slower than fp32. A QDQ graph (`QuantizeLinear` → `Conv` → `DequantizeLinear`, activation scales
fixed by calibration) is fused by ONNX Runtime into `QLinearConv`, whose kernels multiply in int8
(VNNI where present). Not every convolution takes it: on the full model with random weights, six
of the nineteen (the ones that read an upsampled or projected map, and the two that write the
outputs) each moved the points by 3-5e-2 alone, the residual blocks' by 3-9e-3. So the
convolutions are taken one at a time, least sensitive first, and one is kept only while the whole
head stays within `BUDGET` of fp32 on the calibration frames; the transposed convolutions stay
fp32 (their QDQ form ran no faster).

The calibration frames should look like the frames the model will see: the scales are the
ranges the activations reached on them. Quantize on the CPU class that will run the graph: without
VNNI, ONNX Runtime's u8 × s8 kernels sum pairs in 16 bits, which full-range weights can saturate
(`quantize.py`'s `dynamic-channel`), and the budget is checked on the kernels of the CPU it runs on.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path

import onnx

from .quant_common import cpu_session, declare_conv_inputs_float, deviation

# The head's deviation from fp32 (max |Δ| / max |fp32| over points and confidence, on the
# calibration frames) that the kept convolutions may cost: about what one int8 linear stage costs
# (2.1-2.5e-2 for the encoder and decoder step on an AVX-512 EPYC; docs/performance.md).
BUDGET = 2e-2


def quantize(
    src: Path, dst: Path, feeds: list[dict], budget: float = BUDGET, threads: int = 2, log=print
) -> dict:
    """Writes `src` (a point head) to `dst` with its convolutions int8 where `budget` allows (see
    the module's doc), calibrated on `feeds` (its inputs, one frame each, as
    `quant_common.point_head_feeds` makes them); returns the convolutions kept and each one's
    deviation alone."""
    if not feeds:
        raise ValueError("conv-static needs calibration frames: none were given")
    # ONNX Runtime's quantizer warns on the root logger about every tensor it leaves in fp32.
    root = logging.getLogger()
    level = root.level
    root.setLevel(logging.ERROR)
    try:
        return _quantize(src, dst, feeds, budget, threads, log)
    finally:
        root.setLevel(level)


def _quantize(src: Path, dst: Path, feeds: list[dict], budget: float, threads: int, log) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        typed = Path(tmp) / "typed.onnx"
        declare_conv_inputs_float(Path(src), typed)
        graph = onnx.load(str(typed), load_external_data=False).graph
        convs = [n.name for n in graph.node if n.op_type == "Conv"]
        if not convs:
            raise ValueError(f"{src}: no convolution to quantize")
        ref = [cpu_session(typed, threads).run(None, f) for f in feeds]
        trial = Path(tmp) / "trial.onnx"
        # Every trial quantizes the same fp32 graph on the same frames: the activation ranges are
        # calibrated by the first and read back by the rest.
        ranges = Path(tmp) / "ranges.json"

        def cost(keep: list[str]) -> float:
            _qdq(typed, trial, feeds, keep, ranges)
            sess = cpu_session(trial, threads)
            return max(
                deviation(g, r)["max"]
                for f, want in zip(feeds, ref, strict=True)
                for g, r in zip(sess.run(None, f), want, strict=True)
            )

        alone = {c: cost([c]) for c in convs}
        kept, worst = [], 0.0
        for c in sorted(convs, key=alone.get):
            d = cost([*kept, c])
            if d <= budget:
                kept, worst = [*kept, c], d
        log(
            f"conv-static: {len(kept)} of {len(convs)} convolutions in int8, "
            f"{worst:.2e} from fp32 (budget {budget:.0e})"
        )
        if not kept:
            raise ValueError(f"{src}: no convolution stays within {budget:.0e} of fp32 in int8")
        _qdq(typed, trial, feeds, kept, ranges)
        model = onnx.load(str(trial))
    for p in model.metadata_props:
        if p.key == "wint3r.precision":
            p.value = "int8"
    tmp_dst = Path(dst).with_suffix(".onnx.tmp")
    onnx.save_model(model, str(tmp_dst))
    tmp_dst.replace(dst)
    return {"kept": kept, "convolutions": len(convs), "deviation": worst, "alone": alone, "budget": budget}


def _qdq(src: Path, dst: Path, feeds: list[dict], keep: list[str], ranges: Path | None = None) -> None:
    """`src` with the convolutions `keep` in QDQ form: u8 activations (ranges from `feeds`, or
    from the file `ranges` where an earlier call with the same `src` and `feeds` left them), s8
    weights with a scale per output channel."""
    from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = iter(feeds)

        def get_next(self):
            return next(self.it, None)

    quantize_static(
        str(src),
        str(dst),
        Reader(),
        quant_format=QuantFormat.QDQ,
        nodes_to_quantize=keep,
        op_types_to_quantize=["Conv"],
        per_channel=True,
        activation_type=QuantType.QUInt8,
        weight_type=QuantType.QInt8,
        calibration_cache_path=ranges,
    )
