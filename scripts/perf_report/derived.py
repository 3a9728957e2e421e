"""Numbers derived from the results: stage times, GEMM rates, FLOPs, time lost per stage."""

from __future__ import annotations

import statistics

from .common import HEIGHT, MODES, STAGES, WIDTH
from .flops import flops, flops_per_frame


def gemm_rate(res: dict, precision: str, shape_index: int = 0) -> float | None:
    runs = res.get("gemm", {}).get("runs", [])
    vals = [
        r["shapes"][shape_index][precision]["gflops"]
        for r in runs
        if len(r["shapes"]) > shape_index and precision in r["shapes"][shape_index]
    ]
    return statistics.median(vals) if vals else None


def stage_times(res: dict, key: str) -> dict[str, float | None]:
    b = res.get("bench", {}).get(key, {}).get("benches", {})

    def ms(name):
        return b.get(name)["median_ms"] if b.get(name) else None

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


def derived(res: dict) -> dict:
    cfg = res["config"]
    f = flops(cfg, HEIGHT, WIDTH, 8)
    f512 = flops(cfg, HEIGHT, WIDTH, 512)["camera_head"]
    f4096 = flops(cfg, HEIGHT, WIDTH, 4096)["camera_head"]
    per_window = cfg["window_size"] // cfg["window_stride"]
    d = {
        "flops": f,
        "flops_cam": {8: f["camera_head"], 512: f512, 4096: f4096},
        "flops_frame": flops_per_frame(cfg, HEIGHT, WIDTH),
    }
    d["gemm"] = {p: gemm_rate(res, p) for p in MODES}
    d["times"] = {k: stage_times(res, k) for k in MODES}
    lost = {}
    t32 = d["times"]["fp32"]
    g32 = d["gemm"]["fp32"]
    if g32 and all(t32.get(s) for s in STAGES):
        for s in STAGES:
            share = 1 if s == "encoder" else 1 / per_window
            lost[s] = t32[s] * share - f[s] * share / (g32 * 1e9) * 1e3
    d["lost_ms_per_frame_fp32"] = lost
    return d


def ratio(a, b):
    return a / b if a is not None and b else None


def interleaved(res: dict) -> dict[str, dict]:
    """Per mode, the Rust steady windows streamed between the PyTorch windows: the median ms per
    new frame and how many windows it is the median of."""
    runs = (res.get("torch") or {}).get("interleaved") or {}
    out = {}
    for mode, chunks in runs.items():
        ms = [x for c in chunks for x in c["ms_per_frame"]]
        if ms:
            out[mode] = {"ms": statistics.median(ms), "windows": len(ms)}
    return out


def rust_frame_ms(res: dict, d: dict, mode: str) -> tuple[float | None, str]:
    """A mode's ms per frame for the comparison with PyTorch: interleaved with the PyTorch run
    where measured (both saw the same machine), else the criterion steady state."""
    il = interleaved(res).get(mode)
    if il:
        return il["ms"], f"streamed between its windows, median of {il['windows']}"
    return d["times"][mode].get("frame"), "criterion steady state"
