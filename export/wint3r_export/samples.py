"""The project's own sample sequences: a procedural textured room, ray-cast in numpy.

No third-party image is committed; `samples/` is written by this module, deterministically:

- `samples/scene/000000.jpg` ... `000007.jpg`: 640×480, a camera moving smoothly through a box
  room with a checker floor, patterned walls, two spheres and two boxes, hard shadows.
- `samples/portrait/000000.jpg` ... `000002.jpg`: 480×640 views of the same room.

Each folder has `cameras.json` with the true intrinsics and camera-to-world poses used to render
it. Conventions: OpenCV camera axes (x right, y down, z forward); world axes alike, with y down
(the floor is the plane y = FLOOR_Y); metres; a world point X projects to pixel
`K @ (R^T (X - t))` divided by its depth, where pixel (i, j) covers [i, i+1) × [j, j+1).

`python -m wint3r_export.samples` (default `--out samples` at the repository root).
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

REPO = Path(__file__).resolve().parents[2]

# Room interior: x in [-3, 3], y in [CEIL_Y, FLOOR_Y] (y down), z in [-3, 5].
ROOM_MIN = np.array([-3.0, -1.8, -3.0])
ROOM_MAX = np.array([3.0, 1.2, 5.0])
FLOOR_Y = ROOM_MAX[1]
LIGHT = np.array([0.5, -1.4, 1.0])
AMBIENT = 0.35
SUPERSAMPLE = 2  # rays per pixel along each axis
JPEG_QUALITY = 90
FOCAL = 500.0


@dataclass(frozen=True)
class Sphere:
    centre: tuple[float, float, float]
    radius: float
    colours: tuple[tuple[int, int, int], tuple[int, int, int]]


@dataclass(frozen=True)
class Box:
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    colour: tuple[int, int, int]


SPHERES = (
    Sphere((-0.9, FLOOR_Y - 0.6, 2.6), 0.6, ((230, 200, 40), (40, 60, 160))),
    Sphere((0.35, FLOOR_Y - 0.25, 1.5), 0.25, ((220, 70, 60), (250, 250, 245))),
)
BOXES = (
    Box((0.6, FLOOR_Y - 0.8, 2.6), (1.4, FLOOR_Y, 3.4), (70, 160, 90)),
    Box((-2.4, FLOOR_Y - 2.2, 3.8), (-1.8, FLOOR_Y, 4.4), (180, 120, 200)),
)


def _normalise(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def look_at(eye: Sequence[float], target: Sequence[float]) -> np.ndarray:
    """Camera-to-world 4×4 of a camera at `eye` looking at `target`, image rows along world +y."""
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    forward = _normalise(target - eye)
    right = _normalise(np.cross(np.array([0.0, 1.0, 0.0]), forward))
    down = np.cross(forward, right)
    c2w = np.eye(4)
    c2w[:3, :3] = np.stack([right, down, forward], axis=1)
    c2w[:3, 3] = eye
    return c2w


def intrinsics(width: int, height: int) -> np.ndarray:
    return np.array([[FOCAL, 0.0, width / 2], [0.0, FOCAL, height / 2], [0.0, 0.0, 1.0]])


class _Noise:
    """3D value noise on a fixed random lattice (deterministic, smooth, in [0, 1])."""

    def __init__(self, seed: int):
        rng = np.random.default_rng(seed)
        self.table = rng.random(256)
        self.perm = rng.permutation(256)

    def _lattice(self, i: np.ndarray) -> np.ndarray:
        p = self.perm
        return self.table[p[(p[(p[i[..., 0] & 255] + i[..., 1]) & 255] + i[..., 2]) & 255]]

    def __call__(self, x: np.ndarray) -> np.ndarray:
        base = np.floor(x)
        f = x - base
        f = f * f * (3 - 2 * f)
        i = base.astype(np.int64)
        out = np.zeros(x.shape[:-1])
        for corner in np.ndindex(2, 2, 2):
            c = np.array(corner)
            w = np.prod(np.where(c == 1, f, 1 - f), axis=-1)
            out += w * self._lattice(i + c)
        return out


_NOISE = _Noise(7)


def _hit_room(o: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the room's inside wall along each ray and the wall's axis (0 x, 1 y, 2 z)."""
    with np.errstate(divide="ignore"):
        bound = np.where(d > 0, ROOM_MAX, ROOM_MIN)
        t = np.where(d != 0, (bound - o) / d, np.inf)
    axis = np.argmin(t, axis=-1)
    return np.take_along_axis(t, axis[..., None], -1)[..., 0], axis


def _hit_sphere(o: np.ndarray, d: np.ndarray, s: Sphere) -> np.ndarray:
    oc = o - np.asarray(s.centre)
    b = np.sum(oc * d, -1)
    disc = b * b - (np.sum(oc * oc, -1) - s.radius**2)
    root = np.sqrt(np.maximum(disc, 0))
    t = -b - root
    t = np.where(t > 1e-6, t, -b + root)
    return np.where((disc > 0) & (t > 1e-6), t, np.inf)


