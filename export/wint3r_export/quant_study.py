"""Which int8 scheme each stage should use on this CPU: speed and deviation from fp32, per stage.

For every graph and every scheme of `quantize.SCHEMES` that applies to it, the quantized graph is
run on the inputs the fp32 pipeline gives that graph in its second window (frames 2-5; the
camera head then sees the first window's cache), for two sequences: the shared room's real frames
and random frames. Deviation per output = max |q - fp32| / max |fp32| ("max") and the median of
|q - fp32| / |fp32| over the elements larger than 1e-3 of the maximum ("median"). Times are
medians over interleaved rounds (every scheme of a stage once per round), on the room input.

`choose` keeps, per stage, the fastest scheme whose deviation (its worst output, on either
sequence) is no worse than that of `dynamic`, the per-tensor scheme every earlier int8 release
used. Schemes within 5% of the fastest, or within 0.5% of a whole window's fp32 time, count as
tied, and the most accurate of them wins; a scheme within 25% of the fastest with at most half
the winner's deviation wins instead (per-tensor weights saturate AVX2's 16-bit pair sums: on a
Zen 3 EPYC the per-tensor encoder was 9% faster than the per-channel one at 8.6x its deviation).
The point head, fp32 in those releases, takes a convolution scheme (`conv-dynamic`, `conv-static`)
only where its deviation is no worse than the worst of the stages chosen before it. `end_to_end`
then runs whole sequences through recipes and reports points, confidence and poses against fp32.

For the encoder and the decoder step the study also measures lead variants (`BASE+leadP`: the
first P% of the linear layers kept fp32) of each base as accurate as `dynamic`. `ladder` builds
from the chosen recipe a rung per share, and `accurate` takes the fastest rung whose points, run
end to end, stay within `POINTS_BOUND` of fp32 (`--recipe accurate`).

The quantized graphs stay in the work folder, each with a key beside it (the fp32 graph's
sha256, the scheme, the quantizing code's sha256 and ONNX Runtime's version, the calibration
frames' sha256 where the scheme has them): a later study or recipe reuses a graph only while its
key matches.

python -m wint3r_export.quant_study --models models/full --work DIR [--out study.json]
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from . import preprocess
from .quant_common import cpu_session, deviation, frame_feeds
from .quantize import (
    CALIBRATED,
    CONV_SCHEMES,
    GRAPHS,
    LEAD_BASES,
    LEADS,
    MATMUL_SCHEMES,
    RECIPES,
    lead_scheme,
    quantize_dir,
    quantize_graph,
    split_lead,
)
from .reference import OnnxGraphs, camera_cache, run_onnx, schedule

REPO = Path(__file__).resolve().parents[2]
ROOM = REPO.parent / "shared" / "data" / "room" / "rgb"
TARGET = (512, 384)  # (w, h): the report's resolution, the 4:3 bucket
FRAMES = 6  # two windows of 4 with stride 2


def room_images(n: int = FRAMES) -> np.ndarray:
    paths = sorted(ROOM.glob("*.png"), key=lambda p: int(p.stem))[:n]
    if len(paths) < n:
        raise FileNotFoundError(
            f"{ROOM}: {len(paths)} frames, {n} needed (the study measures on real frames: "
            "give it a folder of frames like the ones the model will run on, --calibration DIR)"
        )
    return np.stack([preprocess.load(p, TARGET)[0] for p in paths])


def random_images(n: int = FRAMES, seed: int = 0) -> np.ndarray:
    """Uniform noise pictures, normalised as real frames are."""
    rgb = np.random.default_rng(seed).integers(0, 256, (n, TARGET[1], TARGET[0], 3), dtype=np.uint8)
    return np.stack([preprocess.normalise(x) for x in rgb])


def stage_inputs(
    graphs: OnnxGraphs, images: np.ndarray, head_feeds: list[dict] | None = None
) -> dict[str, dict[str, np.ndarray]]:
    """Each graph's inputs in the second window of `images`, from the fp32 graphs. `head_feeds`,
    if given, gets the point head's inputs of every window, one frame each (conv-static's
    calibration samples, as `quant_common.point_head_feeds` makes them), from the same run."""
    windows = schedule(
        images.shape[0], graphs.manifest["window"]["size"], graphs.manifest["window"]["stride"]
    )
    cache = camera_cache(graphs.manifest)
    state = graphs.initial_state
    tokens = {}
    feeds: dict[str, dict[str, np.ndarray]] = {}
    for t, frames in enumerate(windows if head_feeds is not None else windows[:2]):
        new = [f for f in frames if f not in tokens]
        enc_in = {"images": np.ascontiguousarray(images[new])}
        tokens.update(zip(new, graphs.run("encoder", **enc_in)["tokens"], strict=True))
        dec_in = {"tokens": np.stack([tokens[f] for f in frames]), "state": state}
        dec = graphs.run("decoder_step", **dec_in)
        head_in = {"feat_global": dec["feat_global"], "feat_final": dec["feat_final"]}
        cam_in = {"camera": dec["camera"], **cache.inputs()}
        cam = graphs.run("camera_head", **cam_in)
        cache.append(cam["present_keys"], cam["present_values"])
        state = dec["state_out"]
        if head_feeds is not None:
            head_feeds += frame_feeds(dec)
        if t == 1:
            feeds = {"encoder": enc_in, "decoder_step": dec_in, "point_head": head_in, "camera_head": cam_in}
    return feeds


def schemes_for(graph: str) -> tuple[str, ...]:
    return ("fp32", *(CONV_SCHEMES if graph == "point_head" else MATMUL_SCHEMES))


# The graphs whose leading layers `accurate` keeps fp32: the deep ones whose early errors grow
# (the camera head is a fifth of a percent of a window; the point head has its own schemes).
LEAD_GRAPHS = ("encoder", "decoder_step")


def lead_schemes_for(graph: str, rows: dict) -> list[str]:
    """The lead variants worth measuring once a graph's schemes are: those of each base at least
    as accurate as `dynamic` (per-tensor weights saturate AVX2's 16-bit sums, so there the
    per-channel base is the accurate one)."""
    if graph not in LEAD_GRAPHS:
        return []
    limit = worst(rows["dynamic"], JUDGED[graph])
    bases = [b for b in LEAD_BASES if worst(rows[b], JUDGED[graph]) <= limit]
    return [lead_scheme(b, p) for b in bases for p in LEADS]


def graph_path(work: Path, manifest: dict, graph: str, scheme: str) -> Path:
    return work / scheme / manifest["graphs"][graph]["file"]


# The code that writes a quantized graph: a graph in the work folder is reused only while these
# are what made it (an edit of any makes it anew, as it would otherwise measure old code).
_QUANTIZERS = ("quantize.py", "conv_static.py", "quant_common.py")


@functools.cache
def _code_sha256(names: tuple[str, ...]) -> str:
    """The quantizing code's sha256, read once per process (the code that process runs)."""
    code = hashlib.sha256()
    for name in names:
        code.update((Path(__file__).parent / name).read_bytes())
    return code.hexdigest()


