"""The stream API of the installed wheel: results equal the binary's files bit for bit, every
kind of frame, errors as exceptions, bounded memory, threads, Ctrl-C."""

import ast
import json
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import BINARY, ORT, TINY

# A script's preamble: the sample frames and a helper that runs a whole sequence.
PRE = """
import glob, json, os, sys
import numpy as np
import wint3r
FRAMES = sorted(glob.glob(os.path.join(os.environ["SCENE"], "*.jpg")))
model = wint3r.Model(os.environ["TINY"])

def run(frames, stream=None):
    stream = stream or model.stream()
    out = []
    for f in frames:
        out += stream.push(f)
    return out + stream.finish()
"""


def test_poses_and_maps_equal_the_binarys_and_the_librarys(
    py, binary_run, library_maps, tmp_path
):
    dump = tmp_path / "dump"
    got = py.json(
        PRE
        + """
dump = sys.argv[1]
os.makedirs(dump)
res = run(FRAMES)
for r in res:
    for k in ("pose", "quaternion", "depth", "conf", "points", "local_points"):
        np.save(os.path.join(dump, f"{k}{r.index}.npy"), getattr(r, k))
print(json.dumps([dict(index=r.index, name=r.name, focal=r.focal, slots=r.slots) for r in res]))
""",
        str(dump),
    )
    cams = json.loads((binary_run / "cameras.json").read_text())["frames"]
    assert [g["index"] for g in got] == list(range(8)) == [c["index"] for c in cams]
    for g, c in zip(got, cams, strict=True):
        i = c["index"]
        assert g["name"].endswith(c["image"])
        pose = np.load(dump / f"pose{i}.npy")
        assert pose.dtype == np.float64 and pose.shape == (4, 4)
        assert np.array_equal(pose, np.array(c["c2w"])), i
        assert np.array_equal(
            np.load(dump / f"quaternion{i}.npy"), np.array(c["quaternion"])
        )
        assert (
            g["focal"] == c["model_intrinsics"]["fx"]
            and c["focal_source"] == "supplied"
        )
        assert g["slots"]["pose"] == [
            c["pose_slot"]["window"],
            c["pose_slot"]["position"],
        ]
        assert g["slots"]["points"] == [
            c["point_slot"]["window"],
            c["point_slot"]["position"],
        ]
        stem = f"{i:06d}.npy"
        for key, folder in (("depth", "depth"), ("conf", "conf")):
            mine, theirs = (
                np.load(dump / f"{key}{i}.npy"),
                np.load(binary_run / folder / stem),
            )
            assert mine.dtype == np.float32 and mine.shape == theirs.shape == (384, 512)
            assert np.array_equal(mine, theirs, equal_nan=True), (key, i)
        local = np.load(dump / f"local_points{i}.npy")
        world = np.load(dump / f"points{i}.npy")
        assert local.shape == world.shape == (384, 512, 3) and world.dtype == np.float32
        assert np.array_equal(local[..., 2], np.load(binary_run / "depth" / stem))
        for key in ("points", "local_points", "conf"):
            mine, theirs = (
                np.load(dump / f"{key}{i}.npy"),
                np.load(library_maps / f"{key}{i}.npy"),
            )
            assert mine.dtype == theirs.dtype and np.array_equal(mine, theirs), (key, i)
        # World points are the local ones under the pose (computed in float32 by the engine).
        moved = local.astype(np.float64) @ pose[:3, :3].T + pose[:3, 3]
        assert np.allclose(world, moved, rtol=1e-4, atol=1e-4)


def test_every_array_layout_and_a_path_give_the_same_results(py):
    got = py.json(
        PRE
        + """
rgb = [wint3r.decode(f) for f in FRAMES[:5]]
def key(res):
    return [hash(r.pose.tobytes() + r.points.tobytes() + r.conf.tobytes()) for r in res]
base = key(run(FRAMES[:5]))
fortran = key(run([np.asfortranarray(a) for a in rgb]))
# A strided view: every other column of a frame twice as wide, and channels reversed twice.
wide = [np.repeat(a, 2, axis=1)[:, ::2] for a in rgb]
assert all(not w.flags.c_contiguous for w in wide)
strided = key(run(wide))
flipped = key(run([np.ascontiguousarray(a[..., ::-1])[..., ::-1] for a in rgb]))
c_order = key(run(rgb))
paths = key(run([__import__("pathlib").Path(f) for f in FRAMES[:5]]))
print(json.dumps([base == fortran, base == strided, base == flipped, base == c_order,
                  base == paths, len(base)]))
"""
    )
    assert got == [True, True, True, True, True, 5]


