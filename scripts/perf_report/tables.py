"""The tables of a section: each a function of the results (and of the numbers derived from
them, derived.derived) returning the lines of one markdown table, or None where its step has
not run.

TABLES lists them in the order a new section shows them, each with its name (the marker's
`KEY:TABLE`) and the heading a new section gives it. What the figures mean is written by hand
around the tables in docs/performance.md: a number belongs in a table, its reading beside it.
"""

from __future__ import annotations

import math
import re
import statistics

from .classes import results_section
from .common import HEIGHT, MODE_LABEL, MODES, STAGES, WIDTH
from .derived import (
    CAM_POOLS,
    POINTS_LIMIT,
    TORCH_LOOPS,
    cache_bytes,
    deviation,
    fastest_mode,
    int8_ceiling,
    interleaved,
    load_control,
    paired_shares,
    per_frame,
    points_deviation,
    ratio,
    read_rate,
    rust_frame_ms,
    stage_times,
    strongest_torch,
    torch_loops,
    torch_work,
)
from .flops import flop_terms, flops
from .schema import BENCHES


def f1(x, nd=1, unit=""):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:,.{nd}f}{unit}"


def pct(x, nd=1):
    return "n/a" if x is None else f"{100 * x:.{nd}f}%"


def size(b: float) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if b >= scale:
            return f"{b / scale:,.2f} {unit}"
    return f"{b:.0f} B"


def median_range(x: dict, k: str, show) -> str:
    """A record's median of `k` (`open_time.summarise`), with the range over its rounds where
    there were several, each value through `show` (one unit for the range: 4.69–5.00 GiB)."""
    got = [s[k] for s in x.get("samples") or [] if s.get(k) is not None]
    if len(got) < 2:
        return show(x[k])
    low, high = show(min(got)), show(max(got))
    unit = high.rpartition(" ")[2] if " " in high else None
    if unit and low.endswith(" " + unit):
        low = low.removesuffix(" " + unit)
    return f"{show(x[k])} ({low}–{high})"


def md(cols: str, rows) -> list[str]:
    """A markdown table: `cols` its header cells parted by `|` (`\\|` is a pipe inside a cell),
    a cell ending in `:` right-aligns its column; `rows` its rows of cells."""
    head = re.split(r"(?<!\\)\|", cols)

    def line(cells):
        return "|" + "|".join(f" {c} " if c != "" else " " for c in cells) + "|"

    rule = ["---:" if c.endswith(":") else "---" for c in head]
    body = [line([str(c) for c in r]) for r in rows]
    return [line([c.removesuffix(":") for c in head]), line(rule), *body]


def verdict(ok: bool, by: str) -> str:
    return f"**met**, margin {by}" if ok else f"**missed** by {by}"


def speed_by(sp: float, target: float) -> str:
    if sp >= target:
        return f"{sp / target:.2f}×"
    return f"{target / sp:.2f}× ({sp:.2f}× of {target:g}× reached)"


def x2(x) -> str:
    return f1(x, 2, "×")


# wint3r_export.quantize.RECIPES["int8"] (a test keeps them equal): the per-tensor recipe.
FIRST_RECIPE = {
    "encoder": "dynamic",
    "decoder_step": "dynamic",
    "point_head": "fp32",
    "camera_head": "dynamic",
}


def int8_label(res: dict) -> str:
    """The int8 directory's schemes per graph, as its manifest recorded them (coverage)."""
    cov = res.get("coverage") or []
    schemes = {r["graph"]: r.get("scheme") for r in cov}
    if not cov or set(schemes.values()) == {None} or schemes == FIRST_RECIPE:
        return "dynamic int8, s8 weights per tensor"
    return "int8 per graph: " + ", ".join(f"{g} `{s}`" for g, s in schemes.items())


def step_runs(res: dict) -> dict[str, list[str]]:
    """The steps by the run that measured them: its commit (12 digits, `+` for uncommitted
    changes) and, where recorded, its start; a step recorded without one counts as the env's."""
    out: dict[str, list[str]] = {}
    for name, st in res.get("steps", {}).items():
        at = st if "commit" in st else res["env"]
        run = f"`{at['commit'][:12]}{'+' if at.get('dirty') else ''}`"
        if st.get("run"):
            run += f" (started {st['run']})"
        out.setdefault(run, []).append(name)
    return out


def setup(res, d):
    env, cfg, steps = res["env"], res["config"], res.get("steps", {})
    core, runs, m = results_section(res).core, step_runs(res), env["models"]
    many = f"{len(runs)} runs (steps per run below)" if len(runs) > 1 else "one run"
    ov = env.get("openvino_version", "?")
    ort = f"{env['ort_lib_version']} (Rust, `{env['ort_lib'].rpartition('/')[2]}`)"
    ort += f"; Python onnxruntime {env['onnxruntime_python']}"
    models = f"`{m['fp32']}` (config `{cfg['name']}`, fp32), `{m['int8']}` "
    models += f"({int8_label(res)})"
    if "bf16" in m:
        ort += f"; OpenVINO mode: {env['openvino_lib_version']} with OpenVINO {ov}"
        models += f", `{m['bf16']}` (OpenVINO at bf16)"
    cpu = f"{env['cpu']}{f' ({core})' if core else ''}, {env['cores']} cores, "
    cpu += f"{f1(env['mem_gib'], 0)} GiB; {' '.join(env['cpu_flags'])}"
    threads = f"{env['threads']} intra-op (ONNX Runtime, Rust and Python), 1 inter-op"
    dirty = " + uncommitted changes" if env["dirty"] else ""
    took = sum(s.get("seconds", 0) for s in steps.values()) / 60
    load = [
        f"{k} {v['load_mean']:.1f} (max {v['load_max']:.1f})" for k, v in steps.items()
    ]
    rows = [
        ("measured", f"{env['date']} by `make bench-report`, {many}"),
        ("CPU", cpu),
        ("threads", f"{threads}; `torch.set_num_threads({env['threads']})`"),
        ("ONNX Runtime", ort),
        ("PyTorch", env["torch"]),
        ("Rust", env["rustc"]),
        ("commit", f"`{env['commit'][:12]}`{dirty}"),
    ]
    if len(runs) > 1:
        per_run = "; ".join(f"{r}: {', '.join(n)}" for r, n in runs.items())
        rows.append(("steps per run", per_run))
    rows.append(("models", models))
    if env["tiny_only"]:
        rows.append(("model size", "the tiny model only: `models/full` was missing"))
    window = f"window {cfg['window_size']}, stride {cfg['window_stride']}"
    rows += [
        ("resolution", f"{WIDTH}×{HEIGHT} (the 4:3 bucket), {window}"),
        ("kernel", env["kernel"]),
        ("report run", f"{f1(took, 0)} min (the steps' times summed)"),
        (
            "minutes per step",
            ", ".join(f"{k} {v.get('seconds', 0) / 60:.0f}" for k, v in steps.items()),
        ),
        ("1-min load average per step, mean (max)", ", ".join(load) or "n/a"),
    ]
    steal = [f"{k} {v['steal_pct']:.1f}%" for k, v in steps.items() if "steal_pct" in v]
    if steal:
        rows.append(
            (
                "CPU time stolen by the host per step (`/proc/stat` steal)",
                ", ".join(steal),
            )
        )
    heavy = ("bench", "torch", "torch_bf16", "gemm", "gemm (again)")
    busy = [
        f"`{k}` {v['load_mean']:.1f}"
        for k, v in steps.items()
        if k in heavy and v.get("load_mean", 0) > env["cores"] + 0.5
    ]
    if busy:
        on = f" mean load on {env['cores']} cores: absolute times are pessimistic"
        rows.append(("**a busy machine**", ", ".join(busy) + on))
    return md("|", rows)


def orchestration_shares(res: dict) -> dict[str, dict]:
    got = {k: res.get("bench", {}).get(k, {}).get("orchestration") for k in MODES}
    return {k: o for k, o in got.items() if o}


