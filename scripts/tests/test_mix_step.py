"""Step mix: the choice of a precision per graph from the bench's stage medians and verify's
deviations, and its table (no cargo, verify or soak run here: they are replaced by fakes)."""

import json
from pathlib import Path
from types import SimpleNamespace

import pytest
from perf_report import __main__ as main
from perf_report import tables
from perf_report.derived import POINTS_LIMIT
from perf_report.steps import STEPS, mix

CFG = {"window_size": 4, "window_stride": 2}
# ms per stage and mode, as a Zen 5 run might measure them: the encoder fastest in int8, the
# point head in bf16, the decoder step about equal, the camera head fastest in fp32.
STAGE_MS = {
    "fp32": {
        "encoder": 900,
        "decoder_step": 3000,
        "point_head": 800,
        "camera_head": 10,
    },
    "int8": {
        "encoder": 500,
        "decoder_step": 2900,
        "point_head": 800,
        "camera_head": 12,
    },
    "bf16": {
        "encoder": 700,
        "decoder_step": 2950,
        "point_head": 400,
        "camera_head": 11,
    },
}
BENCH = {
    "encoder": "encoder_frame",
    "decoder_step": "decoder_window",
    "point_head": "point_head_window",
    "camera_head": "camera_head_pool_8",
}


def bench_res(modes=("fp32", "int8", "bf16")) -> dict:
    def benches(k):
        b = {BENCH[s]: {"median_ms": ms} for s, ms in STAGE_MS[k].items()}
        b["steady_state_2_frames"] = {"median_ms": 2 * sum(STAGE_MS[k].values())}
        return {"benches": b}

    return {"config": dict(CFG), "bench": {k: benches(k) for k in modes}}


def rows(points: float) -> list[dict]:
    """A verify run's rows with `points` the worst sequence deviation on points."""
    return [
        {
            "check": "sequence 8 frames",
            "output": "points_world",
            "max_abs": 1.0,
            "rel": points,
        },
        {
            "check": "sequence 8 frames",
            "output": "points_local",
            "max_abs": 1.0,
            "rel": points / 2,
        },
        {"check": "encoder 1x384x512", "output": "tokens", "max_abs": 1.0, "rel": 1.0},
    ]


def test_the_prediction_counts_the_encoder_per_frame_and_the_rest_per_window():
    times = mix.stages_of(bench_res(), ("fp32", "int8", "bf16"))
    fastest_ms, fastest = mix.ranked(CFG, times)[0]
    assert fastest == {
        "encoder": "int8",
        "decoder_step": "int8",
        "point_head": "bf16",
        "camera_head": "fp32",
    }
    assert fastest_ms == pytest.approx(500 + (2900 + 400 + 10) / 2)
    assert len(mix.ranked(CFG, times)) == 3**4
    preds = [ms for ms, _ in mix.ranked(CFG, times)]
    assert preds == sorted(preds)


def test_the_fastest_within_the_target_is_chosen():
    times = mix.stages_of(bench_res(), ("fp32", "int8", "bf16"))
    ranked = [c for _, c in mix.ranked(CFG, times)]
    # Every graph's share is small: the fastest mix misses the target, the second keeps it.
    devs = {
        mix.name(ranked[0]): (2 * POINTS_LIMIT, "a"),
        mix.name(ranked[1]): (POINTS_LIMIT / 2, "b"),
    }
    runs = []

    def deviation_of(c):
        runs.append(mix.name(c))
        return devs.get(mix.name(c), (POINTS_LIMIT / 100, "probe"))

    chosen, tried = mix.choose(CFG, times, deviation_of, tries=3)
    assert chosen == ranked[1]
    cands = [t for t in tried if t["role"] == "candidate"]
    assert [t["within"] for t in cands] == [False, True]
    assert cands[0]["points"] == 2 * POINTS_LIMIT and cands[1]["where"] == "b"
    # Each graph's share is measured once, and before the first whole mix that needs it.
    probes = [t for t in tried if t["role"] == "probe"]
    assert len(runs) == len(set(runs)) == len(tried)
    assert all(sum(m != "fp32" for m in t["choice"].values()) == 1 for t in probes)
    first = tried.index(cands[0])
    for g, m in cands[0]["choice"].items():
        if m != "fp32":
            assert tried.index(next(t for t in probes if t["choice"][g] == m)) < first
    assert cands[0]["predicted_points"] == pytest.approx(
        POINTS_LIMIT / 100 * sum(m != "fp32" for m in cands[0]["choice"].values())
    )
    # None within the tries: no choice, every run kept.
    chosen, tried = mix.choose(
        CFG,
        times,
        lambda c: (
            (1e-3, "x") if sum(m != "fp32" for m in c.values()) == 1 else (1.0, "x")
        ),
        tries=2,
    )
    assert chosen is None
    assert sum(t["role"] == "candidate" for t in tried) == 2
    # A deviation verify could not read counts as missing the target: its graph is never
    # taken again, so the choice falls back to fp32's graphs.
    fp32 = dict.fromkeys(mix.STAGES, "fp32")
    chosen, tried = mix.choose(
        CFG, times, lambda c: (1e-5, "fp32") if c == fp32 else None, tries=1
    )
    assert chosen == fp32
    assert [t["role"] for t in tried[:-1]] == ["probe"] * (len(tried) - 1)
    assert tried[-1]["role"] == "candidate" and tried[-1]["choice"] == fp32


