"""int8: what the quantization made integer, its deviation, and the study of the schemes."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..common import MODE_LABEL
from .fmt import f1

if TYPE_CHECKING:
    from ..render import View


def _int8(v: View) -> list[str]:
    res = v.res
    name8 = v.name8
    L: list[str] = []
    add = L.append
    add("## int8")
    add("")
    cov = res.get("coverage")
    if cov:
        add(
            "What the quantization (`wint3r_export.quantize`) turned into integer products, per graph of "
            f"`{name8}` (counted in the ONNX files):"
        )
        add("")
        add(
            "| graph | scheme | quantized MatMuls | float MatMuls | of them on constant weights | convs int8 / float | file int8 / fp32 |"
        )
        add("| --- | --- | ---: | ---: | ---: | ---: | ---: |")
        for r in cov:
            add(
                f"| {r['graph']} | `{r.get('scheme', 'fp32' if r['graph'] == 'point_head' else 'dynamic')}` | {r['quantized']} | {r['float_matmul']} | "
                f"{r['float_matmul_on_weights']} | {r.get('conv_int8', 0)} / {r['conv']} | "
                f"{r['bytes_int8'] / 2**20:,.0f} / {r['bytes_fp32'] / 2**20:,.0f} MiB |"
            )
        add("")
        add(
            "“On constant weights” are float MatMuls whose B input is a weight (directly or through a `Transpose` of "
            "one): linear layers that stayed fp32. The rest are the attention products (activations × activations)."
        )
        add("")
    L.extend(deviation_section(res.get("verify", {}).get("int8"), "int8"))

    return L


# The outputs each stage is judged by (wint3r_export.quant_study.JUDGED).
QUANT_JUDGED = {
    "encoder": ("tokens",),
    "decoder_step": ("state_out", "feat_final", "feat_global", "camera"),
    "point_head": ("points", "conf"),
    "camera_head": ("poses", "present_keys", "present_values"),
}


def _ladder(q: dict) -> list[str]:
    """`quant_study.accurate`: the recipes from `chosen` towards fp32 and the one it takes."""
    a, e2e = q.get("accurate"), q.get("end_to_end", {})
    if not a:
        return []
    L = [
        "### The accurate recipe (`--recipe accurate`)",
        "",
        (
            "The ladder from `chosen` towards fp32 (`quant_study.ladder`): each rung keeps a larger leading "
            "share of the encoder's and the decoder step's linear layers in fp32 (`BASE+leadP`: the first P% in "
            "graph order, its first blocks; an error made early is grown by every later block). Window = one "
            "steady-state window through the recipe, summed from the stage medians above; points = the worst "
            f"of the two sequences above, max relative; the bound is {a['bound']:.0e}."
        ),
        "",
        "| rung | encoder | decoder_step | window s | speed-up vs fp32 | points max | confident half | within |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | --- |",
    ]
    for name, r in a["rungs"].items():
        recipe = e2e[name]["recipe"]
        half = max(
            (
                e2e[name][k].get("points_confident", {}).get("max", 0.0)
                for k in ("room", "random")
            ),
            default=0.0,
        )
        L.append(
            f"| {'**' + name + '**' if name == a['name'] else name} | `{recipe['encoder']}` | "
            f"`{recipe['decoder_step']}` | {f1(r['window_s'], 2)} | {f1(r['speedup'], 2)}× | "
            f"{r['points']:.1e} | {half:.1e} | {'yes' if r['within'] else 'no'} |"
        )
    L.append("")
    if a["name"]:
        r, fast = a["rungs"][a["name"]], a["rungs"].get("chosen")
        L.append(
            f"`--recipe accurate` takes `{a['name']}`, the fastest rung within the bound: points "
            f"{r['points']:.1e} at {f1(r['speedup'], 2)}× fp32's window"
            + (
                f", against `chosen`'s {fast['points']:.1e} at {f1(fast['speedup'], 2)}×."
                if fast and a["name"] != "chosen"
                else "."
            )
        )
    else:
        L.append(
            f"No rung keeps the points within {a['bound']:.0e}: `--recipe accurate` refuses on this model and CPU, "
            "naming the closest."
        )
    L.append("")
    return L


def _quant_worst(row: dict, graph: str, seq: str, key: str) -> float:
    return max(
        d[key] for o, d in row["deviation"][seq].items() if o in QUANT_JUDGED[graph]
    )


def _quant(v: View) -> list[str]:
    q = v.res.get("quant")
    if not q:
        return []
    L: list[str] = []
    add = L.append
    add("## int8 recipes per stage")
    add("")
    add(
        "Every quantization scheme of `wint3r_export.quantize` on every stage (`wint3r_export.quant_study`, "
        f"step `quant`): the stage's inputs from the fp32 pipeline's second window at {q['resolution'][0]}×"
        f"{q['resolution'][1]}, for the shared room's real frames and for random frames; time = median of "
        f"{q['rounds']} interleaved rounds on the room input, {q['threads']} threads (ONNX Runtime from Python, "
        "the same library as the Rust runtime). Deviation from fp32 = max |q − fp32| / max |fp32| over the "
        "outputs the next stages read (the worst of them; median: the median element's relative error)."
    )
    add("")
    add(
        "| stage | scheme | ms | speed-up | max rel, room | max rel, random | median rel, room | file MiB | kept |"
    )
    add("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    chosen = q.get("chosen", {})
    for graph, st in q["stages"].items():
        rows = st["schemes"]
        base = rows["fp32"]["median_s"]
        for scheme, r in rows.items():
            add(
                f"| {graph} ({st['calls']}) | `{scheme}` | {f1(r['median_s'] * 1e3)} | "
                f"{f1(base / r['median_s'], 2)}× | {_quant_worst(r, graph, 'room', 'max'):.1e} | "
                f"{_quant_worst(r, graph, 'random', 'max'):.1e} | {_quant_worst(r, graph, 'room', 'median'):.1e} | "
                f"{r['bytes'] / 2**20:,.0f} | {'**kept**' if chosen.get(graph) == scheme else ''} |"
            )
    add("")
    conv = (
        "a convolution scheme (`conv-dynamic`; `conv-static`, calibrated on the room's frames, so its random "
        "column is the check on frames it did not see)"
        if "conv-static" in q["stages"].get("point_head", {}).get("schemes", {})
        else "`conv-dynamic`"
    )
    add(
        "The rule (`quant_study.choose`): per stage, the fastest scheme whose deviation (room and random) is no "
        "worse than `dynamic`'s, the per-tensor scheme of every earlier int8 release; schemes within 5% of the "
        "fastest, or within 0.5% of a whole window's fp32 time, are tied and the most accurate wins; a scheme "
        "within 25% of the fastest with at most half the winner's deviation wins instead. The point "
        f"head (fp32 in those releases) takes {conv} only where it is no worse than the worst stage kept "
        "before it. `wint3r-export quantize DIR --out DIR-int8 --recipe auto` applies the same rule on the CPU "
        "it runs on."
    )
    add("")
    e2e = q.get("end_to_end")
    if e2e:
        add(
            "Whole sequences through each recipe against fp32 (the project's streaming loop over the ONNX "
            f"graphs: {next(iter(e2e.values())).get('frames', 8)} frames each; points in world coordinates):"
        )
        add("")
        confident = all("points_confident" in r["room"] for r in e2e.values())
        add(
            "| recipe | sequence | points max / median | "
            + ("points max, confident half | " if confident else "")
            + "confidence max / median | poses max / median | same slots |"
        )
        add(
            "| --- | --- | --- | "
            + ("---: | " if confident else "")
            + "--- | --- | --- |"
        )
        for name, r in e2e.items():
            for seq in ("room", "random"):
                d = r[seq]
                cells = [
                    f"{d[k]['max']:.1e} / {d[k]['median']:.1e}"
                    for k in ("points", "conf", "poses")
                ]
                if confident:
                    cells.insert(1, f"{d['points_confident']['max']:.1e}")
                add(
                    f"| {name} | {seq} | {' | '.join(cells)} | {'yes' if d['same_slots'] else 'no'} |"
                )
        add("")
        if confident:
            add(
                "The confident half: the points whose fp32 confidence is at least their frame's median "
                "(what a viewer or a mesher keeps): their max |q − fp32| ÷ max |fp32| over all points, so it compares "
                "with the column before."
            )
            add("")
        recipe = ", ".join(
            f"{g} `{s}`" for g, s in e2e.get("chosen", {}).get("recipe", {}).items()
        )
        if recipe:
            add(f"`chosen` is {recipe}; `int8` is the earlier per-tensor recipe.")
            add("")
    L += _ladder(q)
    att = q.get("attention")
    if att:
        add(
            "The attention products, which no recipe quantizes: one attention in int8 against ONNX Runtime's "
            "fp32 kernels, at the decoder's two self-attention sizes (random q, k, v; deviation from an exact "
            "float64 attention):"
        )
        add("")
        add(
            "| attention | variant | ms | vs fp32 MultiHeadAttention | max rel | median rel |"
        )
        add("| --- | --- | ---: | ---: | ---: | ---: |")
        for label, a in att.items():
            rows = a["variants"]
            base = rows["fp32 MultiHeadAttention"]["median_s"]
            for name, r in rows.items():
                add(
                    f"| {label}: {a['batch']} × {a['tokens']} tokens, {a['heads']} heads | {name} | "
                    f"{f1(r['median_s'] * 1e3)} | {f1(base / r['median_s'], 2)}× | "
                    f"{r['deviation']['max']:.1e} | {r['deviation']['median']:.1e} |"
                )
        add("")
    return L


def deviation_table(rows: list[dict]) -> dict[str, tuple[float, str]]:
    """Max relative error per output, sequences and single graphs apart."""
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


def deviation_section(ver: dict | None, key: str) -> list[str]:
    """The verify table of one reduced-precision mode."""
    if not ver:
        return []
    env = f"PYTHONPATH={ver['pythonpath']} " if ver.get("pythonpath") else ""
    out = [
        (
            f"Deviation from the fp32 PyTorch model: `{env}.venv/bin/python -m {ver['command']}` "
            f"({f1(ver['seconds'] / 60, 1)} min):"
        ),
        "",
        "| output | max relative error (max \\|Δ\\| / max \\|ref\\|) | where |",
        "| --- | ---: | --- |",
    ]
    for out_name, (rel, where) in deviation_table(ver["rows"]).items():
        out.append(f"| {out_name} | {rel:.2e} | {where} |")
    out += [
        "",
        (
            f"Sequences are the streaming loop over the {MODE_LABEL[key]} ONNX graphs against the fp32 "
            "PyTorch oracle (random weights, 96×64 frames, N = 1…8); graph rows are single graphs at small "
            "shapes."
        ),
        "",
    ]
    return out
