"""The streaming reference: upstream's online inference, over the PyTorch model or the ONNX files.

`run_torch` follows upstream's loop literally (each window re-encodes its four frames, the camera
head runs on the whole pool under the block-causal mask) and is the oracle. `run_onnx` is the
blueprint of the Rust runtime: every frame is encoded once, the camera head runs one window at a
time against a key/value cache, and overlap frames are merged as their windows finish.

Both share the schedule (windows of 4, stride 2, end padding) and the merge (point map from the
slot with the largest confidence sum, pose from the newest slot, re-anchored to frame 0).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from .model import WinT3R


def schedule(n: int, window: int = 4, stride: int = 2) -> list[list[int]]:
    """Frame indices of each window after end padding (copies of the last frame)."""
    if n <= 0:
        return []
    idx = list(range(n))
    if n < window:
        idx += [n - 1] * (window - n)
    elif n % stride:
        idx += [n - 1] * (stride - n % stride)
    return [idx[s : s + window] for s in range(0, len(idx) - window + 1, stride)]


@dataclass
class SequenceResult:
    points_local: np.ndarray  # (N, H, W, 3) camera-frame points of the chosen slot
    conf: np.ndarray  # (N, H, W)
    poses: np.ndarray  # (N, 7) camera-to-world relative to frame 0, [t, q xyzw]
    points_world: np.ndarray  # (N, H, W, 3)
    point_slot: np.ndarray  # (N, 2) int64 (window, position) the point map came from
    pose_slot: np.ndarray  # (N, 2) int64 (window, position) the pose came from
    conf_sum: np.ndarray  # (N,) float64 confidence sum of the chosen slot
    raw_poses: np.ndarray  # (N, 7) before re-anchoring


def quat_to_mat(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) xyzw, not necessarily unit -> (..., 3, 3), rotation of q/|q| (the 2/|q|^2 form)."""
    i, j, k, r = q.unbind(-1)
    s = 2.0 / (q * q).sum(-1)
    m = torch.stack(
        (
            1 - s * (j * j + k * k),
            s * (i * j - k * r),
            s * (i * k + j * r),
            s * (i * j + k * r),
            1 - s * (i * i + k * k),
            s * (j * k - i * r),
            s * (i * k - j * r),
            s * (j * k + i * r),
            1 - s * (i * i + j * j),
        ),
        -1,
    )
    return m.reshape(q.shape[:-1] + (3, 3))


