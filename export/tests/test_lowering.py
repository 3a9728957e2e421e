"""The OpenVINO writing of attention and the patch embedding is the same maths as the default."""

import torch
from tolerance import assert_close

from wint3r_export.model import lowering


def _both(fn, *args):
    default = fn(*args)
    with lowering.for_openvino():
        openvino = fn(*args)
    return default, openvino


def test_attention_with_and_without_a_mask():
    g = torch.Generator().manual_seed(0)
    q, k, v = (torch.randn(2, 3, n, 16, generator=g) for n in (5, 7, 7))
    a, b = _both(lowering.attention, q, k, v)
    assert_close(b, a, 1e-5, "attention")
    mask = torch.rand(5, 7, generator=g) > 0.4
    mask[:, 0] = True  # every query sees at least one key
    a, b = _both(lowering.attention, q, k, v, mask)
    assert_close(b, a, 1e-5, "attention")


def test_patch_embedding_as_one_product():
    g = torch.Generator().manual_seed(0)
    conv = torch.nn.Conv2d(3, 24, kernel_size=16, stride=16)
    images = torch.randn(2, 3, 48, 80, generator=g)
    a, b = _both(lowering.patch_embed, conv, images)
    assert b.shape == (2, 3, 5, 24)
    assert_close(b, a, 1e-5, "patch embedding")
    assert not lowering._openvino, "the context restores the default"
