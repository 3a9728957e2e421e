"""Paths, constants and process helpers shared by the steps."""

from __future__ import annotations

import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
SCRIPTS = REPO / "scripts"
WORK = REPO / "target" / "perf-report"
WINT3R = REPO / "target" / "release" / "wint3r"
REPORT = REPO / "docs" / "performance.md"
ORT_LIB = REPO / ".cache" / "onnxruntime" / "libonnxruntime.so.1.31.1"
# `scripts/fetch-onnxruntime.sh openvino`: the unpacked onnxruntime-openvino wheel, both the
# library the Rust runtime loads and an importable `onnxruntime` for Python (PYTHONPATH).
OPENVINO_PY = REPO / ".cache" / "onnxruntime-openvino"
OPENVINO_LIB = OPENVINO_PY / "onnxruntime" / "capi" / "libonnxruntime.so.1.24.1"
# Precision modes: a model directory each (fp32 export, its int8 quantization, the OpenVINO export).
MODES = ("fp32", "int8", "bf16")
MODE_LABEL = {"fp32": "fp32", "int8": "int8", "bf16": "OpenVINO bf16"}
PY = sys.executable
HEIGHT, WIDTH = 384, 512
STAGES = ("encoder", "decoder_step", "point_head", "camera_head")


def rel(p: Path | str) -> str:
    """A path as the report records it: relative to the repository when inside it."""
    p = Path(p)
    return (
        str(p.relative_to(REPO))
        if p.is_absolute() and p.is_relative_to(REPO)
        else str(p)
    )


def results_dir(report: Path) -> Path:
    """Where a report's sections keep their results: beside it, one file per section
    (docs/performance.md → docs/performance-results/). They are committed with the report, so a
    later run with --only, on any machine of the section's core, keeps the other steps' figures
    and --render-only can rewrite every section from its data."""
    report = Path(report)
    return report.with_name(report.stem + "-results")


def results_path(report: Path, key: str) -> Path:
    """The results file of section `key` (classes.Section.key) of `report`."""
    return results_dir(report) / f"{key}.json"


def unfinished_path(results: Path) -> Path:
    """Where a run keeps its results until every step has run: `unfinished/` beside the section's
    results file. A run that is stopped (or outlasts its machine) leaves its steps there, and
    the next run on the same class and core measures only the others; the section is rendered
    from them once all have run."""
    results = Path(results)
    return results.parent / "unfinished" / results.name


def portable(doc):
    """`doc` (a results document's value) with this machine's own paths as a committed file
    may hold them, wherever they appear in a string (a path, a command, an error message):
    inside the checkout relative to it, the temporary directory as `TMP` and the home
    directory as `~` (the run.json of `wint3r reconstruct` names its input and cache)."""
    if isinstance(doc, dict):
        return {k: portable(v) for k, v in doc.items()}
    if isinstance(doc, list):
        return [portable(v) for v in doc]
    if isinstance(doc, str):
        return _PATHS.sub(lambda m: _ROOT_NAME[m.group(1)], doc)
    return doc


# The checkout first: it may lie under the home or the temporary directory. A root matches only
# as a whole path component (followed by `/`, the end, or anything but a letter, digit, `_`,
# `.` or `-`), so `/tmpdir` is not `TMP` + `dir`. Inside the checkout a path becomes relative, as
# `rel()` writes it: the root and its `/` go; the root alone is `.`.
_ROOTS = [(str(REPO), "")] + [
    (str(Path(root)), name + "/")
    for root, name in ((tempfile.gettempdir(), "TMP"), (Path.home(), "~"))
    if Path(root) != Path("/")
]
_ROOT_NAME = {root + "/": name for root, name in _ROOTS} | {
    root: name.rstrip("/") or "." for root, name in _ROOTS
}
_PATHS = re.compile(
    "("
    + "|".join(f"{re.escape(root)}/|{re.escape(root)}(?![\\w.-])" for root, _ in _ROOTS)
    + ")"
)


def log(msg: str) -> None:
    print(
        f"[perf_report {time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True
    )


def loadavg() -> float:
    return float(Path("/proc/loadavg").read_text().split()[0])


def wait_for_quiet(max_wait: float, threshold: float) -> float:
    """Waits (up to max_wait s) for the 1-minute load average to fall below threshold."""
    t0 = time.time()
    while loadavg() > threshold and time.time() - t0 < max_wait:
        time.sleep(10)
    return loadavg()


def cpu_times() -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs so far (/proc/stat), or None where it cannot be read."""
    try:
        fields = [
            int(x) for x in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]
        ]
    except (OSError, ValueError):
        return None
    # user nice system idle iowait irq softirq steal [guest guest_nice, already in user/nice]
    return (fields[7], sum(fields[:8])) if len(fields) >= 8 else None


def steal_pct(
    before: tuple[int, int] | None, after: tuple[int, int] | None
) -> float | None:
    """The share of CPU time the hypervisor gave to others between two `cpu_times()`."""
    if before is None or after is None or after[1] <= before[1]:
        return None
    return 100.0 * (after[0] - before[0]) / (after[1] - before[1])


class LoadSampler:
    """The 1-minute load average every 15 s, in a daemon thread, for the report; and the steal
    time over a step (CPU time a virtual machine's host gave to other guests: the load average
    does not see it, and it slows every figure measured meanwhile)."""

    def __init__(self, every: float = 15.0):
        self.samples: list[tuple[float, float]] = [(time.time(), loadavg())]
        self.times: dict[float, tuple[int, int] | None] = {}

        def loop():
            while True:
                time.sleep(every)
                self.samples.append((time.time(), loadavg()))

        threading.Thread(target=loop, daemon=True).start()

    def start(self) -> float:
        """Marks a step's start; returns the time to pass to `since`."""
        t0 = time.time()
        self.times[t0] = cpu_times()
        return t0

    def since(self, t0: float) -> dict:
        vals = [v for t, v in self.samples if t >= t0] or [loadavg()]
        vals.append(loadavg())
        out = {
            "load_mean": statistics.mean(vals),
            "load_max": max(vals),
            "load_n": len(vals),
        }
        steal = steal_pct(self.times.get(t0), cpu_times())
        if steal is not None:
            out["steal_pct"] = steal
        return out


