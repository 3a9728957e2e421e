"""Numbers derived from the results, which the tables show beside the measured ones: stage
times, GEMM rates, FLOPs and the time beyond the GEMM rate, the comparison with PyTorch, the
camera cache's read, the deviation per output, and the int8 ceiling."""

from __future__ import annotations

import statistics

from .common import HEIGHT, MODES, STAGES, WIDTH
from .flops import flop_terms, flops, flops_per_frame

POINTS_LIMIT = 5e-2  # target: int8's max relative deviation from fp32 on points
CAM_POOLS = {8: "camera_head", 512: "camera_head_512", 4096: "camera_head_4096"}


def ratio(a, b):
    return a / b if a is not None and b else None


def gemm_rate(res: dict, precision: str, shape_index: int = 0) -> float | None:
    vals = [
        r["shapes"][shape_index][precision]["gflops"]
        for r in res.get("gemm", {}).get("runs", [])
        if len(r["shapes"]) > shape_index and precision in r["shapes"][shape_index]
    ]
    return statistics.median(vals) if vals else None


def stage_times(res: dict, key: str) -> dict[str, float | None]:
    """A mode's criterion medians (ms) by stage; `frame` is the steady state per new frame."""
    b = res.get("bench", {}).get(key, {}).get("benches", {})

    def ms(name):
        return b[name]["median_ms"] if b.get(name) else None

    ss = ms("steady_state_2_frames")
    return {
        "encoder": ms("encoder_frame"),
        "decoder_step": ms("decoder_window"),
        "point_head": ms("point_head_window"),
        "camera_head": ms("camera_head_pool_8"),
        "camera_head_512": ms("camera_head_pool_512"),
        "camera_head_4096": ms("camera_head_pool_4096"),
        "frame": ss / 2 if ss else None,
    }


def paired_shares(res: dict, d: dict, mode: str) -> list[float]:
    """Step paired's rounds of `mode`: each round's frame rate over the GEMM rate measured just
    before it (empty where the step did not run)."""
    rounds = ((res.get("paired") or {}).get("modes") or {}).get(mode) or []
    return [
        d["flops_frame"] / (r["ms_per_frame"] / 1e3) / 1e9 / r["gemm_gflops"]
        for r in rounds
    ]


def fastest_mode(res: dict, modes=MODES) -> str | None:
    """The mode with the fastest steady-state frame in the bench (None: no bench)."""
    frames = {k: f for k in modes if (f := stage_times(res, k).get("frame"))}
    return min(frames, key=frames.get) if frames else None


def derived(res: dict) -> dict:
    cfg = res["config"]
    f = flops(cfg, HEIGHT, WIDTH, 8)
    d = {
        "flops": f,
        "flops_cam": {
            p: flops(cfg, HEIGHT, WIDTH, p)["camera_head"] for p in CAM_POOLS
        },
        "flops_frame": flops_per_frame(cfg, HEIGHT, WIDTH),
        "gemm": {p: gemm_rate(res, p) for p in MODES},
        "times": {k: stage_times(res, k) for k in MODES},
    }
    t32, g32, lost = d["times"]["fp32"], d["gemm"]["fp32"], {}
    if g32 and all(t32.get(s) for s in STAGES):
        for s in STAGES:
            n = per_frame(cfg, s)
            lost[s] = t32[s] * n - f[s] * n / (g32 * 1e9) * 1e3
    d["lost_ms_per_frame_fp32"] = lost
    return d


