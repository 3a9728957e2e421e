"""Reference image preprocessing: upstream `load_images_for_eval(size=512, crop=True)`, step by step.

Per image (the Rust crate's `preprocess` module does the same, and `tests/it/preprocess_parity.rs`
checks it against the fixtures this module writes):

1. `ImageOps.exif_transpose`, then `convert("RGB")`. Alpha is dropped, not composited; 16-bit
   RGB/RGBA/LA keep the high byte; 16-bit grayscale (`I;16`) is clipped to 255, as Pillow does.
2. Resize so that the long edge S = max(w, h) becomes 512: the new size is
   `int(round(x * 512 / S))` for x in (w, h) (Python's round: ties to even). LANCZOS when
   S > 512, else BICUBIC (upsampling included; at S == 512 Pillow returns a copy).
3. Choose the target (W, H) among BUCKETS from the aspect a = long / short of the resized image:
   the first bucket whose ratio exceeds a - 0.001, else the last. Portrait images (h > w) use the
   transposed bucket; square ones are landscape.
4. Centre crop with the box (cx - W//2, cy - H//2, cx + W//2, cy + H//2), cx, cy = w//2, h//2 of
   the resized image. Where the box leaves the image (a > 2.2857) Pillow fills with black.
5. ToTensor + Normalize: float32 (3, H, W) = (u8 / 255 - MEAN) / STD, all in float32.

Lower resolutions (`wint3r reconstruct --size`): every function takes `long_edge` (default
512, upstream). Step 2 resizes to it (LANCZOS above it, BICUBIC below) and step 3 tries
`buckets(long_edge)`: upstream's buckets scaled to that width, heights rounded down to a multiple
of 16. At 512 that is BUCKETS exactly.

A sequence shares one resolution: `load_sequence` takes the target of the FIRST frame and gives
it to every frame. Each later frame is still resized by the per-image rule (long edge 512), then
centre-cropped / black-padded to that target, even when its own bucket differs (a portrait frame
in a landscape sequence keeps its 512-pixel height cropped to the target height and is padded
left and right). Upstream decides per frame; the model needs one size per sequence.

`python -m wint3r_export.preprocess fixtures` writes the parity fixtures of the Rust crate to
tests/fixtures/preprocess (see `write_fixtures`; the room frames come from ../shared/data/room/rgb).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import shutil
import struct
import zlib
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from PIL import Image, ImageOps

LONG_EDGE = 512
# (W, H) landscape buckets of upstream, in the order they are tried.
BUCKETS: tuple[tuple[int, int], ...] = ((512, 384), (512, 336), (512, 288), (512, 256), (512, 224))
# Model sizes are multiples of the patch size (16 in every config).
PATCH = 16
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)
# Decompression-bomb guard, the same number as the Rust side's PIXEL_LIMIT.
PIXEL_LIMIT = 100_000_000
# The repository root (export/wint3r_export/ is two levels down); fixture paths default to it.
REPO = Path(__file__).resolve().parents[2]


@dataclass(frozen=True)
class Geometry:
    """Where the model's pixels come from: the crop box in resized-image pixels (may be negative)."""

    orig_w: int
    orig_h: int
    resized_w: int
    resized_h: int
    crop_x: int
    crop_y: int
    target_w: int
    target_h: int


