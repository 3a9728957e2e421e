"""The OpenVINO bf16 mode, its int8 weights, its kernels, and what the precisions change."""

from __future__ import annotations

import statistics
from typing import TYPE_CHECKING

from ..common import MODE_LABEL, OPENVINO_LIB
from ..common import rel as repo_relative
from ..derived import ratio
from .fmt import f1, median_range, size
from .int8 import (
    deviation_section,
    deviation_table,
)
from .ov_kernels import section as ov_kernels_section

if TYPE_CHECKING:
    from ..render import View


def _openvino(v: View) -> list[str]:
    res = v.res
    env = v.env
    d = v.d
    g32 = v.g32
    L: list[str] = []
    add = L.append
    if "bf16" in env["models"]:
        # The bf16 units this CPU has: AMX tiles, or AVX512-BF16's dot product (AMD Zen 4 on).
        units = "AMX-BF16" if "amx_bf16" in env["cpu_flags"] else "AVX512-BF16"
        add("## OpenVINO bf16")
        add("")
        add(
            f"`{env['models']['bf16']}` is the same model exported with `--openvino`: opset 18 graphs (OpenVINO "
            "2025.4 reads no `Attention` op and fuses the attention chains itself), fp32 weights in the files, run "
            "by ONNX Runtime's OpenVINO execution provider with the CPU plugin's `INFERENCE_PRECISION_HINT` = "
            f"`bf16`, so every product runs on {units} with fp32 accumulation. The Rust runtime loads "
            f"`{repo_relative(OPENVINO_LIB)}` (ONNX Runtime {env.get('openvino_lib_version', '?')} from the "
            "`onnxruntime-openvino` wheel, `scripts/fetch-onnxruntime.sh openvino`) for it; the manifest's "
            "`provider` and `precision` say so, and a library without the provider is refused, never replaced."
        )
        add("")
        gb = d["gemm"]["bf16"]
        if gb:
            add(
                f"The same 2048³ `MatMul` graph on it runs at {f1(gb)} GFLOPS ({f1(ratio(gb, g32), 2)}× the fp32 CPU "
                "provider's): the bf16 GEMM rate used in the stage table."
            )
            add("")
        L.extend(deviation_section(res.get("verify", {}).get("bf16"), "bf16"))

    return L