def _hit_box(o: np.ndarray, d: np.ndarray, b: Box) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t0 = (np.asarray(b.lo) - o) * inv
        t1 = (np.asarray(b.hi) - o) * inv
    near = np.nanmax(np.minimum(t0, t1), -1)
    far = np.nanmin(np.maximum(t0, t1), -1)
    t = np.where(near > 1e-6, near, far)
    return np.where((far >= near) & (t > 1e-6), t, np.inf)


def _occluded(p: np.ndarray) -> np.ndarray:
    """Whether the segment from p to the light crosses an object (hard shadows)."""
    to_light = LIGHT - p
    dist = np.linalg.norm(to_light, axis=-1)
    d = to_light / dist[..., None]
    o = p + 1e-4 * d
    blocked = np.zeros(p.shape[:-1], bool)
    for s in SPHERES:
        blocked |= _hit_sphere(o, d, s) < dist
    for b in BOXES:
        blocked |= _hit_box(o, d, b) < dist
    return blocked


def _room_colour(p: np.ndarray, axis: np.ndarray) -> np.ndarray:
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    noise = _NOISE(p * 1.5)[..., None]
    fine = _NOISE(p * 6.0 + 11.0)[..., None]
    # Floor: checker tiles of 0.5 m with grout lines.
    tiles = ((np.floor(x / 0.5) + np.floor(z / 0.5)) % 2)[..., None]
    floor = np.where(tiles > 0, [205, 190, 160], [120, 80, 55]) * (0.8 + 0.3 * noise)
    gx, gz = np.abs(x / 0.5 - np.rint(x / 0.5)), np.abs(z / 0.5 - np.rint(z / 0.5))
    grout = (np.minimum(gx, gz) < 0.03)[..., None]
    floor = np.where(grout, [60, 55, 50], floor)
    # Ceiling: plain, with a coarse grid.
    grid = ((np.abs(x - np.rint(x)) < 0.02) | (np.abs(z - np.rint(z)) < 0.02))[..., None]
    ceiling = np.where(grid, [150, 150, 150], [225, 225, 220] * (0.9 + 0.1 * fine))
    # Walls: bricks on x walls, vertical stripes and a poster on z walls.
    row = np.floor(y / 0.25)
    u = np.where(axis == 0, z, x)
    brick_u = (u + 0.25 * (row % 2)) / 0.5
    mortar = (np.abs(y / 0.25 - np.rint(y / 0.25)) < 0.06) | (np.abs(brick_u - np.rint(brick_u)) < 0.03)
    bricks = np.where(mortar[..., None], [200, 195, 185], [165, 75, 55] * (0.75 + 0.4 * noise))
    stripes = ((np.floor(x / 0.4) % 2) == 0)[..., None]
    zwall = np.where(stripes, [90, 130, 170], [200, 210, 220]) * (0.9 + 0.15 * fine)
    poster = ((np.abs(x - 0.8) < 0.6) & (np.abs(y + 0.3) < 0.45))[..., None]
    swirl = 0.5 + 0.5 * np.sin(9 * x + 5 * np.sin(7 * y))[..., None]
    zwall = np.where(poster, [250, 220, 60] * swirl + [30, 40, 140] * (1 - swirl), zwall)
    wall = np.where((axis == 0)[..., None], bricks, zwall)
    is_floor = ((axis == 1) & (y > 0))[..., None]
    is_ceiling = ((axis == 1) & (y <= 0))[..., None]
    return np.where(is_floor, floor, np.where(is_ceiling, ceiling, wall))