def targets(res, d):
    cls, t32, g32 = results_section(res).cls, d["times"]["fp32"], d["gemm"]["fp32"]
    tpf, frame = (res.get("torch") or {}).get("seconds_per_frame"), t32.get("frame")
    rows = []
    frac = ratio(d["flops_frame"] / (frame / 1e3) / 1e9, g32) if frame else None
    if frac is not None:
        got = f"{f1(d['flops_frame'] / 1e9, 0)} GFLOP in {f1(frame / 1e3, 2)} s = "
        got += f"{f1(frac * g32)} GFLOPS = {pct(frac)} of {f1(g32)}"
        frac, got = paired_verdict(res, d, "fp32", frac, got)
        by = f"{abs(100 * (frac - 0.85)):.1f} points"
        rows.append(
            (
                "fp32 per-frame pipeline ≥ 85% of the fp32 GEMM rate",
                got,
                verdict(frac >= 0.85, by),
            )
        )
    ms32, how32 = rust_frame_ms(res, d, "fp32")
    if tpf and ms32:
        sp = tpf / (ms32 / 1e3)
        got = f"{x2(sp)}: PyTorch {f1(tpf, 2)} s/frame, fp32 {f1(ms32 / 1e3, 2)} ({how32})"
        if frame and how32 != "criterion steady state":
            got += f"; criterion steady state {x2(tpf / (frame / 1e3))}"
        target = "fp32 ≥ 1.2× faster per frame than the PyTorch loop"
        rows.append((target, got, verdict(sp >= 1.2, speed_by(sp, 1.2))))
    modes = {k: ms for k in MODES if (ms := rust_frame_ms(res, d, k)[0])}
    loops, strongest = torch_loops(res), strongest_torch(res)
    if loops and modes:
        best = min(modes, key=modes.get)
        # Against each PyTorch loop measured; the verdict against the strongest.
        against = {}
        for loop, tpl in loops.items():
            ms, how = rust_frame_ms(res, d, best, loop)
            against[loop] = (tpl / (ms / 1e3), ms, how)
        sp, ms, how = against[strongest]
        got = f"{MODE_LABEL[best]} {f1(ms / 1e3, 2)} s/frame ({how}): " + ", ".join(
            f"{x2(x)} {TORCH_LOOPS[k]} ({f1(loops[k], 2)} s/frame)"
            + (", the strongest" if k == strongest and len(loops) > 1 else "")
            for k, (x, _, _) in against.items()
        )
        ok = verdict(sp >= cls.fastest, speed_by(sp, cls.fastest))
        stretch = f", stretch {cls.stretch:g}×" if cls.stretch else ""
        if cls.stretch:
            ok += f"; stretch {cls.stretch:g}×: " + (
                "**met**"
                if sp >= cls.stretch
                else f"{sp / cls.stretch:.0%} of it reached"
            )
        target = f"fastest mode ≥ {cls.fastest:g}× faster per frame than the strongest PyTorch loop"
        rows.append((f"{target} ({cls.title}{stretch})", got, ok))
    rate = fastest_rate(res, d)
    if rate:
        best, frac, g = rate
        got = f"{MODE_LABEL[best]}: {f1(d['flops_frame'] / 1e9, 0)} GFLOP in "
        got += f"{f1(d['times'][best]['frame'] / 1e3, 2)} s (criterion steady state) = "
        got += f"{f1(frac * g)} G/s = {pct(frac)} of its GEMM rate, {f1(g)} G/s"
        frac, got = paired_verdict(res, d, best, frac, got)
        by = f"{abs(100 * (frac - 0.9)):.1f} points"
        target = "fastest mode's whole frame ≥ 90% of its precision's GEMM rate"
        rows.append((target, got, verdict(frac >= 0.9, by)))
    host = host_share(res, d)
    if host:
        best, ms, share = host
        got = f"{MODE_LABEL[best]}: {f1(ms, 1)} ms a frame outside the graphs = "
        got += (
            f"{pct(share, 2)} of its {f1(d['times'][best]['frame'] / 1e3, 2)} s frame "
        )
        got += "(`wint3r reconstruct`, default outputs)"
        by = f"{abs(100 * share - 1):.2f} points"
        target = "the CLI's own work ≤ 1% of the fastest mode's frame"
        rows.append((target, got, verdict(share <= 0.01, by)))
    pts, acc = points_deviation(res, "int8"), (res.get("quant") or {}).get("accurate")
    if pts:
        rel, where = pts
        got = f"{rel:.2e} ({where}, `verify --quick`)"
        if acc and acc["name"]:
            got += f"; `--recipe accurate`: `{acc['name']}`, "
            got += f"{acc['rungs'][acc['name']]['points']:.1e}"
        elif acc:
            best = min(acc["rungs"], key=lambda n: acc["rungs"][n]["points"])
            got += f"; `--recipe accurate` finds none (closest `{best}`, "
            got += f"{acc['rungs'][best]['points']:.1e})"
        ok = rel <= POINTS_LIMIT
        by = x2(POINTS_LIMIT / rel if ok else rel / POINTS_LIMIT)
        target = f"int8 deviation from fp32 on points ≤ {POINTS_LIMIT:.0e} max relative"
        rows.append((target, got, verdict(ok, by)))
    orch = orchestration_shares(res)
    if orch:
        worst = max(o["percent"] for o in orch.values())
        got = ", ".join(
            f"{k} {o['percent']:.3f}% ({o['frames']} frames, {o['seconds']:.1f} s)"
            for k, o in orch.items()
        )
        by = f"{abs(worst - 1.0):.3f} points (worst {worst:.3f}%)"
        rows.append(("orchestration ≤ 1% of wall time", got, verdict(worst <= 1.0, by)))
    s = res.get("soak")
    if s and s.get("rss_at_kib"):
        g = (s["rss_end_kib"] - s["rss_at_kib"]) * 1024 / 1e6 / (s["frames"] - s["at"])
        got = f"{g:.4f} MB/frame (frames {s['at']}→{s['frames']}, {s['width']}×{s['height']})"
        by = f"{0.5 - g:.3f} MB/frame: {g / 0.5:.1%} of the limit"
        target = f"RSS growth ≤ 0.5 MB/frame over {s['frames']:,} frames (tiny)"
        rows.append((target, got, verdict(g <= 0.5, by)))
    return md("target|measured|verdict", rows) if rows else None


def paired_verdict(res, d, mode: str, frac: float, got: str) -> tuple[float, str]:
    """Where step paired measured `mode`, its median share decides (the bench's steady state and
    the run's GEMM rate, taken apart, are kept beside it); else `frac` and `got` as they are."""
    shares = paired_shares(res, d, mode)
    if not shares:
        return frac, got
    med = statistics.median(shares)
    paired = (
        f"{pct(med)} of the GEMM rate measured just before each stream (step paired, "
    )
    paired += (
        f"median of {len(shares)} rounds, {pct(min(shares))} to {pct(max(shares))})"
    )
    return med, f"{paired}; taken apart: {got}"


def paired_rate(res, d):
    """Step paired: per mode and round, the GEMM rate, the stream's frame just after it, and
    the frame's share of that rate."""
    p = res.get("paired")
    if not p:
        return None
    rows = []
    for k, rounds in p["modes"].items():
        shares = paired_shares(res, d, k)
        for i, (r, sh) in enumerate(zip(rounds, shares, strict=True)):
            rate = d["flops_frame"] / (r["ms_per_frame"] / 1e3) / 1e9
            rows.append(
                (
                    MODE_LABEL[k],
                    i + 1,
                    f1(r["gemm_gflops"]),
                    f1(r["ms_per_frame"], 0),
                    f1(rate),
                    pct(sh),
                    f1(r["load"], 1),
                )
            )
        if shares:
            med = statistics.median(shares)
            rows.append(
                (f"**{MODE_LABEL[k]}, median**", "", "", "", "", f"**{pct(med)}**", "")
            )
    cols = "mode|round:|GEMM 2048³, G/s:|frame, ms (streamed):|frame, G/s:|of the GEMM rate:"
    return md(cols + "|load before:", rows)


def fastest_rate(res, d) -> tuple[str, float, float] | None:
    """The mode with the fastest steady-state frame, that frame's rate over its precision's
    GEMM rate, and that GEMM rate."""
    best = fastest_mode(res)
    g = d["gemm"].get(best) if best else None
    if not g:
        return None
    return best, d["flops_frame"] / (d["times"][best]["frame"] / 1e3) / 1e9 / g, g


def host_share(res, d) -> tuple[str, float, float] | None:
    """Step host's fastest mode, its ms a frame outside the graphs, and that over its bench
    steady-state frame."""
    h = res.get("host") or {}
    best = h.get("fastest")
    run, frame = (h.get("runs") or {}).get(best), d["times"].get(best, {}).get("frame")
    if not (run and frame):
        return None
    return best, run["host_ms_per_frame"], run["host_ms_per_frame"] / frame