def _weights(v: View) -> list[str]:
    """The weights step: the OpenVINO mode with the export's fp32 weights and with int8 ones."""
    w, env = v.res.get("weights"), v.env
    if not w:
        return []
    runs = w["runs"]
    rounds = len(runs["bf16"].get("samples") or [None])

    def secs(t):
        return f1(t, 2)

    def gib(kib):
        return f1(kib / 2**20, 2)

    labels = {"bf16": "fp32 (as exported)", "bf16_int8w": "int8, a scale per column"}
    L = [
        "## OpenVINO bf16 with int8 weights",
        "",
        (
            f"`{w['dirs']['bf16_int8w']}` is `{w['dirs']['bf16']}` rewritten by `wint3r-export int8-weights`: each "
            "`MatMul` on a constant weight of the encoder, the decoder step and the camera head reads s8 values with one "
            "scale per output column through `DequantizeLinear`; the point head (convolutions) keeps its fp32 weights. "
            "The products still run in bf16. In one run, "
            f"`target/release/wint3r reconstruct samples/scene --max-frames {w['frames']} --no-cache --outputs run` "
            f"({env['threads']} threads, a fresh process each): the open and the first frame from `run.json`, the "
            "graphs' time (its `stage_seconds`) per frame — a run that writes no point map runs no point head, whose "
            f"weights are the same fp32 in both — and peak RSS from {runs['bf16']['how']}"
            + (
                f"; medians of {rounds} interleaved rounds, the range in brackets."
                if rounds > 1
                else "."
            )
        ),
        "",
        "| weights | files | open s | first frame s | graphs s per frame | peak RSS GiB |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for k in ("bf16", "bf16_int8w"):
        x = runs[k]
        L.append(
            f"| {labels[k]} | {size(w['bytes'][k])} | {median_range(x, 'open_s', secs)} | {median_range(x, 'first_frame_s', secs)} | "
            f"{median_range(x, 'stage_s_per_frame', secs)} | {median_range(x, 'max_rss_kib', gib)} |"
        )

    def paired(k: str) -> str:
        """The median of the rounds' own ratios: both directories ran in each round, one after
        the other, so a round's ratio is free of the machine's drift between rounds."""
        pairs = zip(
            runs["bf16"].get("samples") or [runs["bf16"]],
            runs["bf16_int8w"].get("samples") or [runs["bf16_int8w"]],
        )
        got = [ratio(y[k], x[k]) for x, y in pairs if x.get(k) and y.get(k) is not None]
        if not got:
            return "n/a"
        if len(got) < 2:
            return f"{f1(got[0], 2)}×"
        return f"{f1(statistics.median(got), 2)}× ({f1(min(got), 2)}–{f1(max(got), 2)})"

    L.append(
        f"| int8 ÷ fp32{', per round' if rounds > 1 else ''} | {f1(w['bytes']['bf16_int8w'] / w['bytes']['bf16'], 2)}× | "
        f"{paired('open_s')} | {paired('first_frame_s')} | {paired('stage_s_per_frame')} | {paired('max_rss_kib')} |"
    )
    L.append("")
    if rounds > 1:
        L += [
            (
                "The ratios are the median of each round's own (both directories ran in every round, one after "
                "the other), the range in brackets."
            ),
            "",
        ]
    ver = w.get("verify") or {}
    if ver.get("bf16") and ver.get("bf16_int8w"):
        fp, q = (
            deviation_table(ver["bf16"]["rows"]),
            deviation_table(ver["bf16_int8w"]["rows"]),
        )
        L += [
            (
                "Deviation from the fp32 PyTorch model, each directory's `verify --quick` in this run (max |Δ| / max "
                "|ref|, the worst row; sequences: the streaming loop at 96×64, N = 1…8):"
            ),
            "",
            "| output | fp32 weights | int8 weights | int8 ÷ fp32 |",
            "| --- | ---: | ---: | ---: |",
        ]
        for name in (n for n in q if n in fp):
            L.append(
                f"| {name} | {fp[name][0]:.2e} | {q[name][0]:.2e} | {f1(ratio(q[name][0], fp[name][0]), 2)}× |"
            )
        L.append("")
    room, acc = w.get("room"), v.res.get("accuracy", {}).get("bf16")
    if room:
        L += [
            (
                "The shared room (8 frames, `--no-edge-filter`) in the OpenVINO mode with each kind of weights, "
                "scored by `wint3r eval` against the fp32 CPU mode's run of the accuracy step (as in *What the "
                "reduced precisions change in the answer*):"
            ),
            "",
            "| weights | ATE rmse | Sim(3) scale | RPE trans rmse | RPE rot rmse (deg) | depth Abs Rel | cloud accuracy |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: |",
        ]
        for label, x in (
            (f"fp32 (`{w['dirs']['bf16']}`, the accuracy step's run)", acc),
            (f"int8 (`{w['dirs']['bf16_int8w']}`)", room),
        ):
            if not x:
                continue
            dep = x["depth"] or {}
            cloud = "–" if x["accuracy"] is None else f"{x['accuracy']:.3g}"
            L.append(
                f"| {label} | {x['ate_rmse']:.3g} | {x['scale']:.4f} | {x['rpe_trans_rmse']:.3g} | "
                f"{x['rpe_rot_deg_rmse']:.3g} | {dep.get('abs_rel', float('nan')):.3g} | {cloud} |"
            )
        L.append("")
    return L


def _ov_kernels(v: View) -> list[str]:
    return ov_kernels_section(v.res)


def _accuracy(v: View) -> list[str]:
    """The accuracy step: each reduced precision's output scored against fp32's."""
    acc, env = v.res.get("accuracy"), v.env
    if not acc:
        return []
    out = [
        "## What the reduced precisions change in the answer",
        "",
        (
            f"`wint3r eval --run room-MODE --gt room-fp32` on the shared room (8 frames, `--no-edge-filter`), on "
            f"{env['cpu']} ({', '.join(env['cpu_flags'])}): each mode's reconstruction scored against fp32's own, "
            "the metrics of the README's *Scoring a run* (Sim(3) alignment; depth after one per-sequence median "
            "scale). Zero would be fp32's answer exactly."
        ),
        "",
        "| mode | ATE rmse | (fp32 extent) | Sim(3) scale | RPE trans rmse | RPE rot rmse (deg) | depth Abs Rel | δ < 1.25 | cloud accuracy |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for key, a in acc.items():
        dep = a["depth"] or {}
        cloud = "–" if a["accuracy"] is None else f"{a['accuracy']:.3g}"
        out.append(
            f"| {MODE_LABEL[key]} | {a['ate_rmse']:.3g} | {a['extent']:.3g} | {a['scale']:.4f} | "
            f"{a['rpe_trans_rmse']:.3g} | {a['rpe_rot_deg_rmse']:.3g} | {dep.get('abs_rel', float('nan')):.3g} | "
            f"{dep.get('delta_1_25', float('nan')):.4f} | {cloud} |"
        )
    out.append("")
    return out