def quat_mul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product a*b of xyzw quaternions."""
    ax, ay, az, aw = a.unbind(-1)
    bx, by, bz, bw = b.unbind(-1)
    return torch.stack(
        (
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ),
        -1,
    )


def relative_to_first(poses: torch.Tensor) -> torch.Tensor:
    """(N, 7) -> (N, 7): T_0^-1 T_i with the unnormalised conjugate of q_0, as upstream."""
    t, q = poses[:, :3], poses[:, 3:]
    q0_inv = torch.cat((-q[:1, :3], q[:1, 3:]), -1)
    q_rel = quat_mul(q0_inv.expand_as(q), q)
    t_rel = torch.einsum("jk,nk->nj", quat_to_mat(q0_inv)[0], t - t[:1])
    return torch.cat((t_rel, q_rel), -1)


class _Merger:
    """Per frame: the best point map so far (largest confidence sum, earliest on ties) and the
    newest pose. Only one candidate per frame is kept."""

    def __init__(self, n: int):
        self.best: list = [None] * n
        self.pose: list = [None] * n

    def offer(self, frame: int, slot: tuple[int, int], points, conf, pose) -> None:
        s = float(np.asarray(conf, dtype=np.float64).sum())
        if self.best[frame] is None or s > self.best[frame][0]:
            self.best[frame] = (s, slot, np.asarray(points), np.asarray(conf))
        if self.pose[frame] is None or slot > self.pose[frame][0]:
            self.pose[frame] = (slot, np.asarray(pose))

    def result(self) -> SequenceResult:
        raw = np.stack([p[1] for p in self.pose]).astype(np.float32)
        rel = relative_to_first(torch.from_numpy(raw))
        pts = np.stack([b[2] for b in self.best]).astype(np.float32)
        rot = quat_to_mat(rel[:, 3:])
        world = torch.einsum("nij,nhwj->nhwi", rot, torch.from_numpy(pts)) + rel[:, None, None, :3]
        return SequenceResult(
            points_local=pts,
            conf=np.stack([b[3] for b in self.best]).astype(np.float32),
            poses=rel.numpy(),
            points_world=world.numpy(),
            point_slot=np.array([b[1] for b in self.best], dtype=np.int64),
            pose_slot=np.array([p[0] for p in self.pose], dtype=np.int64),
            conf_sum=np.array([b[0] for b in self.best], dtype=np.float64),
            raw_poses=raw,
        )


@torch.no_grad()
def _np(x: torch.Tensor) -> np.ndarray:
    """As float32 numpy: under bf16 autocast the heads return bf16, which numpy cannot hold (in
    fp32 `.float()` is a no-op)."""
    return x.float().numpy()


def run_torch(model: WinT3R, images: torch.Tensor) -> SequenceResult:
    """Upstream's online loop on the PyTorch model. images (N, 3, H, W) normalised."""
    cfg = model.cfg
    n = images.shape[0]
    wins = schedule(n, cfg.window_size, cfg.window_stride)
    state = model.initial_state()
    pool, outputs = [], []
    for frames in wins:
        tokens = model.encode(images[frames])  # upstream re-encodes the overlap frames
        state, feat_final, feat_global, camera = model.decode_window(tokens, state)
        pts, conf = model.pts_head(feat_global, feat_final)
        pool.append(camera)
        outputs.append((frames, pts, conf))
    # Upstream re-runs the head on the whole pool after every window and keeps the last result.
    poses = model.cam_head.forward_pool(torch.cat(pool))[-1]
    merger = _Merger(n)
    for t, (frames, pts, conf) in enumerate(outputs):
        for j, f in enumerate(frames):
            slot = t * cfg.window_size + j
            merger.offer(f, (t, j), _np(pts[j]), _np(conf[j]), _np(poses[slot]))
    return merger.result()


def session_providers(graph: dict, threads: int, cpu_only: bool = False) -> list:
    """onnxruntime's providers for a manifest graph entry, as the Rust runtime sets them: the CPU
    provider, or OpenVINO on the CPU with the entry's precision as the plugin's inference hint."""
    if cpu_only or graph.get("provider", "cpu") == "cpu":
        return ["CPUExecutionProvider"]
    import onnxruntime as ort

    if "OpenVINOExecutionProvider" not in ort.get_available_providers():
        raise RuntimeError(
            f"{graph['file']} is exported for OpenVINO, which this onnxruntime ({ort.__version__}) lacks: "
            "put onnxruntime-openvino first on the path (`scripts/fetch-onnxruntime.sh openvino`, then "
            "PYTHONPATH=.cache/onnxruntime-openvino)"
        )
    hint = {"bf16": "bf16", "fp32": "f32"}[graph["precision"]]
    config = {
        "CPU": {
            "INFERENCE_PRECISION_HINT": hint,
            "INFERENCE_NUM_THREADS": str(threads),
            "PERFORMANCE_HINT": "LATENCY",
        }
    }
    options = {"device_type": "CPU", "num_of_threads": str(threads), "load_config": json.dumps(config)}
    return [("OpenVINOExecutionProvider", options)]


class OnnxGraphs:
    """The four graphs of a model directory, through onnxruntime, on the providers the manifest
    names (`cpu_only`: ONNX Runtime's CPU kernels whatever it names)."""

    def __init__(self, model_dir: Path, threads: int = 2, cpu_only: bool = False):
        import onnxruntime as ort

        self.dir = Path(model_dir)
        self.manifest = json.loads((self.dir / "manifest.json").read_text())
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = threads
        opts.inter_op_num_threads = 1
        self.sessions = {
            name: ort.InferenceSession(
                str(self.dir / g["file"]), opts, providers=session_providers(g, threads, cpu_only)
            )
            for name, g in self.manifest["graphs"].items()
        }
        self.initial_state = np.load(self.dir / self.manifest["initial_state"]["file"])

    def run(self, graph: str, **inputs) -> dict:
        sess = self.sessions[graph]
        names = [o.name for o in sess.get_outputs()]
        return dict(zip(names, sess.run(names, inputs), strict=True))


