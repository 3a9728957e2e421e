"""The PyTorch WinT3R, written from the checkpoint's module tree."""

from . import lowering
from .wint3r import WinT3R

__all__ = ["WinT3R", "lowering"]