@pytest.mark.parametrize(
    ("frame", "message"),
    [
        (
            "np.zeros((64, 96, 3), np.float32)",
            "must be uint8 RGB (H×W×3), not dtype float32",
        ),
        (
            "np.zeros((64, 96, 3), np.float64)",
            "not dtype float64 with shape [64, 96, 3]",
        ),
        ("np.zeros((64, 96, 4), np.uint8)", "must be H×W×3 RGB, not shape [64, 96, 4]"),
        ("np.zeros((64, 96), np.uint8)", "must be H×W×3 RGB, not shape [64, 96]"),
        ("np.zeros((0, 0, 3), np.uint8)", "must not be empty (shape [0, 0, 3])"),
        ("[[1, 2, 3]]", "an H×W×3 uint8 numpy array or an image path, not list"),
        ("'no-such-file.jpg'", "no-such-file.jpg: No such file or directory"),
    ],
)
def test_bad_frames_raise_input_errors(py, frame, message):
    got = py.json(
        PRE
        + f"""
s = model.stream()
try:
    s.push({frame})
    print(json.dumps(None))
except wint3r.Error as e:
    good = s.push(wint3r.decode(FRAMES[0]))  # the stream is still usable
    print(json.dumps([type(e).__name__, str(e), s.frames_pushed, len(good)]))
"""
    )
    want = "IoError" if "No such file" in message else "InputError"
    assert got is not None, "accepted"
    assert got[0] == want and message in got[1], got
    assert got[2:] == [1, 0]


def test_a_frame_of_another_size_mid_stream_raises_input_error(py):
    """A stream's frames are one camera's: an array or a path of another size than frame 0 is
    refused with both sizes, before it reaches the engine, and the stream goes on."""
    got = py.json(
        PRE
        + """
PORTRAIT = os.path.join(os.path.dirname(os.environ["SCENE"]), "portrait", "000000.jpg")
s = model.stream()
a = wint3r.decode(FRAMES[0])
s.push(a)
out = []
for bad in (np.ascontiguousarray(a[:240, :200]), a[:, :-2], PORTRAIT):
    try:
        s.push(bad)
        out.append("accepted")
    except wint3r.Error as e:
        out.append([type(e).__name__, str(e), s.frames_pushed])
# The same size again, as an array and as a path: accepted, numbered on from frame 1.
res = s.push(wint3r.decode(FRAMES[1])) + s.push(FRAMES[2]) + s.finish()
out.append([r.index for r in res])
print(json.dumps(out))
"""
    )
    head = "(W×H), but this stream's frames are 640×480 (frame 0's size)"
    sizes = ["200×240", "638×480", "480×640"]
    for g, size in zip(got[:3], sizes, strict=True):
        assert g[0] == "InputError" and g[1].startswith(f"frame 1: {size} {head}"), g
        assert "resize it first" in g[1] and g[2] == 1, g
    assert got[3] == [0, 1, 2]


def test_push_after_finish_raises_input_error(py):
    got = py.json(
        PRE
        + """
s = model.stream()
a = wint3r.decode(FRAMES[0])
s.push(a)
s.finish()
out = []
try:
    s.push(a)
except wint3r.InputError as e:
    out.append(str(e))
out.append(s.finish())
print(json.dumps(out))
"""
    )
    assert got == ["push after finish", []]


def test_a_broken_model_directory_raises_model_error(py, tmp_path):
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "manifest.json").write_text(
        '{"schema": "wint3r-onnx", "schema_version": 99}'
    )
    got = py.json(
        """
import json, sys, wint3r
out = []
for d in sys.argv[1:]:
    try:
        wint3r.Model(d)
    except wint3r.Error as e:
        out.append([type(e).__name__, isinstance(e, wint3r.ModelError), str(e)])
print(json.dumps(out))
""",
        str(broken),
        str(tmp_path / "missing"),
    )
    assert got[0][0] in ("ModelError",) and got[0][1], got
    assert str(broken) in got[0][2]
    assert (
        got[1][0] in ("IoError", "ModelError")
        and str(tmp_path / "missing") in got[1][2]
    )


