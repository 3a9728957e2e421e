"""The PyTorch reference loop and the Rust runtime streamed between its windows."""

from __future__ import annotations

import statistics
from typing import TYPE_CHECKING

from ..common import MODE_LABEL, MODES
from ..derived import interleaved
from .fmt import f1

if TYPE_CHECKING:
    from ..render import View


def _pytorch(v: View) -> list[str]:
    res = v.res
    cfg = v.cfg
    d = v.d
    torch_r = v.torch_r
    tpf = v.tpf
    L: list[str] = []
    add = L.append
    add("## PyTorch reference")
    add("")
    if torch_r:
        add(
            f"`wint3r_export.reference.run_torch` (upstream's online loop: every window re-encodes its "
            f"{cfg['window_size']} frames and the camera head re-runs over the whole pool) with "
            f"`randomize(WinT3R({cfg['name'].upper()}), {torch_r['weights'].split(':')[-1].split()[0]})`, PyTorch "
            f"{torch_r['torch']}, {torch_r['threads']} threads, on {torch_r['frames']} random frames of "
            f"{torch_r['width']}×{torch_r['height']} ({torch_r['windows']} windows, "
            f"{torch_r['encoder_calls_frames']} frame encodings), after a {torch_r['warmup_frames']}-frame warm-up "
            f"call ({f1(torch_r['warmup_seconds'], 1)} s). Load average {f1(torch_r['load_before'], 2)} before, "
            f"{f1(torch_r['load_after'], 2)} after. Peak RSS {f1(torch_r['peak_rss_gib'], 1)} GiB."
        )
        ws = torch_r.get("window_seconds")
        if ws:
            add("")
            add(
                f"Seconds per frame = (median window × {torch_r['windows']} windows + the final pool pass and merge, "
                f"{torch_r['after_windows_seconds']:.1f} s) ÷ {torch_r['frames']} frames, the median keeping load "
                f"bursts out as criterion's median does for the Rust side; the plain mean (wall ÷ frames) is "
                f"{torch_r['seconds_per_frame_mean']:.2f} s/frame. Windows took {min(ws):.1f} / "
                f"{statistics.median(ws):.1f} / {max(ws):.1f} s (min / median / max)."
            )
        chunks = torch_r.get("interleaved") or {}
        if any(chunks.values()):
            add("")
            add(
                f"**Interleaved:** after every {torch_r['interleave_every']} PyTorch windows the loop pauses "
                f"(its clock stopped: {f1(torch_r['paused_seconds'], 0)} s in all) and the Rust runtime streams "
                "10 frames of the same size in each mode listed (`examples/soak`, a fresh process: 4 windows, "
                "the first one, which encodes 4 frames, not counted), so that the two sides of each ratio ran "
                "minutes apart on the same machine. Seconds per new frame of the steady windows, per pause:"
            )
            add("")
            add(
                "| after PyTorch window | load | "
                + " | ".join(MODE_LABEL[k] for k in chunks)
                + " |"
            )
            add("| ---: | ---: | " + " | ".join("---" for _ in chunks) + " |")
            # Every pause streams each mode once, so the pauses line up across modes.
            for pause in zip(*chunks.values(), strict=True):
                cells = [
                    " / ".join(f"{x / 1e3:.2f}" for x in c["ms_per_frame"])
                    for c in pause
                ]
                add(
                    f"| {pause[0]['after_window']} | {pause[0]['loadavg']:.2f} | "
                    + " | ".join(cells)
                    + " |"
                )
        if torch_r["frames"] < 32:
            add("")
            add(
                f"> Measured on {torch_r['frames']} frames, fewer than the 32 of the target, to bound the run time."
            )
        add("")
        add("| | s/frame | vs PyTorch |")
        add("| --- | ---: | ---: |")
        add(
            f"| PyTorch reference ({torch_r['frames']} frames, {f1(torch_r['seconds'], 0)} s) | {f1(tpf, 2)} | 1.00× |"
        )
        il = interleaved(res)
        for k in MODES:
            if k in il:
                fr = il[k]["ms"]
                add(
                    f"| Rust {MODE_LABEL[k]}, streamed between the PyTorch windows (median of {il[k]['windows']} "
                    f"steady windows) | {f1(fr / 1e3, 2)} | {f1(tpf / (fr / 1e3), 2)}× |"
                )
        for k in MODES:
            fr = d["times"][k].get("frame")
            if fr:
                add(
                    f"| Rust {MODE_LABEL[k]} (criterion steady state, bench step) | {f1(fr / 1e3, 2)} | {f1(tpf / (fr / 1e3), 2)}× |"
                )
        for k in MODES:
            r = res.get("rss", {}).get(k)
            if r:
                w = r["run"]["wall_seconds"]
                n = r["run"]["frames"]
                # `--outputs run` needs no point map: since the runtime skips the point head
                # for such runs, this row does less work than the PyTorch loop.
                no_points = r["run"].get("stage_seconds", {}).get("point_head") == 0
                add(
                    f"| Rust {MODE_LABEL[k]} `wint3r reconstruct`, {n} frames incl. load and end padding"
                    f" ({f1(w, 0)} s)"
                    f"{', without the point head (`--outputs run` needs no point map)' if no_points else ''}"
                    f" | {f1(w / n, 2)} | {f1(tpf / (w / n), 2)}× |"
                )
        add("")
    else:
        add("Not measured in this run.")
        add("")

    return L
