"""File helpers shared by the commands that derive one model directory from another."""

from __future__ import annotations

import os
import shutil
from pathlib import Path


def link_or_copy(src: Path, dst: Path) -> None:
    """`dst` as a hard link to `src` (the same bytes, no second copy on disk), or a copy where
    the file system cannot link them."""
    dst.unlink(missing_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)