def graph_key(manifest: dict, graph: str, scheme: str, frames: np.ndarray | None = None) -> dict:
    """What a quantized graph in the work folder was made from: the fp32 graph, the scheme, the
    quantizing code (ours and ONNX Runtime's quantizer) and, for a scheme that calibrates, the
    frames."""
    import onnxruntime

    key = {
        "fp32_sha256": manifest["graphs"][graph]["sha256"],
        "scheme": scheme,
        "code_sha256": _code_sha256(_QUANTIZERS),
        "onnxruntime": onnxruntime.__version__,
    }
    if frames is not None and scheme in CALIBRATED:
        key["frames_sha256"] = hashlib.sha256(np.ascontiguousarray(frames).tobytes()).hexdigest()
    return key


def _key_path(path: Path) -> Path:
    return path.with_name(path.name + ".key.json")


def made_graph(
    work: Path, manifest: dict, graph: str, scheme: str, frames: np.ndarray | None = None
) -> Path | None:
    """The quantized graph a study left in `work`, if its key matches (the frames only where
    given: a recipe applied after a study takes the graphs that study calibrated)."""
    path = graph_path(work, manifest, graph, scheme)
    if scheme == "fp32" or not path.is_file() or not _key_path(path).is_file():
        return None
    try:
        have = json.loads(_key_path(path).read_text())
    except (OSError, ValueError):
        return None
    want = graph_key(manifest, graph, scheme, frames)
    return path if all(have.get(k) == v for k, v in want.items()) else None


