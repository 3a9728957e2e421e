"""Levers measured and not kept, how to reproduce, and the steps that did not run."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..classes import results_section
from .fmt import pct

if TYPE_CHECKING:
    from ..render import View


def _levers(v: View) -> list[str]:
    res = v.res
    d = v.d
    t32 = v.t32
    orch = v.orch
    L: list[str] = []
    add = L.append
    opt = res.get("levers", {}).get("optimizer")
    levers: list[str] = []
    if opt:
        changes = ", ".join(f"{k} {a} → {b}" for k, (a, b) in opt["op_changes"].items())
        med = opt["median_s"]
        gain = "no gain" if opt["ratio"] > 0.98 else f"{1 / opt['ratio']:.2f}× faster"
        levers.append(
            f"- **ONNX Runtime's transformer optimizer** (`onnxruntime.transformers.optimizer`, `vit`, its "
            f"own fusions only) on the fp32 `{opt['graph']}`: the nodes it changed: {changes or 'none'}. "
            "That is bias + GELU, which ONNX Runtime's session optimizer fuses itself at load; the graph "
            "already has the opset-23 `Attention` op and `LayerNormalization` (the optimizer's statistics "
            "count those as its fusions too). Both files, each in a session at `ORT_ENABLE_ALL`, "
            f"{opt['repeats']} interleaved runs at load {opt['load']:.1f}: {med['exported'] * 1e3:,.0f} ms "
            f"exported, {med['optimized'] * 1e3:,.0f} ms optimized ({opt['ratio']:.3f}×), max |difference| "
            f"{opt['max_abs_diff']:.1e}. Not kept: {gain}."
        )
    if orch:
        worst = max(orch.values(), key=lambda v: v["percent"])
        levers.append(
            "- **Preallocated, reused output buffers** (ONNX Runtime I/O binding): every output copy is inside "
            f"the orchestration share above, at most {worst['percent']:.2f}% of wall time, so reused buffers "
            "could save no more than that. Not done."
        )
    lost = d["lost_ms_per_frame_fp32"]
    if lost and t32.get("frame"):
        # Overlapping stages on the same two cores only splits them; it can win back at most the
        # time the stages spend below the GEMM rate.
        below = {s: v for s, v in lost.items() if v > 0}
        levers.append(
            "- **Encoding the next frames while the decoder runs**: every fp32 stage already keeps both "
            "cores busy, and running two at once only splits them between the two. What overlap could win "
            "back is at most the time stages spend below the GEMM rate (Why, in numbers): "
            + (", ".join(f"{s} {v:,.0f} ms" for s, v in below.items()) or "none")
            + f" per frame, {pct(sum(below.values()) / t32['frame'], 1)} of the {t32['frame'] / 1e3:.2f} s "
            "steady state. Not done."
        )
    if levers:
        add("## Levers measured and not kept")
        add("")
        L.extend(levers)
        add("")

    return L


def _reproduce(v: View) -> list[str]:
    res = v.res
    L: list[str] = []
    add = L.append
    add("## How to reproduce")
    add("")
    add("```sh")
    add(
        ".venv/bin/python -m wint3r_export.cli export --random-init 0 --config full --out models/full  # once, ~5 min"
    )
    add(
        "make bench-report        # quantizes models/full-int8 if missing, measures everything, rewrites this section"
    )
    add(
        "# the OpenVINO bf16 mode is measured when models/full-openvino exists: add --openvino to the export"
    )
    add("```")
    add("")
    add(
        "`make bench-report` runs `python -m perf_report` (`scripts/perf_report/`): it builds the release binary, the benches and "
        "`examples/soak.rs`; measures the GEMM graphs; runs `WINT3R_BENCH_MODELS=models/full:models/full-int8 "
        f"WINT3R_BENCH_SECS={res['args']['bench_secs']} cargo bench --bench stages` (and for models/full-openvino "
        "a second time with `ORT_DYLIB_PATH` naming the OpenVINO library and `WINT3R_BENCH_TINY=0`), reads the "
        "bench's results document (`WINT3R_BENCH_JSON`) and each bench's "
        "`target/criterion/<model>/<bench>/new/estimates.json` (`median.point_estimate`); runs the soak (`--json`), "
        "`wint3r reconstruct` under `/usr/bin/time -v`, the PyTorch reference, `wint3r_export.cli verify "
        "models/full-int8 --quick` (and models/full-openvino, with `PYTHONPATH=.cache/onnxruntime-openvino`) and "
        "the profiles; then rewrites this CPU class's section of docs/performance.md (and, for the full "
        "model, its row of the README's Performance table), keeping the other classes'. Raw results are kept in "
        f"`docs/performance-results/{results_section(res).key}.json` (a versioned `wint3r.perf-results` "
        "document, committed with the report); `--render-only` rewrites the markdown from "
        "them and `--only STEP,...` re-measures some steps, keeping the others' results (`--help` lists them and the knobs: threads, PyTorch "
        "frames, soak frames, criterion time)."
    )
    add("")
    add(
        "Individual pieces: `make bench` (tiny benches only); `cargo run --release --example soak -- --frames 10000`; "
        "`target/release/wint3r reconstruct samples/scene --models models/full --out /tmp/o --skip-hash-check "
        "--outputs run`."
    )
    add("")
    return L


def _not_measured(v: View) -> list[str]:
    errors = v.res.get("errors")
    if not errors:
        return []
    return ["## Not measured", "", *(f"- {k}: {e}" for k, e in errors.items()), ""]