def host(res, d):
    """Step host: per run, the time outside the graphs a frame and its parts, against the
    bench's steady-state frame of the same model."""
    h = res.get("host")
    if not h:
        return None
    rows = []
    for k, r in h["runs"].items():
        frame = stage_times(res, k).get("frame")
        label = "tiny (fp32)" if k == "tiny" else MODE_LABEL[k]
        parts = r["parts_ms_per_frame"]
        rest = r["host_ms_per_frame"] - sum(parts.values())
        kept = (
            f"{r['points_kept'] / r['pixels']:.0%}"
            if r.get("pixels") and r.get("points_kept") is not None
            else "n/a"
        )
        rows.append(
            (
                label,
                r["frames"],
                kept,
                f1(r["graphs_ms_per_frame"], 1),
                f1(r["host_ms_per_frame"], 1),
                pct(ratio(r["host_ms_per_frame"], frame), 2),
                *(f1(parts[p], 1) for p in ("preprocess", "filter", "write", "finish")),
                f1(rest, 1),
                len(r["rounds"]),
            )
        )
    cols = "model|frames:|points kept:|graphs, ms a frame:|outside the graphs:"
    cols += (
        "|of the bench's frame:|preprocess:|filter and focal:|write:|finish:|the rest:"
    )
    return md(cols + "|rounds:", rows)


def beyond(res, d):
    """Time per frame beyond the fp32 GEMM rate, by stage."""
    t32, g32, f, cfg = d["times"]["fp32"], d["gemm"]["fp32"], d["flops"], res["config"]
    frame, lost = t32.get("frame"), d["lost_ms_per_frame_fp32"]
    if not (g32 and frame and lost):
        return None
    rows = []
    for s in STAGES:
        ms, at_gemm = t32[s] * per_frame(cfg, s), f[s] * per_frame(cfg, s) / g32 / 1e6
        rate = pct(f[s] / (t32[s] / 1e3) / 1e9 / g32)
        rows.append((s, f1(ms, 0), f1(at_gemm, 0), f1(lost[s], 0), rate))
    rest = frame - sum(t32[s] * per_frame(cfg, s) for s in STAGES)
    ideal = d["flops_frame"] / (g32 * 1e9) * 1e3
    rows.append(
        ("steady state − the stages (orchestration, cache growth, noise)", f1(rest, 0))
    )
    whole = (f1(frame, 0), f1(ideal, 0), f1(frame - ideal, 0), pct(ideal / frame))
    rows.append(("**steady state, per new frame**", *whole))
    cols = "stage|ms per frame:|at the GEMM rate:|beyond:|fp32 rate ÷ GEMM:"
    return md(cols, [r + ("",) * (5 - len(r)) for r in rows])


def work(res, d):
    """The PyTorch loop's work per frame against this runtime's, and their rates."""
    t, tw = res.get("torch"), torch_work(res, d)
    ms32, how = rust_frame_ms(res, d, "fp32")
    if not (tw and t.get("seconds_per_frame") and ms32):
        return None
    tpf, ff, s32 = t["seconds_per_frame"], d["flops_frame"], ms32 / 1e3
    loop = f"{t['windows']} windows of {res['config']['window_size']} encoder frames, "
    loop += f"decoder and point head, over {t['frames']} frames"
    rows = [
        (f"PyTorch loop ({loop})", f1(tw / 1e9, 0), f1(tpf, 2), f1(tw / 1e9 / tpf)),
        (
            f"this runtime, fp32 ({how})",
            f1(ff / 1e9, 0),
            f1(s32, 2),
            f1(ff / 1e9 / s32),
        ),
        (
            "PyTorch ÷ this runtime",
            x2(tw / ff),
            x2(tpf / s32),
            x2(tw / tpf / (ff / s32)),
        ),
    ]
    return md("|GFLOP per frame:|s per frame:|GFLOPS:", rows)


def ceiling(res, d):
    """The int8 ceiling (derived.int8_ceiling) against the strongest PyTorch loop measured and
    the target."""
    c, strongest = int8_ceiling(res, d), strongest_torch(res)
    if not c or not strongest:
        return None
    tpf = torch_loops(res)[strongest]
    lin, att, conv = (c["kinds"][k] for k in ("linear", "attention", "convolution"))
    target, sp = results_section(res).cls.fastest, tpf / (c["ms"] / 1e3)
    lin_from = (
        f"`{lin['op']}`, the fastest int8 op in the int8 `{lin['graph']}`'s profile"
    )
    att_from = (
        f"that profile's fp32 attention, {att['fp32']:.0f} GFLOPS, × {att['gain']:.2f}"
    )
    att_from += f" ({att['variant']})" if att["variant"] else " (no int8 attention)"
    conv_from = f"the fp32 point head, {conv['fp32']:.0f} GFLOPS, × {conv['gain']:.2f}"
    conv_from += f" (`{conv['scheme']}`)" if conv["scheme"] else " (no faster scheme)"
    reach = "out of any int8 recipe's reach" if sp < target else "within reach"
    frame = f"{x2(sp)} the {TORCH_LOOPS[strongest]} loop's {tpf:.2f} s/frame"
    frame += " (the strongest measured)" if len(torch_loops(res)) > 1 else ""
    frame += f"; the target, {target:g}×, is "
    rows = [
        (name, f1(k["flops"] / 1e9, 0), f1(k["gflops"], 0), src, f1(k["ms"], 0))
        for name, k, src in (
            ("linear layers", lin, lin_from),
            ("attention products", att, att_from),
            ("convolutions", conv, conv_from),
        )
    ]
    total = f1(sum(k["flops"] for k in c["kinds"].values()) / 1e9, 0)
    rows.append(
        ("**a frame at the ceiling**", total, "", frame + reach, f1(c["ms"], 0))
    )
    g16 = d["gemm"].get("bf16")
    if g16:
        # The other precision a frame can reach: every product at the bf16 square GEMM's rate
        # (the model's own shapes may beat it, as fp32's do on some classes).
        ms16 = d["flops_frame"] / (g16 * 1e9) * 1e3
        sp16 = tpf / (ms16 / 1e3)
        how = (
            f"OpenVINO bf16's 2048³ GEMM; {x2(sp16)} the {TORCH_LOOPS[strongest]} loop"
        )
        how += ", within reach" if sp16 >= target else ", out of reach"
        rows.append(
            ("*a frame at the bf16 GEMM rate*", total, f1(g16, 0), how, f1(ms16, 0))
        )
    return md(
        "products|GFLOP per frame:|int8 rate, G/s:|the rate is|ms per frame:", rows
    )


def no_flops(p: dict) -> list[dict]:
    return [o for o in p["ops"] if not o["gflops"]]


def graph_label(p: dict) -> str:
    return f"`{p['graph']}`" + (
        f" pool {p['pool']}" if p["graph"] == "camera_head" else ""
    )


def profile_summary(res, d):
    rows = []
    for p in res.get("profile", {}).get("profiles", []):
        mm = [o for o in p["ops"] if o["gflops"]]
        ms = sum(o["ms_per_run"] for o in mm)
        rate = sum(o["gflop_per_run"] for o in mm) / (ms / 1e3) if ms else None
        top = ", ".join(f"{o['op']} {pct(o['share'])}" for o in no_flops(p)[:4])
        share, of = (
            pct(sum(o["share"] for o in mm)),
            pct(ratio(rate, d["gemm"][p["precision"]])),
        )
        rows.append(
            (
                p["why"],
                graph_label(p),
                f1(p["model_run_ms"], 0),
                share,
                f1(rate),
                of,
                top,
            )
        )
    cols = "profile|graph|ms/run:|matmul, attention, conv share:|their GFLOPS:"
    return (
        md(cols + "|of the GEMM rate:|top op types without FLOPs", rows)
        if rows
        else None
    )


def stages(res, d):
    if not any(d["times"]["fp32"].values()):
        return None
    f, t = d["flops"], d["times"]
    modes = [k for k in MODES if any(t[k].values())]
    rows = []
    for label, key, fl in (
        ("encoder, per frame", "encoder", f["encoder"]),
        ("decoder step, per window", "decoder_step", f["decoder_step"]),
        (
            f"point head, per window ({res['config']['window_size']} frames)",
            "point_head",
            f["point_head"],
        ),
        ("camera head, pool 8", "camera_head", d["flops_cam"][8]),
        ("camera head, pool 512", "camera_head_512", d["flops_cam"][512]),
        ("camera head, pool 4096", "camera_head_4096", d["flops_cam"][4096]),
        ("**steady state, per new frame**", "frame", d["flops_frame"]),
    ):
        row = [label, f1(fl / 1e9)]
        for k in modes:
            ms = t[k].get(key)
            rate = fl / (ms / 1e3) / 1e9 if ms else None
            row += [f1(ms), f1(rate), pct(ratio(rate, d["gemm"][k]))]
            row += [] if k == "fp32" else [x2(ratio(t["fp32"].get(key), ms))]
        rows.append(row)
    cols = "stage|GFLOP:" + "".join(
        f"|{k} ms:|{k} GFLOPS:|of {k} GEMM:"
        + ("" if k == "fp32" else f"|{k} speed-up:")
        for k in modes
    )
    return md(cols, rows)


