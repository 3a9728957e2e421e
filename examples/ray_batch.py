#!/usr/bin/env python3
"""Many sequences on a Ray cluster: the manifest of `wint3r batch`, spread over a pool of actors.

    python examples/ray_batch.py MANIFEST --out-root DIR --models MODELS \\
        [--address ADDR] [--workers N] [--threads 2] [--resume] [-- RECONSTRUCT OPTIONS...]

Each actor opens one `wint3r.Model` when it starts and runs one sequence per task with it
(`Model.reconstruct`, as `wint3r batch` runs each of its sequences), so a sequence's outputs are
those of `wint3r batch` on the same manifest. The manifest is read by `wint3r.read_manifest`:
the same CSV or JSON lines, checked the same way (docs/batch.md).

A sequence is written into `DIR/.NAME.partial-ray-PID-ID` and renamed to `DIR/NAME` only once
its run is complete, so `DIR/NAME` is always one whole run. An actor that dies in a sequence
(its process killed, its node lost) is restarted by Ray, opens the model again and retries the
sequence from the start (`max_restarts`, `max_task_retries`); past those the driver submits it
again to a new actor, up to `--attempts` times in all. A retry finds the folder of an attempt
that completed before its actor died and keeps it instead of running again, so each sequence is
finished once. The dead attempts' partial folders are removed at the end, and
`DIR/ray_batch.json` records each sequence's state, worker and attempts.

Without `--address` the script starts a local cluster on 127.0.0.1 (`--num-cpus` cores) and
shuts it down when done; `--address auto` (or `ray://…`, `HOST:PORT`) joins a running one.
Exit code: 0 every sequence done or skipped, 1 one failed, 2 a bad manifest or argument.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import shutil
import sys
import time
import uuid
import warnings
from pathlib import Path
from typing import Any

# A local cluster (no --address) listens on the loopback interface only: Ray advertises (and
# binds) the machine's address even when given 127.0.0.1 unless this is off, read at import.
if not any(a.split("=")[0] == "--address" for a in sys.argv[1:]):
    os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")

import ray
import wint3r

RECORD = "ray_batch.json"


def run_json(folder: Path) -> dict[str, Any] | None:
    try:
        return json.loads((folder / "run.json").read_text())
    except (OSError, ValueError):
        return None


def is_complete(folder: Path) -> bool:
    run = run_json(folder)
    return bool(run and run.get("complete") is True)


def stamp(folder: Path) -> list[int] | None:
    """What tells this run's `folder/run.json` from an earlier one: a run writes a new file
    (inode and time) and the rename into place keeps it."""
    try:
        st = (folder / "run.json").stat()
    except OSError:
        return None
    return [st.st_dev, st.st_ino, st.st_mtime_ns]


def stale(out_root: Path, name: str) -> list[Path]:
    """What killed runs left for `name`: partial folders and a half-swapped old one (the same
    prefixes as `wint3r batch`'s, so either tool cleans up after the other)."""
    prefixes = (f".{name}.partial-", f".{name}.old-")
    return sorted(p for p in out_root.iterdir() if p.name.startswith(prefixes))


def run_sequence(
    model: wint3r.Model,
    entry: dict[str, Any],
    out_root: Path,
    common: list[str],
    before: list[int] | None,
) -> dict[str, Any]:
    """One sequence into a partial folder, renamed into place when complete. `before` is the
    stamp of the folder that was there when the batch started: a complete folder with another
    stamp is an earlier attempt's of this batch, whose actor died after the rename."""
    name, dest = entry["name"], out_root / entry["name"]
    result: dict[str, Any] = {"name": name, "pid": os.getpid()}
    if is_complete(dest) and stamp(dest) != before:
        return result | {
            "state": "done",
            "frames": run_json(dest)["frames"],
            "kept": True,
        }
    token = f"ray-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    partial = out_root / f".{name}.partial-{token}"
    start = time.monotonic()
    try:
        summary = model.reconstruct(
            entry["input"], partial, args=entry["args"], common=common
        )
    except wint3r.Error as e:
        shutil.rmtree(partial, ignore_errors=True)
        return result | {"state": "failed", "error": str(e), "kind": type(e).__name__}
    seconds = time.monotonic() - start
    if not summary.get("complete"):
        shutil.rmtree(partial, ignore_errors=True)
        return result | {"state": "failed", "error": "the run did not complete"}
    # DIR/NAME is the old run or the new one, never a mix: the old one is moved aside first.
    old = out_root / f".{name}.old-{token}"
    if dest.exists():
        dest.rename(old)
    partial.rename(dest)
    shutil.rmtree(old, ignore_errors=True)
    return result | {"state": "done", "frames": summary["frames"], "seconds": seconds}


@ray.remote
class Worker:
    """One process with one model open, for as many sequences as it is given."""

    def __init__(self, models: str, threads: int, cache_dir: str | None):
        self.model = wint3r.Model(models, threads=threads, cache_dir=cache_dir)
        # Whether Ray restarted this actor (its process died): this open is not its first.
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the property reads a deprecated one
            self.restarted = bool(
                ray.get_runtime_context().was_current_actor_reconstructed
            )

    def run(self, entry, out_root, common, before):
        result = run_sequence(self.model, entry, Path(out_root), common, before)
        return result | {"actor_restarted": self.restarted}


def parse(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    own, common = argv, []
    if "--" in argv:
        at = argv.index("--")
        own, common = argv[:at], argv[at + 1 :]
    p = argparse.ArgumentParser(
        description="Run a wint3r batch manifest on a Ray cluster.",
        epilog="Options after -- are `wint3r reconstruct`'s, for every sequence.",
    )
    p.add_argument("manifest", type=Path)
    p.add_argument("--out-root", type=Path, required=True)
    p.add_argument("--models", type=Path, required=True)
    p.add_argument("--address", help="a running cluster (auto, HOST:PORT, ray://…)")
    p.add_argument("--num-cpus", type=int, help="cores of a local cluster")
    p.add_argument("--threads", type=int, default=2, help="intra-op threads per actor")
    p.add_argument("--workers", type=int, help="actors (default: cores / threads)")
    p.add_argument("--cache-dir", help="where each actor keeps optimised graphs")
    p.add_argument("--resume", action="store_true", help="skip complete sequences")
    p.add_argument("--max-restarts", type=int, default=2, help="per actor")
    p.add_argument("--max-task-retries", type=int, default=2, help="per sequence")
    p.add_argument("--attempts", type=int, default=3, help="submissions per sequence")
    p.add_argument("--timeout", type=float, help="give up after this many seconds")
    p.add_argument("--ray-temp-dir", help="a local cluster's temporary folder")
    p.add_argument(
        "--object-store-memory", type=int, help="a local cluster's object store, bytes"
    )
    return p.parse_args(own), common


def main(argv: list[str]) -> int:
    args, common = parse(argv)
    try:
        entries = wint3r.read_manifest(args.manifest)
    except wint3r.Error as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out_root = args.out_root.resolve()
    out_root.mkdir(parents=True, exist_ok=True)
    start = time.monotonic()
    records = {
        e["name"]: {
            "line": e["line"],
            "name": e["name"],
            "input": e["input"],
            "state": "pending",
            "attempts": 0,
        }
        for e in entries
    }
    todo = []
    for e in entries:
        if args.resume and is_complete(out_root / e["name"]):
            records[e["name"]]["state"] = "skipped"
        else:
            todo.append(e)
    # Nothing of this batch runs yet: what killed runs left is theirs.
    removed = [str(p.name) for e in todo for p in stale(out_root, e["name"])]
    for e in todo:
        for p in stale(out_root, e["name"]):
            shutil.rmtree(p)
    before = {e["name"]: stamp(out_root / e["name"]) for e in todo}

    if args.address:
        ray.init(address=args.address)
    else:
        ray.init(
            num_cpus=args.num_cpus,
            _node_ip_address="127.0.0.1",
            include_dashboard=False,
            _temp_dir=args.ray_temp_dir,
            object_store_memory=args.object_store_memory,
        )
    try:
        cores = int(ray.cluster_resources().get("CPU", 1))
        threads = max(1, min(args.threads, cores))
        n = args.workers or max(1, cores // threads)
        n = max(1, min(n, len(todo) or 1))
        new_worker = Worker.options(
            num_cpus=threads,
            max_restarts=args.max_restarts,
            max_task_retries=args.max_task_retries,
        ).remote
        models = str(args.models.resolve())
        actors = [new_worker(models, threads, args.cache_dir) for _ in range(n)]
        idle = list(range(n))
        queue = collections.deque(todo)
        running: dict[Any, tuple[int, dict[str, Any]]] = {}
        while queue or running:
            while queue and idle:
                i, e = idle.pop(), queue.popleft()
                rec = records[e["name"]]
                rec["state"], rec["attempts"] = "running", rec["attempts"] + 1
                ref = actors[i].run.remote(e, str(out_root), common, before[e["name"]])
                running[ref] = (i, e)
            left = None
            if args.timeout is not None:
                left = args.timeout - (time.monotonic() - start)
                if left <= 0:
                    print(f"error: timed out after {args.timeout} s", file=sys.stderr)
                    break
            ready, _ = ray.wait(list(running), num_returns=1, timeout=left)
            for ref in ready:
                i, e = running.pop(ref)
                rec = records[e["name"]]
                try:
                    rec.update(ray.get(ref))
                except ray.exceptions.RayActorError as err:
                    # Ray's own restarts and retries are spent: a new actor, and the
                    # sequence again from the start while attempts are left.
                    rec["error"] = str(err).splitlines()[0]
                    if rec["attempts"] < args.attempts:
                        queue.appendleft(e)
                    else:
                        rec["state"] = "failed"
                    ray.kill(actors[i])
                    actors[i] = new_worker(models, threads, args.cache_dir)
                idle.append(i)
                print(
                    f"{rec['name']}: {rec['state']}"
                    + (f" ({rec['error']})" if rec["state"] == "failed" else ""),
                    file=sys.stderr,
                )
        for a in actors:
            ray.kill(a)
    finally:
        if not args.address:
            ray.shutdown()
    # Every actor is gone: the partial folders still there are dead attempts'.
    for e in todo:
        for p in stale(out_root, e["name"]):
            removed.append(p.name)
            shutil.rmtree(p)
    states = [r["state"] for r in records.values()]
    record = {
        "manifest": str(args.manifest),
        "finished": all(s in ("done", "skipped", "failed") for s in states),
        "wall_seconds": time.monotonic() - start,
        "removed_partials": removed,
        "sequences": list(records.values()),
    }
    tmp = out_root / f".{RECORD}.tmp-{os.getpid()}"
    tmp.write_text(json.dumps(record, indent=2) + "\n")
    tmp.replace(out_root / RECORD)
    counts = collections.Counter(states)
    print(
        f"{len(states)} sequences: {counts['done']} done, {counts['skipped']} skipped, "
        f"{counts['failed']} failed, {counts['pending'] + counts['running']} not run"
    )
    return 0 if all(s in ("done", "skipped") for s in states) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
