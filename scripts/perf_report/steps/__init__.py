"""The measurement steps, one module each, and the order they run in.

A step is a module with `measure(args, dirs, res) -> dict` (its results go to `res[name]`); one
that runs heavy work in a fresh interpreter also has `work(params) -> dict`, listed in WORKERS
and started through `common.worker(name, ...)`. A new step: a module here, an entry in STEPS
and ORDER, and its tables in tables.TABLES (reading `res[name]`, None when the step did not
run). `env` (the Setup table) and `coverage` (the int8 graphs' contents) are not steps: every
measuring run records them.
"""

from . import (
    accuracy,
    bench,
    build,
    gemm,
    host,
    levers,
    mix,
    open_time,
    ov_kernels,
    paired,
    profile,
    quant,
    rss,
    size,
    soak,
    torch_ref,
    verify,
    weights,
)

STEPS = {
    "build": build.measure,
    "quant": quant.measure,
    "gemm": gemm.measure,
    "bench": bench.measure,
    "torch": torch_ref.measure,
    "torch_bf16": torch_ref.measure_bf16,
    "torch_compile": torch_ref.measure_compile,
    "torch_bf16_compile": torch_ref.measure_bf16_compile,
    "paired": paired.measure,
    "soak": soak.measure,
    "rss": rss.measure,
    "host": host.measure,
    "open": open_time.measure,
    "size": size.measure,
    "verify": verify.measure,
    "mix": mix.measure,
    "accuracy": accuracy.measure,
    "profile": profile.measure,
    "levers": levers.measure,
    "weights": weights.measure,
    "openvino": ov_kernels.measure,
}
# `quant` first: it picks the int8 recipe the later steps measure. The GEMM graphs run twice:
# before the bench and after the PyTorch runs (the timed comparisons), the rest (memory,
# deviation, op profiles) after; `paired` right after them (each mode's stream beside its GEMM
# rate, the targets' shares); `mix` after `verify`, whose runs of the single modes it reuses.
ORDER = (
    "build",
    "quant",
    "gemm",
    "bench",
    "torch",
    "torch_bf16",
    "torch_compile",
    "torch_bf16_compile",
    "gemm",
    "paired",
    "soak",
    "rss",
    "host",
    "open",
    "size",
    "verify",
    "mix",
    "accuracy",
    "weights",
    "openvino",
    "profile",
    "levers",
)
WORKERS = {
    "gemm": gemm.work,
    "torch": torch_ref.work,
    "profile": profile.work,
    "optimizer": levers.work,
    "quant": quant.work,
    "ov_kernels": ov_kernels.work,
}