def test_a_graph_whose_share_fails_is_left_for_the_choices_without_it():
    times = mix.stages_of(bench_res(), ("fp32", "int8", "bf16"))
    # int8's decoder step alone passes the limit; every other share is small.
    bad = ("decoder_step", "int8")

    def deviation_of(c):
        if c.get(bad[0]) == bad[1]:
            return (3 * POINTS_LIMIT, "int8 decoder")
        return (POINTS_LIMIT / 10 * sum(m != "fp32" for m in c.values()), "fine")

    chosen, tried = mix.choose(CFG, times, deviation_of, tries=3)
    # The fastest choices share the int8 decoder step: none of them is verified whole.
    cands = [t for t in tried if t["role"] == "candidate"]
    assert all(t["choice"]["decoder_step"] != "int8" for t in cands)
    assert [t["within"] for t in cands] == [True]
    assert chosen == cands[0]["choice"]
    assert chosen["decoder_step"] == "bf16" and chosen["encoder"] == "int8"
    # The one probe of the int8 decoder step is the only run with it.
    assert [t["role"] for t in tried if t["choice"]["decoder_step"] == "int8"] == [
        "probe"
    ]


def test_a_graph_that_is_fp32s_own_file_is_not_ranked_twice():
    man = {
        "fp32": {"graphs": {s: {"sha256": s, "precision": "fp32"} for s in mix.STAGES}},
        "int8": {
            "graphs": {
                s: {"sha256": s if s == "point_head" else s + "-q", "precision": "int8"}
                | ({"precision": "fp32"} if s == "point_head" else {})
                for s in mix.STAGES
            }
        },
        "bf16": {
            "graphs": {
                s: {"sha256": s, "precision": "bf16", "provider": "openvino"}
                for s in mix.STAGES
            }
        },
    }
    same = mix.same_as_fp32(man)
    # Same bytes on another precision or provider are another graph.
    assert same == {("point_head", "int8")}
    times = mix.stages_of(bench_res(), ("fp32", "int8", "bf16"))
    ranked = mix.ranked(CFG, times, same)
    assert len(ranked) == 3**3 * 2
    assert all(c["point_head"] != "int8" for _, c in ranked)
    # Its share is none: no probe runs for it.
    _, tried = mix.choose(CFG, times, lambda c: (1e-3, "x"), tries=1, same=same)
    assert all(t["choice"]["point_head"] != "int8" for t in tried)


def test_points_reads_the_sequences_only():
    assert mix.points(rows(3e-2)) == (3e-2, "points_world, sequence 8 frames")
    assert (
        mix.points([r for r in rows(1.0) if not r["check"].startswith("sequence")])
        is None
    )


def test_skipped_without_openvino_and_refused_without_the_bench():
    args = SimpleNamespace(mix_tries=3, threads=2, open_rounds=1)
    got = mix.measure(
        args, {"fp32": Path("a"), "int8": Path("b")}, bench_res(("fp32", "int8"))
    )
    assert "OpenVINO" in got["skipped"]
    dirs = {k: Path(k) for k in ("fp32", "int8", "bf16")}
    with pytest.raises(RuntimeError, match=r"no stage times of bf16.*--only bench,mix"):
        mix.measure(args, dirs, bench_res(("fp32", "int8")))


