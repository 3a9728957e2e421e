"""The `wint3r` binary's outputs read back by independent Python readers.

The Rust tests (tests/it/cli.rs) parse the outputs with hand-written readers; this test reads them the
way users will: points.ply with plyfile, the .npy maps with numpy, the 16-bit preview with Pillow,
run.json / cameras.json with json, trajectory.tum with numpy, the COLMAP model with COLMAP's own
library (pycolmap), preview.png with Pillow. The binary is the one cargo built
(target/debug or target/release, the newer if both exist); if there is none, `cargo build` makes it.
"""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from plyfile import PlyData
from tolerance import assert_close

REPO = Path(__file__).resolve().parents[2]
FRAMES = 3
MODEL_W, MODEL_H = 512, 384
TIMEOUT_S = 300


def target_dir() -> Path:
    d = os.environ.get("CARGO_TARGET_DIR")
    if not d:
        return REPO / "target"
    return Path(d) if Path(d).is_absolute() else REPO / d


def wint3r_binary() -> Path:
    candidates = [target_dir() / profile / "wint3r" for profile in ("debug", "release")]
    found = [p for p in candidates if p.is_file()]
    if found:
        return max(found, key=lambda p: p.stat().st_mtime)
    cargo = shutil.which("cargo")
    if cargo is None:
        pytest.fail(f"no wint3r binary in {[str(c) for c in candidates]} and no `cargo` on PATH to build one")
    build = subprocess.run(
        [cargo, "build", "--bin", "wint3r"], cwd=REPO, capture_output=True, text=True, timeout=1800
    )
    if build.returncode != 0 or not candidates[0].is_file():
        pytest.fail(f"`cargo build --bin wint3r` failed (exit {build.returncode}):\n{build.stderr[-4000:]}")
    return candidates[0]


def ort_lib() -> Path:
    p = Path(os.environ.get("ORT_DYLIB_PATH") or REPO / ".cache/onnxruntime/libonnxruntime.so.1.31.1")
    if not p.is_file():
        pytest.fail(f"{p} is missing: run scripts/fetch-onnxruntime.sh (or `make test`)")
    return p


