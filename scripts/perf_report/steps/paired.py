"""Each mode's whole frame against its precision's GEMM rate, both measured in the same minutes.

The bench's steady state and step gemm's rates are taken up to hours apart, and a shared
machine's speed drifts between them: on a Zen 5 with 2 cores the OpenVINO bf16 GEMM ran at 663
GFLOPS at one run's start and 531 at its end, and one decoder step with the same inputs took
4.4 to 7.3 s within ten minutes. A share of the GEMM rate from the two is then mostly the drift.
Here each round times the mode's 2048³ GEMM (the rate the targets use; step gemm's graph and
library) and streams the mode right after it (`examples/soak`, 10 frames of 512×384, the first
window not counted, as step mix streams); a round's share is the frame's FLOPs per second over
that round's GEMM rate. Rounds interleave the modes; every round's figures are kept."""

from __future__ import annotations

import statistics

from ..common import MODES, OPENVINO_PY, loadavg, ort_lib, quiet, worker
from .mix import soak_run

SHAPE = [2048, 2048, 2048]


def gemm_rate(mode: str, threads: int, repeats: int) -> float:
    """The mode's 2048³ GEMM rate now, GFLOPS (step gemm's worker, its library)."""
    params = {
        "threads": threads,
        "repeats": repeats,
        "shapes": [SHAPE],
        "modes": [mode],
    }
    env = {"PYTHONPATH": str(OPENVINO_PY)} if mode == "bf16" else None
    return worker("gemm", params, 1800, env)["shapes"][0][mode]["gflops"]


def one_round(mode: str, d, lib, args) -> dict:
    load = quiet(args)
    g = gemm_rate(mode, args.threads, args.gemm_repeats)
    s = soak_run(d, lib, args.threads)
    return {
        "load": load,
        "load_after": loadavg(),
        "gemm_gflops": g,
        "ms_per_frame": statistics.median(s["ms_per_frame"]),
        "windows_ms_per_frame": s["ms_per_frame"],
    }


def measure(args, dirs, res):
    modes = [k for k in MODES if k in dirs]
    got = {k: [] for k in modes}
    for _ in range(max(1, args.open_rounds)):
        for k in modes:
            got[k].append(one_round(k, dirs[k], ort_lib(res, k), args))
    return {"shape": SHAPE, "modes": got}
