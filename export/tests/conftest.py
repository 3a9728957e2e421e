import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(REPO / "export"))

from wint3r_export.config import TINY  # noqa: E402
from wint3r_export.init import randomize  # noqa: E402
from wint3r_export.model import WinT3R  # noqa: E402

torch.set_grad_enabled(False)


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def tiny_model() -> WinT3R:
    """The weights of the committed onnx/tiny (random, seed 0)."""
    return randomize(WinT3R(TINY), 0).eval()


@pytest.fixture(scope="session")
def tiny_graphs(repo):
    from wint3r_export.reference import OnnxGraphs

    d = repo / "onnx" / "tiny"
    if not (d / "manifest.json").is_file():
        pytest.fail(f"{d} is missing: regenerate it with `make fixtures`")
    return OnnxGraphs(d)
