"""The streaming loop's pieces: schedule, block-causal camera head, merge and re-anchoring."""

import numpy as np
import pytest
import torch
from tolerance import EPS32, assert_close

from wint3r_export.reference import CameraCache, _Merger, quat_to_mat, relative_to_first, schedule


@pytest.mark.parametrize(
    "n,windows",
    [
        (0, []),
        (1, [[0, 0, 0, 0]]),
        (2, [[0, 1, 1, 1]]),
        (3, [[0, 1, 2, 2]]),
        (4, [[0, 1, 2, 3]]),
        (5, [[0, 1, 2, 3], [2, 3, 4, 4]]),
        (6, [[0, 1, 2, 3], [2, 3, 4, 5]]),
        (7, [[0, 1, 2, 3], [2, 3, 4, 5], [4, 5, 6, 6]]),
        (8, [[0, 1, 2, 3], [2, 3, 4, 5], [4, 5, 6, 7]]),
    ],
)
def test_schedule(n, windows):
    assert schedule(n) == windows


def test_camera_head_is_block_causal(tiny_model):
    """A window's poses do not depend on later windows, but do on its own window mates.

    Pools of another length run matrix products of another shape, which the CPU's kernels may
    round differently: equal up to a few float32 ulp of the poses' magnitude. A pool of the same
    length with a later slot changed runs the same products: there the earlier poses are
    bit-identical.
    """
    head = tiny_model.cam_head
    pool = torch.randn(12, tiny_model.cfg.cam_dim, generator=torch.Generator().manual_seed(0))
    full = head.forward_pool(pool)[-1]
    prefix = head.forward_pool(pool[:8])[-1]
    assert_close(full[:8], prefix, 16 * EPS32, "poses of a prefix pool")
    changed = pool.clone()
    changed[9] = torch.randn(pool.shape[1], generator=torch.Generator().manual_seed(5))
    other = head.forward_pool(changed)[-1]
    assert torch.equal(other[:8], full[:8]), "a later window changed earlier poses"
    assert (other[8] - full[8]).abs().max() > 1e-3 * full[8].abs().max()  # window mate of slot 9


def test_incremental_camera_head_equals_pool(tiny_model):
    """Window by window against the cache, with noise in the padding beyond past_length."""
    cfg = tiny_model.cfg
    head = tiny_model.cam_head
    gen = torch.Generator().manual_seed(1)
    pool = torch.randn(40, cfg.cam_dim, generator=gen)
    ref = head.forward_pool(pool)
    layers, heads, hd = cfg.cam_iters * cfg.cam_depth, cfg.cam_heads, cfg.cam_dim // cfg.cam_heads
    k = [torch.randn(heads, 48, hd, generator=gen) * 100 for _ in range(layers)]
    v = [torch.randn(heads, 48, hd, generator=gen) * 100 for _ in range(layers)]
    got = []
    for w in range(10):
        past = torch.tensor([4 * w])
        poses, nk, nv = head.forward_window(pool[4 * w : 4 * w + 4], past, k, v)
        for i in range(layers):
            k[i][:, 4 * w : 4 * w + 4] = nk[i]
            v[i][:, 4 * w : 4 * w + 4] = nv[i]
        got.append(poses)
    got = torch.cat(got, dim=1)
    for it in range(cfg.cam_iters):
        assert_close(got[it], ref[it], 1e-6, f"iteration {it}")


def test_camera_cache_grows_in_place_and_keeps_its_slots():
    cache = CameraCache(layers=2, heads=3, head_dim=5)
    rng = np.random.default_rng(0)
    written = []
    for _ in range(40):
        k = rng.standard_normal((2, 3, 4, 5)).astype(np.float32)
        cache.append(k, -k)
        written.append(k)
        assert cache.len <= cache.capacity <= max(64, 1.25 * cache.len + 64)
    every = np.concatenate(written, axis=2)
    for i in range(2):
        np.testing.assert_array_equal(cache.keys[i][:, :160], every[i])
        np.testing.assert_array_equal(cache.values[i][:, :160], -every[i])
        assert not cache.keys[i][:, 160:].any()
    assert cache.inputs()["past_length"].tolist() == [160]


def test_merge_picks_largest_conf_sum_earliest_on_ties_and_newest_pose():
    m = _Merger(2)
    pose = np.array([0, 0, 0, 0, 0, 0, 1], np.float32)
    ones = np.ones((2, 2), np.float32)
    m.offer(0, (0, 0), np.zeros((2, 2, 3)), ones, pose)
    m.offer(1, (0, 1), np.full((2, 2, 3), 1.0), ones, pose)
    m.offer(1, (1, 0), np.full((2, 2, 3), 2.0), ones, pose + 1)  # tie: keep the earliest
    m.offer(0, (1, 1), np.full((2, 2, 3), 3.0), ones * 2, pose * 2)  # larger sum wins
    r = m.result()
    assert r.point_slot.tolist() == [[1, 1], [0, 1]]
    assert r.pose_slot.tolist() == [[1, 1], [1, 0]]
    assert r.points_local[1, 0, 0, 0] == 1.0 and r.points_local[0, 0, 0, 0] == 3.0


def test_relative_to_first():
    gen = torch.Generator().manual_seed(2)
    poses = torch.randn(5, 7, generator=gen)
    rel = relative_to_first(poses)
    q0 = poses[0, 3:]
    # Frame 0 relative to itself: no translation (exactly zero up to rounding of |t0|), and the
    # identity rotation as q0* q0 = (0, 0, 0, |q0|²).
    assert_close(rel[0, :3], torch.zeros(3), 16 * EPS32, "t", scale=float(poses[0, :3].abs().max()))
    assert_close(rel[0, 3:], torch.tensor([0, 0, 0, float((q0 * q0).sum())]), 16 * EPS32, "q")

    # T_rel = T0^-1 T_i as matrices (rotations of the normalised quaternions).
    def mat(p):
        m = torch.eye(4)
        m[:3, :3] = quat_to_mat(p[3:])
        m[:3, 3] = p[:3]
        return m

    for i in range(5):
        want = torch.linalg.inv(mat(poses[0])) @ mat(poses[i])
        assert_close(mat(rel[i]), want, 1e-5, f"T_rel of frame {i}")
