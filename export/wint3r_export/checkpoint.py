"""Strict loading of a WinT3R checkpoint (`pytorch_model.bin` or `.safetensors`).

Upstream loads with strict=False, which silently ignores a wrong file. Here every missing,
unexpected or mis-shaped key is an error, and all of them are listed at once.
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import torch
from torch import nn


class CheckpointError(ValueError):
    pass


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def read_state_dict(path: Path) -> dict[str, torch.Tensor]:
    """The flat state_dict in a checkpoint file; unwraps `model`/`state_dict` and `module.`."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such file")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        sd = load_file(str(path))
    else:
        try:
            sd = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # a pickle that is not a plain tensor dict, or not a checkpoint
            raise CheckpointError(f"{path}: cannot read as a PyTorch state_dict: {e}") from e
    for wrapper in ("model", "state_dict"):
        if isinstance(sd, dict) and wrapper in sd and isinstance(sd[wrapper], dict):
            sd = sd[wrapper]
    if not isinstance(sd, dict) or not all(isinstance(v, torch.Tensor) for v in sd.values()):
        raise CheckpointError(f"{path}: expected a dict of tensors (a state_dict)")
    if sd and all(k.startswith("module.") for k in sd):
        sd = {k[len("module.") :]: v for k, v in sd.items()}
    return sd


def check_state_dict(model: nn.Module, sd: dict[str, torch.Tensor], source: str = "checkpoint") -> None:
    expected = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    problems = []
    for k in sorted(expected.keys() - sd.keys()):
        problems.append(f"missing key {k} {expected[k]}")
    for k in sorted(sd.keys() - expected.keys()):
        problems.append(f"unexpected key {k} {tuple(sd[k].shape)}")
    for k in sorted(expected.keys() & sd.keys()):
        if tuple(sd[k].shape) != expected[k]:
            problems.append(f"shape of {k}: expected {expected[k]}, found {tuple(sd[k].shape)}")
        elif not sd[k].is_floating_point():
            problems.append(f"dtype of {k}: expected a floating-point tensor, found {sd[k].dtype}")
    if problems:
        raise CheckpointError(f"{source}: {len(problems)} problem(s):\n  " + "\n  ".join(problems))


def load_strict(model: nn.Module, path: Path) -> str:
    """Loads `path` into `model` (float32) strictly; returns the file's sha256."""
    sd = read_state_dict(path)
    check_state_dict(model, sd, str(path))
    model.load_state_dict({k: v.to(torch.float32) for k, v in sd.items()}, strict=True)
    return sha256_file(Path(path))
