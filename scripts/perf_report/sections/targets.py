"""Targets, and Why, in numbers: each target's verdict and the profile behind a miss."""

from __future__ import annotations

import statistics
from typing import TYPE_CHECKING

from ..common import MODE_LABEL, MODES, STAGES
from ..derived import ratio, rust_frame_ms
from .ceiling import ceiling_line
from .fmt import f1, pct, speed_by, verdict
from .stages import (
    pool_label,
)

if TYPE_CHECKING:
    from ..render import View

POINTS_LIMIT = 5e-2  # target: int8's max relative deviation from fp32 on points


CAM_POOLS = (8, 512, 4096)  # the camera head benches' cached slots


CAM_KEYS = {8: "camera_head", 512: "camera_head_512", 4096: "camera_head_4096"}


def _targets(v: View) -> list[str]:
    res = v.res
    d = v.d
    t32 = v.t32
    g32 = v.g32
    tpf = v.tpf
    orch = v.orch
    soak = v.soak
    cls = v.cls
    L: list[str] = []
    add = L.append
    add("## Targets")
    add("")
    add("| target | measured | verdict |")
    add("| --- | --- | --- |")
    targets = []
    frame32 = t32.get("frame")
    rate32 = d["flops_frame"] / (frame32 / 1e3) / 1e9 if frame32 else None
    frac = ratio(rate32, g32)
    if frac is not None:
        targets.append(
            (
                "fp32 per-frame pipeline ≥ 85% of the fp32 GEMM rate",
                (
                    f"{f1(d['flops_frame'] / 1e9, 0)} GFLOP/frame in {f1(frame32 / 1e3, 2)} s = "
                    f"{f1(rate32)} GFLOPS = {pct(frac)} of {f1(g32)} GFLOPS"
                ),
                verdict(
                    frac >= 0.85,
                    f"{abs(100 * (frac - 0.85)):.1f} points"
                    + (f": needs {0.85 / frac:.2f}× the speed" if frac < 0.85 else ""),
                ),
            )
        )
    vs32, how32 = rust_frame_ms(res, d, "fp32")
    if tpf and vs32:
        sp = tpf / (vs32 / 1e3)
        other = (
            f"; the criterion steady state gives {f1(tpf / (frame32 / 1e3), 2)}×"
            if frame32 and how32 != "criterion steady state"
            else ""
        )
        tw = torch_work(res, d)
        bound = (
            f"; the work ratio, {tw / d['flops_frame']:.2f}×, is its bound at equal rates, plus what "
            "the kernels gain over PyTorch's"
            if tw
            else ""
        )
        targets.append(
            (
                "fp32 ≥ 1.2× faster per frame than the PyTorch loop",
                (
                    f"PyTorch {f1(tpf, 2)} s/frame, Rust fp32 {f1(vs32 / 1e3, 2)} s/frame ({how32}): "
                    f"{f1(sp, 2)}×{other}{bound}"
                ),
                verdict(sp >= 1.2, speed_by(sp, 1.2)),
            )
        )
    # Every mode as the PyTorch comparison measured it (interleaved where it was).
    modes = {k: rust_frame_ms(res, d, k)[0] for k in MODES if k in d["times"]}
    modes = {k: v for k, v in modes.items() if v}
    if tpf and modes:
        best = min(modes, key=modes.get)
        dev = deviation_summary(res, best)
        best_ms, best_how = rust_frame_ms(res, d, best)
        sp = tpf / (best_ms / 1e3)
        dev_txt = (
            "; deviation from fp32: "
            + ", ".join(f"{k} {v:.1e}" for k, v in dev.items())
            + " (max rel, sequences)"
            if dev
            else ""
        )
        stretch = ""
        if cls.stretch:
            stretch = f"; stretch {cls.stretch:g}×: " + (
                "**met**"
                if sp >= cls.stretch
                else f"{sp / cls.stretch:.0%} of it reached"
            )
        targets.append(
            (
                (
                    f"fastest mode ≥ {cls.fastest:g}× faster per frame than the PyTorch loop "
                    f"({cls.title}{f', stretch {cls.stretch:g}×' if cls.stretch else ''})"
                ),
                f"fastest: {MODE_LABEL[best]}, {f1(best_ms / 1e3, 2)} s/frame ({best_how}) = {f1(sp, 2)}× "
                f"PyTorch{dev_txt}"
                + "".join(
                    f"; {MODE_LABEL[k]} {f1(modes[k] / 1e3, 2)} s/frame = {f1(tpf / (modes[k] / 1e3), 2)}×"
                    for k in modes
                    if k not in (best, "fp32")
                ),
                verdict(sp >= cls.fastest, speed_by(sp, cls.fastest)) + stretch,
            )
        )
    pts = points_deviation(res, "int8")
    if pts:
        rel, where = pts
        acc = accurate_text(res)
        targets.append(
            (
                f"int8 deviation from fp32 on points ≤ {POINTS_LIMIT:.0e} max relative",
                f"{rel:.2e} ({where}; the sequences of `verify --quick`)"
                + (f"; {acc[1]}" if acc else ""),
                verdict(
                    rel <= POINTS_LIMIT,
                    f"{POINTS_LIMIT / rel:.2f}×"
                    if rel <= POINTS_LIMIT
                    else f"{rel / POINTS_LIMIT:.2f}× (why: below)",
                )
                + (f"; {acc[0]}" if acc else ""),
            )
        )
    if orch:
        worst = max(v["percent"] for v in orch.values())
        targets.append(
            (
                "orchestration ≤ 1% of wall time",
                ", ".join(
                    f"{k} {v['percent']:.3f}% ({v['frames']} frames, {v['seconds']:.1f} s)"
                    for k, v in orch.items()
                ),
                verdict(
                    worst <= 1.0, f"{abs(worst - 1.0):.3f} points (worst {worst:.3f}%)"
                ),
            )
        )
    growth = cache_growth(res, d)
    if growth:
        bw = read_rate(res)
        per_mode = []
        for k, rows in growth.items():
            cells = []
            for pool, extra_ms, extra_bytes in rows:
                rate = extra_bytes / (extra_ms / 1e3) / 1e9 if extra_ms > 0 else None
                cells.append(
                    f"pool {pool:,} +{extra_ms:,.1f} ms for +{extra_bytes / 1e6:,.0f} MB"
                    + (
                        f" = {rate:,.1f} GB/s"
                        + (f" ({pct(rate / bw, 0)})" if bw else "")
                        if rate
                        else " (no growth measured)"
                    )
                )
            per_mode.append(f"{MODE_LABEL[k]}: " + ", ".join(cells))
        kv = {p: cache_bytes(res["config"], p) for p in CAM_POOLS}
        targets.append(
            (
                (
                    "camera head growth with the cache (reported: the pool is exact and "
                    "block-causal, so the head reads all of it once per window)"
                ),
                "cache read per window at pool "
                + " / ".join(f"{p:,}" for p in kv)
                + ": "
                + " / ".join(f"{b / 1e6:,.1f}" for b in kv.values())
                + " MB (f32 keys and values); the head's growth over pool 8, and the cache bytes over "
                "pool 8 ÷ that time"
                + (
                    f" (in brackets: of the memory read rate measured in this run, {bw:.1f} GB/s)"
                    if bw
                    else " (the memory read rate was not measured)"
                )
                + ": "
                + "; ".join(per_mode),
                "reported",
            )
        )
    if soak and soak.get("rss_at_kib"):
        growth = (
            (soak["rss_end_kib"] - soak["rss_at_kib"])
            * 1024
            / 1e6
            / (soak["frames"] - soak["at"])
        )
        targets.append(
            (
                f"RSS growth ≤ 0.5 MB/frame over {soak['frames']:,} frames (tiny)",
                f"{growth:.4f} MB/frame (frames {soak['at']}→{soak['frames']}, {soak['width']}×{soak['height']})",
                verdict(
                    growth <= 0.5,
                    f"{0.5 - growth:.3f} MB/frame: {growth / 0.5:.1%} of the limit",
                ),
            )
        )
    for t in targets:
        add(f"| {t[0]} | {t[1]} | {t[2]} |")
    add("")
    add(why_section(res, d, tpf, cls.fastest))

    return L


