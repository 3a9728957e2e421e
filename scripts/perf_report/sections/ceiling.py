"""The int8 ceiling: a frame's time with every product in int8 at the best rate the run measured
for its kind, and no time spent outside the products.

It bounds what any int8 recipe can reach on the CPU that ran the report, whatever it costs in
accuracy, so a missed speed target says whether quantizing more could still meet it.
"""

from __future__ import annotations

from ..common import HEIGHT, WIDTH
from ..flops import flop_terms

# The profiled kernels that multiply in int8 (ONNX Runtime's CPU provider), and its attention ops.
INT8_OPS = (
    "DynamicQuantizeMatMul",
    "MatMulIntegerToFloat",
    "MatMulInteger",
    "QGemm",
    "QLinearMatMul",
)
ATTENTION_OPS = ("MultiHeadAttention", "Attention", "GroupQueryAttention")
KINDS = ("linear", "attention", "convolution")


def kind_flops(cfg: dict) -> dict[str, float]:
    """A steady-state frame's FLOPs by kind of product: one encoder frame and a window's share
    of the other stages, as `flops_per_frame` counts them."""
    per_window = cfg["window_size"] // cfg["window_stride"]
    out = dict.fromkeys(KINDS, 0.0)
    for stage, terms in flop_terms(cfg, HEIGHT, WIDTH, 8).items():
        share = 1 if stage == "encoder" else 1 / per_window
        for name, _, flops in terms:
            if "QKᵀ" in name:
                kind = "attention"
            elif stage == "point_head" or "conv" in name:
                kind = "convolution"
            else:
                kind = "linear"
            out[kind] += flops * share
    return out


def _best_speedup(rows: dict, base: str, admit) -> tuple[float, str | None]:
    """The largest speed-up over `rows[base]` (median seconds) among the rows whose name
    `admit`s, and that name; 1 and None where none is faster or there is no base."""
    t0 = rows.get(base, {}).get("median_s")
    speedups = [
        (t0 / r["median_s"], name)
        for name, r in rows.items()
        if t0 and admit(name) and r.get("median_s")
    ]
    return max([(1.0, None), *speedups], key=lambda t: t[0])


def _attention_gain(res: dict) -> tuple[float, str | None]:
    """The int8 attention's best speed-up over fp32 `MultiHeadAttention` (step quant's attention
    table, at each of its sizes), and the variant."""
    best = [
        (gain, f"`{name}` on the {size} attention")
        for size, a in res.get("quant", {}).get("attention", {}).items()
        for gain, name in [
            _best_speedup(
                a["variants"], "fp32 MultiHeadAttention", lambda n: n.startswith("int8")
            )
        ]
        if name
    ]
    return max([(1.0, None), *best], key=lambda t: t[0])


def _conv_gain(res: dict) -> tuple[float, str | None]:
    """The point head's best speed-up over fp32 by a convolution scheme of the recipe study, and
    the scheme."""
    schemes = (
        res.get("quant", {}).get("stages", {}).get("point_head", {}).get("schemes", {})
    )
    return _best_speedup(schemes, "fp32", lambda n: n != "fp32")


def int8_ceiling(res: dict, d: dict) -> dict | None:
    """Per kind: FLOPs per frame, the rate taken and where it comes from; and the frame's ms.
    None without a profile of an int8 graph that holds both int8 products and attention, or
    without the fp32 point head's time."""
    prof = next(
        (
            p
            for p in res.get("profile", {}).get("profiles", [])
            if p["precision"] == "int8"
            and any(o["op"] in INT8_OPS and o["gflops"] for o in p["ops"])
            and any(o["op"] in ATTENTION_OPS and o["gflops"] for o in p["ops"])
        ),
        None,
    )
    t_head = d["times"]["fp32"].get("point_head")
    if not prof or not t_head:
        return None
    lin = max(
        (o for o in prof["ops"] if o["op"] in INT8_OPS and o["gflops"]),
        key=lambda o: o["gflops"],
    )
    att = [o for o in prof["ops"] if o["op"] in ATTENTION_OPS and o["gflops"]]
    att_fp32 = sum(o["gflop_per_run"] for o in att) / (
        sum(o["ms_per_run"] for o in att) / 1e3
    )
    att_gain, att_variant = _attention_gain(res)
    conv_fp32 = d["flops"]["point_head"] / 1e9 / (t_head / 1e3)
    conv_gain, conv_scheme = _conv_gain(res)
    flops = kind_flops(res["config"])
    kinds = {
        "linear": {"gflops": lin["gflops"], "op": lin["op"], "graph": prof["graph"]},
        "attention": {
            "gflops": att_fp32 * att_gain,
            "fp32": att_fp32,
            "gain": att_gain,
            "variant": att_variant,
            "graph": prof["graph"],
        },
        "convolution": {
            "gflops": conv_fp32 * conv_gain,
            "fp32": conv_fp32,
            "gain": conv_gain,
            "scheme": conv_scheme,
        },
    }
    for k, v in kinds.items():
        v["flops"] = flops[k]
        v["ms"] = flops[k] / (v["gflops"] * 1e9) * 1e3
    return {"kinds": kinds, "ms": sum(v["ms"] for v in kinds.values())}


def ceiling_line(res: dict, d: dict, tpf: float | None, target: float) -> str | None:
    """The Why bullet: the ceiling against the PyTorch loop and the class's target."""
    c = int8_ceiling(res, d)
    if not c or not tpf:
        return None
    k = c["kinds"]
    lin, att, conv = k["linear"], k["attention"], k["convolution"]
    speed = tpf / (c["ms"] / 1e3)
    att_how = (
        f" × {att['gain']:.2f}, the int8 attention's best speed-up in the attention table: "
        f"{att['variant']}"
        if att["variant"]
        else ", no int8 attention measured"
    )
    conv_how = (
        f" × {conv['gain']:.2f}, `{conv['scheme']}`'s speed-up in the recipe study"
        if conv["scheme"]
        else ", no convolution scheme faster in the recipe study"
    )
    return (
        f"- **The int8 ceiling on this CPU**: with every product of a frame in int8 at the best "
        f"rate this run measured for its kind, and no time at all outside the products (norms, "
        f"activations, orchestration), a frame would take {c['ms'] / 1e3:.2f} s: "
        f"{speed:.2f}× the PyTorch loop's {tpf:.2f} s/frame, against the target's {target:g}×. "
        f"Linear layers {lin['flops'] / 1e9:,.0f} GFLOP per frame at {lin['gflops']:.0f} GOPS "
        f"(`{lin['op']}`, the fastest int8 op in the profile of the int8 `{lin['graph']}`); "
        f"attention products {att['flops'] / 1e9:,.0f} GFLOP at {att['gflops']:.0f} (the same "
        f"profile's fp32 attention, {att['fp32']:.0f} GFLOPS{att_how}); convolutions "
        f"{conv['flops'] / 1e9:,.0f} GFLOP at {conv['gflops']:.0f} (the fp32 point head's "
        f"{conv['fp32']:.0f} GFLOPS{conv_how}). "
        + (
            "So no int8 recipe reaches the target on this CPU, whatever it gives up in accuracy."
            if speed < target
            else "The target lies within it: what the measured modes miss is in the products "
            "kept in fp32 for accuracy and in the time outside the products."
        )
    )