def test_a_wrong_runtime_library_raises_ort_error(py, tmp_path):
    fake = tmp_path / "libonnxruntime.so"
    fake.write_bytes(b"not a library")
    got = py.json(
        """
import json, os, sys, wint3r
try:
    wint3r.Model(os.environ["TINY"], ort_lib=sys.argv[1])
    print(json.dumps(None))
except wint3r.Error as e:
    print(json.dumps([type(e).__name__, str(e)]))
""",
        str(fake),
    )
    assert got[0] == "OrtError" and "ONNX Runtime library" in got[1], got


def test_info_is_the_cli_info_as_a_dict(py):
    info = py.json(
        PRE + "print(json.dumps(model.info))",
    )
    assert info["config"] == "tiny" and info["window"] == 4 and info["stride"] == 2
    assert info["onnx_runtime"].startswith("1.31.1")
    assert info["camera_cache"]["bytes_per_slot"] == 8192
    assert sorted(info["graphs"]) == [
        "camera_head",
        "decoder_step",
        "encoder",
        "point_head",
    ]


def test_poses_only_gives_the_same_poses_without_maps(py):
    got = py.json(
        PRE
        + """
full = run(FRAMES)
poses = run(FRAMES, model.stream(poses_only=True))
print(json.dumps([[np.array_equal(a.pose, b.pose) for a, b in zip(full, poses)],
                  [b.points.shape for b in poses[:1]], [b.focal for b in poses[:1]]]))
"""
    )
    assert got == [[True] * 8, [[0, 0, 3]], [None]]


def test_memory_grows_only_by_the_camera_cache(py):
    """500 frames of a 96×64 sequence: the results are dropped, so the process grows only by
    the camera cache (2 slots × 8 KiB a frame for tiny, allocated ahead by at most a quarter)."""
    got = py.json(
        """
import json, os, tracemalloc
import numpy as np
import wint3r
def rss():
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")
model = wint3r.Model(os.environ["TINY"])
s = model.stream(size=96)
rng = np.random.default_rng(0)
frames = [rng.integers(0, 256, (64, 96, 3), dtype=np.uint8) for _ in range(8)]
def push(n):
    for i in range(n):
        for r in s.push(frames[i % 8]):
            assert r.points.shape == (64, 96, 3)
push(100)
tracemalloc.start()
before, cache_before = rss(), s.cache_bytes
push(400)
py_growth = tracemalloc.get_traced_memory()[0]
print(json.dumps([rss() - before, s.cache_bytes - cache_before, s.cache_bytes, py_growth]))
""",
        timeout=900,
    )
    rss_growth, cache_growth, cache_bytes, py_growth = got
    designed = 400 * 2 * 8192
    assert designed <= cache_growth <= 1.5 * designed
    assert cache_bytes <= 1.25 * 500 * 2 * 8192 + 4 * 8192
    # Each frame's maps are ~150 KB: a leak of them would be ~60 MB here.
    assert rss_growth <= cache_growth + 4 * 2**20, got
    assert py_growth < 256 * 1024, got


def test_two_streams_in_two_threads_equal_one_at_a_time(py):
    got = py.json(
        PRE
        + """
import threading
alone = [r.pose.tobytes() + r.points.tobytes() for r in run(FRAMES)]
results = {}
def work(k):
    results[k] = [r.pose.tobytes() + r.points.tobytes() for r in run(FRAMES)]
threads = [threading.Thread(target=work, args=(k,)) for k in range(2)]
for t in threads: t.start()
for t in threads: t.join()
print(json.dumps([results[0] == alone, results[1] == alone]))
"""
    )
    assert got == [True, True]