def deviation_summary(res: dict, key: str) -> dict[str, float]:
    rows = res.get("verify", {}).get(key, {}).get("rows", [])
    out: dict[str, float] = {}
    for r in rows:
        if r["check"].startswith("sequence") and r["output"] in (
            "points_local",
            "conf",
            "poses",
        ):
            name = "points" if r["output"] == "points_local" else r["output"]
            out[name] = max(out.get(name, 0.0), r["rel"])
    return out


def confident_text(res: dict) -> str:
    """How much of the max the least confident points make, from the study's `chosen` sequences."""
    chosen = ((res.get("quant") or {}).get("end_to_end") or {}).get("chosen")
    if not chosen or "points_confident" not in chosen["room"]:
        return ""
    parts = []
    for seq in ("room", "random"):
        every, half = (
            chosen[seq]["points"]["max"],
            chosen[seq]["points_confident"]["max"],
        )
        why = (
            "made by the least confident points"
            if half * 1.5 <= every
            else "the confident points' too"
        )
        parts.append(
            f"{seq} {every:.1e} over all points, {half:.1e} over the confident half ({why})"
        )
    return (
        " In the study's whole sequences (step quant) the `chosen` recipe's points deviate: "
        + "; ".join(parts)
        + " — the confident half being the points whose fp32 confidence is at least their frame's median."
    )