class CameraCache:
    """The camera head's key/value cache as the runtime keeps it (the Rust runtime's blueprint).

    One (heads, capacity, head_dim) buffer per layer for keys and one for values; the first `len`
    slots are valid, the rest zeros. A window's keys and values are written in place; when full,
    the capacity grows by a quarter (rounded up to 64 slots), so appends are amortised O(1) and
    the padding the graph reads and masks stays within about a quarter of the cache. `dtype`
    float16 stores the keys and values rounded to nearest (a `half_cache` camera head).
    """

    GRANULE = 64

    def __init__(self, layers: int, heads: int, head_dim: int, dtype=np.float32):
        self.len = 0
        self.dtype = np.dtype(dtype)
        self.keys = [np.zeros((heads, 0, head_dim), self.dtype) for _ in range(layers)]
        self.values = [np.zeros((heads, 0, head_dim), self.dtype) for _ in range(layers)]

    @property
    def capacity(self) -> int:
        return self.keys[0].shape[1]

    def inputs(self) -> dict:
        feed = {"past_length": np.array([self.len], np.int64)}
        feed.update({f"past_keys.{i}": k for i, k in enumerate(self.keys)})
        feed.update({f"past_values.{i}": v for i, v in enumerate(self.values)})
        return feed

    def append(self, present_keys: np.ndarray, present_values: np.ndarray) -> None:
        """present_* (layers, heads, w, head_dim)."""
        w = present_keys.shape[2]
        if self.len + w > self.capacity:
            cap = max(self.len + w, self.capacity + self.capacity // 4)
            cap = -(-cap // self.GRANULE) * self.GRANULE
            for bufs in (self.keys, self.values):
                for i, b in enumerate(bufs):
                    grown = np.zeros((b.shape[0], cap, b.shape[2]), self.dtype)
                    grown[:, : self.len] = b[:, : self.len]
                    bufs[i] = grown
        for bufs, present in ((self.keys, present_keys), (self.values, present_values)):
            for b, p in zip(bufs, present, strict=True):
                b[:, self.len : self.len + w] = p
        self.len += w


def camera_cache(manifest: dict) -> CameraCache:
    """An empty cache of the dtype the manifest's camera head reads (`past_keys.0`)."""
    cfg = manifest["config"]
    heads = cfg["cam_heads"]
    inputs = {t["name"]: t["dtype"] for t in manifest["graphs"]["camera_head"]["inputs"]}
    dtype = np.float16 if inputs.get("past_keys.0") == "float16" else np.float32
    return CameraCache(cfg["cam_iters"] * cfg["cam_depth"], heads, cfg["cam_dim"] // heads, dtype)


def run_onnx(graphs: OnnxGraphs, images: np.ndarray) -> SequenceResult:
    """The runtime's loop over the ONNX graphs. images (N, 3, H, W) float32 normalised."""
    window, stride = graphs.manifest["window"]["size"], graphs.manifest["window"]["stride"]
    n = images.shape[0]
    cache = camera_cache(graphs.manifest)
    state = graphs.initial_state
    tokens: dict[int, np.ndarray] = {}
    merger = _Merger(n)
    for t, frames in enumerate(schedule(n, window, stride)):
        new = sorted({f for f in frames if f not in tokens})
        if new:
            enc = graphs.run("encoder", images=np.ascontiguousarray(images[new]))["tokens"]
            tokens.update(zip(new, enc, strict=True))
        for f in [f for f in tokens if f < frames[0]]:
            del tokens[f]  # no later window contains it
        dec = graphs.run("decoder_step", tokens=np.stack([tokens[f] for f in frames]), state=state)
        state = dec["state_out"]
        head = graphs.run("point_head", feat_global=dec["feat_global"], feat_final=dec["feat_final"])
        cam = graphs.run("camera_head", camera=dec["camera"], **cache.inputs())
        cache.append(cam["present_keys"], cam["present_values"])
        for j, f in enumerate(frames):
            merger.offer(f, (t, j), head["points"][j], head["conf"][j], cam["poses"][j])
    return merger.result()