def test_measure_verifies_the_fastest_streams_the_choice_beside_the_modes_and_renders(
    monkeypatch, tmp_path
):
    monkeypatch.setattr(mix, "WORK", tmp_path)
    dirs = {k: tmp_path / k for k in ("fp32", "int8", "bf16")}
    for k, d in dirs.items():
        # int8's point head is fp32's own file, as `quantize` leaves it.
        graphs = {
            s: {"sha256": s if (k, s) in (("fp32", s), ("int8", "point_head")) else k + s,
                "precision": "fp32" if (k, s) in (("fp32", s), ("int8", "point_head")) else k}
            for s in mix.STAGES
        }  # fmt: skip
        d.mkdir()
        (d / "manifest.json").write_text(json.dumps({"graphs": graphs}))
    res = bench_res()
    # The verify step's runs of the single modes: reused, never run again.
    res["verify"] = {"int8": {"rows": rows(8e-2)}, "bf16": {"rows": rows(4e-2)}}
    fastest = mix.name(mix.ranked(CFG, mix.stages_of(res, mix.MODES))[0][1])
    verified, made, streamed = [], [], []

    def run_verify(args, d, key, openvino):
        verified.append((d.name, openvino))
        one_graph = sum(m != "fp32" for m in d.name.split("-")) == 1
        return {
            "rows": rows(1e-2 if one_graph else 9e-2 if d.name == fastest else 3e-2)
        }

    def mixed_dir(dirs_, choice, root):
        made.append(dict(choice))
        out = root / mix.name(choice)
        out.mkdir(parents=True, exist_ok=True)
        (out / "manifest.json").write_text('{"precision": "mixed"}')
        return out

    def soak_run(model, lib, threads):
        streamed.append((Path(model).name, Path(lib).name))
        ms = {"fp32": 2600, "int8": 2100, "bf16": 2200}.get(Path(model).name, 1800)
        per = {s: [ms / 4, ms / 4] for s in mix.SOAK_STAGE}
        return {"ms_per_frame": [ms, ms + 10], "stages_ms_per_frame": per}

    monkeypatch.setattr(mix.verify, "run_verify", run_verify)
    monkeypatch.setattr(mix, "mixed_dir", mixed_dir)
    monkeypatch.setattr(mix, "soak_run", soak_run)
    monkeypatch.setattr(mix, "quiet", lambda args: 0.5)
    monkeypatch.setattr(
        mix, "ort_lib", lambda res, k: f"/lib/{'ov' if k == 'bf16' else 'default'}.so"
    )
    args = SimpleNamespace(mix_tries=3, threads=2, open_rounds=2)
    got = mix.measure(args, dirs, res)
    # Each graph's share is 1e-2 (probes); the fastest whole mix misses (9e-2), the second
    # keeps the target (3e-2).
    cands = [t for t in got["tries"] if t["role"] == "candidate"]
    assert [t["within"] for t in cands] == [False, True]
    assert got["chosen"] == cands[1]["choice"] == made[-1]
    assert all(t["points"] == 1e-2 for t in got["tries"] if t["role"] == "probe")
    # Every run verified a mixed directory, on the OpenVINO build where it holds a bf16 graph.
    # (and the choice's directory once more, for its streams).
    assert len(verified) == len(got["tries"]) == len(made) - 1
    # Each run's copy of the graphs is gone once verified; the choice's is written again.
    assert [p.name for p in (tmp_path / "mixed").iterdir()] == [mix.name(got["chosen"])]
    assert all(ov == ("bf16" in d.split("-")) for d, ov in verified)
    assert got["same_as_fp32"] == ["point_head:int8"]
    assert got["manifest_precision"] == "mixed"
    s = got["streams"]
    want = ["fp32", "int8", "bf16", "int8_openvino", "mixed"]
    assert [k for k in s if k != "loads"] == want
    # Interleaved: each round streams every run once, in the same order.
    names = [m for m, _ in streamed]
    assert names[:5] == names[5:] and len(names) == 10
    assert s["mixed"]["lib"].endswith("libonnxruntime.so.1.24.1")
    assert s["int8_openvino"]["lib"] == s["mixed"]["lib"]
    assert s["mixed"]["ms_per_frame"] == 1805 and s["mixed"]["windows"] == 4
    assert s["fp32"]["stages_ms_per_frame"]["encoder"] == 650

    full = {"config": CFG, "env": {}, **res, "mix": got}
    table = tables.mixed(full, {})
    text = "\n".join(table)
    assert "**a precision per graph**" in text and "int8 on the OpenVINO build" in text
    mixed_row = next(line for line in table if "precision per graph" in line)
    chosen = got["chosen"]
    cells = [c.strip() for c in mixed_row.strip("|").split("|")]
    assert cells[1:5] == [tables.mix_label(chosen[g]) for g in mix.STAGES]
    assert cells[-1] == "3.00e-02" and cells[-2] == "1.44×"
    assert "Load average before the streams: 0.50–0.50." in text
    tried = tables.mix_tries(full, None)
    assert len(tried) == 2 + len(got["tries"]) and "**yes**" in tried[-1]
    whole = [line for line in tried if line.startswith("| candidate |")]
    assert len(whole) == 2 and whole[0].endswith("| no |") and "**yes**" in whole[1]
    assert tried[2].startswith("| probe |")


