"""The reference preprocessing: buckets, EXIF orientation, padding, normalisation, sequences."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from tolerance import EPS32, assert_close

from wint3r_export import preprocess as pp

FIXTURES = pp.REPO / "tests/fixtures/preprocess"


def _png(w: int, h: int, colour=(200, 120, 40)) -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (w, h), colour).save(buf, format="PNG")
    return buf.getvalue()


@pytest.mark.parametrize(
    ("size", "target"),
    [
        ((1920, 1080), (512, 288)),
        ((640, 480), (512, 384)),
        ((800, 600), (512, 384)),
        ((512, 512), (512, 384)),
        ((1000, 1000), (512, 384)),
        ((1024, 640), (512, 288)),
        ((300, 200), (512, 336)),
        ((2048, 1024), (512, 256)),
        ((1080, 1920), (288, 512)),
        ((1242, 375), (512, 224)),
        ((1, 1), (512, 384)),
    ],
)
def test_bucket_examples(size, target):
    assert pp.target_for(*size) == target
    tensor, rgb, geometry = pp.load(_png(*size))
    assert rgb.shape == (target[1], target[0], 3) and rgb.dtype == np.uint8
    assert tensor.shape == (3, target[1], target[0]) and tensor.dtype == np.float32
    assert (geometry.orig_w, geometry.orig_h) == size
    assert (geometry.target_w, geometry.target_h) == target
    assert max(geometry.resized_w, geometry.resized_h) == pp.LONG_EDGE


def test_resized_size_rounds_like_python():
    assert pp.resized_size(300, 200) == (512, 341)
    assert pp.resized_size(1242, 375) == (512, 155)
    # 3 * 512 / 1024 = 1.5 -> 2 and 5 * 512 / 1024 = 2.5 -> 2: ties go to the even neighbour.
    assert pp.resized_size(1024, 3) == (512, 2)
    assert pp.resized_size(1024, 5) == (512, 2)
    with pytest.raises(ValueError, match="would be"):
        pp.resized_size(1100, 1)


def test_resample_filter_choice():
    """Lanczos above 512, bicubic otherwise (also up), no resize at exactly 512."""
    rng = np.random.default_rng(0)
    for w, h, method in [(800, 600, Image.Resampling.LANCZOS), (200, 150, Image.Resampling.BICUBIC)]:
        img = Image.fromarray(rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
        rgb, _ = pp.resize_crop(img)
        assert np.array_equal(rgb, np.asarray(img.resize((512, 384), method)))
    img = Image.fromarray(rng.integers(0, 256, (384, 512, 3), dtype=np.uint8))
    assert np.array_equal(pp.resize_crop(img)[0], np.asarray(img))


def test_lower_long_edges_scale_the_buckets():
    """`--size`: buckets scaled to the long edge, heights rounded down to 16; 512 is upstream."""
    assert pp.buckets(512) == pp.BUCKETS
    assert pp.buckets(384) == ((384, 288), (384, 240), (384, 208), (384, 192), (384, 160))
    assert pp.target_for(1920, 1080, 384) == (384, 208)
    assert pp.target_for(1080, 1920, 256) == (144, 256)
    rng = np.random.default_rng(1)
    img = Image.fromarray(rng.integers(0, 256, (480, 640, 3), dtype=np.uint8))
    rgb, g = pp.resize_crop(img, long_edge=384)
    assert np.array_equal(rgb, np.asarray(img.resize((384, 288), Image.Resampling.LANCZOS)))
    assert (g.resized_w, g.resized_h, g.target_w, g.target_h) == (384, 288, 384, 288)


# Pillow's transposition for each EXIF orientation (what the camera must be undone with).
_UNDO = {
    1: None,
    2: Image.Transpose.FLIP_LEFT_RIGHT,
    3: Image.Transpose.ROTATE_180,
    4: Image.Transpose.FLIP_TOP_BOTTOM,
    5: Image.Transpose.TRANSPOSE,
    6: Image.Transpose.ROTATE_270,
    7: Image.Transpose.TRANSVERSE,
    8: Image.Transpose.ROTATE_90,
}
# Its inverse: how to store a picture so that orientation o shows it upright.
_STORE = {1: None, 6: Image.Transpose.ROTATE_90, 8: Image.Transpose.ROTATE_270}


@pytest.mark.parametrize("orientation", range(1, 9))
def test_exif_orientation(orientation):
    upright = np.zeros((48, 64, 3), np.uint8)
    upright[:24, :32] = (255, 0, 0)  # red top-left block
    upright[:24, 32:] = (0, 255, 0)
    upright[24:, :32] = (0, 0, 255)
    upright[24:, 48:] = (255, 255, 255)
    store = _STORE.get(orientation, _UNDO[orientation])  # the others are their own inverse
    stored = Image.fromarray(upright)
    if store is not None:
        stored = stored.transpose(store)
    exif = Image.Exif()
    exif[0x0112] = orientation
    buf = io.BytesIO()
    stored.save(buf, format="JPEG", quality=100, subsampling=0, exif=exif.tobytes())
    data = buf.getvalue()

    got = np.asarray(pp.open_rgb(data)).astype(int)
    # Semantics: the picture comes back upright (up to JPEG error)...
    assert got.shape == upright.shape
    assert np.abs(got - upright).max() <= 12
    # ...and exactly as decoding without EXIF and transposing first.
    raw = Image.open(io.BytesIO(data)).convert("RGB")
    if _UNDO[orientation] is not None:
        raw = raw.transpose(_UNDO[orientation])
    assert np.array_equal(got, np.asarray(raw))
    _, rgb, geometry = pp.load(data)
    assert (geometry.orig_w, geometry.orig_h) == (64, 48)
    assert rgb.shape == (384, 512, 3)


def test_very_wide_image_is_padded_with_black():
    _, rgb, geometry = pp.load(_png(1242, 375, (255, 255, 255)))
    assert (geometry.resized_w, geometry.resized_h) == (512, 155)
    assert (geometry.crop_x, geometry.crop_y) == (0, 77 - 112)
    assert rgb.shape == (224, 512, 3)
    top, bottom = 112 - 77, 112 - 77 + 155
    assert not rgb[:top].any() and not rgb[bottom:].any()
    assert (rgb[top:bottom] == 255).all()


def test_alpha_is_dropped_not_composited():
    rgba = Image.new("RGBA", (64, 48), (10, 200, 30, 0))
    buf = io.BytesIO()
    rgba.save(buf, format="PNG")
    _, rgb, _ = pp.load(buf.getvalue())
    assert (rgb == (10, 200, 30)).all()


# (channel, u8 value) -> (v / 255 - mean) / std, worked out by hand from the ImageNet statistics
# (mean 0.485/0.456/0.406, std 0.229/0.224/0.225) in exact decimal arithmetic.
_NORMALISED = {
    (0, 0): -2.1179039301310043,
    (0, 255): 2.2489082969432315,
    (1, 128): 0.20518207282913165,
    (2, 51): -0.9155555555555556,
    (2, 255): 2.64,
}


def test_normalisation_against_hand_values_and_torch():
    """The formula against hand values (within float32 rounding of the largest), and the float32
    bits against upstream's order of torch operations."""
    rgb = np.arange(256, dtype=np.uint8)[None, :, None].repeat(3, -1)
    ours = pp.normalise(rgb)
    assert ours.shape == (3, 1, 256) and ours.dtype == np.float32
    got = [ours[c, 0, v] for c, v in _NORMALISED]
    assert_close(got, list(_NORMALISED.values()), 8 * EPS32, "hand values")
    # The rounding order: upstream's ToTensor divides by 255 in float32, then torchvision's
    # Normalize subtracts and divides in place, each op rounded to float32.
    x = torch.from_numpy(rgb).permute(2, 0, 1).to(torch.float32).div(255)
    mean = torch.tensor([0.485, 0.456, 0.406])[:, None, None]
    ref = x.sub_(mean).div_(torch.tensor([0.229, 0.224, 0.225])[:, None, None]).numpy()
    assert np.array_equal(ours.view(np.uint32), ref.view(np.uint32)), "float32 bits of upstream's ops"


