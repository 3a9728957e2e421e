"""Types of the wint3r package (the module itself is compiled from Rust)."""

import os
from collections.abc import Callable
from typing import Any, TypeAlias

import numpy as np
import numpy.typing as npt

__version__: str

_Path: TypeAlias = str | os.PathLike[str]

class Error(Exception):
    """Every error of wint3r; the message is the command line's."""

class InputError(Error):
    """Bad input or arguments: a frame, an image file, an option."""

class ModelError(Error):
    """A model directory that fails its contract, or a graph that fails."""

class NonFiniteError(ModelError):
    """A graph returned NaN or infinite values: the model's graphs are broken."""

class OrtError(Error):
    """The ONNX Runtime library could not be loaded, or failed."""

class IoError(Error):
    """A file could not be read or written."""

class InternalError(Error):
    """A bug of wint3r, not of its input."""

class Frame:
    """One final frame of a stream."""

    index: int
    """Position in the sequence (0-based)."""
    name: str
    """The image path, or "frame N" for an array."""
    pose: npt.NDArray[np.float64]
    """4×4 camera-to-world (world = the first frame's camera), as cameras.json's c2w."""
    quaternion: npt.NDArray[np.float64]
    """Unit quaternion x, y, z, w (w ≥ 0) of the pose's rotation."""
    @property
    def focal(self) -> float | None:
        """Focal length in model pixels estimated from the point map (cameras.json's
        model_intrinsics.fx); None without one. Computed when first read, from local_points
        and conf as they are then: a push does not pay for it."""
    points: npt.NDArray[np.float32]
    """World points, H×W×3 (0×0×3 for a poses-only stream)."""
    local_points: npt.NDArray[np.float32]
    """Camera points, H×W×3."""
    depth: npt.NDArray[np.float32]
    """Local z of the point map, H×W, as depth/NNNNNN.npy."""
    conf: npt.NDArray[np.float32]
    """Confidence, H×W, as conf/NNNNNN.npy."""
    slots: dict[str, tuple[int, int]]
    """{"pose": (window, position), "points": (window, position)}: the slots that gave them."""
    crop: dict[str, tuple[int, int]]
    """{"resized": (w, h), "offset": (x, y), "original": (w, h)}: the model image's crop."""

class Stream:
    """One sequence, fed frame by frame (see Model.stream)."""

    frames_pushed: int
    """Frames pushed so far."""
    cache_bytes: int
    """Bytes held by the camera cache."""

    def push(self, frame: npt.NDArray[np.uint8] | _Path) -> list[Frame]:
        """Adds the next frame, an H×W×3 uint8 RGB array (any strides) or an image path;
        returns the frames that became final. Every frame has the first one's size: another
        size raises InputError and is not pushed. The GIL is released while the graphs run.
        Ctrl-C raises KeyboardInterrupt before the next frame; frames finished meanwhile come
        with the next call."""

    def finish(self) -> list[Frame]:
        """Ends the sequence; returns every frame not final yet."""

class Model:
    """An opened model directory: its contract and four ONNX Runtime sessions."""

    def __init__(
        self,
        dir: _Path,
        threads: int | None = None,
        cache_dir: _Path | None = None,
        ort_lib: _Path | None = None,
    ) -> None:
        """Opens and checks `dir` (manifest and graph digests). `threads`: intra-op threads
        (default: one per physical core); `cache_dir`: where optimised graphs are kept
        (default: the user's cache folder); `ort_lib`: the ONNX Runtime library (default:
        the onnxruntime package's)."""

    @property
    def info(self) -> dict[str, Any]:
        """What `wint3r info` prints, as a dict."""

    def stream(self, poses_only: bool = False, size: int = 512) -> Stream:
        """A new sequence. `poses_only` skips the point head (frames come with empty maps);
        `size`: the long edge frames are resized to, as `--size`."""

    def reconstruct(
        self,
        input: _Path,
        out: _Path,
        args: list[str] | None = None,
        common: list[str] | None = None,
        progress: bool | Callable[[int, int, float], object] | None = None,
        **options: Any,
    ) -> dict[str, Any]:
        """Runs `wint3r reconstruct INPUT --out OUT` on this model, without opening it again
        (as `wint3r batch` runs each sequence), and returns run.json as a dict. `options` as
        for `wint3r.reconstruct`; `common`: more flags as command-line words (a batch's);
        `args`: the sequence's own words (a manifest entry's `args`), which win over both.
        The flags of how the model opens (`threads`, `ort_lib`, `cache_dir` …) are the
        Model's: giving them raises InputError."""

def reconstruct(
    input: _Path,
    out: _Path,
    models: _Path,
    progress: bool | Callable[[int, int, float], object] | None = None,
    ort_lib: _Path | None = None,
    **options: Any,
) -> dict[str, Any]:
    """Runs `wint3r reconstruct INPUT --out OUT --models MODELS` and returns run.json as a
    dict. `options` are the command's flags: `every=2` is `--every 2`, `no_edge_filter=True`
    is `--no-edge-filter`, `outputs=["ply", "cameras"]` is `--outputs ply,cameras`.
    `progress`: True for a line on stderr, or a callback `(done, total, seconds)`. Ctrl-C
    stops at the next frame, writes the frames finished so far, then raises KeyboardInterrupt."""

def eval(run: _Path, gt: _Path, **options: Any) -> dict[str, Any]:
    """Runs `wint3r eval --run RUN --gt GT` and returns the report as a dict; `options` are
    the command's flags as for reconstruct (`out=`, `plot=`, `max_time_diff=` …)."""

def read_manifest(path: _Path) -> list[dict[str, Any]]:
    """The sequences of a `wint3r batch` manifest (CSV or JSON lines), checked as the batch
    checks them (names, options, each name once): dicts of `line`, `input`, `name` and
    `args`, the sequence's options as command-line words for `Model.reconstruct(args=)`.
    A bad manifest raises InputError naming its line."""

def decode(path: _Path) -> npt.NDArray[np.uint8]:
    """The H×W×3 RGB pixels of an image file as the stream decodes them (EXIF applied)."""
