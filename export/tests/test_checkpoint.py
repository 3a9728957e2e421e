"""Strict checkpoint loading: every accepted layout loads; every bad key is listed."""

import pytest
import torch
from safetensors.torch import save_file

from wint3r_export.checkpoint import CheckpointError, load_strict
from wint3r_export.config import TINY
from wint3r_export.init import randomize
from wint3r_export.model import WinT3R


@pytest.fixture(scope="module")
def weights():
    return {k: v.clone() for k, v in randomize(WinT3R(TINY), 3).state_dict().items()}


def _assert_loaded(path, weights):
    m = WinT3R(TINY)
    digest = load_strict(m, path)
    assert len(digest) == 64
    for k, v in m.state_dict().items():
        assert torch.equal(v, weights[k]), k


@pytest.mark.parametrize("layout", ["flat", "model", "state_dict", "module"])
def test_bin_layouts(tmp_path, weights, layout):
    sd = {
        "flat": weights,
        "model": {"model": weights, "epoch": torch.tensor(3)},
        "state_dict": {"state_dict": weights},
        "module": {f"module.{k}": v for k, v in weights.items()},
    }[layout]
    path = tmp_path / "pytorch_model.bin"
    torch.save(sd, path)
    _assert_loaded(path, weights)


def test_safetensors(tmp_path, weights):
    path = tmp_path / "model.safetensors"
    save_file({k: v.contiguous() for k, v in weights.items()}, str(path))
    _assert_loaded(path, weights)


def test_half_precision_file_is_upcast(tmp_path, weights):
    path = tmp_path / "half.bin"
    torch.save({k: v.half() for k, v in weights.items()}, path)
    m = WinT3R(TINY)
    load_strict(m, path)
    assert all(v.dtype == torch.float32 for v in m.state_dict().values())


def test_every_problem_is_listed(tmp_path, weights):
    sd = dict(weights)
    del sd["enc_norm.weight"]
    del sd["cam_head.trunk.0.ls1.gamma"]
    sd["head.extra"] = torch.zeros(3)
    sd["dec_norm.bias"] = torch.zeros(5)
    path = tmp_path / "bad.bin"
    torch.save(sd, path)
    with pytest.raises(CheckpointError) as e:
        load_strict(WinT3R(TINY), path)
    msg = str(e.value)
    assert "4 problem(s)" in msg
    assert "missing key enc_norm.weight" in msg
    assert "missing key cam_head.trunk.0.ls1.gamma" in msg
    assert "unexpected key head.extra" in msg
    assert "shape of dec_norm.bias: expected (64,), found (5,)" in msg
    assert str(path) in msg


def test_not_a_checkpoint(tmp_path):
    path = tmp_path / "junk.bin"
    path.write_bytes(b"not a pickle")
    with pytest.raises(CheckpointError, match="junk.bin"):
        load_strict(WinT3R(TINY), path)
    with pytest.raises(CheckpointError, match="no such file"):
        load_strict(WinT3R(TINY), tmp_path / "absent.bin")