def test_the_step_is_wired_and_runs_alone_with_only():
    assert STEPS["mix"] is mix.measure
    assert main.plan({"mix"}, {}) == [("mix", "start")]
    order = [n for n, _ in main.plan(None, {})]
    assert order.index("bench") < order.index("verify") < order.index("mix")
    names = [n for n, _, _ in tables.TABLES]
    assert names.index("verify-bf16") < names.index("mix") < names.index("mix-tries")
    skipped = tables.mixed({"config": CFG, "mix": {"skipped": "why"}}, {})
    assert skipped[-1] == "| not measured | why |"
    assert tables.mix_tries({"config": CFG, "mix": {"skipped": "why"}}, {}) is None
    assert tables.mixed({"config": CFG}, {}) is None


def test_a_stream_counts_its_windows_after_the_first(monkeypatch):
    """soak_run reads examples/soak's document: the blocks after the first window's."""
    from perf_report import schema

    def block(first, ms, camera):
        return {
            "first_frame": first,
            "frames": 2,
            "ms_per_frame": ms,
            "camera_head_ms_per_frame": camera,
            "other_graphs_ms_per_frame": ms - camera,
            "outside_graphs_ms_per_frame": 0.0,
            "cache_slots": first,
            "encoder_ms_per_frame": ms / 2,
            "decoder_step_ms_per_frame": ms / 4,
            "point_head_ms_per_frame": ms / 8,
        }

    def run(cmd, timeout, env, **kw):
        assert (
            env["ORT_DYLIB_PATH"] == "lib.so" and cmd[cmd.index("--threads") + 1] == 2
        )
        doc = {
            "models": "m", "frames": 10, "height": 384, "width": 512, "threads": 2, "at": 10,
            "rss_start_kib": 1, "rss_at_kib": 1, "rss_end_kib": 1, "cache_slots": 8,
            "cache_bytes": 8, "cache_bytes_per_slot": 1, "cache_layers": 1, "cache_heads": 1,
            "cache_head_dim": 1, "wall_seconds": 1.0, "samples": [], "block": 2,
            # Frames 0-1 encode only, 2-3 hold the first window (its first runs, slow).
            "blocks": [block(0, 500, 0.0), block(2, 9000, 5.0), block(4, 1000, 5.0), block(6, 1100, 5.0)],
        }  # fmt: skip
        schema.dump(Path(cmd[cmd.index("--json") + 1]), doc, schema.SOAK)
        return SimpleNamespace(returncode=0, stderr="")

    monkeypatch.setattr(mix, "run", run)
    got = mix.soak_run(Path("m"), "lib.so", 2)
    assert got["ms_per_frame"] == [1000, 1100]
    assert got["stages_ms_per_frame"]["encoder"] == [500, 550]
    assert got["stages_ms_per_frame"]["camera_head"] == [5.0, 5.0]
