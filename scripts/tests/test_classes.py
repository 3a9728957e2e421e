"""The CPU class a machine's flags name, and the class a results document was measured on."""

import pytest
from perf_report import schema
from perf_report.classes import BY_KEY, CLASSES, anchor, cpu_class, results_class
from perf_report.steps.env import RECORDED_FLAGS


# Flag sets as /proc/cpuinfo lists them (abridged), one per class seen on the project's CPUs.
def flags(line: str) -> list[str]:
    return line.split()


SAPPHIRE_RAPIDS = flags(
    "fpu sse4_2 avx avx2 fma f16c avx512f avx512dq avx512cd avx512bw avx512vl avx512_vnni "
    "avx512_bf16 amx_bf16 amx_tile amx_int8"
)
CASCADE_LAKE = flags(
    "fpu sse4_2 avx avx2 fma f16c avx512f avx512dq avx512cd avx512bw avx512vl avx512_vnni"
)
ZEN3 = flags("fpu sse4_2 avx avx2 fma f16c bmi2 sha_ni vaes vpclmulqdq")


@pytest.mark.parametrize(
    ("have", "key"),
    [
        (SAPPHIRE_RAPIDS, "amx"),
        (CASCADE_LAKE, "avx512"),
        (CASCADE_LAKE + ["avx512_bf16"], "avx512"),  # Cooper Lake: bf16, still no AMX
        (ZEN3, "avx2"),
        (ZEN3 + ["avx_vnni"], "avx2"),  # AVX-VNNI is not AVX-512
        (["avx2", "avx512f", "amx_tile"], "amx"),  # any amx_* flag is the AMX class
        # The subset the results' env records (steps/env.py) names the same classes.
        (list(RECORDED_FLAGS), "amx"),
        (["avx2", "avx512f", "avx512_vnni"], "avx512"),
        (["avx2"], "avx2"),
    ],
)
def test_the_flags_name_the_class(have, key):
    assert cpu_class(have) == key
    assert cpu_class(set(have)) == key


def test_a_cpu_without_avx2_is_no_class():
    with pytest.raises(ValueError, match="no avx2 flag"):
        cpu_class(flags("fpu sse4_2 avx"))
    with pytest.raises(ValueError, match="no avx2 flag"):
        cpu_class([])


def test_flag_names_are_whole_words():
    # `avx512f` names the class, a flag that merely starts like it does not.
    assert cpu_class(["avx2", "avx512fp16x"]) == "avx2"
    assert cpu_class(["avx2", "avx512_vnni"]) == "avx2"


def test_the_titles_and_their_targets():
    assert [c.key for c in CLASSES] == ["amx", "avx512", "avx2"]
    assert [c.title for c in CLASSES] == [
        "AMX Xeon",
        "AVX-512 without AMX",
        "AVX2 without AVX-512",
    ]
    assert (BY_KEY["amx"].fastest, BY_KEY["amx"].stretch) == (5.0, 8.0)
    assert (BY_KEY["avx512"].fastest, BY_KEY["avx512"].stretch) == (2.5, None)
    assert (BY_KEY["avx2"].fastest, BY_KEY["avx2"].stretch) == (2.5, None)
    assert len({c.tag for c in CLASSES}) == len(CLASSES)


def test_github_anchors_of_the_titles():
    assert [anchor(c.title) for c in CLASSES] == [
        "amx-xeon",
        "avx-512-without-amx",
        "avx2-without-avx-512",
    ]
    assert anchor("Setup — AVX2") == "setup--avx2"
    assert anchor("Lower resolution (`--size`) — AMX") == "lower-resolution---size--amx"


def test_the_results_class_is_recorded_or_read_off_the_recorded_flags():
    assert (
        results_class({"env": {"cpu_class": "avx512", "cpu_flags": ["avx2"]}}).key
        == "avx512"
    )
    # Results written before the class was recorded: from their flags.
    assert results_class({"env": {"cpu_flags": ["avx2", "avx512f"]}}).key == "avx512"
    assert (
        results_class({"env": {"cpu_flags": ["avx2"]}}).title == "AVX2 without AVX-512"
    )


def test_results_of_no_known_class_are_refused():
    with pytest.raises(schema.SchemaError, match="CPU class 'sse'"):
        results_class({"env": {"cpu_class": "sse", "cpu_flags": ["avx2"]}})
    with pytest.raises(schema.SchemaError, match="no avx2 flag"):
        results_class({"env": {"cpu_flags": []}})
