"""`wint3r eval` checked against independent implementations on the shared room.

A real run of the binary (tiny model, random weights: poor but finite scores) is scored against the
room's ground truth; the trajectory numbers must equal `evo`'s (`evo_ape`, `evo_rpe` on the same
TUM files), and the Umeyama scale, depth metrics and point-cloud metrics must equal short NumPy /
SciPy computations written here from the definitions, all to 1e-6 relative.
"""

import json
import shutil
import subprocess
import zipfile
from pathlib import Path

import numpy as np
import pytest
from plyfile import PlyData
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation
from test_cli_outputs import ort_lib, wint3r_binary
from tolerance import assert_close

REPO = Path(__file__).resolve().parents[2]
ROOM = REPO.parent / "shared" / "data" / "room"
RTOL = 1e-6
TIMEOUT_S = 600
# The room's frames are 434x350: long edge to 512 gives 512x413, centre-cropped to 512x384.
RESIZED_W, RESIZED_H, CROP_Y = 512, 413, (413 - 384) // 2


def evo_tool(name: str) -> str:
    exe = Path(shutil.which(name) or REPO / ".venv" / "bin" / name)
    if not exe.is_file():
        pytest.fail(
            f"`{name}` is missing: install it with `.venv/bin/pip install -r export/requirements.txt` (evo)"
        )
    return str(exe)


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    if not (ROOM / "condition.npz").is_file():
        pytest.fail(f"{ROOM} (the shared room with ground truth) is missing")
    tmp = tmp_path_factory.mktemp("eval")
    out = tmp / "run"
    cmd = [
        str(wint3r_binary()),
        "reconstruct",
        str(ROOM / "rgb"),
        "--models",
        str(REPO / "onnx" / "tiny"),
        "--out",
        str(out),
        "--no-edge-filter",
        "--max-points",
        "20000",
        "--quiet",
        "--ort-lib",
        str(ort_lib()),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    cond = np.load(ROOM / "condition.npz")
    poses = cond["poses"].astype(np.float64)
    # The ground truth as a TUM file, timestamps = frame index like the run's trajectory.tum.
    gt_tum = tmp / "gt.tum"
    lines = []
    for i, c2w in enumerate(poses):
        q = Rotation.from_matrix(c2w[:3, :3]).as_quat()  # x y z w
        lines.append(" ".join(repr(float(v)) for v in [i, *c2w[:3, 3], *q]))
    gt_tum.write_text("\n".join(lines) + "\n")
    return {"tmp": tmp, "run": out, "cond": cond, "poses": poses, "gt_tum": gt_tum}


def wint3r_eval(room, gt, *extra) -> dict:
    report = room["tmp"] / f"report-{len(list(room['tmp'].glob('report-*')))}.json"
    cmd = [
        str(wint3r_binary()),
        "eval",
        "--run",
        str(room["run"]),
        "--gt",
        str(gt),
        "--out",
        str(report),
        *extra,
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    return json.loads(report.read_text())


def evo_stats(room, tool: str, *args) -> dict:
    res = room["tmp"] / f"evo-{len(list(room['tmp'].glob('evo-*')))}.zip"
    cmd = [
        evo_tool(tool),
        "tum",
        str(room["gt_tum"]),
        str(room["run"] / "trajectory.tum"),
        *args,
        "--save_results",
        str(res),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode == 0, done.stdout + done.stderr
    with zipfile.ZipFile(res) as z:
        return json.loads(z.read("stats.json"))


def compare_stats(ours: dict, evo: dict, what: str):
    for key in ("rmse", "mean", "median", "std", "min", "max"):
        assert_close(ours[key], evo[key], RTOL, f"{what} {key}")


@pytest.mark.parametrize("alignment", ["sim3", "se3"])
def test_ate_and_rpe_equal_evo(room, alignment):
    report = wint3r_eval(room, room["gt_tum"])
    assert report["association"]["by"] == "timestamp" and report["frames"]["matched"] == 8
    t = report["trajectory"][alignment]
    align = ["--align", "--correct_scale"] if alignment == "sim3" else ["--align"]
    compare_stats(t["ate"], evo_stats(room, "evo_ape", *align), f"{alignment} ATE")
    rpe = [*align, "--delta", "1", "--delta_unit", "f"]
    compare_stats(t["rpe_translation"], evo_stats(room, "evo_rpe", *rpe), f"{alignment} RPE translation")
    rot = evo_stats(room, "evo_rpe", *rpe, "--pose_relation", "angle_deg")
    compare_stats(t["rpe_rotation_deg"], rot, f"{alignment} RPE rotation")


def numpy_umeyama(src, dst, with_scale):
    """Umeyama 1991, eqs. 34-43, from the paper."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    var_s = ((src - mu_s) ** 2).sum(1).mean()
    cov = (dst - mu_d).T @ (src - mu_s) / len(src)
    u, d, vt = np.linalg.svd(cov)
    s = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        s[2, 2] = -1
    r = u @ s @ vt
    c = np.trace(np.diag(d) @ s) / var_s if with_scale else 1.0
    return c, r, mu_d - c * r @ mu_s


def est_poses(run: Path) -> np.ndarray:
    frames = json.loads((run / "cameras.json").read_text())["frames"]
    return np.array([f["c2w"] for f in frames], dtype=np.float64)


def test_umeyama_scale_and_ate_equal_numpy(room):
    report = wint3r_eval(room, ROOM)
    assert report["association"]["by"] == "index"
    est, gt = est_poses(room["run"])[:, :3, 3], room["poses"][:, :3, 3]
    for name, with_scale in [("sim3", True), ("se3", False)]:
        c, r, t = numpy_umeyama(est, gt, with_scale)
        got = report["trajectory"][name]
        assert_close(got["scale"], c, RTOL, f"{name} scale")
        assert_close(got["rotation"], r, RTOL, f"{name} rotation")
        err = np.linalg.norm((c * (r @ est.T)).T + t - gt, axis=1)
        assert_close(got["ate"]["rmse"], np.sqrt((err**2).mean()), RTOL, f"{name} ATE rmse")
        assert_close(
            [f["ate_sim3"] for f in report["per_frame"]] if with_scale else err,
            err,
            RTOL,
            f"{name} per-frame ATE",
        )


def gt_at_model_pixels(gt: np.ndarray) -> np.ndarray:
    """Nearest ground-truth pixel of each model pixel centre, through resize and crop."""
    h, w = gt.shape
    v, u = np.mgrid[0:384, 0:512]
    x = np.floor((u + 0.5) * w / RESIZED_W).astype(int)
    y = np.floor((v + 0.5 + CROP_Y) * h / RESIZED_H).astype(int)
    return gt[y, x]


def depth_metrics(p, g):
    ratio = np.maximum(p / g, g / p)
    return {
        "abs_rel": np.mean(np.abs(p - g) / g),
        "sq_rel": np.mean((p - g) ** 2 / g),
        "rmse": np.sqrt(np.mean((p - g) ** 2)),
        "delta_1_25": np.mean(ratio < 1.25),
        "delta_1_25_2": np.mean(ratio < 1.25**2),
        "delta_1_25_3": np.mean(ratio < 1.25**3),
    }


def numpy_depth(room, min_conf=None):
    frames = []
    for i in range(8):
        p = np.load(room["run"] / "depth" / f"{i:06d}.npy").astype(np.float64)
        c = np.load(room["run"] / "conf" / f"{i:06d}.npy")
        g = gt_at_model_pixels(room["cond"]["depths"][i]).astype(np.float64)
        m = np.isfinite(g) & (g > 0) & np.isfinite(p) & (p > 0)
        if min_conf is not None:
            m &= c >= min_conf
        frames.append((p[m], g[m]))
    per_frame = [depth_metrics(p * np.median(g) / np.median(p), g) for p, g in frames]
    p_all, g_all = np.concatenate([f[0] for f in frames]), np.concatenate([f[1] for f in frames])
    seq_scale = np.median(g_all) / np.median(p_all)
    return {
        "per_frame_median": {k: np.mean([m[k] for m in per_frame]) for k in per_frame[0]},
        "per_sequence_median": depth_metrics(p_all * seq_scale, g_all),
        "sequence_scale": seq_scale,
        "pixels": len(p_all),
    }


def test_depth_metrics_equal_numpy(room):
    conf = np.concatenate([np.load(room["run"] / "conf" / f"{i:06d}.npy").ravel() for i in range(8)])
    threshold = float(np.quantile(conf, 0.3))  # keeps about 70% of the pixels
    report = wint3r_eval(room, ROOM, "--conf-threshold", repr(threshold))
    for section, want in [
        (report["depth"], numpy_depth(room)),
        (report["confidence"]["depth"], numpy_depth(room, threshold)),
    ]:
        assert section["pixels"] == want["pixels"]
        assert_close(section["sequence_scale"], want["sequence_scale"], RTOL, "sequence scale")
        for scaling in ("per_frame_median", "per_sequence_median"):
            for k, v in want[scaling].items():
                assert_close(section[scaling][k], v, RTOL, f"{scaling} {k}")
    share = report["confidence"]["depth"]["pixels"] / report["depth"]["pixels"]
    assert 0.5 < share < 0.9, share


def test_point_cloud_metrics_equal_scipy(room):
    report = wint3r_eval(room, ROOM, "--cloud-max-points", "0")
    sim = report["trajectory"]["sim3"]
    c, r, t = sim["scale"], np.array(sim["rotation"]), np.array(sim["translation"])
    v = PlyData.read(str(room["run"] / "points.ply"))["vertex"]
    pred = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float64)
    pred = (c * (r @ pred.T)).T + t
    k, d = room["cond"]["intrinsics"].astype(np.float64), room["cond"]["depths"].astype(np.float64)
    gt = []
    for i in range(8):
        yy, xx = np.nonzero(np.isfinite(d[i]) & (d[i] > 0))
        z = d[i][yy, xx]
        cam = np.stack([(xx - k[i, 0, 2]) / k[i, 0, 0] * z, (yy - k[i, 1, 2]) / k[i, 1, 1] * z, z], axis=1)
        gt.append(cam @ room["poses"][i][:3, :3].T + room["poses"][i][:3, 3])
    gt = np.concatenate(gt)
    acc, _ = cKDTree(gt).query(pred)
    comp, _ = cKDTree(pred).query(gt)
    got = report["point_cloud"]
    assert (got["predicted_points"], got["gt_points"]) == (len(pred), len(gt))
    assert_close(got["accuracy_mean"], acc.mean(), RTOL, "accuracy")
    assert_close(got["accuracy_median"], np.median(acc), RTOL, "accuracy median")
    assert_close(got["completeness_mean"], comp.mean(), RTOL, "completeness")
    assert_close(got["completeness_median"], np.median(comp), RTOL, "completeness median")


def test_a_run_scored_against_itself_is_perfect(room):
    report = wint3r_eval(room, room["run"])
    sim = report["trajectory"]["sim3"]
    # Zero up to rounding, relative to the size of the scene.
    extent = np.abs(est_poses(room["run"])[:, :3, 3]).max()
    assert abs(sim["scale"] - 1) < 1e-9, sim["scale"]
    assert sim["ate"]["rmse"] < 1e-9 * extent, sim["ate"]
    assert report["depth"]["per_sequence_median"]["abs_rel"] < 1e-12
    assert report["point_cloud"]["accuracy_mean"] < 1e-9 * extent