def render(c2w: np.ndarray, width: int, height: int) -> np.ndarray:
    """(height, width, 3) uint8 rendering through the camera `c2w` with `intrinsics`."""
    k = intrinsics(width, height)
    n = SUPERSAMPLE
    offsets = (np.arange(n) + 0.5) / n
    u = (np.arange(width)[:, None] + offsets[None, :]).reshape(-1)
    v = (np.arange(height)[:, None] + offsets[None, :]).reshape(-1)
    uu, vv = np.meshgrid(u, v)
    cam = np.stack([(uu - k[0, 2]) / k[0, 0], (vv - k[1, 2]) / k[1, 1], np.ones_like(uu)], -1)
    d = _normalise(cam @ c2w[:3, :3].T)
    o = np.broadcast_to(c2w[:3, 3], d.shape)

    t, axis = _hit_room(o, d)
    colour = np.zeros(d.shape)
    normal = np.zeros(d.shape)
    which = np.full(t.shape, -1)  # -1 room, else object index
    for i, s in enumerate(SPHERES):
        ts = _hit_sphere(o, d, s)
        closer = ts < t
        t, which = np.where(closer, ts, t), np.where(closer, i, which)
    for j, b in enumerate(BOXES):
        tb = _hit_box(o, d, b)
        closer = tb < t
        t, which = np.where(closer, tb, t), np.where(closer, len(SPHERES) + j, which)
    p = o + t[..., None] * d

    room = which < 0
    colour[room] = _room_colour(p[room], axis[room])
    normal[room] = -np.eye(3)[axis[room]] * np.sign(d[room][np.arange(room.sum()), axis[room]])[:, None]
    for i, s in enumerate(SPHERES):
        m = which == i
        nrm = (p[m] - np.asarray(s.centre)) / s.radius
        lon = np.arctan2(nrm[:, 0], nrm[:, 2])
        lat = np.arcsin(np.clip(nrm[:, 1], -1, 1))
        check = ((np.floor(lon / (np.pi / 6)) + np.floor(lat / (np.pi / 8))) % 2)[:, None]
        colour[m] = np.where(check > 0, s.colours[0], s.colours[1])
        normal[m] = nrm
    for j, b in enumerate(BOXES):
        m = which == len(SPHERES) + j
        lo, hi = np.asarray(b.lo), np.asarray(b.hi)
        rel = (p[m] - (lo + hi) / 2) / ((hi - lo) / 2)
        face = np.argmax(np.abs(rel), -1)
        nrm = np.eye(3)[face] * np.sign(rel[np.arange(len(face)), face])[:, None]
        grid = (np.abs(p[m] * 5 - np.rint(p[m] * 5)) < 0.05).sum(-1) >= 2
        shade = 0.85 + 0.15 * face[:, None] / 2
        colour[m] = np.where(grid[:, None], [30, 30, 30], np.asarray(b.colour) * shade)
        normal[m] = nrm

    to_light = _normalise(LIGHT - p)
    lambert = np.clip(np.sum(normal * to_light, -1), 0, 1)
    lambert = np.where(_occluded(p), 0.0, lambert)
    falloff = 1.0 / (1.0 + 0.04 * np.sum((LIGHT - p) ** 2, -1))
    light = AMBIENT + (1 - AMBIENT) * 1.6 * lambert * falloff
    img = colour * light[..., None]
    img = img.reshape(height, n, width, n, 3).mean((1, 3))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def scene_poses(count: int = 8) -> list[np.ndarray]:
    """A smooth sideways dolly with a slight rise, looking into the room."""
    poses = []
    for i in range(count):
        s = i / (count - 1)
        eye = (-1.0 + 1.6 * s, 0.05 - 0.15 * np.sin(np.pi * s), -1.2 + 0.5 * s)
        target = (-0.2 + 0.6 * s, 0.5, 3.0)
        poses.append(look_at(eye, target))
    return poses


def portrait_poses() -> list[np.ndarray]:
    return [look_at((0.3 - 0.3 * i, -0.2, -0.6 + 0.2 * i), (0.0 - 0.2 * i, 0.6, 2.6)) for i in range(3)]


def _write_sequence(out: Path, poses: list[np.ndarray], width: int, height: int, note: str) -> None:
    out.mkdir(parents=True, exist_ok=True)
    frames = []
    for i, c2w in enumerate(poses):
        name = f"{i:06d}.jpg"
        buf = io.BytesIO()
        Image.fromarray(render(c2w, width, height)).save(buf, format="JPEG", quality=JPEG_QUALITY)
        (out / name).write_bytes(buf.getvalue())
        frames.append({"file": name, "c2w": np.round(c2w, 12).tolist()})
    k = intrinsics(width, height)
    doc = {
        "description": note,
        "generator": "python -m wint3r_export.samples",
        "convention": (
            "OpenCV camera axes (x right, y down, z forward); c2w maps camera to world "
            f"coordinates; world y points down, the floor is y = {FLOOR_Y:.1f}; metres; pixel (i, j) "
            "covers [i, i+1) x [j, j+1), so a camera point (x, y, z) lands at (fx x/z + cx, fy y/z + cy)"
        ),
        "width": width,
        "height": height,
        "fx": k[0, 0],
        "fy": k[1, 1],
        "cx": k[0, 2],
        "cy": k[1, 2],
        "K": k.tolist(),
        "frames": frames,
    }
    (out / "cameras.json").write_text(_compact_json(doc))


def _compact_json(doc: dict) -> str:
    """Indented JSON with every matrix row and every frame on one line."""
    body = ",\n".join(f" {json.dumps(k)}: {json.dumps(v)}" for k, v in doc.items() if k != "frames")
    frames = ",\n".join(f"  {json.dumps(f)}" for f in doc["frames"])
    return "{\n" + body + ',\n "frames": [\n' + frames + "\n ]\n}\n"


def write_samples(out_dir: str | Path) -> None:
    """Write samples/scene (8 frames 640×480) and samples/portrait (3 frames 480×640)."""
    out = Path(out_dir)
    for sub in ("scene", "portrait"):
        if (out / sub).exists():
            shutil.rmtree(out / sub)
    _write_sequence(out / "scene", scene_poses(), 640, 480, "procedural room, camera dolly, 8 frames")
    _write_sequence(out / "portrait", portrait_poses(), 480, 640, "procedural room, portrait, 3 frames")


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m wint3r_export.samples")
    parser.add_argument("--out", default=str(REPO / "samples"))
    args = parser.parse_args(argv)
    write_samples(args.out)
    print(f"wrote {args.out}/scene and {args.out}/portrait")


if __name__ == "__main__":
    main()