def test_sequence_uses_the_first_frames_target(tmp_path):
    land, port = tmp_path / "a.png", tmp_path / "b.png"
    land.write_bytes(_png(640, 480))
    port.write_bytes(_png(480, 640, (255, 255, 255)))
    tensors, rgbs, geometries = pp.load_sequence([land, port])
    assert tensors.shape == (2, 3, 384, 512)
    g = geometries[1]
    assert (g.resized_w, g.resized_h, g.crop_x, g.crop_y) == (384, 512, -64, 64)
    assert not rgbs[1][:, :64].any() and not rgbs[1][:, 448:].any()
    assert (rgbs[1][:, 64:448] == 255).all()
    with pytest.raises(ValueError):
        pp.load_sequence([])


def test_committed_fixtures_are_current(tmp_path):
    """The committed Rust fixtures are what the generator writes now (deterministic output)."""
    committed = FIXTURES / "manifest.json"
    assert committed.is_file(), "missing; run `python -m wint3r_export.preprocess fixtures`"
    manifest = pp.write_fixtures(tmp_path / "fx")
    want = json.loads(committed.read_text())
    assert manifest["images"] == want["images"]
    assert manifest["normalise_f32_bits"] == want["normalise_f32_bits"]
    for entry in manifest["images"]:
        for key in ("source", "expected"):
            assert (tmp_path / "fx" / entry[key]).read_bytes() == (FIXTURES / entry[key]).read_bytes()


def test_room_entries_when_the_frames_are_there():
    room = Path(pp.REPO.parent / "shared/data/room/rgb")
    if not room.is_dir():
        pytest.skip("shared/data/room/rgb not present")
    want = json.loads((FIXTURES / "manifest.json").read_text())["room"]
    paths = sorted(room.glob("*.png"), key=lambda p: (len(p.stem), p.stem))
    _, rgbs, _ = pp.load_sequence(paths)
    assert [pp._sha256(r) for r in rgbs] == [e["sha256"] for e in want]


def test_sample_renderer_agrees_with_its_cameras():
    """A tiny render through a pose looking at a sphere shows the sphere at its projection."""
    from wint3r_export import samples

    sphere = samples.SPHERES[0]
    c2w = samples.look_at((0.0, 0.0, -1.0), sphere.centre)
    assert np.allclose(c2w[:3, :3] @ c2w[:3, :3].T, np.eye(3)) and np.isclose(np.linalg.det(c2w[:3, :3]), 1)
    w, h = 64, 48
    img = samples.render(c2w, w, h).astype(int)
    k = samples.intrinsics(w, h)
    cam = c2w[:3, :3].T @ (np.asarray(sphere.centre) - c2w[:3, 3])
    u, v = (k @ (cam / cam[2]))[:2]
    assert np.allclose((u, v), (w / 2, h / 2))
    r, g, b = img[h // 2, w // 2]
    yellow, blue = r > b and g > b, b > r and b > g  # the sphere's two checker colours
    assert yellow or blue
    # The floor is below (image rows grow with world y): the bottom row is not the ceiling.
    assert img[-1].mean() < 200 and img.shape == (h, w, 3)
