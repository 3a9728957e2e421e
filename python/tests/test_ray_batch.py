"""examples/ray_batch.py on a local Ray cluster (127.0.0.1, two cores): one worker is killed in
the middle of a sequence, and every sequence still finishes once, its folder equal to the one
`wint3r batch` writes in one process, with no partial or duplicate folder left."""

import json
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import pytest
from conftest import BINARY, ORT, ROOT, SCENE, TINY

SCRIPT = ROOT / "examples" / "ray_batch.py"
# Every output but the page and the picture (the slowest to write), for every sequence.
COMMON = [
    "--outputs",
    "cameras,tum,depth,ply,colmap,glb,run",
    "--no-edge-filter",
    "--max-points",
    "5000",
]
# run.json's fields that are times (or, for `open`, the process's one model open).
TIMING = {"wall_seconds", "frames_per_second", "stage_seconds", "first_frame_seconds"}


def sequences(root: Path) -> list[tuple[str, str, str]]:
    """(input, name, every) of five short sequences; `long` (24 frames) is the one to kill."""
    scene = sorted(SCENE.glob("*.jpg"))
    long = root / "long"
    long.mkdir()
    for i in range(24):
        shutil.copy(scene[i % 8 if i < 16 else 7 - i % 8], long / f"{i:06d}.jpg")
    listed = root / "reversed.txt"
    listed.write_text("".join(f"{p}\n" for p in reversed(scene)))
    return [
        (str(long), "long", ""),
        (str(SCENE), "scene", ""),
        (str(SCENE.parent / "portrait"), "portrait", ""),
        (str(listed), "reversed", ""),
        (str(SCENE), "every-2", "2"),
    ]


def files(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def without_times(run_json: bytes) -> dict:
    run = json.loads(run_json)
    run.pop("open")
    for k in TIMING:
        run.pop(k)
    return run


def session_processes(sid: int) -> list[int]:
    """The processes still in session `sid` (the script's: it was started in one of its own)."""
    left = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
        except OSError:
            continue
        # pid (comm) state ppid pgrp session …; comm may hold spaces and parentheses.
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[3]) == sid and fields[0] != "Z":
            left.append(int(d.name))
    return left


def listening(pids: list[int]) -> list[str]:
    """The addresses the processes `pids` listen on (TCP, v4 and v6), as hex of /proc/net."""
    inodes = set()
    for pid in pids:
        try:
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                link = os.readlink(fd)
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            continue
    found = []
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == "0A" and f[9] in inodes:  # LISTEN
                found.append(f[1].split(":")[0])
    return found


# 127.0.0.1 in /proc/net/tcp, and as ::ffff:127.0.0.1 or ::1 in tcp6.
LOOPBACK = {
    "0100007F",
    "0000000000000000FFFF00000100007F",
    "00000000000000000000000001000000",
}


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, list[str]]:
    """The manifest, and its single-process run: `wint3r batch`, one model, one thread like
    each actor."""
    root = tmp_path_factory.mktemp("sequences")
    seqs = sequences(root)
    manifest = root / "manifest.csv"
    manifest.write_text(
        "input,name,every\n" + "".join(f"{i},{n},{e}\n" for i, n, e in seqs)
    )
    ref = root / "ref"
    subprocess.run(
        [str(BINARY), "batch", str(manifest), "--out-root", str(ref)]
        + ["--models", str(TINY), "--threads", "1", *COMMON],
        check=True,
        env=dict(os.environ, ORT_DYLIB_PATH=str(ORT)),
        capture_output=True,
        timeout=600,
    )
    return manifest, ref, sorted(n for _, n, _ in seqs)


