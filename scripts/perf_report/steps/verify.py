"""The int8 and bf16 deviation from fp32 (`wint3r_export.cli verify --quick`), read from the
rows verify prints (its only output; `ROW` is that line's layout)."""

from __future__ import annotations

import re
import subprocess
import time
from pathlib import Path

from ..common import OPENVINO_PY, PY, REPO, WORK, quiet, run

ROW = re.compile(
    r"^(?P<check>.*?\S)\s+(?P<output>\S+)\s+max_abs\s+(?P<abs>\S+)\s+rel\s+(?P<rel>\S+)\s+\(tol (?P<tol>\S+)\)\s+(?P<flag>ok|FAIL)$"
)


def measure(args, dirs, res):
    """Each reduced-precision mode against the fp32 PyTorch model (`verify --quick`)."""
    return {
        k: run_verify(args, dirs[k], k, openvino=k == "bf16")
        for k in ("int8", "bf16")
        if k in dirs
    }


def run_verify(args, model_dir: Path, key: str, openvino: bool) -> dict:
    """`verify --quick` of `model_dir` (through the OpenVINO wheel's onnxruntime where
    `openvino`), its stdout kept as verify-KEY.stdout."""
    quiet(args)
    t0 = time.time()
    cmd = [
        PY,
        "-m",
        "wint3r_export.cli",
        "verify",
        model_dir,
        "--quick",
        "--threads",
        args.threads,
    ]
    env = {"PYTHONPATH": str(OPENVINO_PY)} if openvino else None
    p = run(cmd, 4 * 3600, env, stdout=subprocess.PIPE)
    (WORK / f"verify-{key}.stdout").write_text(p.stdout)
    if p.returncode != 0:
        raise RuntimeError(f"verify {model_dir} failed")
    rows = []
    for line in p.stdout.splitlines():
        mt = ROW.match(line.strip())
        if mt:
            rows.append(
                {
                    "check": mt["check"],
                    "output": mt["output"],
                    "max_abs": float(mt["abs"]),
                    "rel": float(mt["rel"]),
                }
            )
    return {
        "command": " ".join(
            str(c.relative_to(REPO) if isinstance(c, Path) else c) for c in cmd[2:]
        ),
        "pythonpath": str(OPENVINO_PY.relative_to(REPO)) if env else None,
        "seconds": time.time() - t0,
        "rows": rows,
    }