def made_graphs(work: Path, manifest: dict):
    """`quantize_dir`'s `graph_file`: the graphs a study made in `work` that are still current."""
    return functools.partial(made_graph, work, manifest)


def study(
    fp32_dir: Path, work: Path, threads: int = 2, rounds: int = 3, log=print, frames: np.ndarray | None = None
) -> dict:
    """Speed and deviation of every scheme, per stage (see the module's doc). `frames`: the real
    frames to measure on (at least `FRAMES`), the shared room's unless given."""
    fp32_dir, work = Path(fp32_dir), Path(work)
    real = room_images() if frames is None else frames
    if real.shape[0] < FRAMES:
        raise ValueError(f"the study needs {FRAMES} real frames, got {real.shape[0]}")
    graphs = OnnxGraphs(fp32_dir, threads=threads, cpu_only=True)
    manifest = graphs.manifest
    # conv-static calibrates on every window of the real frames (the first window's point maps,
    # from the initial state, span a wider range); the random frames stay unseen.
    calibration: list[dict] = []
    inputs = {
        "room": stage_inputs(graphs, real, calibration),
        "random": stage_inputs(graphs, random_images()),
    }
    del graphs
    out: dict = {"threads": threads, "rounds": rounds, "resolution": list(TARGET), "stages": {}}
    for graph in GRAPHS:
        stage = _Stage(graph, fp32_dir, work, manifest, inputs, threads, real, calibration, log)
        for scheme in schemes_for(graph):
            stage.measure(scheme)
        for scheme in lead_schemes_for(graph, stage.rows):
            stage.measure(scheme)
        stage.time(rounds)
        out["stages"][graph] = {"calls": _calls(graph, inputs["room"][graph]), "schemes": stage.rows}
        del stage
    return out


class _Stage:
    """One graph's schemes in the study: each quantized (or reused), its deviation from fp32 on
    every input, then all timed in interleaved rounds."""

    def __init__(self, graph, fp32_dir, work, manifest, inputs, threads, real, calibration, log):
        self.graph, self.work, self.manifest = graph, work, manifest
        self.src = fp32_dir / manifest["graphs"][graph]["file"]
        self.inputs, self.threads, self.log = inputs, threads, log
        self.real, self.calibration = real, calibration
        self.sessions: dict = {}
        self.rows: dict = {}
        self.refs: dict = {}

    def measure(self, scheme: str) -> None:
        graph, work, manifest = self.graph, self.work, self.manifest
        path = self.src if scheme == "fp32" else graph_path(work, manifest, graph, scheme)
        if scheme != "fp32" and made_graph(work, manifest, graph, scheme, self.real) is None:
            self.log(f"quantizing {graph} with {scheme}")
            path.parent.mkdir(parents=True, exist_ok=True)
            _key_path(path).unlink(missing_ok=True)
            t0 = time.time()
            quantize_graph(self.src, path, scheme, calibration=self.calibration)
            _key_path(path).write_text(json.dumps(graph_key(manifest, graph, scheme, self.real)))
            self.log(f"  {time.time() - t0:.0f} s")
        sess = self.sessions[scheme] = cpu_session(path, self.threads)
        names = [o.name for o in sess.get_outputs()]
        dev = {}
        for k, feed in self.inputs.items():
            got = sess.run(None, feed[graph])
            ref = self.refs.setdefault(k, got)  # fp32 is measured first
            dev[k] = {n: deviation(g, r) for n, g, r in zip(names, got, ref, strict=True)}
        self.rows[scheme] = {"deviation": dev, "seconds": [], "bytes": path.stat().st_size}

    def time(self, rounds: int) -> None:
        for _ in range(rounds):
            for scheme, sess in self.sessions.items():
                t0 = time.perf_counter()
                sess.run(None, self.inputs["room"][self.graph])
                self.rows[scheme]["seconds"].append(time.perf_counter() - t0)
        for scheme, r in self.rows.items():
            r["median_s"] = statistics.median(r["seconds"])
            self.log(
                f"{self.graph:13s} {scheme:20s} {r['median_s'] * 1e3:9.1f} ms  worst max rel {worst(r):.2e}"
            )