def accurate_text(res: dict) -> tuple[str, str] | None:
    """(verdict, measured) of the study's accurate recipe (step quant), when it ran."""
    q = res.get("quant") or {}
    a = q.get("accurate")
    if not a:
        return None
    frames = next(iter(q["end_to_end"].values())).get("frames", 8)
    w, h = q["resolution"]
    where = f"{frames} frames at {w}×{h}, room and random"
    if not a["name"]:
        best = min(a["rungs"], key=lambda n: a["rungs"][n]["points"])
        r = a["rungs"][best]
        return (
            f"`--recipe accurate` finds no recipe within it (closest `{best}`, {r['points']:.1e})",
            f"the study's ladder ({where}): closest `{best}`, {r['points']:.1e}",
        )
    r = a["rungs"][a["name"]]
    return (
        f"**met** by `--recipe accurate` at {f1(r['speedup'], 2)}× fp32's window",
        f"`--recipe accurate` ({where}): `{a['name']}`, points {r['points']:.1e}",
    )


def points_deviation(res: dict, key: str) -> tuple[float, str] | None:
    """A mode's largest max relative deviation from fp32 on points over the sequences of its
    verify run, and where (output, check)."""
    rows = [
        r
        for r in res.get("verify", {}).get(key, {}).get("rows", [])
        if r["check"].startswith("sequence")
        and r["output"] in ("points_local", "points_world")
    ]
    if not rows:
        return None
    r = max(rows, key=lambda r: r["rel"])
    return r["rel"], f"{r['output']}, {r['check']}"


def torch_work(res: dict, d: dict) -> float | None:
    """FLOPs per frame of the PyTorch loop: every window encodes its frames, then the decoder
    and the point head (its camera head, < 1%, left out)."""
    torch_r = res.get("torch")
    if not torch_r or not torch_r.get("frames"):
        return None
    f = d["flops"]
    win = res["config"]["window_size"]
    return (
        torch_r["windows"]
        * (win * f["encoder"] + f["decoder_step"] + f["point_head"])
        / torch_r["frames"]
    )


def cache_bytes(cfg: dict, pool: int) -> int:
    """The camera cache at `pool` slots: keys and values, f32, of every layer of every
    refinement iteration; the camera head reads all of it once per window."""
    return pool * 2 * cfg["cam_iters"] * cfg["cam_depth"] * cfg["cam_dim"] * 4


def read_rate(res: dict) -> float | None:
    """The memory read rate measured with the GEMM graphs (GB/s, median of the runs)."""
    reads = [
        g["read"]["gbps"] for g in res.get("gemm", {}).get("runs", []) if g.get("read")
    ]
    return statistics.median(reads) if reads else None


def cache_growth(res: dict, d: dict) -> dict[str, list[tuple[int, float, int]]]:
    """Per mode, for each pool above 8 measured: (pool, ms over pool 8, cache bytes over pool 8)."""
    out = {}
    for k in MODES:
        t = d["times"][k]
        rows = [
            (
                p,
                t[CAM_KEYS[p]] - t["camera_head"],
                cache_bytes(res["config"], p) - cache_bytes(res["config"], 8),
            )
            for p in CAM_POOLS[1:]
            if t.get(CAM_KEYS[p]) and t.get("camera_head")
        ]
        if rows:
            out[k] = rows
    return out


def speedup_line(d: dict, key: str, tail: str) -> str:
    """Each stage's speed-up of mode `key` over fp32, and its GEMM graph's."""
    t32, t = d["times"]["fp32"], d["times"][key]
    sp = ", ".join(f"{s} {f1(ratio(t32.get(s), t.get(s)), 2)}×" for s in STAGES)
    gemm = f1(ratio(d["gemm"][key], d["gemm"]["fp32"]), 2)
    return f"- {MODE_LABEL[key]} speed-up per stage: {sp}; the {key} GEMM graph is {gemm}× the fp32 one. {tail}"