def per_frame(cfg: dict, stage: str) -> float:
    """A stage's runs per new frame in steady state: the encoder once, the rest once a window."""
    return 1 if stage == "encoder" else 1 / (cfg["window_size"] // cfg["window_stride"])


# The PyTorch loops a run may measure (steps/torch_ref.py), by results key.
TORCH_LOOPS = {
    "torch": "PyTorch fp32",
    "torch_bf16": "PyTorch bf16 autocast",
    "torch_compile": "PyTorch fp32 compiled",
    "torch_bf16_compile": "PyTorch bf16 autocast compiled",
}


def torch_loops(res: dict) -> dict[str, float]:
    """Each PyTorch loop measured, by results key: its s per frame."""
    return {
        k: t["seconds_per_frame"]
        for k in TORCH_LOOPS
        if (t := res.get(k)) and t.get("seconds_per_frame")
    }


def strongest_torch(res: dict) -> str | None:
    """The results key of the fastest PyTorch loop measured (None: none was)."""
    loops = torch_loops(res)
    return min(loops, key=loops.get) if loops else None


def interleaved(res: dict, loop: str = "torch") -> dict[str, dict]:
    """Per mode, the Rust steady windows streamed between the windows of the PyTorch `loop`:
    the median ms per new frame and how many windows it is the median of."""
    out = {}
    for mode, chunks in ((res.get(loop) or {}).get("interleaved") or {}).items():
        ms = [x for c in chunks for x in c["ms_per_frame"]]
        if ms:
            out[mode] = {"ms": statistics.median(ms), "windows": len(ms)}
    return out


def rust_frame_ms(
    res: dict, d: dict, mode: str, loop: str = "torch"
) -> tuple[float | None, str]:
    """A mode's ms per frame for the comparison with the PyTorch `loop`: interleaved with it
    where measured (both saw the same machine), else the criterion steady state."""
    il = interleaved(res, loop).get(mode)
    if il:
        return il["ms"], f"streamed between its windows, median of {il['windows']}"
    return d["times"][mode].get("frame"), "criterion steady state"


def torch_work(res: dict, d: dict) -> float | None:
    """FLOPs per frame of the PyTorch loop: every window encodes its frames, then the decoder
    and the point head (its camera head, < 1%, left out)."""
    t = res.get("torch")
    if not t or not t.get("frames"):
        return None
    f, win = d["flops"], res["config"]["window_size"]
    return (
        t["windows"]
        * (win * f["encoder"] + f["decoder_step"] + f["point_head"])
        / t["frames"]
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


def load_control(res: dict) -> float | None:
    """The point head's fp32 ÷ int8 time where both directories hold the same file: the load
    drift between the two halves of the bench run (1 = none)."""
    sha = res["env"].get("graph_sha256", {})
    a, b = sha.get("fp32", {}).get("point_head"), sha.get("int8", {}).get("point_head")
    if a is None or a != b:
        return None
    return ratio(
        stage_times(res, "fp32")["point_head"], stage_times(res, "int8")["point_head"]
    )


def deviation(rows: list[dict]) -> dict[str, tuple[float, str]]:
    """A verify run's max relative error per output (`points_local (sequence)`,
    `tokens (encoder)`, …) and where: the sequences first."""
    out: dict[str, tuple[float, str]] = {}
    for r in rows:
        if r["output"] == "slots":
            continue
        seq = r["check"].startswith("sequence")
        key = f"{r['output']} ({'sequence' if seq else r['check'].split()[0]})"
        if key not in out or r["rel"] > out[key][0]:
            out[key] = (r["rel"], r["check"])
    return dict(
        sorted(out.items(), key=lambda kv: (not kv[0].endswith("(sequence)"), kv[0]))
    )


def points_deviation(res: dict, key: str) -> tuple[float, str] | None:
    """A mode's largest deviation on points over the sequences of its verify run, and where."""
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
    """A steady-state frame's FLOPs by kind of product, as `flops_per_frame` counts them."""
    out = dict.fromkeys(KINDS, 0.0)
    for stage, terms in flop_terms(cfg, HEIGHT, WIDTH, 8).items():
        for name, _, n in terms:
            if "QKᵀ" in name:
                kind = "attention"
            elif stage == "point_head" or "conv" in name:
                kind = "convolution"
            else:
                kind = "linear"
            out[kind] += n * per_frame(cfg, stage)
    return out


def _best_speedup(rows: dict, base: str, admit) -> tuple[float, str | None]:
    """The largest speed-up over `rows[base]` (median seconds) among the rows whose name
    `admit`s, and that name; 1 and None where none is faster or there is no base."""
    t0 = rows.get(base, {}).get("median_s")
    got = [
        (t0 / r["median_s"], n)
        for n, r in rows.items()
        if t0 and admit(n) and r.get("median_s")
    ]
    return max([(1.0, None), *got], key=lambda t: t[0])


def int8_ceiling(res: dict, d: dict) -> dict | None:
    """A frame with every product in int8 at the best rate the run measured for its kind, and
    no time outside the products: per kind its FLOPs, rate, where the rate comes from and ms;
    and the frame's ms. It bounds what any int8 recipe can reach on this CPU. None without a
    profile of an int8 graph holding both int8 products and attention, or without the fp32
    point head's time."""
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
    att_gain, att_variant = max(
        [(1.0, None)]
        + [
            (g, f"`{n}` on the {size} attention")
            for size, a in res.get("quant", {}).get("attention", {}).items()
            for g, n in [
                _best_speedup(
                    a["variants"],
                    "fp32 MultiHeadAttention",
                    lambda n: n.startswith("int8"),
                )
            ]
            if n
        ],
        key=lambda t: t[0],
    )
    conv_fp32 = d["flops"]["point_head"] / 1e9 / (t_head / 1e3)
    schemes = (
        res.get("quant", {}).get("stages", {}).get("point_head", {}).get("schemes", {})
    )
    conv_gain, conv_scheme = _best_speedup(schemes, "fp32", lambda n: n != "fp32")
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
    for k, n in kind_flops(res["config"]).items():
        kinds[k]["flops"] = n
        kinds[k]["ms"] = n / (kinds[k]["gflops"] * 1e9) * 1e3
    return {"kinds": kinds, "ms": sum(v["ms"] for v in kinds.values())}
