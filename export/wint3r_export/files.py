"""File helpers shared by the commands that derive one model directory from another."""

from __future__ import annotations

import shutil
from pathlib import Path


def copy_file(src: Path, dst: Path) -> None:
    """`dst` as a copy of `src`. Not a hard link, although that would save the disk: onnx refuses
    to load external data whose file has several links (a guard against reading files outside
    the model), so a linked directory, or its source, would no longer load or check."""
    dst.unlink(missing_ok=True)
    shutil.copyfile(src, dst)
