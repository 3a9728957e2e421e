"""Reads a wint3r Rerun recording back headless, with the Rerun SDK's own dataset server on
127.0.0.1, and checks it frame by frame against the run's cameras.json and points.ply (read
here with numpy, not with wint3r's code):

    python rerun_read.py RECORDING.rrd OUT_DIR

- the `frame` timeline holds every frame of cameras.json, once;
- world/camera's Transform3D is cameras.json's c2w (float32 tolerance);
- world/camera's Pinhole is cameras.json's model_intrinsics, camera axes RDF;
- world/points, frame after frame, is points.ply (a --no-fuse run): the same points and
  colours, in the same order;
- world/camera/image is a JPEG of the model's size whose pixels are the points' colours (to
  JPEG's error), where every pixel has a point.

Prints a JSON summary of what it compared; exits non-zero at the first difference."""

import io
import json
import sys
from pathlib import Path

import numpy as np
import rerun as rr
from PIL import Image


def read_ply(path: Path) -> np.ndarray:
    """The vertices of a binary little-endian PLY, as a structured array."""
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].decode("ascii").splitlines()
    assert header[0] == "ply" and header[1] == "format binary_little_endian 1.0", header
    types = {
        "float": "<f4",
        "uchar": "u1",
        "double": "<f8",
        "int": "<i4",
        "uint": "<u4",
    }
    fields, count = [], None
    for line in header:
        words = line.split()
        if words[:2] == ["element", "vertex"]:
            count = int(words[2])
        elif words[0] == "property":
            fields.append((words[2], types[words[1]]))
    vertices = np.frombuffer(data, dtype=np.dtype(fields), count=count, offset=end)
    assert len(vertices) == count
    return vertices


def quat_matrix(x: float, y: float, z: float, w: float) -> np.ndarray:
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def column(table, entity: str, component: str) -> list:
    name = f"{entity}:{component}"
    assert name in table.column_names, f"{name} not in {table.column_names}"
    return table.column(name).to_pylist()


def one(cell):
    """A component's single instance in a row."""
    assert cell is not None and len(cell) == 1, cell
    return cell[0]


def main() -> None:
    recording, out = Path(sys.argv[1]), Path(sys.argv[2])
    cameras = json.loads((out / "cameras.json").read_text())["frames"]
    ply = read_ply(out / "points.ply")

    with rr.server.Server(host="127.0.0.1", datasets={"run": [str(recording)]}) as srv:
        # The client must outlive the query: its reader runs through it.
        client = srv.client()
        dataset = client.get_dataset("run")
        table = dataset.reader(index="frame").to_arrow_table()
    table = table.sort_by("frame")

    frames = table.column("frame").to_pylist()
    assert frames == [c["index"] for c in cameras], (frames, len(cameras))
    translation = column(table, "/world/camera", "Transform3D:translation")
    quaternion = column(table, "/world/camera", "Transform3D:quaternion")
    projection = column(table, "/world/camera", "Pinhole:image_from_camera")
    resolution = column(table, "/world/camera", "Pinhole:resolution")
    camera_xyz = column(table, "/world/camera", "Pinhole:camera_xyz")
    positions = column(table, "/world/points", "Points3D:positions")
    colors = column(table, "/world/points", "Points3D:colors")
    blobs = column(table, "/world/camera/image", "EncodedImage:blob")
    media = column(table, "/world/camera/image", "EncodedImage:media_type")

    at, image_checked = 0, 0
    for row, cam in enumerate(cameras):
        c2w = np.array(cam["c2w"])
        t = np.array(one(translation[row]))
        r = quat_matrix(*one(quaternion[row]))
        scale = max(1.0, float(np.abs(c2w[:3, 3]).max()))
        assert np.allclose(t, c2w[:3, 3], rtol=0, atol=1e-6 * scale), (row, t, c2w)
        assert np.allclose(r, c2w[:3, :3], rtol=0, atol=1e-6), (row, r, c2w)

        k = np.array(one(projection[row])).reshape(3, 3).T  # stored column-major
        mk = cam["model_intrinsics"]
        want = [[mk["fx"], 0, mk["cx"]], [0, mk["fy"], mk["cy"]], [0, 0, 1]]
        assert np.allclose(k, want, rtol=1e-6, atol=0), (row, k, mk)
        assert one(resolution[row]) == [mk["width"], mk["height"]], (
            row,
            resolution[row],
        )
        # RDF: x right, y down, z forward (ViewCoordinates' axis codes 1 = Up … see
        # rerun's components.ViewCoordinates: Right = 3, Down = 2, Forward = 5).
        assert one(camera_xyz[row]) == [3, 2, 5], camera_xyz[row]

        xyz = np.array(positions[row] or [], dtype=np.float32).reshape(-1, 3)
        rgba = np.array(colors[row] or [], dtype=np.uint32)
        n = len(xyz)
        assert len(rgba) == n, (row, len(rgba), n)
        mine = ply[at : at + n]
        assert len(mine) == n, (row, at, n, len(ply))
        ply_xyz = np.stack([mine["x"], mine["y"], mine["z"]], axis=1)
        assert np.array_equal(xyz, ply_xyz), row
        ply_rgb = np.stack([mine["red"], mine["green"], mine["blue"]], axis=1)
        rgb = np.stack(
            [(rgba >> 24) & 255, (rgba >> 16) & 255, (rgba >> 8) & 255], axis=1
        )
        assert np.array_equal(rgb, ply_rgb), row
        at += n

        assert one(media[row]) == "image/jpeg", media[row]
        image = Image.open(io.BytesIO(bytes(one(blobs[row]))))
        assert image.format == "JPEG" and image.mode == "RGB", (
            image.format,
            image.mode,
        )
        assert image.size == (mk["width"], mk["height"]), (row, image.size)
        if n == mk["width"] * mk["height"]:
            pixels = np.asarray(image, dtype=np.int16).reshape(-1, 3)
            err = np.abs(pixels - ply_rgb.astype(np.int16)).mean()
            assert err < 4.0, (row, err)
            image_checked += 1
    assert at == len(ply), (at, len(ply))
    print(
        json.dumps(
            {
                "frames": len(frames),
                "points": at,
                "images_compared": image_checked,
                "columns": sorted(table.column_names),
            }
        )
    )


if __name__ == "__main__":
    main()
