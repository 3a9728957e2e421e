"""The results documents, one place: their names, layout versions and required fields.

Three documents, each a JSON object with `"schema"` (its name) and `"version"` (its layout):

- `wint3r.bench`, written by benches/stages.rs when WINT3R_BENCH_JSON names a file: per model
  its criterion bench ids and orchestration share;
- `wint3r.soak`, written by examples/soak.rs with `--json FILE`: memory and time along a stream;
- `wint3r.perf-results`, written by this package (docs/performance-results/KEY.json, one per
  section of the report): every step's results, what that section is rendered from.

A change of layout bumps the version here and in the writer (the Rust constants `SCHEMA` and
`VERSION` of the bench and the example); a reader refuses any other version, naming the file.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

BENCH = "wint3r.bench"
SOAK = "wint3r.soak"
RESULTS = "wint3r.perf-results"
VERSIONS = {BENCH: 1, SOAK: 1, RESULTS: 1}

# The results' bench keys and the criterion bench each one is (below `<model>/`).
BENCHES = {
    "encoder_frame": "encoder_frame",
    "decoder_window": "decoder_window",
    "point_head_window": "point_head_window",
    "camera_head_pool_8": "camera_head_pool/8",
    "camera_head_pool_512": "camera_head_pool/512",
    "camera_head_pool_4096": "camera_head_pool/4096",
    "steady_state_2_frames": "steady_state_2_frames",
}

NUM = "number"  # a finite int or float
OPT_INT = "int or null"
_ORCHESTRATION = {"percent": NUM, "frames": int, "seconds": NUM}
_BENCH_MODEL = {
    "group": str,
    "dir": str,
    "benches": [str],
    "orchestration": _ORCHESTRATION,
}
_SOAK_BLOCK = {
    "first_frame": int,
    "frames": int,
    "ms_per_frame": NUM,
    "camera_head_ms_per_frame": NUM,
    "other_graphs_ms_per_frame": NUM,
    "outside_graphs_ms_per_frame": NUM,
    "cache_slots": int,
}
_SOAK_SAMPLE = {"frames": int, "rss_kib": int, "cache_slots": int, "seconds": NUM}
FIELDS = {
    BENCH: {"threads": int, "height": int, "width": int, "models": [_BENCH_MODEL]},
    SOAK: {
        "models": str,
        "frames": int,
        "height": int,
        "width": int,
        "threads": int,
        "at": int,
        "rss_start_kib": int,
        "rss_at_kib": OPT_INT,
        "rss_end_kib": int,
        "cache_slots": int,
        "cache_bytes": int,
        "cache_bytes_per_slot": int,
        "cache_layers": int,
        "cache_heads": int,
        "cache_head_dim": int,
        "wall_seconds": NUM,
        "samples": [_SOAK_SAMPLE],
        "block": int,
        "blocks": [_SOAK_BLOCK],
    },
    RESULTS: {"env": dict, "config": dict, "args": dict},
}


class SchemaError(ValueError):
    """A results document that is not of the expected name, version or layout."""


def _check(value, spec, where: str) -> None:
    if spec == NUM:
        ok = (
            isinstance(value, int | float)
            and not isinstance(value, bool)
            and math.isfinite(value)
        )
        if not ok:
            raise SchemaError(f"{where}: expected a finite number, got {value!r}")
    elif spec == OPT_INT:
        if value is not None and (
            not isinstance(value, int) or isinstance(value, bool)
        ):
            raise SchemaError(f"{where}: expected an integer or null, got {value!r}")
    elif isinstance(spec, dict):
        if not isinstance(value, dict):
            raise SchemaError(
                f"{where}: expected an object, got {type(value).__name__}"
            )
        for key, sub in spec.items():
            if key not in value:
                raise SchemaError(f"{where}: field `{key}` is missing")
            _check(value[key], sub, f"{where}.{key}")
    elif isinstance(spec, list):
        if not isinstance(value, list):
            raise SchemaError(f"{where}: expected a list, got {type(value).__name__}")
        for i, item in enumerate(value):
            _check(item, spec[0], f"{where}[{i}]")
    elif not isinstance(value, spec) or (spec is int and isinstance(value, bool)):
        raise SchemaError(f"{where}: expected {spec.__name__}, got {value!r}")


def check(doc, name: str, source: str = "document") -> dict:
    """Returns `doc` if it is a `name` document of the version this package reads, else raises
    SchemaError naming `source` and the first field that is wrong."""
    if not isinstance(doc, dict):
        raise SchemaError(f"{source}: expected a JSON object, got {type(doc).__name__}")
    if doc.get("schema") != name:
        raise SchemaError(
            f"{source}: field `schema` is {doc.get('schema')!r}, expected {name!r}"
        )
    if doc.get("version") != VERSIONS[name]:
        raise SchemaError(
            f"{source}: {name} version {doc.get('version')!r}, this report reads version "
            f"{VERSIONS[name]}: rerun the step that wrote it"
        )
    _check(doc, FIELDS[name], source)
    return doc


def load(path: Path, name: str) -> dict:
    """Reads and checks a `name` document; a missing or malformed file is a SchemaError."""
    try:
        doc = json.loads(Path(path).read_text())
    except OSError as e:
        raise SchemaError(
            f"{path}: cannot read the {name} document: {e.strerror}"
        ) from e
    except json.JSONDecodeError as e:
        raise SchemaError(f"{path}: not JSON ({e})") from e
    return check(doc, name, str(path))


def stamp(doc: dict, name: str) -> dict:
    """`doc` with its `schema` and `version` first."""
    rest = {k: v for k, v in doc.items() if k not in ("schema", "version")}
    return {"schema": name, "version": VERSIONS[name], **rest}


def write_text(path: Path, text: str) -> None:
    """Writes `path` atomically: a temp file beside it, fsync, rename over."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


def dump(path: Path, doc: dict, name: str) -> None:
    """Writes a `name` document atomically, checked first."""
    doc = check(stamp(doc, name), name, str(path))
    write_text(path, json.dumps(doc, indent=1) + "\n")
