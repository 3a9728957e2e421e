"""Memory, the time to the first frame, the orchestration share and the lower resolutions."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING

from ..common import MODE_LABEL, MODES, REPO, STAGES
from .fmt import f1, median_range, pct, size

if TYPE_CHECKING:
    from ..render import View


def _memory(v: View) -> list[str]:
    env = v.env
    soak = v.soak
    rss = v.rss
    L: list[str] = []
    add = L.append
    add("## Memory")
    add("")
    if rss:
        add(
            f"`target/release/wint3r reconstruct samples/scene --models DIR --skip-hash-check --outputs run` "
            f"({env['threads']} threads), peak resident set from {rss['fp32']['how']}:"
        )
        add("")
        add(
            "| model | files | peak RSS | frames | windows | wall s | encoder s | decoder s | point head s | camera head s | other stages |"
        )
        add(
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |"
        )
        for k in MODES:
            r = rss.get(k)
            if not r:
                continue
            run_ = r["run"]
            st = run_["stage_seconds"]
            other = ", ".join(f"{n} {v:.2f}" for n, v in st.items() if n not in STAGES)
            add(
                f"| {env['models'][k]} | {size(r['model_bytes'])} | {size(r['max_rss_kib'] * 1024)} | "
                f"{run_['frames']} | {run_['windows']} | {f1(run_['wall_seconds'], 1)} | {f1(st.get('encoder'), 2)} | "
                f"{f1(st.get('decoder_step'), 2)} | {f1(st.get('point_head'), 2)} | {f1(st.get('camera_head'), 2)} | {other or '–'} |"
            )
        add("")
        add(
            "Stage seconds are from the run's `run.json` (time inside `Session::run` per graph, and the CLI's own stages)."
        )
        add("")
    if soak:
        layers, heads, hd = cache_layout(soak)
        per_slot = 2 * layers * heads * hd * 4
        growth_kib = (soak["rss_end_kib"] - soak["rss_at_kib"]) / (
            soak["frames"] - soak["at"]
        )
        cache_per_frame = 2 * per_slot
        add(
            f"Soak (`examples/soak.rs`): {soak['frames']:,} generated frames of {soak['width']}×{soak['height']} "
            f"streamed through `onnx/tiny`, results dropped, VmRSS from `/proc/self/status` "
            f"({f1(soak['wall_seconds'], 0)} s):"
        )
        add("")
        add("| | |")
        add("| --- | --- |")
        add(
            f"| VmRSS at frame {soak['at']} / {soak['frames']} | {soak['rss_at_kib'] / 1024:.1f} MiB / {soak['rss_end_kib'] / 1024:.1f} MiB |"
        )
        add(
            f"| growth | {growth_kib:.1f} KiB/frame = {growth_kib * 1024 / 1e6:.4f} MB/frame |"
        )
        add(
            f"| camera cache, documented | 2 × {layers} layers × {heads} heads × {hd} head_dim × 4 B = {per_slot:,} B/slot "
            f"(Rust reports {soak['cache_bytes_per_slot']:,}), 2 slots/frame = {cache_per_frame / 1024:.1f} KiB/frame |"
        )
        add(
            f"| camera cache share of the growth | {pct(cache_per_frame / 1024 / growth_kib if growth_kib > 0 else None)} |"
        )
        add(
            f"| cache at the end | {soak['cache_slots']:,} slots, {soak['cache_bytes'] / 2**20:.1f} MiB allocated (capacity grows by a quarter) |"
        )
        add("")
        pts = ", ".join(
            f"{s['frames']}: {s['rss_kib'] / 1024:.1f}"
            for s in soak["samples"][:: max(1, len(soak["samples"]) // 10)]
        )
        add(f"VmRSS (MiB) by frame: {pts}.")
        add("")
        blocks = soak.get("blocks") or []
        if len(blocks) >= 2:
            add(soak_blocks(blocks, per_slot))
            add("")

    return L


def cache_layout(soak: dict) -> tuple[int, int, int]:
    """The camera cache's (layers, heads, head_dim) the soak ran with; results written before
    the soak recorded them (it streamed onnx/tiny) take them from that manifest."""
    if "cache_layers" in soak:
        return soak["cache_layers"], soak["cache_heads"], soak["cache_head_dim"]
    c = json.loads((REPO / "onnx" / "tiny" / "manifest.json").read_text())["config"]
    return (
        c["cam_iters"] * c["cam_depth"],
        c["cam_heads"],
        c["cam_dim"] // c["cam_heads"],
    )


def soak_blocks(blocks: list[dict], per_slot: int) -> str:
    """Time per frame along the soak, per block, and first block against last."""
    intro = (
        f"Time per frame along the stream, per block of {blocks[0]['frames']:,} frames (wall time of "
        "`push`, split into the camera head, the other three graphs and the time outside the graphs):"
    )
    L = [
        intro,
        "",
        "| frames | ms/frame | camera head | other graphs | outside graphs | cache slots at the end |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]
    for b in blocks:
        L.append(
            f"| {b['first_frame']:,}–{b['first_frame'] + b['frames']:,} | {b['ms_per_frame']:.2f} | "
            f"{b['camera_head_ms_per_frame']:.2f} | {b['other_graphs_ms_per_frame']:.2f} | "
            f"{b['outside_graphs_ms_per_frame']:.3f} | {b['cache_slots']:,} |"
        )
    a, z = blocks[0], blocks[-1]

    def change(k: str) -> str:
        if not a[k]:
            return "–"
        return f"{a[k]:.2f} → {z[k]:.2f} ms ({z[k] / a[k]:.2f}×)"

    # Camera head ms/frame against the mean number of cached slots over each block.
    slots = [
        b["cache_slots"] - b["frames"] for b in blocks
    ]  # two slots per frame: the mean
    cam = [b["camera_head_ms_per_frame"] for b in blocks]
    slope = (cam[-1] - cam[0]) / max(slots[-1] - slots[0], 1) * 1000
    other = z["other_graphs_ms_per_frame"] / a["other_graphs_ms_per_frame"]
    other_txt = (
        "stay flat (within 5%)"
        if other <= 1.05
        else f"took {other:.2f}× as long in the last block (machine load; their inputs do not change)"
    )
    summary = (
        f"First block against last: per frame {change('ms_per_frame')}; the encoder, decoder step "
        f"and point head {change('other_graphs_ms_per_frame')}, which {other_txt}; outside the graphs "
        f"{change('outside_graphs_ms_per_frame')}; the camera head {change('camera_head_ms_per_frame')}, "
        f"about {slope:.2f} ms per frame more for every 1,000 cached slots. The camera head is the model's "
        "attention over every earlier window (block-causal, two slots per frame): its cost is its fixed "
        f"work plus one read of the cache ({per_slot:,} B per slot), which grows with the stream by design."
    )
    L += ["", summary]
    return "\n".join(L)


# The runs of step `open`, in order, and what each is.
OPEN_RUNS = (
    ("first", "first (cache empty)"),
    ("later", "later (from the cache)"),
    ("no_cache", "`--no-cache`"),
)


def _first_frame(v: View) -> list[str]:
    runs = v.open
    if not runs:
        return []
    env = v.env
    first = next(iter(runs.values()))
    rounds = len(first["first"].get("samples") or [None])
    window = v.cfg["window_size"]

    def secs(t):
        return f1(t, 2)

    def rss(kib):
        return size(kib * 1024)

    L: list[str] = []
    add = L.append
    add("## Time to the first frame")
    add("")
    add(
        f"`target/release/wint3r reconstruct samples/scene --models DIR --max-frames {window} --outputs run` "
        f"({env['threads']} threads), each run a fresh process: a user's first run, whose cache of optimised "
        "graphs is empty (every graph is optimised and saved, then opened from what was saved), a later run "
        "(the graphs from that cache, their weights memory-mapped) and one without the cache. From each "
        "run's `run.json`: the model's open (the sessions, built at once where every graph comes from the "
        "cache, is saved to it or keeps its weights in a file beside it, else one after another, and the "
        "files' sha256 check) and the time from the run's start "
        f"to its first frame written; peak RSS from {first['first']['how']}."
        + (
            f" Each figure is the median of {rounds} rounds (every mode's three runs once per round, "
            "each round with an empty cache), its range in brackets."
            if rounds > 1
            else ""
        )
    )
    add("")
    add(
        "| model | run | open s | sessions s | sha256 check | first frame s | peak RSS | graphs from the cache |"
    )
    add("| --- | --- | ---: | ---: | --- | ---: | ---: | --- |")
    for k in MODES:
        r = runs.get(k)
        if not r:
            continue
        for name, label in OPEN_RUNS:
            x = r.get(name)
            if not x:
                continue
            h = x.get("hash") or {}
            check = (
                f"{h.get('mode', '?').replace('_', ' ')}: {h.get('hashed', 0)} hashed, "
                f"{h.get('remembered', 0)} remembered"
            )
            graphs = x.get("graphs") or {}
            hits = sum(g.get("cache") == "hit" for g in graphs.values())
            saved = sum(bool(g.get("written")) for g in graphs.values())
            ov = sum(g.get("cache") == "openvino" for g in graphs.values())
            cached = f"{hits} of {len(graphs)}" + (f", {saved} saved" if saved else "")
            if ov:
                cached = f"OpenVINO's own, {ov} of {len(graphs)}"
            elif k == "bf16":
                cached = "none: OpenVINO compiles each graph at open"
            add(
                f"| {env['models'][k]} | {label} | {median_range(x, 'open_s', secs)} | {median_range(x, 'sessions_s', secs)} | "
                f"{check} | {median_range(x, 'first_frame_s', secs)} | {median_range(x, 'max_rss_kib', rss)} | {cached} |"
            )
    add("")
    ratios = [
        f"{env['models'][k]} {f1(r['later']['open_s'] / r['first']['open_s'], 2)}×"
        for k, r in runs.items()
        if r.get("first", {}).get("open_s")
        and r.get("later", {}).get("open_s") is not None
    ]
    if ratios:
        add(f"A later open takes, of the first one's time: {', '.join(ratios)}.")
        add("")
    return L


def _orchestration(v: View) -> list[str]:
    env = v.env
    orch = v.orch
    rss = v.rss
    L: list[str] = []
    add = L.append
    if orch:
        add("## Orchestration")
        add("")
        add(
            "Printed by the bench (`<model>/orchestration_share`): one fresh stream of 8 frames (3 windows incl. "
            "the end), wall time minus time inside `Session::run`, ÷ wall time. It counts everything the runtime "
            "does around the graphs: stacking window inputs, copying outputs out of ONNX Runtime, the camera "
            "cache append, the merge."
        )
        add("")
        for k, o in orch.items():
            add(f"- {env['models'][k]}: {o['percent']:.3f}% of {o['seconds']:.1f} s")
        for k in MODES:
            r = rss.get(k)
            if r:
                st = r["run"]["stage_seconds"]
                inside = sum(st.get(s, 0.0) for s in STAGES)
                add(
                    f"- `wint3r reconstruct` {env['models'][k]}: {inside:.1f} s inside the graphs of "
                    f"{r['run']['wall_seconds']:.1f} s wall ({pct(1 - inside / r['run']['wall_seconds'], 2)} outside, "
                    "incl. model load, image decoding and writing)"
                )
        add("")

    return L


def _size(v: View) -> list[str]:
    res = v.res
    cfg = v.cfg
    L: list[str] = []
    add = L.append
    sized = res.get("size") or {}
    if sized:
        add("## Lower resolution (`--size`)")
        add("")
        add(
            "`wint3r reconstruct samples/scene --size N` (8 frames of 640×480; the buckets scale with the long "
            "edge): time inside the four graphs from run.json ÷ 8 frames (the first window and the end "
            "included), the sizes of a mode run back to back. Wall time adds the model load (the OpenVINO "
            "compilation included) and the image decoding."
        )
        add("")
        add(
            "| mode | `--size` | model image | pixels | graph time per frame | speed-up vs 512 | wall | load |"
        )
        add("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |")
        for key, runs in sized.items():
            base = next((r for r in runs if r["size"] == 512), None)
            for r in runs:
                w, h = r["model_size"]
                per = r["graph_seconds"] / max(r["frames"], 1)
                sp = base["graph_seconds"] / r["graph_seconds"] if base else None
                add(
                    f"| {MODE_LABEL[key]} | {r['size']} | {w}×{h} | {w * h:,} | {per:.2f} s | "
                    f"{f1(sp, 2, '×') if sp else '–'} | {r['wall_seconds']:.1f} s | {r['load']:.1f} |"
                )
        add("")
        for key, runs in sized.items():
            base = next((r for r in runs if r["size"] == 512), None)
            if not base:
                continue
            per_stage = "; ".join(
                f"{r['size']}: "
                + ", ".join(
                    f"{g} {base['stage_seconds'][g] / r['stage_seconds'][g]:.2f}×"
                    for g in STAGES
                    if r["stage_seconds"].get(g) and base["stage_seconds"].get(g)
                )
                for r in runs
                if r is not base
            )
            add(f"- {MODE_LABEL[key]}, speed-up per stage vs 512: {per_stage}.")
        add("")
        add(
            f"The state tokens ({cfg['state_size']:,}) do not shrink with the image, and the camera head "
            "sees one token per frame whatever the size. The quality side of the trade cannot be measured "
            "here: these weights are random, and the released checkpoint was trained at 512 (upstream's "
            "only size with a checkpoint), so its accuracy at a lower size is unknown until checked on real "
            "frames with the real weights."
        )
        add("")

    return L