@pytest.mark.parametrize(
    "retry",
    [
        # Ray restarts the actor and retries the sequence on it.
        ["--max-restarts", "2", "--max-task-retries", "2"],
        # Ray gives up on the actor: the script submits the sequence to a new one.
        ["--max-restarts", "0", "--max-task-retries", "0"],
    ],
    ids=["ray-retry", "resubmitted"],
)
def test_a_worker_killed_mid_sequence_is_retried_and_every_sequence_finishes_once(
    ray_python, reference, tmp_path, retry
):
    manifest, ref, names = reference
    out = tmp_path / "out"
    # Ray's sockets live under its temporary folder: a short path keeps them under the limit.
    ray_tmp = Path(tempfile.mkdtemp(prefix="wr"))
    env = {
        k: v for k, v in os.environ.items() if k not in ("ORT_DYLIB_PATH", "PYTHONPATH")
    }
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    cmd = [str(ray_python), str(SCRIPT), str(manifest), "--out-root", str(out)]
    cmd += ["--models", str(TINY), "--num-cpus", "2", "--threads", "1"]
    cmd += [
        "--workers",
        "2",
        "--timeout",
        "500",
        "--ray-temp-dir",
        str(ray_tmp),
        *retry,
    ]
    cmd += ["--object-store-memory", str(100 * 2**20), "--", *COMMON]
    log = tmp_path / "ray.log"
    proc = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        env=env,
        stdout=subprocess.PIPE,
        stderr=log.open("w"),
        text=True,
        start_new_session=True,
    )
    killed, sockets = None, []
    try:
        # Kill the actor running `long` once it has written a few frames, not at the start.
        deadline = time.monotonic() + 420
        while killed is None and proc.poll() is None and time.monotonic() < deadline:
            for partial in out.glob(".long.partial-ray-*") if out.is_dir() else []:
                done = len(list((partial / "depth").glob("*.npy")))
                if 4 <= done < 20:
                    pid = int(partial.name.split("-")[2])
                    # The whole cluster is up: what does it listen on?
                    sockets = listening(session_processes(proc.pid))
                    os.kill(pid, signal.SIGKILL)
                    killed = (pid, partial.name, done)
                    break
            time.sleep(0.05)
        stdout, _ = proc.communicate(timeout=max(30, deadline - time.monotonic()))
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        left = session_processes(proc.pid)
        for pid in left:
            os.kill(pid, signal.SIGKILL)
        shutil.rmtree(ray_tmp, ignore_errors=True)
    stderr = log.read_text()
    assert killed is not None, f"never saw `long` mid-way\n{stderr[-4000:]}"
    assert proc.returncode == 0, stderr[-4000:]
    assert left == [], "Ray's processes outlived the script"
    # The GCS, the raylet and each worker listen; on the loopback interface only.
    assert len(sockets) >= 4 and set(sockets) <= LOOPBACK, sockets
    assert stdout.strip().splitlines()[-1] == (
        "5 sequences: 5 done, 0 skipped, 0 failed, 0 not run"
    )

    pid, partial, _ = killed
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
    record = json.loads((out / "ray_batch.json").read_text())
    by_name = {r["name"]: r for r in record["sequences"]}
    assert sorted(by_name) == names
    assert all(r["state"] == "done" for r in by_name.values()), record
    # The killed attempt's folder was left partial and removed at the end; the sequence was
    # finished by another process, a restarted actor (Ray's retry) or a new one (resubmitted).
    assert partial in record["removed_partials"], record
    long = by_name["long"]
    assert long["pid"] != pid and long["frames"] == 24
    if retry[1] == "0":
        assert long["attempts"] == 2 and not long["actor_restarted"], long
    else:
        assert long["attempts"] == 1 and long["actor_restarted"], long
    assert not long.get("kept"), long  # run again from the start, not found complete

    # Exactly the sequences' folders (and the record): no partial, no old, no duplicate.
    assert sorted(p.name for p in out.iterdir()) == sorted(names + ["ray_batch.json"])
    for name in names:
        mine, theirs = files(out / name), files(ref / name)
        assert sorted(mine) == sorted(theirs), name
        assert len(mine) > 10
        for rel, data in theirs.items():
            if rel == "run.json":
                assert without_times(mine[rel]) == without_times(data), name
                assert json.loads(mine[rel])["complete"] is True
            else:
                assert mine[rel] == data, (name, rel)