def bench_run(res, d):
    b = res.get("bench")
    if not b:
        return None
    control = load_control(res)
    drift = x2(control) if control else "n/a (different files)"
    row = (
        f1(b.get("seconds", 0) / 60),
        f1(b.get("load_before"), 2),
        f1(b.get("load_after"), 2),
    )
    cols = (
        "bench run, min:|load before:|load after:|criterion time per full-size bench:"
    )
    cols += "|point head fp32 ÷ int8 (the same file: the load's drift):"
    secs = b.get("bench_secs", res["args"]["bench_secs"])
    return md(cols, [(*row, f"{secs} s", drift)])


def criterion(res, d):
    b = res.get("bench")
    if not b:
        return None
    groups, rows = b.get("groups", {}), []
    for key in (*MODES, "tiny"):
        if key == "tiny" and groups.get("tiny") == groups.get("fp32"):
            continue
        for name, x in b.get(key, {}).get("benches", {}).items():
            if x:
                ci = " – ".join(f1(v, 2) for v in x["median_ci_ms"])
                med, n = f1(x["median_ms"], 2), x["iterations"] or "n/a"
                rows.append((groups.get(key), BENCHES[name], med, ci, n))
    return md("model|bench|median ms:|95% CI ms|iterations:", rows)


GEMM_WHEN = {"start": "before the bench", "end": "after the PyTorch run"}


def gemm(res, d):
    merged: dict[str, list[dict]] = {}
    loads: dict[str, float] = {}
    for r in res.get("gemm", {}).get("runs", []):
        shapes = merged.setdefault(r["when"], [])
        loads.setdefault(r["when"], r["load"])
        for i, sh in enumerate(r["shapes"]):
            if i == len(shapes):
                shapes.append({})
            shapes[i].update(sh)
    if not merged:
        return None
    modes = [k for k in MODES if any(k in sh for s in merged.values() for sh in s)]

    def cells(x):
        best = f"{f1(x['gflops'])} ({f1(x.get('best_gflops'))})" if x else "n/a"
        return [f1(x["median_s"] * 1e3) if x else "n/a", best]

    rows = []
    for when, shapes in merged.items():
        for sh in shapes:
            a = sh.get("fp32")
            row = [
                GEMM_WHEN.get(when, when),
                f1(loads[when], 2),
                f"{sh['m']}×{sh['k']}×{sh['n']}",
            ]
            for k in modes:
                x = sh.get(k)
                row += cells(x) + (
                    []
                    if k == "fp32"
                    else [x2(ratio(x and x["gflops"], a and a["gflops"]))]
                )
            rows.append(row)
    unit = {"fp32": "GFLOPS", "int8": "GOPS", "bf16": "GFLOPS"}
    cols = "when|load:|M×K×N" + "".join(
        f"|{k} ms:|{k} {unit[k]} (best):" + ("" if k == "fp32" else f"|{k} ÷ fp32:")
        for k in modes
    )
    return md(cols, rows)


def read(res, d):
    """The memory read rate (a `ReduceSum` the size of a camera cache) of each GEMM run."""
    rows = [
        (GEMM_WHEN.get(r["when"], r["when"]), f1(r["load"], 2), f1(x["bytes"] / 1e6, 0))
        + (f1(x["median_s"] * 1e3), f1(x["gbps"]))
        for r in res.get("gemm", {}).get("runs", [])
        if (x := r.get("read"))
    ]
    return md("when|load:|MB read:|ms:|GB/s:", rows) if rows else None


def torch_loop(key: str):
    """The table of the PyTorch loop `key` (derived.TORCH_LOOPS: fp32, bf16 autocast, each
    also compiled)."""
    return lambda res, d: torch_table(res, key)


def torch_table(res, key):
    t = res.get(key)
    if not t or "skipped" in t:
        return None
    seed, ws = t["weights"].split(":")[-1].split()[0], t.get("window_seconds") or []
    model = f"`randomize(WinT3R({res['config']['name'].upper()}), {seed})`"
    frames = f"{t['frames']} random frames of {t['width']}×{t['height']}: "
    frames += f"{t['windows']} windows, {t['encoder_calls_frames']} frame encodings"
    rows = [
        (
            "run",
            f"`reference.run_torch`, {model}, PyTorch {t['torch']}, {t['threads']} threads",
        ),
        ("frames", frames),
        ("warm-up call", f"{t['warmup_frames']} frames, {f1(t['warmup_seconds'])} s"),
        (
            "load average",
            f"{f1(t['load_before'], 2)} before, {f1(t['load_after'], 2)} after",
        ),
        ("peak RSS", f"{f1(t['peak_rss_gib'])} GiB"),
        (
            "wall",
            f"{f1(t['seconds'], 0)} s, the pauses for the interleaved streams left out",
        ),
    ]
    if ws:
        per = f"{t['seconds_per_frame']:.2f} = (median window × {t['windows']} + the final "
        per += f"pass) ÷ {t['frames']}; the mean, wall ÷ frames: {t['seconds_per_frame_mean']:.2f}"
        rows += [
            (
                "window s (min / median / max)",
                f"{min(ws):.1f} / {statistics.median(ws):.1f} / {max(ws):.1f}",
            ),
            ("final pool pass and merge", f"{t['after_windows_seconds']:.1f} s"),
            ("s per frame", per),
        ]
    if any((t.get("interleaved") or {}).values()):
        every = f"every {t['interleave_every']} windows, paused {f1(t['paused_seconds'], 0)} s"
        rows.append(("interleaved streams", every))
    if t.get("autocast"):
        rows.append(("precision", '`torch.autocast("cpu", dtype=torch.bfloat16)`'))
        rows.append(("patch needed", t["patch"]))
    if t.get("compile"):
        rows.append(("compiled", t["compile"]))
        rows.append(("compile (the warm-up call)", f"{f1(t['warmup_seconds'], 0)} s"))
    for r in t.get("deviation") or []:
        rel = f", {r['rel']:.1e} of fp32's largest" if r["rel"] is not None else ""
        rows.append(
            (
                f"against the fp32 loop: {r['output']}",
                f"max abs {r['max_abs']:.2e}{rel}",
            )
        )
    return md("|", rows)


def interleaved_runs(res, d):
    chunks = (res.get("torch") or {}).get("interleaved") or {}
    if not any(chunks.values()):
        return None
    rows = [
        [pause[0]["after_window"], f"{pause[0]['loadavg']:.2f}"]
        + [" / ".join(f"{x / 1e3:.2f}" for x in c["ms_per_frame"]) for c in pause]
        for pause in zip(*chunks.values(), strict=True)  # every pause streams each mode
    ]
    return md(
        "after PyTorch window:|load:|" + "|".join(MODE_LABEL[k] for k in chunks), rows
    )


def vs_torch(res, d):
    t, loops = res.get("torch"), torch_loops(res)
    if not t or "torch" not in loops:
        return None
    rows = [
        (
            f"{TORCH_LOOPS[k]} ({res[k]['frames']} frames, {f1(res[k]['seconds'], 0)} s)",
            tpl,
        )
        for k, tpl in loops.items()
    ]
    for loop in loops:
        for k, il in interleaved(res, loop).items():
            label = f"Rust {MODE_LABEL[k]}, streamed between the {TORCH_LOOPS[loop]} windows "
            rows.append((label + f"(median of {il['windows']})", il["ms"] / 1e3))
    for k in MODES:
        if d["times"][k].get("frame"):
            rows.append(
                (
                    f"Rust {MODE_LABEL[k]}, criterion steady state",
                    d["times"][k]["frame"] / 1e3,
                )
            )
    for k, r in (res.get("rss") or {}).items():
        run = r["run"]
        # `--outputs run` needs no point map, so the runtime runs no point head.
        skip = (
            ", no point head"
            if run.get("stage_seconds", {}).get("point_head") == 0
            else ""
        )
        label = f"Rust {MODE_LABEL[k]} `wint3r reconstruct`, {run['frames']} frames with load "
        label += f"and end padding ({f1(run['wall_seconds'], 0)} s){skip}"
        rows.append((label, run["wall_seconds"] / run["frames"]))
    cols = "|s/frame:|" + "|".join(f"vs {TORCH_LOOPS[k]}:" for k in loops)
    if len(loops) == 1:
        cols = "|s/frame:|vs PyTorch:"
    return md(
        cols,
        [(lb, f1(s, 2), *(x2(tpl / s) for tpl in loops.values())) for lb, s in rows],
    )