def _calls(graph: str, feed: dict) -> str:
    lead = next(iter(feed.values())).shape[0]
    return {"encoder": f"{lead} frames", "camera_head": "one window"}.get(graph, "one window of 4 frames")


def worst(row: dict, outputs: tuple[str, ...] | None = None) -> float:
    """A scheme's worst max-relative deviation over its outputs and both sequences."""
    return max(
        d["max"]
        for seq in row["deviation"].values()
        for name, d in seq.items()
        if outputs is None or name in outputs
    )


# The outputs a stage is judged by: what later stages or the user read (the camera head's keys
# and values feed later windows, and follow from the same products as its poses).
JUDGED = {
    "encoder": ("tokens",),
    "decoder_step": ("state_out", "feat_final", "feat_global", "camera"),
    "point_head": ("points", "conf"),
    "camera_head": ("poses", "present_keys", "present_values"),
}


# Speeds this close count as equal: medians of a few rounds on a shared 2-core machine.
TIE = 0.05
# A difference this small against a whole window's fp32 time is no speed a user can see.
WINDOW_TIE = 0.005
# A scheme this much slower than the fastest still wins if it at least halves its deviation:
# int8 is chosen for speed, but not at any cost in accuracy.
ACCURATE_TIE, ACCURATE_GAIN = 0.25, 2.0


def choose(result: dict) -> dict[str, str]:
    """The recipe the study's rule picks (see the module's doc)."""
    recipe, bound = {}, 0.0
    # One window in fp32: each stage is timed on one steady-state window's call.
    window = sum(st["schemes"]["fp32"]["median_s"] for st in result["stages"].values())
    for graph in ("encoder", "decoder_step", "camera_head", "point_head"):
        rows = result["stages"][graph]["schemes"]
        dev = {s: worst(r, JUDGED[graph]) for s, r in rows.items()}
        limit = bound if graph == "point_head" else dev["dynamic"]
        ok = [s for s in rows if dev[s] <= limit or s == "fp32"]
        fastest = min(rows[s]["median_s"] for s in ok)
        # A tie, won by the more accurate: within TIE of the fastest (two schemes on one kernel
        # differ by noise only), or within WINDOW_TIE of a whole window's time (a stage that
        # costs nothing next to the others buys no speed with its accuracy).
        slack = max(fastest * TIE, window * WINDOW_TIE)
        tied = [s for s in ok if rows[s]["median_s"] <= fastest + slack]
        best = min(tied, key=lambda s: (dev[s], rows[s]["median_s"]))
        # A slower scheme within ACCURATE_TIE of the fastest that cuts the winner's deviation
        # ACCURATE_GAIN-fold wins instead (the most accurate of such).
        better = [
            s
            for s in ok
            if rows[s]["median_s"] <= fastest * (1 + ACCURATE_TIE) and dev[s] * ACCURATE_GAIN <= dev[best]
        ]
        best = min([best, *better], key=lambda s: (dev[s], rows[s]["median_s"]))
        recipe[graph] = best
        if graph != "point_head":
            bound = max(bound, dev[best])
    return {g: recipe[g] for g in GRAPHS}


# The bound on int8's points the project aims at: max relative deviation from fp32 over whole
# sequences (docs/performance.md, Targets).
POINTS_BOUND = 5e-2
SEQUENCES = ("room", "random")


def ladder(result: dict, chosen: dict[str, str]) -> dict[str, dict[str, str]]:
    """Recipes from `chosen` towards fp32: for each share in `LEADS`, `chosen` with that leading
    share of the encoder's and decoder step's linear layers kept fp32, on the base each was
    chosen with (where the study measured that variant; a graph without one keeps its scheme)."""
    rungs = {"chosen": dict(chosen)}
    for percent in LEADS:
        recipe = dict(chosen)
        for graph in LEAD_GRAPHS:
            base, had = split_lead(chosen[graph])
            lead = lead_scheme(base, percent)
            if percent > had and lead in result["stages"][graph]["schemes"]:
                recipe[graph] = lead
        if recipe not in rungs.values():
            rungs[f"lead{percent}"] = recipe
    return rungs