def write_frames(folder: Path) -> list[Path]:
    """Small smooth 160x120 frames with a moving square (preprocessed to 512x384)."""
    folder.mkdir()
    y, x = np.mgrid[0:120, 0:160]
    paths = []
    for i in range(FRAMES):
        rgb = np.stack([x * 255 // 160, y * 255 // 120, (x + y + 40 * i) % 256], axis=-1).astype(np.uint8)
        rgb[40:70, 20 + 15 * i : 50 + 15 * i] = (250, 240, 30)
        p = folder / f"frame_{i}.png"
        Image.fromarray(rgb).save(p)
        paths.append(p)
    return paths


def reconstruct(tmp: Path, out: Path, *extra: str) -> subprocess.CompletedProcess:
    """`wint3r reconstruct` of tmp/input into `out` with the flags below and `extra`."""
    cmd = [
        str(wint3r_binary()),
        "reconstruct",
        str(tmp / "input"),
        "--models",
        str(REPO / "onnx" / "tiny"),
        "--out",
        str(out),
        "--ort-lib",
        str(ort_lib()),
        "--quiet",
        # The tiny model's random depth is all edges; keep every finite point instead.
        "--no-edge-filter",
        "--max-depth",
        "0",
        # The per-frame cloud, whose points are the pixels frame by frame, each seen once (the
        # fused cloud's tracks are checked in tests/it/fuse.rs).
        "--no-fuse",
        *extra,
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert proc.returncode == 0, f"{cmd} exited {proc.returncode}:\n{proc.stdout}\n{proc.stderr}"
    assert "panicked" not in proc.stderr
    return proc


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    write_frames(tmp / "input")
    out = tmp / "out"
    proc = reconstruct(tmp, out)
    # The same run's COLMAP model as text, beside it.
    reconstruct(tmp, tmp / "text", "--outputs", "colmap", "--colmap-format", "text")
    return out, proc


def test_summary_line(run):
    _, proc = run
    assert proc.stdout.count("\n") == 1 and proc.stdout.endswith("\n"), proc.stdout
    assert proc.stdout.startswith(f"{FRAMES} frames, "), proc.stdout


def test_depth_and_conf_npy(run):
    out, _ = run
    for i in range(FRAMES):
        depth = np.load(out / "depth" / f"{i:06d}.npy", allow_pickle=False)
        conf = np.load(out / "conf" / f"{i:06d}.npy", allow_pickle=False)
        for a in (depth, conf):
            assert a.dtype == np.float32
            assert a.shape == (MODEL_H, MODEL_W)
            assert np.isfinite(a).all()
        assert (depth > 0).all(), "the model's depth is positive"
        assert conf.min() >= 1.0, "confidence is 1 + exp(.)"
        preview = Image.open(out / "depth" / f"{i:06d}.png")
        assert preview.mode == "I;16" and preview.size == (MODEL_W, MODEL_H)
        p = np.asarray(preview).astype(np.int64)
        assert p.min() == 1 and p.max() == 65535, "nearest and farthest depth"
        # Near is dark, far is bright.
        assert p.flat[np.argmin(depth)] == 1 and p.flat[np.argmax(depth)] == 65535


def test_points_ply(run):
    out, _ = run
    ply = PlyData.read(str(out / "points.ply"))
    assert not ply.text and ply.byte_order == "<", "binary little-endian"
    assert [e.name for e in ply.elements] == ["vertex"]
    v = ply["vertex"]
    names = [p.name for p in v.properties]
    assert names == ["x", "y", "z", "red", "green", "blue", "confidence"]
    dtypes = {name: v.data.dtype[name] for name in names}
    for name in ("x", "y", "z", "confidence"):
        assert dtypes[name] == np.dtype("<f4"), (name, dtypes[name])
    for name in ("red", "green", "blue"):
        assert dtypes[name] == np.dtype("u1"), (name, dtypes[name])
    # No filter but "finite": every pixel of every frame.
    assert v.count == FRAMES * MODEL_W * MODEL_H
    conf = np.concatenate([np.load(out / "conf" / f"{i:06d}.npy").ravel() for i in range(FRAMES)])
    np.testing.assert_array_equal(v["confidence"], conf)
    # Frame 0 is the world frame: its world z is its depth map (row-major pixel order).
    depth0 = np.load(out / "depth" / "000000.npy").ravel()
    assert_close(v["z"][: depth0.size], depth0, 1e-5, "frame 0 world z")


def quat_to_rot(q):
    x, y, z, w = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_cameras_json_and_tum(run):
    out, _ = run
    cams = json.loads((out / "cameras.json").read_text())
    assert cams["quaternion_order"] == "xyzw"
    frames = cams["frames"]
    assert [f["index"] for f in frames] == list(range(FRAMES))
    assert [f["image"] for f in frames] == [f"frame_{i}.png" for i in range(FRAMES)]
    tum = np.loadtxt(out / "trajectory.tum", comments="#", ndmin=2)
    assert tum.shape == (FRAMES, 8)
    np.testing.assert_array_equal(tum[:, 0], np.arange(FRAMES))
    for f, row in zip(frames, tum, strict=True):
        q = np.array(f["quaternion"])
        assert abs(np.linalg.norm(q) - 1) < 1e-12 and q[3] >= 0, q
        c2w = np.array(f["c2w"])
        assert c2w.shape == (4, 4)
        np.testing.assert_array_equal(c2w[3], [0, 0, 0, 1])
        r = c2w[:3, :3]
        assert_close(r @ r.T, np.eye(3), 1e-9, "R Rᵀ")
        assert abs(np.linalg.det(r) - 1) < 1e-9
        assert_close(r, quat_to_rot(q), 1e-9, "R of q")
        np.testing.assert_array_equal(c2w[:3, 3], f["translation"])
        # TUM: timestamp tx ty tz qx qy qz qw, the same camera-to-world pose.
        assert_close(row[1:4], f["translation"], 1e-14, "TUM t")
        assert_close(row[4:], q, 1e-14, "TUM q")
        k = f["intrinsics"]
        assert (k["width"], k["height"]) == (160, 120)
        assert k["fx"] > 0 and k["fy"] > 0
        assert (k["cx"], k["cy"]) == (80.0, 60.0)
    assert_close(np.array(frames[0]["c2w"]), np.eye(4), 1e-6, "frame 0 c2w")


def test_run_json(run):
    out, _ = run
    r = json.loads((out / "run.json").read_text())
    assert r["complete"] is True
    assert r["frames"] == FRAMES
    assert r["threads"] == 2
    assert r["skipped_frames"] == []
    assert r["ort_version"].startswith("1.31.")
    assert r["wall_seconds"] > 0
    assert abs(r["frames_per_second"] - FRAMES / r["wall_seconds"]) < 1e-9
    assert set(r["contract"]["graphs"]) == {"encoder", "decoder_step", "point_head", "camera_head"}
    manifest = json.loads((REPO / "onnx" / "tiny" / "manifest.json").read_text())
    for name, g in manifest["graphs"].items():
        assert r["contract"]["graphs"][name] == g["sha256"]


def test_colmap_model_loads_in_pycolmap_with_tracks(run):
    try:
        import pycolmap
    except ImportError:
        pytest.fail("pycolmap is missing: run scripts/setup-python.sh (it is in export/requirements.txt)")
    out, _ = run
    rec = pycolmap.Reconstruction(str(out / "colmap" / "sparse" / "0"))
    n = PlyData.read(str(out / "points.ply"))["vertex"].count
    assert rec.num_images() == FRAMES
    assert rec.num_points3D() == n
    report = json.loads((out / "run.json").read_text())["colmap"]
    assert report["points"] == n
    # Every point in front of its camera has a one-observation track (the tiny model's random
    # depth is positive, so all of them), and each observation is listed by its image.
    assert rec.compute_num_observations() == report["observations"] == n
    assert sum(im.num_points3D for im in rec.images.values()) == n
    for p in rec.points3D.values():
        assert p.track.length() == 1
    # pycolmap's own reprojection of every observation gives the writer's mean.
    rec.update_point_3d_errors()
    got, want = rec.compute_mean_reprojection_error(), report["mean_reprojection_error_px"]
    assert np.isfinite(got) and got > 0
    assert abs(got - want) <= 1e-6 * want, (got, want)


def test_colmap_binary_and_text_models_read_the_same_in_pycolmap(run):
    import pycolmap

    out, _ = run
    model = out / "colmap" / "sparse" / "0"
    assert sorted(p.name for p in model.iterdir()) == ["cameras.bin", "images.bin", "points3D.bin"]
    text_model = out.parent / "text" / "colmap" / "sparse" / "0"
    assert sorted(p.name for p in text_model.iterdir()) == ["cameras.txt", "images.txt", "points3D.txt"]
    b, t = pycolmap.Reconstruction(str(model)), pycolmap.Reconstruction(str(text_model))
    assert b.num_points3D() == t.num_points3D() > 0
    for i, cam in b.cameras.items():
        assert cam.model == t.cameras[i].model == pycolmap.CameraModelId.PINHOLE
        assert (cam.width, cam.height) == (t.cameras[i].width, t.cameras[i].height) == (160, 120)
        np.testing.assert_array_equal(cam.params, t.cameras[i].params)
    for i, im in b.images.items():
        ti = t.images[i]
        assert (im.name, im.camera_id) == (ti.name, ti.camera_id)
        np.testing.assert_array_equal(im.cam_from_world().matrix(), ti.cam_from_world().matrix())
        xy = np.array([p.xy for p in im.points2D])
        # The text holds each f32 pixel's shortest digits, read back as f64: equal as f32.
        np.testing.assert_array_equal(
            xy.astype(np.float32), np.array([p.xy for p in ti.points2D], np.float32)
        )
        assert [p.point3D_id for p in im.points2D] == [p.point3D_id for p in ti.points2D]
    for i, p in b.points3D.items():
        q = t.points3D[i]
        np.testing.assert_array_equal(p.xyz.astype(np.float32), q.xyz.astype(np.float32))
        np.testing.assert_array_equal(p.color, q.color)
        assert p.error == q.error
        assert [(e.image_id, e.point2D_idx) for e in p.track.elements] == [
            (e.image_id, e.point2D_idx) for e in q.track.elements
        ]


def test_preview_png(run):
    out, _ = run
    img = Image.open(out / "preview.png")
    assert img.format == "PNG" and img.mode == "RGB" and img.size == (1024, 768)
    rgb = np.asarray(img).reshape(-1, 3)
    background = (rgb == (24, 24, 28)).all(axis=1)
    assert 0.01 < 1 - background.mean() < 0.99, "points drawn on the background"