def test_the_gil_is_released_while_the_graphs_run(py):
    got = py.json(
        PRE
        + """
import threading, time
rgb = [wint3r.decode(f) for f in FRAMES]
spans = []
def work():
    s = model.stream()
    for a in rgb:
        t = time.perf_counter(); s.push(a); spans.append((t, time.perf_counter()))
    t = time.perf_counter(); s.finish(); spans.append((t, time.perf_counter()))
th = threading.Thread(target=work); th.start()
ticks = []
while th.is_alive():
    ticks.append(time.perf_counter())
    sum(range(200))
long = max(spans, key=lambda s: s[1] - s[0])
inside = sum(long[0] < t < long[1] for t in ticks)
print(json.dumps([long[1] - long[0], inside]))
"""
    )
    seconds, inside = got
    assert seconds > 0.05
    assert inside > 100, got  # the main thread ran all along the longest push


def test_ctrl_c_raises_at_the_next_frame_and_keeps_the_finished_ones(py):
    got = py.json(
        PRE
        + """
import os, signal, threading
# Python's own handler, whatever this process inherited (a background job ignores SIGINT).
signal.signal(signal.SIGINT, signal.default_int_handler)
rgb = [wint3r.decode(f) for f in FRAMES] * 3
s = model.stream()
out, interrupted = [], False
threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGINT)).start()
# Python itself may raise it between two pushes too: the loop is inside the try.
try:
    for a in rgb:
        out += s.push(a)
except KeyboardInterrupt:
    interrupted = True
pushed = s.frames_pushed
out += s.finish()
print(json.dumps([interrupted, pushed, [r.index for r in out]]))
"""
    )
    interrupted, pushed, indices = got
    assert interrupted and 0 < pushed < 24
    assert indices == list(range(pushed))


def test_info_names_what_wint3r_info_prints(py):
    text = subprocess.run(
        [str(BINARY), "info", "--models", str(TINY)],
        env=dict(os.environ, ORT_DYLIB_PATH=str(ORT)),
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    info = py.json(PRE + "print(json.dumps(model.info))")
    assert f"config           {info['config']} (precision {info['precision']})" in text
    assert f"onnx runtime     {info['onnx_runtime']}" in text
    for name, g in info["graphs"].items():
        line = next(l for l in text.splitlines() if l.startswith(f"graph {name} "))
        assert " + ".join(g["files"]) in line and f"sha256 {g['sha256'][:12]}" in line
        assert f"opset {g['opset']}" in line


def test_one_stream_from_two_threads_at_once_raises_instead_of_crashing(py):
    got = py.json(
        PRE
        + """
import threading
rgb = [wint3r.decode(f) for f in FRAMES]
s = model.stream()
errors = []
def work():
    for a in rgb:
        try:
            s.push(a)
        except RuntimeError as e:
            errors.append(str(e))
threads = [threading.Thread(target=work) for _ in range(2)]
for t in threads: t.start()
for t in threads: t.join()
done = s.finish()
print(json.dumps([len(errors) + s.frames_pushed, len(errors) > 0, len(done) > 0]))
"""
    )
    assert got == [16, True, True]


def test_the_stub_names_what_the_module_has(py):
    stub = ast.parse(
        (Path(__file__).parents[1] / "wint3r" / "__init__.pyi").read_text()
    )
    classes = {n.name: n for n in stub.body if isinstance(n, ast.ClassDef)}
    functions = {n.name for n in stub.body if isinstance(n, ast.FunctionDef)}
    members = {
        name: sorted(
            getattr(m, "name", None) or getattr(getattr(m, "target", None), "id", None)
            for m in c.body
            if isinstance(m, ast.FunctionDef | ast.AnnAssign)
        )
        for name, c in classes.items()
    }
    got = py.json(
        """
import json, sys, wint3r
want = json.loads(sys.argv[1])
missing = [f"{c}.{m}" for c, ms in want["members"].items() for m in ms
           if not hasattr(getattr(wint3r, c), m)]
missing += [f for f in want["functions"] if not callable(getattr(wint3r, f, None))]
print(json.dumps([missing, sorted(n for n in wint3r.__all__ if not n.startswith("__"))]))
""",
        json.dumps({"members": members, "functions": sorted(functions)}),
    )
    missing, public = got
    assert missing == []
    assert public == sorted(set(classes) | functions)
