"""The section of step `openvino`: OpenVINO's own kernels for the decoder step, per version."""

from __future__ import annotations

import statistics

from ..common import HEIGHT, WIDTH
from ..flops import flop_terms

BASE = "2025.4.1 opset18"
LABEL = {
    "opset18": "opset 18 (the OpenVINO export's)",
    "opset23": "opset 23 (the CPU provider's)",
}


def _f(x: float | None, nd: int = 2) -> str:
    return "n/a" if x is None else f"{x:,.{nd}f}"


def _med_range(xs: list[float], nd: int = 2, unit: str = "") -> str:
    if not xs:
        return "n/a"
    if len(xs) == 1:
        return f"{_f(xs[0], nd)}{unit}"
    return (
        f"{_f(statistics.median(xs), nd)}{unit} ({_f(min(xs), nd)}–{_f(max(xs), nd)})"
    )


def _flops(cfg: dict) -> tuple[float, float]:
    """The decoder step's (linear, attention) FLOPs per window: QKᵀ and AV are the attention."""
    terms = flop_terms(cfg, HEIGHT, WIDTH)["decoder_step"]
    att = sum(t[2] for t in terms if "QKᵀ" in t[0])
    return sum(t[2] for t in terms) - att, att


def _rate(flops: float, ms: float) -> str:
    return f" ({flops / ms / 1e6:,.0f})" if ms else ""


def _per_round(rounds: list[dict], k: str) -> list[float]:
    """Each round's speed of `k` against BASE: both ran in it, one after the other."""
    return [
        statistics.median(r[BASE]["run_s"]) / statistics.median(r[k]["run_s"])
        for r in rounds
        if k in r and BASE in r
    ]


def _read_as(s: dict) -> str:
    """The ops OpenVINO's reader made of a graph's attentions."""
    return ", ".join(f"{n} `{t}`" for t, n in sorted(s["attentions"].items())) or "none"


def _where(s: dict) -> str:
    """Where a run's attentions are in the compiled graph."""
    types = s["attention_types"]
    total = sum(s["attentions"].values())
    parts = [f"{n} in `{t}`" for t, n in sorted(types.items())]
    if sum(types.values()) < total:
        parts.append(f"{total - sum(types.values())} not found")
    return ", ".join(parts) or "none"


