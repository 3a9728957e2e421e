"""The results documents: what the readers accept and what they refuse, naming the field."""

import copy
import json

import pytest
from perf_report import schema


def soak_doc() -> dict:
    block = {
        "first_frame": 0,
        "frames": 4,
        "ms_per_frame": 2.5,
        "camera_head_ms_per_frame": 0.5,
        "other_graphs_ms_per_frame": 1.5,
        "outside_graphs_ms_per_frame": 0.5,
        "cache_slots": 8,
    }
    return {
        "schema": "wint3r.soak",
        "version": 1,
        "models": "onnx/tiny",
        "frames": 4,
        "height": 64,
        "width": 96,
        "threads": 2,
        "at": 2,
        "rss_start_kib": 1000,
        "rss_at_kib": 1100,
        "rss_end_kib": 1200,
        "cache_slots": 8,
        "cache_bytes": 65536,
        "cache_bytes_per_slot": 8192,
        "cache_layers": 8,
        "cache_heads": 4,
        "cache_head_dim": 32,
        "wall_seconds": 0.1,
        "samples": [{"frames": 4, "rss_kib": 1200, "cache_slots": 8, "seconds": 0.1}],
        "block": 4,
        "blocks": [block],
    }


def bench_doc() -> dict:
    return {
        "schema": "wint3r.bench",
        "version": 1,
        "threads": 2,
        "height": 384,
        "width": 512,
        "models": [
            {
                "group": "tiny",
                "dir": "onnx/tiny",
                "benches": ["tiny/encoder_frame"],
                "orchestration": {"percent": 0.5, "frames": 8, "seconds": 1.0},
            }
        ],
    }


@pytest.mark.parametrize(
    "make,name", [(soak_doc, schema.SOAK), (bench_doc, schema.BENCH)]
)
def test_a_well_formed_document_is_accepted(make, name):
    doc = make()
    assert schema.check(doc, name) is doc


@pytest.mark.parametrize(
    "edit,message",
    [
        (lambda d: d.pop("cache_slots"), "field `cache_slots` is missing"),
        (lambda d: d.update(version=2), "version 2"),
        (lambda d: d.update(schema="wint3r.bench"), "field `schema`"),
        (lambda d: d.update(frames="4"), "document.frames: expected int"),
        (lambda d: d.update(frames=True), "document.frames: expected int"),
        (
            lambda d: d.update(wall_seconds=float("nan")),
            "document.wall_seconds: expected a finite number",
        ),
        (
            lambda d: d.update(rss_at_kib=1.5),
            "document.rss_at_kib: expected an integer or null",
        ),
        (
            lambda d: d["blocks"][0].pop("ms_per_frame"),
            "document.blocks[0]: field `ms_per_frame`",
        ),
        (lambda d: d.update(samples={}), "document.samples: expected a list"),
    ],
)
def test_a_soak_document_with_a_wrong_field_is_refused_naming_it(edit, message):
    doc = soak_doc()
    edit(doc)
    with pytest.raises(
        schema.SchemaError, match=message.replace("[", r"\[").replace("]", r"\]")
    ):
        schema.check(doc, schema.SOAK)


def test_a_bench_document_with_a_wrong_model_entry_is_refused_naming_it():
    doc = bench_doc()
    doc["models"][0]["orchestration"]["percent"] = None
    with pytest.raises(
        schema.SchemaError, match=r"models\[0\]\.orchestration\.percent"
    ):
        schema.check(doc, schema.BENCH)


def test_a_soak_without_a_baseline_sample_is_accepted():
    doc = soak_doc()
    doc["rss_at_kib"] = None  # fewer frames than --at
    schema.check(doc, schema.SOAK)


def test_load_names_the_file_of_a_missing_or_malformed_document(tmp_path):
    with pytest.raises(schema.SchemaError, match="missing.json: cannot read"):
        schema.load(tmp_path / "missing.json", schema.SOAK)
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(schema.SchemaError, match="bad.json: not JSON"):
        schema.load(bad, schema.SOAK)


def test_dump_stamps_the_schema_and_round_trips(tmp_path):
    res = {
        "env": {"cores": 2},
        "config": {"name": "tiny"},
        "args": {},
        "soak": soak_doc(),
    }
    path = tmp_path / "results.json"
    schema.dump(path, copy.deepcopy(res), schema.RESULTS)
    doc = json.loads(path.read_text())
    assert list(doc)[:2] == ["schema", "version"]
    assert (
        doc["schema"] == schema.RESULTS
        and doc["version"] == schema.VERSIONS[schema.RESULTS]
    )
    back = schema.load(path, schema.RESULTS)
    assert {k: v for k, v in back.items() if k not in ("schema", "version")} == res
    assert [p.name for p in tmp_path.iterdir()] == ["results.json"]  # no temp file left
