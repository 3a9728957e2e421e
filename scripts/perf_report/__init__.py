"""Measure the runtime and write this CPU class's section of docs/performance.md (`make bench-report`).

docs/performance.md keeps one section per CPU class and core (classes.py: AMX Xeon, AVX-512
without AMX, AVX2 without AVX-512); a run rewrites the tables of its own section and its row of
README.md's summary table (full model only), and keeps every other byte of both files, the text
written by hand around the tables included (splice.py). Every table of a section is measured by
this package on that machine:

- the Rust criterion benches (benches/stages.rs) for the fp32 model, its int8 variant and its
  OpenVINO bf16 export: milliseconds per stage, steady state per frame, the orchestration share;
- FLOPs per stage from the manifest's dims (flops.py, formulas in the report) and the achieved rates;
- the fp32, int8 and OpenVINO bf16 GEMM rates of ONNX Runtime (a MatMul graph, same threads);
- the PyTorch reference loop (wint3r_export.reference.run_torch) on the same frames size, in
  fp32 and, on a CPU with native bf16, under bf16 autocast (the strongest PyTorch there: the
  targets and the README's row quote ratios against both), with that loop's deviation from fp32;
- peak RSS of `wint3r reconstruct` (under /usr/bin/time -v) and its run.json;
- a 10,000-frame soak of the tiny model (examples/soak.rs): RSS growth and time per frame;
- the int8 and bf16 deviation from fp32 (`wint3r_export.cli verify --quick`);
- ONNX Runtime's per-node profile of the stages that miss their targets;
- OpenVINO's own runtimes (2025.4, the OpenVINO mode's, and 2026.4, the plugin's) on the decoder
  step: which kernels its attention compiles into, and their speed.

Without models/full it says how to export it and reports the committed tiny model only.
Heavy measurements run in subprocesses (`--worker ...`), one at a time; the results
(schema.py: `wint3r.perf-results`) go beside the report, one file per section
(docs/performance-results/KEY.json, committed with it), so a later run with `--only` keeps the
other steps' figures on a fresh checkout, and `--render-only` rewrites the tables from them.

Measure → JSON → tables: steps/ (one module per measurement) write the results; tables.py turns
them into markdown tables, one function each, with the numbers derived.py computes from them
(flops.py: the FLOP model; classes.py: the CPU classes and cores); render.py puts the tables of
a section in place between their markers (splice.py) and keeps the text written by hand around
them. Modules import downwards only: common, schema, flops ← classes ← derived, splice ← tables
← render ← __main__, the steps beside the renderer (scripts/tests/test_imports.py).
"""

import sys
from pathlib import Path

# The report measures the export pipeline of this checkout (wint3r_export), whatever else is on
# the path; every module of the package may import it.
_EXPORT = str(Path(__file__).resolve().parents[2] / "export")
if _EXPORT not in sys.path:
    sys.path.insert(0, _EXPORT)