def window_seconds(result: dict, recipe: dict[str, str]) -> float:
    """One steady-state window's time through `recipe`, from the study's stage medians."""
    return sum(result["stages"][g]["schemes"][s]["median_s"] for g, s in recipe.items())


def accurate(result: dict, bound: float | None = None) -> dict:
    """Of the ladder's recipes run end to end (`result["end_to_end"]`), the fastest whose points
    stay within `bound` (`POINTS_BOUND`) of fp32 on every sequence: `name` and `recipe`, None
    where none does."""
    bound = POINTS_BOUND if bound is None else bound
    e2e = result["end_to_end"]
    fp32 = window_seconds(result, dict.fromkeys(GRAPHS, "fp32"))
    rungs = {}
    for name in result["ladder"]:
        window = window_seconds(result, e2e[name]["recipe"])
        points = max(e2e[name][k]["points"]["max"] for k in SEQUENCES)
        rungs[name] = {
            "window_s": window,
            "speedup": fp32 / window,
            "points": points,
            "within": points <= bound,
        }
    within = [n for n, r in rungs.items() if r["within"]]
    best = min(within, key=lambda n: rungs[n]["window_s"]) if within else None
    return {"bound": bound, "rungs": rungs, "name": best, "recipe": e2e[best]["recipe"] if best else None}


def confident_deviation(got: np.ndarray, ref: np.ndarray, conf: np.ndarray) -> dict:
    """`deviation` over the points (N, H, W, 3) whose fp32 confidence (N, H, W) is at least its
    frame's median, the half a viewer or a mesher keeps, on the scale of all points (max |ref|),
    so that it compares with theirs. The max over all points can sit at a few of the least
    confident (on the room, Zen 4: at the 0.7th percentile of its frame's confidence)."""
    keep = conf >= np.median(conf.reshape(conf.shape[0], -1), axis=1)[:, None, None]
    return deviation(got[keep], ref[keep], scale=float(np.abs(np.asarray(ref, np.float64)).max()))


def end_to_end(
    fp32_dir: Path,
    recipes: dict[str, dict[str, str]],
    work: Path,
    threads: int = 2,
    frames: int = 8,
    log=print,
    real: np.ndarray | None = None,
) -> dict:
    """Whole sequences (the room's first `frames` frames, or the real frames `real`, and as many
    random frames) through each recipe's directory, against fp32: points (world), confidence
    and poses, max and median; and the points a user keeps after the usual confidence filter
    (`confident_deviation`)."""
    fp32_dir, work = Path(fp32_dir), Path(work)
    manifest = json.loads((fp32_dir / "manifest.json").read_text())
    real = room_images(frames) if real is None else real
    seqs = {"room": real, "random": random_images(real.shape[0], seed=1)}
    ref_graphs = OnnxGraphs(fp32_dir, threads=threads, cpu_only=True)
    refs = {k: run_onnx(ref_graphs, imgs) for k, imgs in seqs.items()}
    del ref_graphs
    out = {}
    for name, recipe in recipes.items():
        d = work / f"recipe-{name}"
        quantize_dir(fp32_dir, d, recipe, log=log, graph_file=made_graphs(work, manifest))
        graphs = OnnxGraphs(d, threads=threads, cpu_only=True)
        res = {"recipe": recipe, "frames": frames}
        for k, imgs in seqs.items():
            t0 = time.perf_counter()
            got = run_onnx(graphs, imgs)
            seconds = time.perf_counter() - t0
            ref = refs[k]
            res[k] = {
                "points": deviation(got.points_world, ref.points_world),
                "points_confident": confident_deviation(got.points_world, ref.points_world, ref.conf),
                "conf": deviation(got.conf, ref.conf),
                "poses": deviation(got.poses, ref.poses),
                "same_slots": bool((got.point_slot == ref.point_slot).all()),
                "seconds": seconds,
            }
            dev = " ".join(f"{o} {res[k][o]['max']:.2e}" for o in ("points", "conf", "poses"))
            log(f"{name:14s} {k:6s} max rel: {dev}")
        out[name] = res
        del graphs
    return out


