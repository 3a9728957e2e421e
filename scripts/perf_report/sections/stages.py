"""Milliseconds per stage, the GEMM reference, the op profiles and the FLOP model's terms."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from ..common import HEIGHT, MODES, STAGES, WIDTH
from ..derived import ratio, stage_times
from ..flops import flop_terms, flops
from ..schema import BENCHES
from .fmt import f1, pct

if TYPE_CHECKING:
    from ..render import View


def _stages(v: View) -> list[str]:
    res = v.res
    env = v.env
    cfg = v.cfg
    d = v.d
    t32 = v.t32
    t8 = v.t8
    g32 = v.g32
    g8 = v.g8
    f = v.f
    per_window = v.per_window
    L: list[str] = []
    add = L.append
    add("## Milliseconds per stage")
    add("")
    add(
        f"Rust criterion benches (`benches/stages.rs`, {env['threads']} threads, {WIDTH}×{HEIGHT}); medians. "
        "GFLOPS = FLOPs (below) ÷ median time; “of GEMM” = that rate ÷ the same precision's 2048³ GEMM rate "
        f"measured in this run (fp32 {f1(g32)} GFLOPS, int8 {f1(g8)} GOPS, OpenVINO bf16 {f1(d['gemm']['bf16'])} "
        "GFLOPS)."
    )
    add("")
    tb, gb = d["times"]["bf16"], d["gemm"]["bf16"]
    add(
        "| stage | GFLOP | fp32 ms | fp32 GFLOPS | of fp32 GEMM | int8 ms | int8 GFLOPS | of int8 GEMM | int8 speed-up "
        "| bf16 ms | bf16 GFLOPS | of bf16 GEMM | bf16 speed-up |"
    )
    add(
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"
    )
    rows = [
        ("encoder, per frame", "encoder", f["encoder"]),
        ("decoder step, per window", "decoder_step", f["decoder_step"]),
        (
            f"point head, per window ({cfg['window_size']} frames)",
            "point_head",
            f["point_head"],
        ),
        ("camera head, pool 8", "camera_head", d["flops_cam"][8]),
        ("camera head, pool 512", "camera_head_512", d["flops_cam"][512]),
        ("camera head, pool 4096", "camera_head_4096", d["flops_cam"][4096]),
        ("**steady state, per new frame**", "frame", d["flops_frame"]),
    ]
    for label, key, fl in rows:
        a, b, c = t32.get(key), t8.get(key), tb.get(key)
        ra = fl / (a / 1e3) / 1e9 if a else None
        rb = fl / (b / 1e3) / 1e9 if b else None
        rc = fl / (c / 1e3) / 1e9 if c else None
        add(
            f"| {label} | {f1(fl / 1e9, 1)} | {f1(a, 1)} | {f1(ra)} | {pct(ratio(ra, g32))} | {f1(b, 1)} | {f1(rb)} | "
            f"{pct(ratio(rb, g8))} | {f1(ratio(a, b), 2)}× | {f1(c, 1)} | {f1(rc)} | {pct(ratio(rc, gb))} | "
            f"{f1(ratio(a, c), 2)}× |"
        )
    add("")
    add(
        f"Steady state = `steady_state_2_frames` ÷ 2: a running stream pushes the {per_window} new frames of one "
        "window (encoder for the new frames, decoder, point head, camera head against the growing cache, merge). "
        "Its FLOPs: one encoder frame + ½ × (decoder + point head + camera head at pool 8)."
    )
    add("")
    control = load_control(res)
    if control:
        add(control)
        add("")
    bench = res.get("bench", {})
    if bench:
        add(
            f"Bench run: {f1(bench.get('seconds', 0) / 60, 1)} min, load average {f1(bench.get('load_before'), 2)} before, "
            f"{f1(bench.get('load_after'), 2)} after; criterion measurement time {res['args']['bench_secs']} s per "
            "full-size bench (`WINT3R_BENCH_SECS`), 10 samples minimum."
        )
        add("")
        add(
            "<details><summary>criterion medians with 95% confidence intervals and iteration counts</summary>"
        )
        add("")
        add("| model | bench | median ms | 95% CI ms | iterations |")
        add("| --- | --- | ---: | --- | ---: |")
        for key in (*MODES, "tiny"):
            group = bench.get("groups", {}).get(key)
            if key == "tiny" and group == bench.get("groups", {}).get("fp32"):
                continue
            for bname, b in bench.get(key, {}).get("benches", {}).items():
                if b:
                    ci = (
                        f"{f1(b['median_ci_ms'][0], 2)} – {f1(b['median_ci_ms'][1], 2)}"
                    )
                    add(
                        f"| {group} | {BENCHES[bname]} | {f1(b['median_ms'], 2)} | {ci} | {b['iterations'] or 'n/a'} |"
                    )
        add("")
        add("</details>")
        add("")

    return L


def load_control(res: dict) -> str | None:
    """The point head is the same file in both directories: its time ratio is load drift."""
    sha = res["env"].get("graph_sha256", {})
    a, b = sha.get("fp32", {}).get("point_head"), sha.get("int8", {}).get("point_head")
    if a is None or a != b:
        return None
    a = stage_times(res, "fp32").get("point_head")
    b = stage_times(res, "int8").get("point_head")
    if not a or not b:
        return None
    return (
        f"**Load control:** the point head is the same file in both directories (same sha256), so its "
        f"fp32 ÷ int8 time ratio, {a / b:.2f}×, measures how much the machine's load changed between "
        "the two halves of the bench run (1.00× = none); int8 speed-ups above are off by about that factor."
    )


GEMM_WHEN = {"start": "before the bench", "end": "after the PyTorch run"}


def _gemm(v: View) -> list[str]:
    res = v.res
    env = v.env
    L: list[str] = []
    add = L.append
    add("## GEMM reference (ONNX Runtime, Python)")
    add("")
    add(
        f"A single `MatMul` graph (A [M,K] input × B [K,N] constant), fp32, and the same quantized by "
        "`onnxruntime.quantization.quantize_dynamic` with s8 weights (`QInt8`, per tensor, `MatMulConstBOnly`: "
        f"the project's int8 recipe, u8 activations quantized per call), `intra_op_num_threads={env['threads']}`, "
        "3 warm-up runs each, then fp32 and int8 runs interleaved (so both see the same load) and the median "
        "of each; “best” is the fastest run. The bf16 column is the fp32 graph on the OpenVINO execution "
        "provider at bf16, measured right after in a second interpreter (its onnxruntime is another build). "
        "Measured before the bench and again after the PyTorch run; the rate used above is the median of the "
        "two measurements."
    )
    add("")
    add(
        "| when | load | M×K×N | fp32 ms | fp32 GFLOPS (best) | int8 ms | int8 GOPS (best) | int8 ÷ fp32 "
        "| bf16 ms | bf16 GFLOPS (best) | bf16 ÷ fp32 |"
    )
    add("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    merged: dict[str, list[dict]] = {}
    loads: dict[str, float] = {}
    for r in res.get("gemm", {}).get("runs", []):
        rows_ = merged.setdefault(r["when"], [])
        loads.setdefault(r["when"], r["load"])
        for i, shape in enumerate(r["shapes"]):
            if i == len(rows_):
                rows_.append({})
            rows_[i].update(shape)

    def cell(x: dict | None) -> str:
        if not x:
            return "n/a | n/a"
        return f"{f1(x['median_s'] * 1e3, 1)} | {f1(x['gflops'])} ({f1(x.get('best_gflops'))})"

    for when, shapes in merged.items():
        for sh in shapes:
            a, b, c = sh.get("fp32"), sh.get("int8"), sh.get("bf16")
            add(
                f"| {GEMM_WHEN.get(when, when)} | {f1(loads[when], 2)} | {sh['m']}×{sh['k']}×{sh['n']} | "
                f"{cell(a)} | {cell(b)} | {f1(ratio(b and b['gflops'], a and a['gflops']), 2)}× | "
                f"{cell(c)} | {f1(ratio(c and c['gflops'], a and a['gflops']), 2)}× |"
            )
    add("")
    if res.get("gemm", {}).get("runs"):
        s1 = res["gemm"]["runs"][0]["shapes"]
        if len(s1) > 1:
            add(
                f"The second shape is the decoder's MLP `fc1` ({s1[1]['m']} window tokens × {s1[1]['k']} → {s1[1]['n']}), "
                "for how the model's own shapes compare with the square GEMM."
            )
            add("")

    return L


def pool_label(p: dict, fmt: str) -> str:
    return fmt.format(p["pool"]) if p["graph"] == "camera_head" else ""


def _profiles(v: View) -> list[str]:
    res = v.res
    env = v.env
    cfg = v.cfg
    L: list[str] = []
    add = L.append
    profs = res.get("profile", {}).get("profiles", [])
    if profs:
        add("## Profiles")
        add("")
        add(
            "ONNX Runtime's per-node profiler (`SessionOptions.enable_profiling`, Python onnxruntime, same graph file, "
            f"{env['threads']} threads, {WIDTH}×{HEIGHT} inputs), one warm-up run then "
            f"{profs[0]['runs']} profiled runs; kernel time per op type per run. GFLOPS from the node shapes "
            "(matmul-like ops and convolutions only)."
        )
        add("")
        for p in profs:
            add(f"### {p['why']}: `{p['graph']}`{pool_label(p, ' (pool {})')}")
            add("")
            add(
                f"`{Path(p['model_dir']).name}/{p['graph']}`: {f1(p['model_run_ms'], 1)} ms per run under the profiler "
                f"({f1(p['node_ms_per_run'], 1)} ms in kernels). FLOPs of its matmul, attention and conv nodes from their "
                f"profiled shapes: {f1(sum(o['gflop_per_run'] for o in p['ops']), 1)} GFLOP per run; the formulas "
                f"below give {f1(flops(cfg, HEIGHT, WIDTH, p['pool'])[p['graph']] / 1e9, 1)}."
            )
            add("")
            add("| op type | ms/run | share | nodes/run | GFLOP/run | GFLOPS |")
            add("| --- | ---: | ---: | ---: | ---: | ---: |")
            for o in p["ops"][:12]:
                add(
                    f"| {o['op']} | {f1(o['ms_per_run'], 1)} | {pct(o['share'])} | {f1(o['nodes_per_run'], 0)} | "
                    f"{f1(o['gflop_per_run'], 1) if o['gflop_per_run'] else '–'} | {f1(o['gflops']) if o['gflops'] else '–'} |"
                )
            rest = p["ops"][12:]
            if rest:
                add(
                    f"| {len(rest)} other op types | {f1(sum(o['ms_per_run'] for o in rest), 1)} | {pct(sum(o['share'] for o in rest))} | | | |"
                )
            add("")

    return L


def _flops(v: View) -> list[str]:
    cfg = v.cfg
    d = v.d
    f = v.f
    per_window = v.per_window
    L: list[str] = []
    add = L.append
    add("## FLOPs per stage")
    add("")
    add(
        "Counted from the manifest's dims, 2 flops per multiply-add: linear layers, attention QKᵀ and AV, "
        "convolutions including the transposed ones. **Not counted**: LayerNorm/GroupNorm, softmax, GELU/ReLU/SiLU, "
        "RoPE and its float16 casts, the bilinear resize, exp, residual adds and other elementwise work."
    )
    add("")
    p = cfg["patch_size"]
    P = (HEIGHT // p) * (WIDTH // p)
    add(
        f"Symbols: P = (H/{p})(W/{p}) = {P} tokens per frame; E = enc_dim = {cfg['enc_dim']}, L_e = enc_depth = "
        f"{cfg['enc_depth']}; D = dec_dim = {cfg['dec_dim']}, L_d = dec_depth = {cfg['dec_depth']}, S = state_size = "
        f"{cfg['state_size']}, T = 4(1+P) = {4 * (1 + P)} window tokens; r = mlp_ratio = {cfg['mlp_ratio']}; "
        f"C = cam_dim = {cfg['cam_dim']}, I = cam_iters = {cfg['cam_iters']}, L_c = cam_depth = {cfg['cam_depth']}, "
        f"n = 4 new camera tokens; Cp = pts_proj_dim = {cfg['pts_proj_dim']}, c_k = pts_upsample = "
        f"{cfg['pts_upsample']}, n_k = (2ᵏ·H/{p})(2ᵏ·W/{p}) pixels at stage k, R = pts_res_blocks = "
        f"{cfg['pts_res_blocks']}, C_l = pts_last_conv = {cfg['pts_last_conv']}, F = 4 frames, H×W = {HEIGHT}×{WIDTH}."
    )
    add("")
    terms = flop_terms(cfg, HEIGHT, WIDTH, 8)
    titles = {
        "encoder": "encoder (per frame)",
        "decoder_step": "decoder step (per window: image branch + state branch per layer)",
        "point_head": "point head (per window of 4 frames)",
        "camera_head": "camera head (per window, pool = 8 past slots; 512: "
        f"{d['flops_cam'][512] / 1e9:.2f}, 4096: {d['flops_cam'][4096] / 1e9:.2f} GFLOP)",
    }
    for s in STAGES:
        add(f"**{titles[s]}** — {f[s] / 1e9:,.1f} GFLOP")
        add("")
        add("| term | formula | GFLOP |")
        add("| --- | --- | ---: |")
        for label, formula, flop in terms[s]:
            add(f"| {label} | {formula} | {flop / 1e9:,.2f} |")
        add("")
    add(
        f"Per new frame in steady state: encoder + (decoder + point head + camera head) / {per_window} = "
        f"**{d['flops_frame'] / 1e9:,.1f} GFLOP**. (The PyTorch reference encodes every frame twice — "
        "each window re-encodes its overlap — so it does more work per frame than this.)"
    )
    add("")

    return L