def buckets(long_edge: int = LONG_EDGE) -> tuple[tuple[int, int], ...]:
    """Landscape buckets at a long edge: BUCKETS scaled, heights rounded down to PATCH."""
    return tuple((long_edge, max(long_edge * bh // (bw * PATCH), 1) * PATCH) for bw, bh in BUCKETS)


def resized_size(w: int, h: int, long_edge: int = LONG_EDGE) -> tuple[int, int]:
    """Size after the long-edge resize of a (w, h) image (upstream `_resize_pil_image`)."""
    s = max(w, h)
    rw, rh = (int(round(x * long_edge / s)) for x in (w, h))
    if rw < 1 or rh < 1:
        # Upstream fails inside Pillow here; say why instead.
        raise ValueError(f"a {w}x{h} image resized to long edge {long_edge} would be {rw}x{rh}")
    return rw, rh


def bucket_for_resized(rw: int, rh: int, long_edge: int = LONG_EDGE) -> tuple[int, int]:
    """Target (W, H) of a resized image of size (rw, rh)."""
    portrait = rh > rw
    aspect = rh / rw if portrait else rw / rh
    tried = buckets(long_edge)
    chosen = tried[-1]
    for bw, bh in tried:
        if bw / bh > aspect - 0.001:
            chosen = (bw, bh)
            break
    return (chosen[1], chosen[0]) if portrait else chosen


def target_for(w: int, h: int, long_edge: int = LONG_EDGE) -> tuple[int, int]:
    """Target (W, H) of an image of size (w, h) after EXIF orientation."""
    return bucket_for_resized(*resized_size(w, h, long_edge), long_edge)


def open_rgb(src: str | Path | bytes) -> Image.Image:
    """Open, apply the EXIF orientation and convert to RGB (step 1)."""
    img = Image.open(io.BytesIO(src) if isinstance(src, bytes) else src)
    w, h = img.size
    if w * h > PIXEL_LIMIT:
        raise ValueError(f"{w}x{h} image exceeds the limit of {PIXEL_LIMIT} pixels")
    return ImageOps.exif_transpose(img).convert("RGB")


def resize_crop(
    img: Image.Image, target: tuple[int, int] | None = None, long_edge: int = LONG_EDGE
) -> tuple[np.ndarray, Geometry]:
    """Steps 2-4 on an RGB image: the (H, W, 3) uint8 model image and its geometry.

    `target` (W, H) overrides the image's own bucket (sequence rule, see the module docs).
    """
    w, h = img.size
    rw, rh = resized_size(w, h, long_edge)
    resample = Image.Resampling.LANCZOS if max(w, h) > long_edge else Image.Resampling.BICUBIC
    resized = img.resize((rw, rh), resample)
    tw, th = target if target is not None else bucket_for_resized(rw, rh, long_edge)
    x0, y0 = rw // 2 - tw // 2, rh // 2 - th // 2
    cropped = resized.crop((x0, y0, x0 + tw, y0 + th))
    geometry = Geometry(w, h, rw, rh, x0, y0, tw, th)
    return np.asarray(cropped, dtype=np.uint8).copy(), geometry


def normalise(rgb: np.ndarray) -> np.ndarray:
    """Step 5: (H, W, 3) uint8 -> (3, H, W) float32, torchvision ToTensor + Normalize in float32."""
    x = rgb.transpose(2, 0, 1).astype(np.float32) / np.float32(255)
    mean = np.asarray(MEAN, dtype=np.float32)[:, None, None]
    std = np.asarray(STD, dtype=np.float32)[:, None, None]
    return ((x - mean) / std).astype(np.float32)


def load(
    src: str | Path | bytes, target: tuple[int, int] | None = None, long_edge: int = LONG_EDGE
) -> tuple[np.ndarray, np.ndarray, Geometry]:
    """One image: (tensor (3, H, W) float32, rgb (H, W, 3) uint8, geometry)."""
    rgb, geometry = resize_crop(open_rgb(src), target, long_edge)
    return normalise(rgb), rgb, geometry


def load_sequence(
    paths: Sequence[str | Path], long_edge: int = LONG_EDGE
) -> tuple[np.ndarray, list[np.ndarray], list[Geometry]]:
    """A sequence at the first frame's target: ((N, 3, H, W) float32, rgb images, geometries)."""
    if not paths:
        raise ValueError("load_sequence: no images")
    tensors, rgbs, geometries = [], [], []
    target = None
    for path in paths:
        tensor, rgb, geometry = load(path, target, long_edge)
        target = (geometry.target_w, geometry.target_h)
        tensors.append(tensor)
        rgbs.append(rgb)
        geometries.append(geometry)
    return np.stack(tensors), rgbs, geometries


# ---------------------------------------------------------------------------------------------
# Parity fixtures of the Rust crate.


def _pattern(w: int, h: int, seed: int) -> np.ndarray:
    """A compressible test picture with what stresses a resampler: flat regions with hard edges
    (ringing and clipping), thin lines, saturated colours, a gradient band and one small noise
    patch. Noise or gradients everywhere would make the fixtures too large."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    u, v = (x + 0.5) / w, (y + 0.5) / h
    img = np.zeros((h, w, 3), np.uint8)
    img[:] = rng.integers(40, 200, 3)
    cell = max(min(w, h) // 8, 2)
    checker = ((x // cell + y // cell) % 2).astype(bool)
    img[checker & (u < 0.5) & (v > 0.5)] = (250, 250, 250)
    img[(u > 0.5) & (v > 0.6)] = (255, 0, 0)
    img[(u > 0.75) & (v > 0.6)] = (0, 0, 255)
    band = (v > 0.1) & (v < 0.25)
    img[band] = np.stack([255 * u, 128 + 0 * u, 255 * (1 - u)], -1)[band].astype(np.uint8)
    img[(x % max(w // 5, 3) == 0) | (y % max(h // 5, 3) == 1)] = (0, 0, 0)
    img[(u - 0.7) ** 2 + (v - 0.4) ** 2 < 0.01] = rng.integers(0, 256, 3)
    ph, pw = max(h // 10, 1), max(w // 10, 1)
    img[h // 2 : h // 2 + ph, w // 4 : w // 4 + pw] = rng.integers(0, 256, (ph, pw, 3))
    return img


def _png_bytes(arr: np.ndarray, color_type: int, bit_depth: int, trns: bytes | None = None) -> bytes:
    """A minimal PNG encoder: Pillow cannot write 16-bit RGB / RGBA / LA, nor 16-bit tRNS."""
    h, w = arr.shape[:2]
    if bit_depth < 8:
        # Pack 8 // bit_depth samples per byte, most significant first (gray only).
        per = 8 // bit_depth
        padded = np.zeros((h, -(-w // per) * per), np.uint8)
        padded[:, :w] = arr
        groups = padded.reshape(h, -1, per).astype(np.uint16)
        shifts = np.arange(per - 1, -1, -1, dtype=np.uint16) * bit_depth
        rows = (groups << shifts).sum(-1).astype(np.uint8)
    else:
        rows = np.ascontiguousarray(arr).astype(">u2" if bit_depth == 16 else "u1")
    raw = b"".join(b"\x00" + rows[y].tobytes() for y in range(h))

    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = zlib.crc32(kind + data) & 0xFFFFFFFF
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", crc)

    header = struct.pack(">IIBBBBB", w, h, bit_depth, color_type, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", header)
        + (chunk(b"tRNS", trns) if trns is not None else b"")
        + chunk(b"IDAT", zlib.compress(raw, 9))
        + chunk(b"IEND", b"")
    )


def _save(img: Image.Image, fmt: str, **kw) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format=fmt, **kw)
    return buf.getvalue()


def _exif_jpeg(rgb: np.ndarray, orientation: int) -> bytes:
    exif = Image.Exif()
    exif[0x0112] = orientation
    # Quality 100, 4:4:4: flat areas stay flat, which keeps the expected PNGs small.
    return _save(Image.fromarray(rgb), "JPEG", quality=100, subsampling=0, exif=exif.tobytes())


def fixture_sources() -> list[tuple[str, bytes, tuple[int, int] | None, str]]:
    """(file name, bytes, forced target or None, what it exercises) of every fixture source."""
    out: list[tuple[str, bytes, tuple[int, int] | None, str]] = []

    def add(name: str, data: bytes, note: str, target: tuple[int, int] | None = None) -> None:
        out.append((name, data, target, note))

    def png(w: int, h: int, seed: int) -> bytes:
        return _save(Image.fromarray(_pattern(w, h, seed)), "PNG", optimize=True)

    def jpg(w: int, h: int, seed: int, **kw) -> bytes:
        return _save(Image.fromarray(_pattern(w, h, seed)), "JPEG", **{"quality": 90, **kw})

    # Every bucket in both orientations, down (Lanczos) and up (bicubic).
    add("land_4x3_down.png", png(800, 600, 1), "512x384, lanczos")
    add("land_4x3_up.png", png(200, 150, 2), "512x384, bicubic up")
    add("land_3x2_up.png", png(300, 200, 3), "300x200 -> 512x341 -> 512x336")
    add("land_336_exact.png", png(1024, 672, 4), "ratio equal to the 512x336 bucket")
    add("land_16x10_down.png", png(1024, 640, 5), "512x320 -> 512x288")
    add("land_16x9_down.jpg", jpg(1024, 576, 6), "512x288, jpeg 4:2:0")
    add("land_2x1_down.jpg", jpg(800, 400, 7, subsampling=0), "512x256, jpeg 4:4:4")
    add("land_224_up.png", png(400, 175, 8), "512x224, bicubic up")
    add("land_wide_pad.png", png(1242, 375, 9), "512x155 padded to 512x224")
    add("port_3x4_down.png", png(480, 640, 10), "384x512")
    add("port_2x3_up.jpg", jpg(200, 300, 11, subsampling=1), "341x512 -> 336x512, jpeg 4:2:2")
    add("port_9x16_up.png", png(270, 480, 12), "288x512, bicubic up")
    add("port_1x2_down.png", png(300, 600, 13), "256x512 (600 > 512: lanczos)")
    add("port_224_down.png", png(240, 560, 14), "219x512 -> 224x512 padded")
    add("port_tall_pad.png", png(200, 700, 15), "146x512 padded to 224x512")
    add("square_up.png", png(100, 100, 16), "512x512 -> 512x384")
    add("square_512.png", png(512, 512, 17), "no resize (Pillow copy)")
    add("square_down.jpg", jpg(600, 600, 18, progressive=True), "progressive jpeg, 512x384")
    add("exact_512x384.png", png(512, 384, 19), "no resize, no crop")
    add("tiny_1x1.png", png(1, 1, 20), "one pixel becomes 512x384")
    add("tiny_3x2.png", png(3, 2, 21), "3x2 -> 512x341 -> 512x336")
    # EXIF orientations (5..8 turn the 320x240 picture into a portrait one).
    base = _pattern(320, 240, 22)
    for o in range(1, 9):
        add(f"exif_o{o}.jpg", _exif_jpeg(base, o), f"EXIF orientation {o}")
    exif6 = Image.Exif()
    exif6[0x0112] = 6
    add(
        "png_exif_o6.png",
        _save(Image.fromarray(_pattern(160, 120, 23)), "PNG", exif=exif6.tobytes()),
        "PNG eXIf orientation 6",
    )
    # Pixel formats: everything ends as RGB the way Pillow's convert("RGB") does it.
    rgb = _pattern(240, 180, 24)
    gray = (rgb.astype(np.uint16) * [299, 587, 114]).sum(-1) // 1000
    alpha = np.linspace(0, 255, rgb.shape[1]).astype(np.uint8)[None, :].repeat(rgb.shape[0], 0)
    wide16 = rgb.astype(np.uint16) * 257 + np.arange(rgb.shape[1], dtype=np.uint16)[None, :, None]
    add("gray8.png", _png_bytes(gray.astype(np.uint8), 0, 8), "8-bit gray")
    add("gray16.png", _png_bytes(gray.astype(np.uint16) * 2, 0, 16), "16-bit gray (I;16 clips at 255)")
    add("gray16_trns.png", _png_bytes(gray.astype(np.uint16) * 2, 0, 16, b"\x00\x80"), "I;16 + tRNS")
    add("rgb_trns.png", _png_bytes(rgb, 2, 8, b"\x00\x00\x00\x00\x00\x00"), "RGB + tRNS (ignored)")
    add("gray_alpha.png", _png_bytes(np.stack([gray, alpha], -1).astype(np.uint8), 4, 8), "LA")
    add("la16.png", _png_bytes(np.stack([gray * 257, alpha.astype(np.uint16) * 257], -1), 4, 16), "16-bit LA")
    add("rgba.png", _png_bytes(np.concatenate([rgb, alpha[..., None]], -1), 6, 8), "RGBA, alpha dropped")
    add("rgb16.png", _png_bytes(wide16, 2, 16), "16-bit RGB keeps the high byte")
    rgba16 = np.concatenate([wide16, (alpha.astype(np.uint16) * 257)[..., None]], -1)
    add("rgba16.png", _png_bytes(rgba16, 6, 16), "16-bit RGBA")
    pal = Image.fromarray(rgb).quantize(colors=32, method=Image.Quantize.MEDIANCUT)
    add("palette.png", _save(pal, "PNG"), "palette")
    pal_t = pal.copy()
    pal_t.info["transparency"] = 0
    add("palette_trns.png", _save(pal_t, "PNG", transparency=0), "palette with tRNS (ignored)")
    gray2 = (gray // 64).astype(np.uint8)
    add("gray2bit.png", _png_bytes(gray2, 0, 2), "2-bit gray")
    add("bilevel.png", _save(Image.fromarray(gray > 128), "PNG"), "1-bit")
    cmyk = Image.fromarray(_pattern(320, 240, 28)).convert("CMYK")
    add("cmyk.jpg", _save(cmyk, "JPEG", quality=95), "CMYK jpeg (Adobe, inverted)")
    add("gray.jpg", _save(Image.fromarray(gray.astype(np.uint8)), "JPEG", quality=90), "gray jpeg")
    # The sequence rule: a later frame goes to the first frame's target.
    add("seq_portrait_in_land.png", png(480, 640, 25), "portrait frame at 512x384", (512, 384))
    add("seq_land_at_288.png", png(640, 480, 26), "4:3 frame at 512x288", (512, 288))
    add("seq_wide_at_384.png", png(1242, 375, 27), "wide frame at 512x384", (512, 384))
    return out


def _lut() -> dict[str, list[str]]:
    """Normalised value of every u8 per channel, through torch as upstream does, as f32 hex bits."""
    import torch

    values = torch.arange(256, dtype=torch.uint8).reshape(1, 256).expand(3, 256).contiguous()
    x = values.to(torch.float32).div(255)
    mean = torch.as_tensor(MEAN, dtype=torch.float32)[:, None]
    std = torch.as_tensor(STD, dtype=torch.float32)[:, None]
    out = x.sub(mean).div(std).numpy()
    ref = normalise(np.arange(256, dtype=np.uint8)[None, :, None].repeat(3, -1))[:, 0, :]
    if not np.array_equal(out.view(np.uint32), ref.view(np.uint32)):
        raise AssertionError("numpy normalise differs from torch")
    return {"rgb"[c]: [f"{b:08x}" for b in out[c].view(np.uint32)] for c in range(3)}


def _sha256(rgb: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(rgb).tobytes()).hexdigest()


# Sources also written at lower long edges (`--size`): shrinking and enlarging, a crop to a
# scaled bucket, portrait, black padding, an exact-size image, a sequence target.
SIZED_SOURCES = (
    "land_4x3_down.png",
    "land_4x3_up.png",
    "land_16x9_down.jpg",
    "land_wide_pad.png",
    "port_9x16_up.png",
    "exact_512x384.png",
    "seq_portrait_in_land.png",
)
FIXTURE_SIZES = (384, 256)


def write_fixtures(out_dir: str | Path, room_dir: str | Path | None = None) -> dict:
    """Write the Rust parity fixtures to `out_dir` (replacing it); deterministic.

    `sources/` holds the inputs, `expected/` the Pillow result (H, W, 3) as lossless PNG;
    `manifest.json` lists them with the expected geometry, the normalisation table and, when
    `room_dir` is given, sha256 and per-channel sums of the 8 room frames as a sequence.
    """
    out = Path(out_dir)
    if out.exists():
        shutil.rmtree(out)
    (out / "sources").mkdir(parents=True)
    (out / "expected").mkdir()
    entries = []
    sources = fixture_sources()
    stems = [Path(name).stem for name, *_ in sources]
    if len(set(stems)) != len(stems):
        raise AssertionError("two fixture sources share a stem, so would share an expected PNG")
    sized = [(s, LONG_EDGE, "") for s in sources] + [
        (s, edge, f"@{edge}") for s in sources if s[0] in SIZED_SOURCES for edge in FIXTURE_SIZES
    ]
    for (name, data, target, note), long_edge, suffix in sized:
        (out / "sources" / name).write_bytes(data)
        if suffix and target is not None:
            target = (target[0] * long_edge // LONG_EDGE, target[1] * long_edge // LONG_EDGE)
        _, rgb, geometry = load(data, target, long_edge)
        expected = Path(name).stem + suffix + ".png"
        (out / "expected" / expected).write_bytes(_save(Image.fromarray(rgb), "PNG", optimize=True))
        entries.append(
            {
                "source": f"sources/{name}",
                "expected": f"expected/{expected}",
                "target": list(target) if target else None,
                "long_edge": long_edge,
                "geometry": asdict(geometry),
                "sha256": _sha256(rgb),
                "format": Image.open(io.BytesIO(data)).format,
                "note": note,
            }
        )
    manifest: dict = {
        "generator": "python -m wint3r_export.preprocess fixtures",
        "images": entries,
        "normalise_f32_bits": _lut(),
    }
    if room_dir is not None:
        paths = sorted(Path(room_dir).glob("*.png"), key=lambda p: (len(p.stem), p.stem))
        _, rgbs, geometries = load_sequence(paths)
        manifest["room"] = [
            {
                "file": p.name,
                "geometry": asdict(g),
                "sha256": _sha256(r),
                "channel_sums": [int(s) for s in r.reshape(-1, 3).sum(0, dtype=np.int64)],
            }
            for p, r, g in zip(paths, rgbs, geometries, strict=True)
        ]
    (out / "manifest.json").write_text(json.dumps(manifest, indent=1) + "\n")
    return manifest


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m wint3r_export.preprocess")
    sub = parser.add_subparsers(dest="cmd", required=True)
    fx = sub.add_parser("fixtures", help="write the Rust parity fixtures")
    fx.add_argument("--out", default=str(REPO / "tests/fixtures/preprocess"))
    fx.add_argument("--room", default=str(REPO.parent / "shared/data/room/rgb"), help="'' to skip")
    args = parser.parse_args(argv)
    room = Path(args.room) if args.room else None
    if room is not None and not room.is_dir():
        parser.error(f"--room {room}: no such directory")
    manifest = write_fixtures(args.out, room)
    print(f"wrote {len(manifest['images'])} fixtures to {args.out}")


if __name__ == "__main__":
    main()