def _attention_graphs(batch: int, tokens: int, heads: int, dim: int) -> dict[str, bytes]:
    """One attention over (batch, heads, tokens, dim) inputs q, k, v, four ways: ONNX Runtime's
    `MultiHeadAttention` (flash, what the fp32 graphs use for whole windows), the materialised
    fp32 chain, and int8 chains where QKᵀ, PV or both multiply u8 activations (dynamic, per
    tensor) by symmetric s8 keys or values (the fast int8 kernels need s8 on one side)."""
    from onnx import TensorProto as T
    from onnx import helper as h
    from onnx import numpy_helper as nh

    def graph(nodes, inits):
        inputs = [h.make_tensor_value_info(n, T.FLOAT, [batch, heads, tokens, dim]) for n in "qkv"]
        used = {i for n in nodes for i in n.input}
        inits = [i for i in inits if i.name in used]
        g = h.make_graph(nodes, "attention", inputs, [h.make_tensor_value_info("o", T.FLOAT, None)], inits)
        m = h.make_model(g, opset_imports=[h.make_opsetid("", 21), h.make_opsetid("com.microsoft", 1)])
        m.ir_version = 10
        return m.SerializeToString()

    consts = [
        nh.from_array(np.array(dim**-0.5, np.float32), "scale"),
        nh.from_array(np.array(0, np.int8), "z8"),
        nh.from_array(np.array(1 / 127, np.float32), "c127"),
        nh.from_array(np.array([batch, tokens, heads * dim], np.int64), "bnd"),
    ]

    def s8(x):  # symmetric int8: scale = max|x| / 127
        return [
            h.make_node("Abs", [x], [x + "_abs"]),
            h.make_node("ReduceMax", [x + "_abs"], [x + "_max"], keepdims=0),
            h.make_node("Mul", [x + "_max", "c127"], [x + "_s"]),
            h.make_node("QuantizeLinear", [x, x + "_s", "z8"], [x + "_q"]),
        ]

    scores_fp32 = [
        h.make_node("Transpose", ["k"], ["kT"], perm=[0, 1, 3, 2]),
        h.make_node("MatMul", ["q", "kT"], ["s"]),
        h.make_node("Mul", ["s", "scale"], ["logits"]),
    ]
    scores_int8 = [
        h.make_node("DynamicQuantizeLinear", ["q"], ["q_q", "q_s", "q_z"]),
        h.make_node("Transpose", ["k"], ["kT"], perm=[0, 1, 3, 2]),
        *s8("kT"),
        h.make_node("MatMulInteger", ["q_q", "kT_q", "q_z", "z8"], ["s_i"]),
        h.make_node("Cast", ["s_i"], ["s_f"], to=T.FLOAT),
        h.make_node("Mul", ["q_s", "kT_s"], ["s_scale"]),
        h.make_node("Mul", ["s_scale", "scale"], ["s_scale2"]),
        h.make_node("Mul", ["s_f", "s_scale2"], ["logits"]),
    ]
    softmax = [h.make_node("Softmax", ["logits"], ["p"], axis=-1)]
    pv_fp32 = [h.make_node("MatMul", ["p", "v"], ["o"])]
    pv_int8 = [
        h.make_node("DynamicQuantizeLinear", ["p"], ["p_q", "p_s", "p_z"]),
        *s8("v"),
        h.make_node("MatMulInteger", ["p_q", "v_q", "p_z", "z8"], ["o_i"]),
        h.make_node("Cast", ["o_i"], ["o_f"], to=T.FLOAT),
        h.make_node("Mul", ["p_s", "v_s"], ["o_scale"]),
        h.make_node("Mul", ["o_f", "o_scale"], ["o"]),
    ]
    to_bnd = []
    for x in "qkv":
        to_bnd += [
            h.make_node("Transpose", [x], [x + "_t"], perm=[0, 2, 1, 3]),
            h.make_node("Reshape", [x + "_t", "bnd"], [x + "_3"]),
        ]
    mha = h.make_node(
        "MultiHeadAttention", ["q_3", "k_3", "v_3"], ["o"], domain="com.microsoft", num_heads=heads
    )
    return {
        "fp32 MultiHeadAttention": graph([*to_bnd, mha], consts),
        "fp32 MatMul chain": graph([*scores_fp32, *softmax, *pv_fp32], consts),
        "int8 QKᵀ": graph([*scores_int8, *softmax, *pv_fp32], consts),
        "int8 PV": graph([*scores_fp32, *softmax, *pv_int8], consts),
        "int8 QKᵀ and PV": graph([*scores_int8, *softmax, *pv_int8], consts),
    }