def why_section(res: dict, d: dict, tpf: float | None, fastest: float) -> str:
    """Where targets are missed: the numbers that say why (`fastest`: the class's target for
    its fastest mode over the PyTorch loop, `tpf` s/frame)."""
    L = []
    g32 = d["gemm"]["fp32"]
    t32, t8 = d["times"]["fp32"], d["times"]["int8"]
    f = d["flops"]
    lost = d["lost_ms_per_frame_fp32"]
    frame = t32.get("frame")
    if g32 and frame and lost:
        per_window = res["config"]["window_size"] // res["config"]["window_stride"]
        ideal = d["flops_frame"] / (g32 * 1e9) * 1e3
        L.append("### Why, in numbers")
        L.append("")
        L.append(
            f"At the fp32 GEMM rate ({g32:.1f} GFLOPS) a frame's {d['flops_frame'] / 1e9:,.0f} GFLOP would take "
            f"{ideal / 1e3:.2f} s; it takes {frame / 1e3:.2f} s. Time per frame beyond the GEMM rate, by stage "
            "(stage time × its share per frame − its FLOPs ÷ the GEMM rate):"
        )
        L.append("")
        L.append("| stage | ms per frame | at GEMM rate | beyond | fp32 rate ÷ GEMM |")
        L.append("| --- | ---: | ---: | ---: | ---: |")
        for s in STAGES:
            share = 1 if s == "encoder" else 1 / per_window
            t = t32[s] * share
            L.append(
                f"| {s} | {t:,.0f} | {f[s] * share / (g32 * 1e9) * 1e3:,.0f} | {lost[s]:,.0f} | "
                f"{pct(f[s] / (t32[s] / 1e3) / 1e9 / g32)} |"
            )
        rest = frame - sum(
            t32[s] * (1 if s == "encoder" else 1 / per_window) for s in STAGES
        )
        L.append(
            f"| steady state − sum of the stages (orchestration, cache growth, noise) | {rest:,.0f} | | | |"
        )
        L.append("")
        torch_r = res.get("torch")
        tw = torch_work(res, d)
        if tw and torch_r.get("seconds_per_frame"):
            work = tw / d["flops_frame"]
            ms32, how32 = rust_frame_ms(res, d, "fp32")
            tpf = torch_r["seconds_per_frame"]
            speed = tpf / (ms32 / 1e3)
            L.append(
                f"The PyTorch loop does {tw / 1e9:,.0f} GFLOP per frame ({torch_r['windows']} windows of "
                f"{res['config']['window_size']} encoder frames, decoder and point head, over {torch_r['frames']} "
                f"frames), this runtime {d['flops_frame'] / 1e9:,.0f}: {work:.2f}× less work, the only source of "
                f"a speed-up when both run their products at the GEMM rate; the measured speed-up is {speed:.2f}× "
                f"({how32}). PyTorch's rate: {tw / 1e9 / tpf:,.1f} GFLOPS, this runtime's "
                f"{d['flops_frame'] / 1e9 / (ms32 / 1e3):,.1f}."
            )
            L.append("")
    profs = res.get("profile", {}).get("profiles", [])
    g = {"fp32": g32, "int8": d["gemm"]["int8"]}
    for p in profs:
        ops = p["ops"]
        if not ops:
            continue
        mm = [o for o in ops if o["gflops"]]
        mm_ms = sum(o["ms_per_run"] for o in mm)
        mm_gf = sum(o["gflop_per_run"] for o in mm)
        other = [o for o in ops if not o["gflops"]][:4]
        rate = mm_gf / (mm_ms / 1e3) if mm_ms else None
        L.append(
            f"- **{p['why']}, `{p['graph']}`{pool_label(p, ' pool {}')}** "
            f"({p['model_run_ms']:,.0f} ms/run profiled): matmul/attention/conv kernels take {pct(sum(o['share'] for o in mm))} "
            f"of kernel time at {f1(rate)} GFLOPS ({pct(ratio(rate, g[p['precision']]))} of the {p['precision']} GEMM "
            f"rate); the top op types without FLOPs: "
            + ", ".join(f"{o['op']} {pct(o['share'])}" for o in other)
            + "."
        )
    # The camera head at two pools (labelled "... camera head growth", earlier "... camera head
    # (target: ...)"; the worst-stage profile of the camera head is labelled otherwise).
    cam = [
        p for p in profs if p["graph"] == "camera_head" and "camera head" in p["why"]
    ]
    if len(cam) == 2:
        a = {o["op"]: o["ms_per_run"] for o in cam[0]["ops"]}
        b = {o["op"]: o["ms_per_run"] for o in cam[1]["ops"]}
        delta = sorted(
            ((b.get(k, 0) - a.get(k, 0), k) for k in set(a) | set(b)), reverse=True
        )[:5]
        L.append(
            f"- camera head pool {cam[0]['pool']} → {cam[1]['pool']}: {cam[0]['model_run_ms']:,.0f} → "
            f"{cam[1]['model_run_ms']:,.0f} ms; the growth by op type: "
            + ", ".join(f"{k} +{v:,.1f} ms" for v, k in delta)
            + "."
        )
        pool = cam[1]["pool"]
        kv = cache_bytes(res["config"], pool)
        bw = read_rate(res)
        t32 = d["times"]["fp32"]
        grown = next(
            (ms for p_, ms, _ in cache_growth(res, d).get("fp32", []) if p_ == pool),
            None,
        )
        weights = next(
            (
                r["bytes_fp32"]
                for r in res.get("coverage") or []
                if r["graph"] == "camera_head"
            ),
            None,
        )
        text = (
            f"  The growth is the read of the cache: at pool {pool:,} it is {kv / 1e6:,.0f} MB of keys and "
            "values (f32), read in place once per window"
        )
        if bw and t32.get("camera_head"):
            floor = kv / (bw * 1e9) * 1e3
            text += (
                f"; at the memory read rate measured in this run ({bw:.1f} GB/s, ONNX Runtime `ReduceSum` "
                f"over 402 MB, {res['args']['threads']} threads) that read alone takes {floor:,.0f} ms"
                + (
                    f", against the {grown:,.0f} ms the fp32 head grew from pool 8"
                    if grown
                    else ""
                )
                + f" and the {t32['camera_head']:,.0f} ms of the pool-8 head itself"
                + (
                    f" (which reads its {weights / 1e6:,.0f} MB of weights once per refinement iteration)"
                    if weights
                    else ""
                )
            )
        L.append(
            text
            + ". An exact block-causal pool reads all of its cache every window: this growth is "
            "by design, and only a cache in fewer bits, which changes the poses, would shrink it."
        )
    pts = points_deviation(res, "int8")
    if pts and pts[0] > POINTS_LIMIT:
        graphs: dict[str, float] = {}
        for r in res["verify"]["int8"]["rows"]:
            if not r["check"].startswith("sequence") and r["output"] != "slots":
                g_ = r["check"].split()[0]
                graphs[g_] = max(graphs.get(g_, 0.0), r["rel"])
        worst = max(graphs.values(), default=None)
        L.append(
            f"- int8 points deviation {pts[0]:.2e} ({pts[1]}), {pts[0] / POINTS_LIMIT:.2f}× the "
            f"{POINTS_LIMIT:.0e} limit"
            + (
                ": single graphs at small shapes deviate by at most "
                + ", ".join(f"{k} {x:.1e}" for k, x in graphs.items())
                + f"; the sequence, {pts[0] / worst:.1f}× the worst of them, carries each window's "
                "error into the next through the decoder's state and the camera cache, and the points "
                "are read off the decoder's features"
                if worst
                else ""
            )
            + "."
            + confident_text(res)
        )
    cov = res.get("coverage") or []
    if cov and t8.get("frame"):
        left = [
            r
            for r in cov
            if r["float_matmul_on_weights"]
            and r["float_matmul_on_weights"] >= r["quantized"]
        ]
        for r in left:
            L.append(
                f"- int8: `{r['graph']}` kept {r['float_matmul_on_weights']} of its weight MatMuls in float "
                f"({r['quantized']} quantized): its linear layers read each weight through a `Transpose` of the "
                "initializer (each used by all refinement iterations), which `quantize_dynamic` with "
                "`MatMulConstBOnly` skips; so int8 cannot speed it up, and its measured ratio "
                f"({f1(ratio(t32.get('camera_head'), t8.get('camera_head')), 2)}× at pool 8) is load drift "
                "(see the load control below)."
                if r["graph"] == "camera_head" and r.get("scheme", "dynamic") != "fp32"
                else f"- int8: `{r['graph']}` stays fp32 in this int8 directory (its recipe's choice "
                "for this CPU class), so its int8 ratio "
                f"({f1(ratio(t32.get(r['graph']), t8.get(r['graph'])), 2)}× at pool 8) is load drift "
                "(see the load control below)."
                if r["graph"] == "camera_head"
                else f"- int8: `{r['graph']}` kept {r['float_matmul_on_weights']} weight MatMuls in float."
            )
        L.append(
            speedup_line(
                d,
                "int8",
                "The attention products, the point head's convolutions and everything elementwise stay fp32.",
            )
        )
        ceiling = ceiling_line(res, d, tpf, fastest)
        if ceiling:
            L.append(ceiling)
    if t32.get("frame") and d["times"]["bf16"].get("frame"):
        L.append(
            speedup_line(
                d,
                "bf16",
                "Every product runs in bf16, the attention ones and the convolutions included.",
            )
        )
    if L:
        L.append("")
    return "\n".join(L)