def memory(res, d):
    rss, rows = res.get("rss"), []
    for k, r in (rss or {}).items():
        run, st = r["run"], r["run"]["stage_seconds"]
        other = (
            ", ".join(f"{n} {v:.2f}" for n, v in st.items() if n not in STAGES) or "–"
        )
        row = [
            res["env"]["models"][k],
            size(r["model_bytes"]),
            size(r["max_rss_kib"] * 1024),
        ]
        row += [run["frames"], run["windows"], f1(run["wall_seconds"])]
        rows.append(row + [f1(st.get(s), 2) for s in STAGES] + [other])
    cols = "model|files:|peak RSS:|frames:|windows:|wall s:|encoder s:|decoder s:"
    return (
        md(cols + "|point head s:|camera head s:|other stages", rows) if rows else None
    )


def soak(res, d):
    s = res.get("soak")
    if not s or not s.get("rss_at_kib"):
        return None
    layers, heads, dim = s["cache_layers"], s["cache_heads"], s["cache_head_dim"]
    slot, kib = (
        2 * layers * heads * dim * 4,
        (s["rss_end_kib"] - s["rss_at_kib"]) / (s["frames"] - s["at"]),
    )
    by_frame = s["samples"][:: max(1, len(s["samples"]) // 10)]
    stream = f"{s['frames']:,} generated frames of {s['width']}×{s['height']}, `{s['models']}`"
    per_slot = (
        f"2 × {layers} layers × {heads} heads × {dim} head_dim × 4 B = {slot:,} B "
    )
    per_slot += (
        f"(Rust: {s['cache_bytes_per_slot']:,}); 2 a frame: {2 * slot / 1024:.1f} KiB"
    )
    end = f"{s['cache_slots']:,} slots, {s['cache_bytes'] / 2**20:.1f} MiB allocated"
    rss = f"{s['rss_at_kib'] / 1024:.1f} MiB / {s['rss_end_kib'] / 1024:.1f} MiB"
    rows = [
        ("stream", f"{stream}, {f1(s['wall_seconds'], 0)} s"),
        (f"VmRSS at frame {s['at']} / {s['frames']}", rss),
        ("growth", f"{kib:.1f} KiB/frame = {kib * 1024 / 1e6:.4f} MB/frame"),
        ("camera cache per slot", per_slot),
        (
            "camera cache share of the growth",
            pct(2 * slot / 1024 / kib if kib > 0 else None),
        ),
        ("cache at the end", end),
        (
            "VmRSS (MiB) by frame",
            ", ".join(f"{x['frames']}: {x['rss_kib'] / 1024:.1f}" for x in by_frame),
        ),
    ]
    return md("|", rows)


SOAK_COLS = ("ms_per_frame", "camera_head_ms_per_frame", "other_graphs_ms_per_frame")


def soak_blocks(res, d):
    blocks = (res.get("soak") or {}).get("blocks") or []
    if len(blocks) < 2:
        return None
    out, a, z = "outside_graphs_ms_per_frame", blocks[0], blocks[-1]
    rows = [
        (
            f"{b['first_frame']:,}–{b['first_frame'] + b['frames']:,}",
            *(f"{b[k]:.2f}" for k in SOAK_COLS),
        )
        + (f"{b[out]:.3f}", f"{b['cache_slots']:,}")
        for b in blocks
    ]
    rows.append(
        ("**last ÷ first**", *(x2(ratio(z[k], a[k])) for k in (*SOAK_COLS, out)), "")
    )
    # The camera head against the mean cached slots of a block (two slots a frame).
    slots = [b["cache_slots"] - b["frames"] for b in blocks]
    slope = (z[SOAK_COLS[1]] - a[SOAK_COLS[1]]) / max(slots[-1] - slots[0], 1) * 1000
    rows.append(("**per 1,000 more cached slots**", "", f"{slope:+.2f}", "", "", ""))
    cols = "frames|ms/frame:|camera head:|other graphs:|outside graphs:|cache slots at the end:"
    return md(cols, rows)


def cache(res, d):
    """The camera head's growth with its cache, against one read of the cache."""
    cfg, bw, rows = res["config"], read_rate(res), []
    for k in MODES:
        t = d["times"][k]
        for pool, key in CAM_POOLS.items():
            if not (t.get("camera_head") and (ms := t.get(key))):
                continue
            kv, grown = cache_bytes(cfg, pool), ms - t["camera_head"]
            extra = kv - cache_bytes(cfg, 8)
            rate = extra / (grown / 1e3) / 1e9 if pool != 8 and grown > 0 else None
            row = (
                MODE_LABEL[k],
                f"{pool:,}",
                f1(kv / 1e6),
                f1(ms),
                "" if pool == 8 else f"{grown:+,.1f}",
            )
            row += (f1(rate) if rate else "", pct(rate / bw, 0) if rate and bw else "")
            rows.append(row + (f1(kv / (bw * 1e9) * 1e3, 0) if bw else "n/a",))
    cols = "mode|pool:|cache MB (f32 keys, values):|head ms:|over pool 8, ms:"
    cols += f"|extra bytes ÷ that, GB/s:|of the read rate ({f1(bw)} GB/s):|the cache's read alone, ms:"
    return md(cols, rows) if rows else None


def camera_ops(res, d):
    """The camera head's growth from pool 8 to 4096 by op type (its two profiles)."""
    cam = [
        p
        for p in res.get("profile", {}).get("profiles", [])
        if p["graph"] == "camera_head" and "camera head" in p["why"]
    ]
    if len(cam) != 2:
        return None
    a, b = ({o["op"]: o["ms_per_run"] for o in p["ops"]} for p in cam)
    grown = sorted(
        ((b.get(k, 0) - a.get(k, 0), k) for k in set(a) | set(b)), reverse=True
    )
    rows = [
        (k, f1(a.get(k, 0.0)), f1(b.get(k, 0.0)), f"{g:+,.1f}") for g, k in grown[:5]
    ]
    whole = [p["model_run_ms"] for p in cam]
    rows.append(
        (
            "**the profiled run**",
            f1(whole[0]),
            f1(whole[1]),
            f"{whole[1] - whole[0]:+,.1f}",
        )
    )
    return md(
        f"op type|pool {cam[0]['pool']} ms:|pool {cam[1]['pool']} ms:|growth ms:", rows
    )


OPEN_RUNS = {
    "first": "first (cache empty)",
    "later": "later (from the cache)",
    "no_cache": "`--no-cache`",
}


def first_frame(res, d):
    runs = res.get("open")
    if not runs:
        return None

    def secs(t):
        return f1(t, 2)

    def rss(kib):
        return size(kib * 1024)

    rows = []
    for k, r in runs.items():
        model = res["env"]["models"][k]
        for name, label in OPEN_RUNS.items():
            if not (x := r.get(name)):
                continue
            h, graphs = x.get("hash") or {}, x.get("graphs") or {}
            hits = sum(g.get("cache") == "hit" for g in graphs.values())
            saved = sum(bool(g.get("written")) for g in graphs.values())
            ov = sum(g.get("cache") == "openvino" for g in graphs.values())
            cached = f"{hits} of {len(graphs)}" + (f", {saved} saved" if saved else "")
            if ov:
                cached = f"OpenVINO's own, {ov} of {len(graphs)}"
            elif k == "bf16":
                cached = "none: OpenVINO compiles each graph at open"
            check = (
                f"{h.get('mode', '?').replace('_', ' ')}: {h.get('hashed', 0)} hashed, "
            )
            check += f"{h.get('remembered', 0)} remembered"
            times = [median_range(x, c, secs) for c in ("open_s", "sessions_s")]
            last = [
                median_range(x, "first_frame_s", secs),
                median_range(x, "max_rss_kib", rss),
            ]
            rows.append((model, label, *times, check, *last, cached))
        first, later = r.get("first", {}), r.get("later", {})
        if first.get("open_s") and later.get("open_s") is not None:
            cols = ("open_s", "sessions_s", "first_frame_s", "max_rss_kib")
            q = [x2(ratio(later[c], first[c])) for c in cols]
            rows.append((model, "**later ÷ first**", q[0], q[1], "", q[2], q[3], ""))
    cols = "model|run|open s:|sessions s:|sha256 check|first frame s:|peak RSS:"
    return md(cols + "|graphs from the cache", rows)


def orchestration(res, d):
    orch, rss, rows = orchestration_shares(res), res.get("rss") or {}, []
    if not orch:
        return None
    for k in (k for k in MODES if k in orch or k in rss):
        o, r = orch.get(k), rss.get(k)
        share = (
            (f"{o['percent']:.3f}%", f"{o['frames']} frames, {o['seconds']:.1f} s")
            if o
            else ("n/a", "")
        )
        inside = (
            sum(r["run"]["stage_seconds"].get(s, 0.0) for s in STAGES) if r else None
        )
        wall = r["run"]["wall_seconds"] if r else None
        out = pct(1 - inside / wall, 2) if r else "n/a"
        rows.append((res["env"]["models"][k], *share, f1(inside), f1(wall), out))
    cols = "model|bench: orchestration share:|of a stream of"
    return md(
        cols + "|`wint3r reconstruct`: in the graphs, s:|wall s:|outside the graphs:",
        rows,
    )


def lower_res(res, d):
    rows = []
    for k, runs in (res.get("size") or {}).items():
        base = next((r for r in runs if r["size"] == 512), {})
        for r in runs:
            (w, h), st, b = (
                r["model_size"],
                r["stage_seconds"],
                base.get("stage_seconds", {}),
            )
            row = [MODE_LABEL[k], r["size"], f"{w}×{h}", f"{w * h:,}"]
            row += [f"{r['graph_seconds'] / max(r['frames'], 1):.2f} s"]
            row += [x2(ratio(base.get("graph_seconds"), r["graph_seconds"]))]
            row += [x2(ratio(b.get(g), st.get(g))) for g in STAGES]
            rows.append(row + [f"{r['wall_seconds']:.1f} s", f"{r['load']:.1f}"])
    cols = "mode|`--size`:|model image|pixels:|graph time per frame:|speed-up vs 512:|"
    return (
        md(cols + "|".join(f"{g}:" for g in STAGES) + "|wall:|load:", rows)
        if rows
        else None
    )


def levers(res, d):
    rows = []
    opt = res.get("levers", {}).get("optimizer")
    if opt:
        med = {k: f"{v * 1e3:,.0f} ms" for k, v in opt["median_s"].items()}
        changes = ", ".join(f"{k} {a} → {b}" for k, (a, b) in opt["op_changes"].items())
        got = f"nodes changed: {changes or 'none'}; {opt['repeats']} interleaved runs at load "
        got += f"{opt['load']:.1f}: {med['exported']} exported, {med['optimized']} optimized, "
        got += f"max \\|difference\\| {opt['max_abs_diff']:.1e}"
        gain = "no gain" if opt["ratio"] > 0.98 else f"{1 / opt['ratio']:.2f}× faster"
        lever = (
            f"ONNX Runtime's transformer optimizer (`vit`) on the fp32 `{opt['graph']}`"
        )
        rows.append((lever, got, f"{opt['ratio']:.3f}× the time: {gain}"))
    orch = orchestration_shares(res)
    if orch:
        worst = f"at most {max(o['percent'] for o in orch.values()):.2f}% of wall time"
        lever = "preallocated, reused output buffers (I/O binding)"
        rows.append(
            (lever, "every output copy is inside the orchestration share", worst)
        )
    lost, frame = d["lost_ms_per_frame_fp32"], d["times"]["fp32"].get("frame")
    if lost and frame:
        below = {s: v for s, v in lost.items() if v > 0}
        got = "at most the time the stages spend below the GEMM rate: "
        got += (
            ", ".join(f"{s} {v:,.0f} ms" for s, v in below.items()) or "none"
        ) + " per frame"
        gain = f"at most {pct(sum(below.values()) / frame)} of the {frame / 1e3:.2f} s steady state"
        rows.append(("encoding the next frames while the decoder runs", got, gain))
    return md("lever|measured|gain", rows) if rows else None


def coverage(res, d):
    rows = [
        (
            r["graph"],
            f"`{r.get('scheme', 'fp32' if r['graph'] == 'point_head' else 'dynamic')}`",
        )
        + (r["quantized"], r["float_matmul"], r["float_matmul_on_weights"])
        + (f"{r.get('conv_int8', 0)} / {r['conv']}",)
        + (f"{r['bytes_int8'] / 2**20:,.0f} / {r['bytes_fp32'] / 2**20:,.0f} MiB",)
        for r in res.get("coverage") or []
    ]
    cols = "graph|scheme|quantized MatMuls:|float MatMuls:|of them on constant weights:"
    return md(cols + "|convs int8 / float:|file int8 / fp32:", rows) if rows else None


def verify(mode):
    def table(res, d):
        ver = res.get("verify", {}).get(mode)
        if not ver:
            return None
        rows = [
            (k, f"{rel:.2e}", where)
            for k, (rel, where) in deviation(ver["rows"]).items()
        ]
        return md(
            "output|max relative error (max \\|Δ\\| / max \\|ref\\|):|where", rows
        )

    return table


# The mix step's timed runs besides the modes (steps/mix.py), by results key.
MIX_RUNS = {
    "int8_openvino": "int8 on the OpenVINO build",
    "mixed": "**a precision per graph**",
}


def mix_label(mode: str) -> str:
    return MODE_LABEL.get(mode, mode)


def mixed(res, d):
    """The mix chosen by measuring beside the single modes, streamed in the same rounds: per
    graph its mode (a single mode's own for the others), the bench's prediction, the streamed
    time and the points' deviation from fp32."""
    m = res.get("mix")
    if not m:
        return None
    if "skipped" in m:
        return md("|", [("not measured", m["skipped"])])
    streams, chosen = m.get("streams") or {}, m.get("chosen")
    if chosen is None:
        whole = sum(t.get("role", "candidate") == "candidate" for t in m["tries"])
        return md(
            "|",
            [
                (
                    "no choice",
                    f"none of the {whole} mixes verified whole kept the points "
                    + f"within {m['limit']:.0e}",
                )
            ],
        )
    times = m["stages_ms"]
    dev = {k: points_deviation(res, k) for k in MODES}
    tried = {tuple(t["choice"].values()): t for t in m["tries"]}
    t32 = (streams.get("fp32") or {}).get("ms_per_frame")
    rows = []
    for k, run in streams.items():
        if k == "loads":
            continue
        if k == "mixed":
            per = chosen
        elif k == "int8_openvino":
            per = dict.fromkeys(STAGES, "int8")
        else:
            per = dict.fromkeys(STAGES, k)
        cfg = res["config"]
        pred = sum(times[per[s]][s] * per_frame(cfg, s) for s in STAGES)
        if k == "mixed":
            p = tried.get(tuple(chosen.values()), {}).get("points")
        else:
            p = (dev.get(k) or (None,))[0] if k in MODES else None
        lo, hi = run["range_ms"]
        rows.append(
            (
                MIX_RUNS.get(k) or MODE_LABEL[k],
                *(mix_label(per[s]) for s in STAGES),
                f1(pred / 1e3, 2),
                f"{run['ms_per_frame'] / 1e3:.2f} ({lo / 1e3:.2f}–{hi / 1e3:.2f}, {run['windows']} windows)",
                x2(ratio(t32, run["ms_per_frame"])),
                "" if p is None else f"{p:.2e}",
            )
        )
    loads = [x for x in streams.get("loads") or [] if x is not None]
    cols = "run|encoder|decoder step|point head|camera head|predicted s/frame (bench):"
    cols += "|streamed s/frame:|vs fp32 streamed:|points vs fp32 (max rel.):"
    lines = md(cols, rows)
    if loads:
        lines.append("")
        lines.append(
            f"Load average before the streams: {min(loads):.2f}–{max(loads):.2f}."
        )
    return lines


def mix_tries(res, d):
    """Each mix the step verified, in the order run: a probe (fp32 but one graph: that graph's
    share of the deviation) or a candidate (predicted within the target from its graphs'
    shares), and whether it kept the target."""
    m = res.get("mix")
    if not m or "skipped" in m or not m.get("tries"):
        return None
    rows = [
        (
            t.get("role", "candidate"),
            *(mix_label(t["choice"][s]) for s in STAGES),
            f1(t["predicted_ms"] / 1e3, 2),
            "" if t.get("predicted_points") is None else f"{t['predicted_points']:.2e}",
            "" if t["points"] is None else f"{t['points']:.2e}",
            t["where"] or "",
            "**yes**" if t["within"] else "no",
        )
        for t in m["tries"]
    ]
    cols = "run|encoder|decoder step|point head|camera head|predicted s/frame:"
    cols += "|predicted points (sum of shares):|points vs fp32:|where"
    return md(cols + f"|within {m['limit']:.0e}", rows)


# The outputs each stage is judged by (wint3r_export.quant_study.JUDGED).
QUANT_JUDGED = {
    "encoder": ("tokens",),
    "decoder_step": ("state_out", "feat_final", "feat_global", "camera"),
    "point_head": ("points", "conf"),
    "camera_head": ("poses", "present_keys", "present_values"),
}


def quant(res, d):
    q = res.get("quant")
    if not q:
        return None
    rows = []
    for graph, st in q["stages"].items():
        base = st["schemes"]["fp32"]["median_s"]
        for scheme, r in st["schemes"].items():
            dev = r["deviation"]
            worst = [
                max(x[k] for o, x in dev[seq].items() if o in QUANT_JUDGED[graph])
                for seq, k in (("room", "max"), ("random", "max"), ("room", "median"))
            ]
            kept = "**kept**" if q.get("chosen", {}).get(graph) == scheme else ""
            row = (f"{graph} ({st['calls']})", f"`{scheme}`", f1(r["median_s"] * 1e3))
            row += (x2(base / r["median_s"]), *(f"{w:.1e}" for w in worst))
            rows.append(row + (f"{r['bytes'] / 2**20:,.0f}", kept))
    cols = (
        "stage|scheme|ms:|speed-up:|max rel, room:|max rel, random:|median rel, room:"
    )
    return md(cols + "|file MiB:|kept", rows)


def quant_e2e(res, d):
    e2e = (res.get("quant") or {}).get("end_to_end")
    if not e2e:
        return None
    confident = all("points_confident" in r["room"] for r in e2e.values())
    rows = []
    for name, r in e2e.items():
        for seq in ("room", "random"):
            x = r[seq]
            cells = [
                f"{x[k]['max']:.1e} / {x[k]['median']:.1e}"
                for k in ("points", "conf", "poses")
            ]
            if confident:
                cells.insert(1, f"{x['points_confident']['max']:.1e}")
            rows.append((name, seq, *cells, "yes" if x["same_slots"] else "no"))
    half = "|points max, confident half:" if confident else ""
    return md(
        f"recipe|sequence|points max / median{half}|confidence max / median|poses max / median|same slots",
        rows,
    )


def ladder(res, d):
    q = res.get("quant") or {}
    a, e2e = q.get("accurate"), q.get("end_to_end", {})
    if not a:
        return None
    rows = []
    for name, r in a["rungs"].items():
        recipe, seqs = e2e[name]["recipe"], (e2e[name][k] for k in ("room", "random"))
        half = max(
            (s.get("points_confident", {}).get("max", 0.0) for s in seqs), default=0.0
        )
        row = (f"**{name}**" if name == a["name"] else name, f"`{recipe['encoder']}`")
        row += (f"`{recipe['decoder_step']}`", f1(r["window_s"], 2), x2(r["speedup"]))
        rows.append(
            row + (f"{r['points']:.1e}", f"{half:.1e}", "yes" if r["within"] else "no")
        )
    cols = "rung|encoder|decoder_step|window s:|speed-up vs fp32:|points max:|confident half:"
    return md(cols + f"|within {a['bound']:.0e}", rows)


def attention(res, d):
    rows = []
    for label, a in ((res.get("quant") or {}).get("attention") or {}).items():
        base = a["variants"]["fp32 MultiHeadAttention"]["median_s"]
        for name, r in a["variants"].items():
            what = f"{label}: {a['batch']} × {a['tokens']} tokens, {a['heads']} heads"
            dev = (f"{r['deviation']['max']:.1e}", f"{r['deviation']['median']:.1e}")
            rows.append(
                (what, name, f1(r["median_s"] * 1e3), x2(base / r["median_s"]), *dev)
            )
    cols = "attention|variant|ms:|vs fp32 MultiHeadAttention:|max rel:|median rel:"
    return md(cols, rows) if rows else None


def paired(runs: dict, k: str) -> str:
    """The median of each round's int8 ÷ fp32 (both ran in every round, one after the other,
    so a round's ratio is free of the drift between rounds), with their range."""
    a = runs["bf16"].get("samples") or [runs["bf16"]]
    b = runs["bf16_int8w"].get("samples") or [runs["bf16_int8w"]]
    got = [
        ratio(y[k], x[k])
        for x, y in zip(a, b, strict=False)
        if x.get(k) and y.get(k) is not None
    ]
    if len(got) < 2:
        return x2(got[0]) if got else "n/a"
    return f"{x2(statistics.median(got))} ({f1(min(got), 2)}–{f1(max(got), 2)})"


WEIGHTS_TIMED = ("open_s", "first_frame_s", "stage_s_per_frame", "max_rss_kib")


def weights(res, d):
    w = res.get("weights")
    if not w:
        return None
    runs, labels = (
        w["runs"],
        {"bf16": "fp32 (as exported)", "bf16_int8w": "int8, a scale per column"},
    )

    def show(c):
        return (
            (lambda kib: f1(kib / 2**20, 2))
            if c == "max_rss_kib"
            else (lambda t: f1(t, 2))
        )

    rows = [
        (
            labels[k],
            size(w["bytes"][k]),
            *(median_range(runs[k], c, show(c)) for c in WEIGHTS_TIMED),
        )
        for k in labels
    ]
    files = x2(w["bytes"]["bf16_int8w"] / w["bytes"]["bf16"])
    rows.append(
        ("int8 ÷ fp32, per round", files, *(paired(runs, c) for c in WEIGHTS_TIMED))
    )
    return md(
        "weights|files:|open s:|first frame s:|graphs s per frame:|peak RSS GiB:", rows
    )


def weights_verify(res, d):
    ver = (res.get("weights") or {}).get("verify") or {}
    if not (ver.get("bf16") and ver.get("bf16_int8w")):
        return None
    fp, q = deviation(ver["bf16"]["rows"]), deviation(ver["bf16_int8w"]["rows"])
    rows = [
        (n, f"{fp[n][0]:.2e}", f"{q[n][0]:.2e}", x2(ratio(q[n][0], fp[n][0])))
        for n in q
        if n in fp
    ]
    return md("output|fp32 weights:|int8 weights:|int8 ÷ fp32:", rows)


def scores(label: str, x: dict, full: bool = True) -> list:
    """A `wint3r eval` against fp32's run (steps accuracy and weights) as a row."""
    dep = x["depth"] or {}
    nan = float("nan")
    row = [label, f"{x['ate_rmse']:.3g}"] + ([f"{x['extent']:.3g}"] if full else [])
    row += [
        f"{x['scale']:.4f}",
        f"{x['rpe_trans_rmse']:.3g}",
        f"{x['rpe_rot_deg_rmse']:.3g}",
    ]
    row += [f"{dep.get('abs_rel', nan):.3g}"] + (
        [f"{dep.get('delta_1_25', nan):.4f}"] if full else []
    )
    return row + ["–" if x["accuracy"] is None else f"{x['accuracy']:.3g}"]


def weights_room(res, d):
    w = res.get("weights") or {}
    room, acc = w.get("room"), (res.get("accuracy") or {}).get("bf16")
    if not room:
        return None
    rows = (
        [scores(f"fp32 (`{w['dirs']['bf16']}`, the accuracy step's run)", acc, False)]
        if acc
        else []
    )
    rows.append(scores(f"int8 (`{w['dirs']['bf16_int8w']}`)", room, False))
    cols = "weights|ATE rmse:|Sim(3) scale:|RPE trans rmse:|RPE rot rmse (deg):"
    return md(cols + "|depth Abs Rel:|cloud accuracy:", rows)


def accuracy(res, d):
    acc = res.get("accuracy")
    if not acc:
        return None
    cols = "mode|ATE rmse:|(fp32 extent):|Sim(3) scale:|RPE trans rmse:|RPE rot rmse (deg):"
    return md(
        cols + "|depth Abs Rel:|δ < 1.25:|cloud accuracy:",
        [scores(MODE_LABEL[k], a) for k, a in acc.items()],
    )


OV_BASE = "2025.4.1 opset18"
OV_GRAPH = {
    "opset18": "opset 18 (the OpenVINO export's)",
    "opset23": "opset 23 (the CPU provider's)",
}


def med_range(xs: list[float], nd: int = 2, unit: str = "") -> str:
    if len(xs) < 2:
        return f1(xs[0], nd, unit) if xs else "n/a"
    return (
        f"{f1(statistics.median(xs), nd, unit)} ({f1(min(xs), nd)}–{f1(max(xs), nd)})"
    )


def ov_kernels(res, d):
    o = res.get("openvino")
    if not o:
        return None
    terms = flop_terms(res["config"], HEIGHT, WIDTH)["decoder_step"]
    att_fl = sum(t[2] for t in terms if "QKᵀ" in t[0])
    lin_fl = sum(t[2] for t in terms) - att_fl
    rows = []
    for k in o["variants"]:
        got = [r[k] for r in o["rounds"] if k in r]
        if not got:
            continue
        lin, att = (
            statistics.median(s[c] for s in got) for c in ("linear_ms", "attention_ms")
        )
        other = statistics.median(sum(s["other_ms"].values()) for s in got)
        vs = [
            statistics.median(r[OV_BASE]["run_s"]) / statistics.median(r[k]["run_s"])
            for r in o["rounds"]
            if k in r and OV_BASE in r
        ]
        first = got[0]
        total, found = (
            sum(first["attentions"].values()),
            sum(first["attention_types"].values()),
        )
        where = [f"{n} in `{t}`" for t, n in sorted(first["attention_types"].items())]
        where += [f"{total - found} not found"] if found < total else []
        version, graph = k.split(" ", 1)
        read_as = ", ".join(
            f"{n} `{t}`" for t, n in sorted(first["attentions"].items())
        )
        row = [
            version,
            OV_GRAPH.get(graph, graph),
            read_as or "none",
            ", ".join(where) or "none",
        ]
        row += [
            sum(s["sdpa_layers"] for s in got),
            med_range([s["compile_s"] for s in got], 1),
        ]
        row += [med_range([statistics.median(s["run_s"]) for s in got])]
        row += ["1.00×" if k == OV_BASE else med_range(vs, 2, "×")]
        row += [
            f"{lin:,.0f} ({lin_fl / lin / 1e6:,.0f})",
            f"{att:,.0f} ({att_fl / att / 1e6:,.0f})",
        ]
        row += [f"{other:,.0f}", pct(att / (lin + att + other), 0)]
        rows.append(row + [pct(att_fl / att / (lin_fl / lin), 0)])
    cols = (
        "OpenVINO|graph|attentions read as|compiled into|SDPA layers:|compile s:|run s:"
    )
    cols += "|speed vs 2025.4, opset 18:|linear ms (GFLOPS):|attention ms (GFLOPS):|other ms:"
    return md(cols + "|attention share:|attention rate ÷ linear:", rows)


def profiles(res, d):
    rows = []
    for p in res.get("profile", {}).get("profiles", []):
        name = f"**`{p['model_dir'].rpartition('/')[2]}/{p['graph']}`"
        name += f"{' pool ' + str(p['pool']) if p['graph'] == 'camera_head' else ''}**: {p['why']}"
        run = f"{f1(p['model_run_ms'])} per run ({f1(p['node_ms_per_run'])} in kernels)"
        model = flops(res["config"], HEIGHT, WIDTH, p["pool"])[p["graph"]] / 1e9
        fl = f"{f1(sum(o['gflop_per_run'] for o in p['ops']))} (formulas: {f1(model)})"
        rows.append((name, run, "", "", fl, ""))
        for o in p["ops"][:12]:
            gf = (
                f1(o["gflop_per_run"]) if o["gflop_per_run"] else "–",
                f1(o["gflops"]) if o["gflops"] else "–",
            )
            rows.append(
                (
                    o["op"],
                    f1(o["ms_per_run"]),
                    pct(o["share"]),
                    f1(o["nodes_per_run"], 0),
                    *gf,
                )
            )
        if rest := p["ops"][12:]:
            ms, sh = sum(o["ms_per_run"] for o in rest), sum(o["share"] for o in rest)
            rows.append((f"{len(rest)} other op types", f1(ms), pct(sh), "", "", ""))
    return (
        md("op type|ms/run:|share:|nodes/run:|GFLOP/run:|GFLOPS:", rows)
        if rows
        else None
    )


STAGE_TITLE = {
    "encoder": "encoder, per frame",
    "decoder_step": "decoder step, per window",
    "point_head": "point head, per window",
    "camera_head": "camera head, per window at pool 8",
}


def flop_table(res, d):
    cfg, rows = res["config"], []
    for s, terms in flop_terms(cfg, HEIGHT, WIDTH, 8).items():
        rows.append((f"**{STAGE_TITLE[s]}**", "", f"**{d['flops'][s] / 1e9:,.1f}**"))
        rows += [(label, formula, f"{n / 1e9:,.2f}") for label, formula, n in terms]
    for p in (512, 4096):
        rows.append(
            (
                f"**camera head at pool {p:,}**",
                "",
                f"**{d['flops_cam'][p] / 1e9:,.2f}**",
            )
        )
    per = f"encoder + (decoder + point head + camera head) ÷ {cfg['window_size'] // cfg['window_stride']}"
    rows.append(
        ("**steady state, per new frame**", per, f"**{d['flops_frame'] / 1e9:,.1f}**")
    )
    return md("term|formula|GFLOP:", rows)


def symbols(res, d):
    c = res["config"]
    p = c["patch_size"]
    P = (HEIGHT // p) * (WIDTH // p)
    cam = f"{c['cam_dim']}, {c['cam_iters']}, {c['cam_depth']}, 4"
    pts = f"{c['pts_proj_dim']}, {c['pts_upsample']}, {c['pts_res_blocks']}, {c['pts_last_conv']}"
    rows = [
        ("P", f"(H/{p})(W/{p}), tokens per frame", P),
        ("E, L_e", "enc_dim, enc_depth", f"{c['enc_dim']}, {c['enc_depth']}"),
        (
            "D, L_d, S",
            "dec_dim, dec_depth, state_size",
            f"{c['dec_dim']}, {c['dec_depth']}, {c['state_size']}",
        ),
        ("T", "4(1+P), window tokens", 4 * (1 + P)),
        ("r", "mlp_ratio", c["mlp_ratio"]),
        ("C, I, L_c, n", "cam_dim, cam_iters, cam_depth, new camera tokens", cam),
        (
            "Cp, c_k, R, C_l",
            "pts_proj_dim, pts_upsample, pts_res_blocks, pts_last_conv",
            pts,
        ),
        ("n_k", f"(2ᵏ·H/{p})(2ᵏ·W/{p}), pixels at stage k", ""),
        ("F, H×W", "frames per window, the image", f"4, {HEIGHT}×{WIDTH}"),
    ]
    return md("symbol|is|value", rows)


def errors(res, d):
    errs = res.get("errors")
    return md("step|not measured", list(errs.items())) if errs else None


# (name, heading, table), in the order a new section shows them.
TABLES = (
    ("setup", "Setup", setup),
    ("targets", "Targets", targets),
    ("beyond", "Time beyond the GEMM rate", beyond),
    ("paired", "The frame and its GEMM rate, measured together", paired_rate),
    ("work", "PyTorch's work and this runtime's", work),
    ("ceiling", "The int8 ceiling", ceiling),
    ("profile-summary", "The profiles at a glance", profile_summary),
    ("stages", "Milliseconds per stage", stages),
    ("bench-run", "The bench run", bench_run),
    ("criterion", "Criterion's estimates", criterion),
    ("gemm", "GEMM reference (ONNX Runtime, Python)", gemm),
    ("read", "Memory read rate", read),
    ("torch", "PyTorch reference", torch_loop("torch")),
    ("torch-bf16", "PyTorch under bf16 autocast", torch_loop("torch_bf16")),
    ("torch-compile", "PyTorch compiled", torch_loop("torch_compile")),
    (
        "torch-bf16-compile",
        "PyTorch under bf16 autocast, compiled",
        torch_loop("torch_bf16_compile"),
    ),
    (
        "interleaved",
        "Streamed between the PyTorch windows, s per new frame",
        interleaved_runs,
    ),
    ("vs-torch", "Against the PyTorch loop", vs_torch),
    ("memory", "Memory", memory),
    ("soak", "Soak", soak),
    ("soak-blocks", "Time per frame along the soak", soak_blocks),
    ("cache", "Camera head growth with the cache", cache),
    ("camera-ops", "Camera head growth by op type", camera_ops),
    ("first-frame", "Time to the first frame", first_frame),
    ("orchestration", "Orchestration", orchestration),
    ("host", "The CLI's own work outside the graphs", host),
    ("size", "Lower resolution (`--size`)", lower_res),
    ("levers", "Levers measured and not kept", levers),
    ("coverage", "int8", coverage),
    ("verify-int8", "int8 deviation from fp32", verify("int8")),
    ("quant", "int8 recipes per stage", quant),
    ("quant-sequences", "Whole sequences per recipe", quant_e2e),
    ("ladder", "The accurate recipe (`--recipe accurate`)", ladder),
    ("attention", "Attention in int8", attention),
    ("verify-bf16", "OpenVINO bf16 deviation from fp32", verify("bf16")),
    ("mix", "A precision per graph", mixed),
    ("mix-tries", "The mixes tried", mix_tries),
    ("weights", "OpenVINO bf16 with int8 weights", weights),
    ("weights-verify", "int8 weights' deviation from fp32", weights_verify),
    ("weights-room", "int8 weights on the shared room", weights_room),
    ("ov-kernels", "OpenVINO's kernels for the decoder step", ov_kernels),
    ("accuracy", "What the reduced precisions change in the answer", accuracy),
    ("profiles", "Profiles", profiles),
    ("flops", "FLOPs per stage", flop_table),
    ("symbols", "The FLOP model's symbols", symbols),
    ("errors", "Not measured", errors),
)


def render_tables(res: dict, d: dict) -> dict[str, str | None]:
    """Each table's markdown (with its last newline), None where its step has not run."""
    out = {}
    for name, _, fn in TABLES:
        lines = fn(res, d)
        out[name] = "\n".join(lines) + "\n" if lines else None
    return out