def section(res: dict) -> list[str]:
    o = res.get("openvino")
    if not o:
        return []
    rounds, variants = o["rounds"], o["variants"]
    lin_flops, att_flops = _flops(res["config"])
    env = res["env"]
    plugin = (
        "which offers no device on AMD CPUs such as this one: the table shows what the plugin's OpenVINO "
        "would do with the same graph"
        if env.get("cpu_core", "").startswith("AMD")
        else "the OpenVINO these graphs would get through the plugin"
    )

    def runs(k: str) -> list[float]:
        return [statistics.median(r[k]["run_s"]) for r in rounds if k in r]

    def share(k: str, key: str) -> float:
        return statistics.median(r[k][key] for r in rounds if k in r)

    L = [
        "## OpenVINO's kernels for the decoder step",
        "",
        (
            f"The decoder step at {WIDTH}×{HEIGHT} (one window, the state's {res['config']['state_size']} tokens) "
            "on OpenVINO's own runtime, without ONNX Runtime: its PyPI wheel, a fresh process per run, "
            f"{env['threads']} threads, `INFERENCE_PRECISION_HINT` = `{o['precision']}`. OpenVINO 2025.4 is the "
            "one inside the `onnxruntime-openvino` wheel the OpenVINO mode loads; 2026.4 the one inside the "
            f"`onnxruntime-ep-openvino` plugin, {plugin}. Run time: the median of 3 runs after a warm-up; "
            f"{len(rounds)} interleaved round{'s' if len(rounds) != 1 else ''}, median (range). "
            "Linear, attention and other: OpenVINO's per-layer profile of a round's last run (medians); "
            "an attention is the compiled layer that holds the read graph's softmax or `ScaledDotProductAttention` op."
        ),
        "",
        (
            "| OpenVINO | graph | attentions read as | compiled into | compile s | run s | "
            "speed vs 2025.4, opset 18 | linear ms (GFLOPS) | attention ms (GFLOPS) | other ms |"
        ),
        "| --- | --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for k in variants:
        if not any(k in r for r in rounds):
            continue
        first = next(r[k] for r in rounds if k in r)
        version, graph = k.split(" ", 1)
        lin, att = share(k, "linear_ms"), share(k, "attention_ms")
        other = statistics.median(
            sum(r[k]["other_ms"].values()) for r in rounds if k in r
        )
        vs = "1.00×" if k == BASE else _med_range(_per_round(rounds, k), 2, "×")
        compile_s = [r[k]["compile_s"] for r in rounds if k in r]
        L.append(
            f"| {version} | {LABEL.get(graph, graph)} | {_read_as(first)} | {_where(first)} | {_med_range(compile_s, 1)} | "
            f"{_med_range(runs(k))} | {vs} | {lin:,.0f}{_rate(lin_flops, lin)} | "
            f"{att:,.0f}{_rate(att_flops, att)} | {other:,.0f} |"
        )
    L.append("")
    L.extend(_reading(o, lin_flops, att_flops))
    return L


def _reading(o: dict, lin_flops: float, att_flops: float) -> list[str]:
    """What the table says about the issue's questions, from the numbers themselves."""
    rounds = o["rounds"]
    samples = [s for r in rounds for s in r.values()]
    sdpa = sum(s["sdpa_layers"] for s in samples)
    fused = all(
        set(s["attention_types"]) == {"Subgraph"}
        and sum(s["attention_types"].values()) == sum(s["attentions"].values())
        for s in samples
    )
    read_sdpa = sorted(
        {
            k
            for r in rounds
            for k, s in r.items()
            if "ScaledDotProductAttention" in s["attentions"]
        }
    )
    out = []
    if sdpa == 0 and fused:
        out.append(
            "- No run has a `ScaledDotProductAttention` layer (OpenVINO's fused SDPA kernel): every attention of "
            "every variant is compiled into a `Subgraph`, OpenVINO's Snippets kernel for the whole "
            "MatMul–Softmax–MatMul chain (the scores are never written out)."
            + (
                f" Where the reader made `ScaledDotProductAttention` ops ({', '.join(k.replace('opset', 'opset ') for k in read_sdpa)}), the CPU plugin "
                "decomposed them into the same kind of `Subgraph`."
                if read_sdpa
                else ""
            )
        )
    elif sdpa:
        out.append(
            f"- {sdpa} `ScaledDotProductAttention` layers over all runs: OpenVINO's fused SDPA kernel is used."
        )
    base = [r[BASE] for r in rounds if BASE in r]
    if base:
        lin = statistics.median(s["linear_ms"] for s in base)
        att = statistics.median(s["attention_ms"] for s in base)
        tot = statistics.median(
            s["linear_ms"] + s["attention_ms"] + sum(s["other_ms"].values())
            for s in base
        )
        if lin and att and tot:
            out.append(
                f"- In 2025.4 (the OpenVINO mode's) the attention takes {100 * att / tot:.0f}% of the profiled step, "
                f"at {att_flops / att / 1e6:,.0f} GFLOPS against the linear layers' {lin_flops / lin / 1e6:,.0f} "
                f"({100 * (att_flops / att) / (lin_flops / lin):.0f}% of their rate)."
            )
    for k in o["variants"]:
        if k == BASE:
            continue
        got = _per_round(rounds, k)
        if got:
            out.append(
                f"- OpenVINO {k.replace('opset', 'opset ')} against 2025.4 on opset 18: "
                f"{_med_range(got, 2, '×')} the speed, per round."
            )
    return out + [""]
