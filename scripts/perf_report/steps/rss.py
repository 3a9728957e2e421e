"""Peak RSS of `wint3r reconstruct` per mode (under /usr/bin/time -v) and its run.json."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ..common import OPENVINO_LIB, REPO, log, ort_lib, run, wait_for_quiet


def _max_rss_child(
    cmd: list, env: dict, timeout: float
) -> tuple[int, float, float, str]:
    """(exit code, peak RSS KiB, wall s, how measured); /usr/bin/time -v where it exists."""
    timer = Path("/usr/bin/time")
    t0 = time.time()
    if timer.is_file():
        p = run(
            [timer, "-v", *cmd],
            timeout,
            env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
        )
        m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
        sys.stderr.write(p.stderr[-2000:])
        return (
            p.returncode,
            float(m.group(1)) if m else float("nan"),
            time.time() - t0,
            "/usr/bin/time -v",
        )
    log("$ " + " ".join(map(str, cmd)))
    proc = subprocess.Popen([str(c) for c in cmd], cwd=REPO, env={**os.environ, **env})
    _, status, usage = os.wait4(proc.pid, 0)
    return (
        os.waitstatus_to_exitcode(status),
        float(usage.ru_maxrss),
        time.time() - t0,
        "wait4 rusage",
    )


def measure(args, dirs, res):
    out = {}
    for key, d in dirs.items():
        wait_for_quiet(args.quiet_wait, args.quiet_load)
        lib = OPENVINO_LIB if key == "bf16" else ort_lib(res)
        with tempfile.TemporaryDirectory() as tmp:
            cmd = [
                REPO / "target" / "release" / "wint3r", "reconstruct", REPO / "samples" / "scene",
                "--models", d, "--out", tmp, "--skip-hash-check", "--outputs", "run", "--quiet",
                "--threads", args.threads, "--ort-lib", lib,
            ]  # fmt: skip
            code, rss, wall, how = _max_rss_child(cmd, {}, 7200)
            if code != 0:
                raise RuntimeError(f"wint3r reconstruct with {d} failed (exit {code})")
            run_json = json.loads((Path(tmp) / "run.json").read_text())
        size = sum(f.stat().st_size for f in d.iterdir() if f.is_file())
        out[key] = {
            "max_rss_kib": rss,
            "wall_s": wall,
            "how": how,
            "run": run_json,
            "model_bytes": size,
        }
    return out


# `wint3r reconstruct --size`: the long edges measured, upstream's 512 first.