def attention(manifest: dict, threads: int = 2, rounds: int = 5, seed: int = 0, log=print) -> dict:
    """The decoder's attention products in int8 (which `dynamic` leaves in fp32): time and
    deviation from an exact float64 attention, at the image branch's two self-attention sizes at
    512×384: over the whole window (one sequence) and within each frame (4 sequences)."""
    import onnxruntime as ort

    cfg = manifest["config"]
    heads, dim = cfg["dec_heads"], cfg["dec_dim"] // cfg["dec_heads"]
    patches = (TARGET[0] // cfg["patch_size"]) * (TARGET[1] // cfg["patch_size"])
    window = manifest["window"]["size"]
    # Each frame's patches and its camera token.
    sizes = {"window": (1, window * (patches + 1)), "frame": (window, patches + 1)}
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    rng = np.random.default_rng(seed)
    out = {}
    for label, (batch, tokens) in sizes.items():
        q, k, v = (rng.standard_normal((batch, heads, tokens, dim)).astype(np.float32) for _ in range(3))
        s = np.einsum("bhnd,bhmd->bhnm", q.astype(np.float64), k.astype(np.float64)) * dim**-0.5
        p = np.exp(s - s.max(-1, keepdims=True))
        exact = np.einsum("bhnm,bhmd->bhnd", p / p.sum(-1, keepdims=True), v.astype(np.float64))
        del s, p
        sessions = {
            name: ort.InferenceSession(g, opts, providers=["CPUExecutionProvider"])
            for name, g in _attention_graphs(batch, tokens, heads, dim).items()
        }
        feed = {"q": q, "k": k, "v": v}
        rows = {}
        for name, sess in sessions.items():
            got = sess.run(None, feed)[0]
            if got.ndim == 3:  # MultiHeadAttention's (batch, tokens, heads·dim)
                got = got.reshape(batch, tokens, heads, dim).transpose(0, 2, 1, 3)
            rows[name] = {"deviation": deviation(got, exact), "seconds": []}
        for _ in range(rounds):
            for name, sess in sessions.items():
                t0 = time.perf_counter()
                sess.run(None, feed)
                rows[name]["seconds"].append(time.perf_counter() - t0)
        for name, r in rows.items():
            r["median_s"] = statistics.median(r["seconds"])
            ms, dev = r["median_s"] * 1e3, r["deviation"]["max"]
            log(f"attention {label} ({batch}×{tokens}) {name:24s} {ms:8.1f} ms  max rel {dev:.2e}")
        out[label] = {"batch": batch, "tokens": tokens, "heads": heads, "head_dim": dim, "variants": rows}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--models", type=Path, required=True, help="the fp32 model directory")
    ap.add_argument("--work", type=Path, required=True, help="where the quantized graphs are kept")
    ap.add_argument("--out", type=Path, help="write the results here (JSON)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--frames", type=int, default=8, help="frames of the end-to-end sequences")
    args = ap.parse_args(argv)
    res = study(args.models, args.work, args.threads, args.rounds)
    chosen = choose(res)
    print("chosen:", chosen)
    res["chosen"] = chosen
    res["ladder"] = ladder(res, chosen)
    res["end_to_end"] = end_to_end(
        args.models,
        {"int8": RECIPES["int8"], **res["ladder"]},
        args.work,
        args.threads,
        args.frames,
    )
    res["accurate"] = accurate(res)
    print(f"accurate (points within {POINTS_BOUND:g} of fp32):", res["accurate"]["recipe"])
    if args.out:
        args.out.write_text(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