def run(
    cmd: list, timeout: float, env: dict | None = None, **kw
) -> subprocess.CompletedProcess:
    log("$ " + " ".join(str(c) for c in cmd))
    full_env = {**os.environ, **(env or {})}
    return subprocess.run(
        [str(c) for c in cmd],
        check=False,
        cwd=REPO,
        env=full_env,
        timeout=timeout,
        text=True,
        **kw,
    )


def python_path(*extra: Path | str) -> str:
    """PYTHONPATH for a child interpreter: `extra` first, then this package and the export
    pipeline of this checkout."""
    return os.pathsep.join(str(p) for p in (*extra, SCRIPTS, REPO / "export"))


def worker(name: str, params: dict, timeout: float, env: dict | None = None) -> dict:
    """Runs `python -m perf_report --worker name` in a fresh interpreter and returns its JSON
    result. `env["PYTHONPATH"]`, if given, goes first on the child's path."""
    env = dict(env or {})
    env["PYTHONPATH"] = python_path(
        *([env["PYTHONPATH"]] if "PYTHONPATH" in env else [])
    )
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "out.json"
        cmd = [
            PY,
            "-m",
            "perf_report",
            "--worker",
            name,
            "--params",
            json.dumps(params),
            "--out",
            out,
        ]
        p = run(cmd, timeout, env)
        if p.returncode != 0 or not out.is_file():
            raise RuntimeError(f"worker {name} failed (exit {p.returncode})")
        return json.loads(out.read_text())


def ort_session(
    path: str, threads: int, profile_prefix: str | None = None, layout: bool = True
):
    """A CPU ONNX Runtime session as the runtime opens one (intra-op threads, 1 inter-op, every
    graph optimization). `layout=False` leaves out the layout transforms (NCHWc convolutions,
    whose channels are padded to the CPU's block size, so their profiled shapes count padding)."""
    import onnxruntime as ort

    o = ort.SessionOptions()
    o.intra_op_num_threads = threads
    o.inter_op_num_threads = 1
    level = ort.GraphOptimizationLevel
    o.graph_optimization_level = (
        level.ORT_ENABLE_ALL if layout else level.ORT_ENABLE_EXTENDED
    )
    if profile_prefix:
        o.enable_profiling = True
        o.profile_file_prefix = profile_prefix
    return ort.InferenceSession(path, o, providers=["CPUExecutionProvider"])


def ort_lib(res: dict, mode: str = "fp32") -> str:
    """The ONNX Runtime library a mode runs on: the OpenVINO one for bf16, else this run's
    (recorded relative to the repository)."""
    return str(OPENVINO_LIB if mode == "bf16" else REPO / res["env"]["ort_lib"])


def quiet(args, heavy: bool = False) -> float:
    """Waits for a quiet machine before a step (longer before the heavy ones); the load."""
    return wait_for_quiet(
        args.quiet_wait_heavy if heavy else args.quiet_wait, args.quiet_load
    )


def max_rss_child(
    cmd: list, env: dict, timeout: float
) -> tuple[int, float, float, str, str]:
    """(exit code, peak RSS KiB, wall s, how measured, the program's last error line or "");
    /usr/bin/time -v where it exists."""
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
        errors = [line for line in p.stderr.splitlines() if line.startswith("Error: ")]
        return (
            p.returncode,
            float(m.group(1)) if m else float("nan"),
            time.time() - t0,
            "/usr/bin/time -v",
            errors[-1] if errors else "",
        )
    log("$ " + " ".join(map(str, cmd)))
    proc = subprocess.Popen([str(c) for c in cmd], cwd=REPO, env={**os.environ, **env})
    _, status, usage = os.wait4(proc.pid, 0)
    return (
        os.waitstatus_to_exitcode(status),
        float(usage.ru_maxrss),
        time.time() - t0,
        "wait4 rusage",
        "",
    )


def reconstruct_measured(
    models: Path,
    lib: Path | str,
    threads: int,
    extra: list,
    outputs: str | None = "run",
) -> dict:
    """`wint3r reconstruct samples/scene --outputs OUTPUTS` (None: the default outputs) of
    `models` plus `extra`, a fresh process: its run.json (`run`), peak RSS (`max_rss_kib`,
    measured `how`) and wall time (`wall_s`)."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [
            WINT3R, "reconstruct", REPO / "samples" / "scene",
            "--models", models, "--out", tmp, "--quiet",
            "--threads", threads, "--ort-lib", lib, *extra,
        ]  # fmt: skip
        if outputs is not None:
            cmd += ["--outputs", outputs]
        code, rss, wall, how, error = max_rss_child(cmd, {}, 7200)
        if code != 0:
            # The report is committed: it names files inside the repository only.
            args = " ".join(
                "TMP"
                if str(a).startswith(tempfile.gettempdir())
                else rel(a)
                if isinstance(a, Path)
                else str(a)
                for a in extra
            )
            raise RuntimeError(
                f"wint3r reconstruct with {rel(models)} {args} failed (exit {code})"
                + (f": {error.removeprefix('Error: ')}" if error else "")
            )
        run_json = json.loads((Path(tmp) / "run.json").read_text())
    return {"max_rss_kib": rss, "wall_s": wall, "how": how, "run": run_json}
