"""A model directory whose graphs come from several exports of one model: a precision per graph.

The fastest precision differs by stage and CPU class (on a Zen 5 EPYC the encoder was fastest
in int8, the point head in OpenVINO bf16), so a directory may take each of its four graphs from
another directory of the same export: the int8 encoder on ONNX Runtime's CPU kernels beside the
OpenVINO bf16 point head, in one process. Each graph keeps its manifest entry (file, weights
file, sha256, opset, precision, provider, quantization) and its files are copied (not
hard-linked: the directory stays independent of its sources, and onnx's checker refuses
external data with several links); the manifest's `precision` is the graphs' own where they
agree and `mixed` where they do not, and `source.mixed_from` names each graph's directory.

Refused, naming the field: sources of another config, window, preprocessing, initial state or
checkpoint (graphs of two exports do not compose), a source whose files differ from its
manifest's sha256, and sources that disagree on the camera cache's dtype (a `half-cache`
directory beside a float32 one: the mix's cache would silently be the camera head's alone).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import onnx

from . import manifest as manifest_mod
from .checkpoint import sha256_file

GRAPHS = ("encoder", "decoder_step", "point_head", "camera_head")
# What every source must share, as manifest fields: the graphs of two exports do not compose.
SHARED = ("config", "window", "preprocess", "initial_state", "source.checkpoint")
# `source` fields that describe how one directory was derived; the mix records its own.
DERIVED = ("quantized_from", "quantization_recipe", "int8_chosen_on", "camera_cache_from", "mixed_from")
CACHE_INPUTS = ("past_keys.", "past_values.")


def _field(m: dict, path: str):
    v = m
    for k in path.split("."):
        v = v.get(k) if isinstance(v, dict) else None
    return v


def _first_difference(a, b, path: str) -> tuple[str, object, object] | None:
    """The first leaf field (dotted path) where `a` and `b` differ, with both values."""
    if isinstance(a, dict) and isinstance(b, dict):
        for k in sorted(set(a) | set(b)):
            d = _first_difference(a.get(k), b.get(k), f"{path}.{k}")
            if d:
                return d
        return None
    return None if a == b else (path, a, b)


def cache_dtype(m: dict) -> str:
    """The dtype a manifest's camera head reads its cache in (`float32` or `float16`)."""
    cam = m["graphs"]["camera_head"]
    return next((t["dtype"] for t in cam["inputs"] if t["name"].startswith(CACHE_INPUTS)), "float32")


def _file_cache_dtype(path: Path) -> str | None:
    """The dtype of the camera head file's first cache input, as ONNX declares it."""
    g = onnx.load(str(path), load_external_data=False).graph
    for i in g.input:
        if i.name.startswith(CACHE_INPUTS):
            return onnx.helper.tensor_dtype_to_np_dtype(i.type.tensor_type.elem_type).name
    return None


def label(g: dict) -> str:
    """A graph entry's precision and provider, as `wint3r info` says them: `int8 on cpu`."""
    return f"{g['precision']} on {g.get('provider', 'cpu')}"


def mix_dir(sources: dict[str, Path], dst: Path, log=print, verify: bool = True) -> dict:
    """Writes the model directory `dst`, each graph (by name, all four) from its directory in
    `sources` with that directory's manifest entry; returns the manifest. `verify`: check each
    source file against its manifest's sha256 first (a mix of a damaged file would carry the
    damage under a digest nobody checked)."""
    missing = [g for g in GRAPHS if g not in sources]
    extra = sorted(set(sources) - set(GRAPHS))
    if missing or extra:
        raise ValueError(
            f"a mix takes each of {', '.join(GRAPHS)} from one directory; "
            + (f"none given for {', '.join(missing)}" if missing else f"unknown graphs {', '.join(extra)}")
        )
    dst = Path(dst)
    srcs = {g: Path(sources[g]) for g in GRAPHS}
    for g, s in srcs.items():
        if s.resolve() == dst.resolve():
            raise ValueError(f"{dst}: the output must be another directory than the sources ({g})")
    manifests = {}
    for s in dict.fromkeys(srcs.values()):
        if not (s / "manifest.json").is_file():
            raise FileNotFoundError(f"{s}: no manifest.json (not a model directory)")
        manifests[s] = manifest_mod.read(s / "manifest.json")
    base_dir = srcs["encoder"]
    base = manifests[base_dir]
    for s, m in manifests.items():
        for field in SHARED:
            d = _first_difference(_field(base, field), _field(m, field), field)
            if d:
                path, a, b = d
                raise ValueError(
                    f"{path}: {base_dir} has {a!r}, {s} has {b!r}; a mix takes its graphs from "
                    "directories of one export (the same config, checkpoint and initial state)"
                )
    dtypes = {s: cache_dtype(m) for s, m in manifests.items()}
    if len(set(dtypes.values())) > 1:
        said = ", ".join(f"{s} {d}" for s, d in dtypes.items())
        raise ValueError(
            f"camera cache dtype (graphs.camera_head.inputs.past_keys.*.dtype): {said}; a mix takes "
            "its graphs from directories with one camera cache (make a `half-cache` variant of each, "
            "or of none)"
        )
    chosen_on = {
        manifests[s]["source"]["int8_chosen_on"]
        for g, s in srcs.items()
        if manifests[s]["graphs"][g]["precision"] == "int8" and "int8_chosen_on" in manifests[s]["source"]
    }
    if len(chosen_on) > 1:
        raise ValueError(
            f"source.int8_chosen_on: the int8 graphs were chosen on different int8 kernels "
            f"({', '.join(sorted(chosen_on))}); take them from directories measured on one CPU class"
        )
    entries = {}
    for g, s in srcs.items():
        entry = dict(manifests[s]["graphs"][g])
        if verify:
            for f, want in [(entry["file"], entry["sha256"])] + (
                [(entry["data"]["file"], entry["data"]["sha256"])] if "data" in entry else []
            ):
                got = sha256_file(s / f)
                if got != want:
                    raise ValueError(
                        f"graphs.{g}: {s / f} has sha256 {got}, its manifest says {want}; "
                        "re-export that directory"
                    )
        if g == "camera_head":
            declared, in_file = cache_dtype(manifests[s]), _file_cache_dtype(s / entry["file"])
            if in_file != declared:
                raise ValueError(
                    f"graphs.camera_head.inputs.past_keys.0.dtype: {s}'s manifest says {declared}, "
                    f"{s / entry['file']} reads {in_file}"
                )
        entries[g] = entry
    dst.mkdir(parents=True, exist_ok=True)
    for g, s in srcs.items():
        log(f"{g}: {label(entries[g])} from {s}")
        for f in manifest_mod.graph_files(entries[g]):
            shutil.copyfile(s / f, dst / f)
    state = base["initial_state"]["file"]
    shutil.copyfile(base_dir / state, dst / state)
    labels = {(e["precision"], e.get("provider", "cpu")) for e in entries.values()}
    precisions = {e["precision"] for e in entries.values()}
    m = dict(base)
    m["graphs"] = entries
    m["precision"] = precisions.pop() if len(labels) == 1 else "mixed"
    source = {k: v for k, v in base["source"].items() if k not in DERIVED}
    source["mixed_from"] = {g: s.name for g, s in srcs.items()}
    if chosen_on:
        source["int8_chosen_on"] = chosen_on.pop()
    half = {manifests[srcs["camera_head"]]["source"].get("camera_cache_from")} - {None}
    if half:
        source["camera_cache_from"] = half.pop()
    m["source"] = source
    manifest_mod.write(dst / "manifest.json", m)
    return m
