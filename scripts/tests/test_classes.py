"""The CPU class a machine's flags name, its core, and the section a results document goes to."""

import pytest
from perf_report import schema
from perf_report.classes import (
    BY_KEY,
    CLASSES,
    Section,
    anchor,
    check_same_section,
    class_of_key,
    core_name,
    cpu_class,
    native_bf16,
    results_class,
    results_section,
    section_of_anchor,
)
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


def test_bf16_is_native_with_avx512_bf16_or_amx_bf16_only():
    assert native_bf16(SAPPHIRE_RAPIDS) and native_bf16(CASCADE_LAKE + ["avx512_bf16"])
    assert native_bf16(["avx2", "amx_bf16"])
    assert not native_bf16(CASCADE_LAKE) and not native_bf16(ZEN3 + ["avx512f"])
    # The flags the results record are enough to tell it again.
    assert {"avx512_bf16", "amx_bf16"} <= set(RECORDED_FLAGS)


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


# /proc/cpuinfo's first lines on the cores seen here (abridged); the model name alone does not
# tell them apart: both EPYCs call themselves "AMD EPYC".
ZEN1_INFO = """processor\t: 0
vendor_id\t: AuthenticAMD
cpu family\t: 23
model\t\t: 1
model name\t: AMD EPYC
stepping\t: 2
flags\t\t: fpu avx avx2 fma
"""
SAPPHIRE_RAPIDS_INFO = """processor\t: 0
vendor_id\t: GenuineIntel
cpu family\t: 6
model\t\t: 143
model name\t: Intel(R) Xeon(R) Platinum 8481C CPU @ 2.70GHz
"""
ARM_INFO = """processor\t: 0
BogoMIPS\t: 50.00
CPU implementer\t: 0x41
CPU part\t: 0xd0c
"""


def test_the_core_is_the_vendor_family_and_model():
    assert core_name(ZEN1_INFO) == "AMD family 23 model 1"
    assert core_name(SAPPHIRE_RAPIDS_INFO) == "Intel family 6 model 143"
    # Another vendor keeps its vendor_id; a format without the three fields names no core.
    assert (
        core_name(ZEN1_INFO.replace("AuthenticAMD", "HygonGenuine"))
        == "HygonGenuine family 23 model 1"
    )
    assert core_name(ARM_INFO) is None
    assert core_name("") is None


def test_a_section_is_its_class_or_its_class_and_core():
    avx2 = BY_KEY["avx2"]
    old = Section(avx2, None)
    assert (old.key, old.title, old.tag) == ("avx2", "AVX2 without AVX-512", "AVX2")
    zen1 = Section(avx2, "AMD family 23 model 1")
    assert zen1.key == "avx2@amd-family-23-model-1"
    assert zen1.title == "AVX2 without AVX-512, AMD family 23 model 1"
    assert zen1.tag == "AVX2, AMD family 23 model 1"
    assert class_of_key(zen1.key) == class_of_key(old.key) == "avx2"
    # The heading's anchor names the section again: README rows link to it.
    for c in CLASSES:
        for sec in (Section(c, None), Section(c, "Intel family 6 model 143")):
            assert section_of_anchor(anchor(sec.title)) == sec.key
    assert section_of_anchor("setup--avx2") is None
    assert section_of_anchor("avx2-without-avx-512-") is None


def test_the_results_section_is_the_recorded_core_or_none():
    env = {"cpu_class": "avx2", "cpu_flags": ["avx2"]}
    assert results_section({"env": env}) == Section(BY_KEY["avx2"], None)
    assert results_section(
        {"env": {**env, "cpu_core": "AMD family 23 model 1"}}
    ).key == ("avx2@amd-family-23-model-1")


def test_kept_results_of_another_class_or_core_are_not_merged():
    zen1 = Section(BY_KEY["avx2"], "AMD family 23 model 1")
    kept = {"env": {"cpu_class": "avx2", "cpu_flags": ["avx2"]}}
    check_same_section(kept, zen1)  # no core recorded: taken to be this one's
    check_same_section(
        {"env": {**kept["env"], "cpu_core": "AMD family 23 model 1"}}, zen1
    )
    with pytest.raises(
        schema.SchemaError,
        match="measured on AVX2 without AVX-512, AMD family 25 model 1, this machine is "
        "AVX2 without AVX-512, AMD family 23 model 1",
    ):
        check_same_section(
            {"env": {**kept["env"], "cpu_core": "AMD family 25 model 1"}}, zen1
        )
    with pytest.raises(schema.SchemaError, match="measured on AMX Xeon, this machine"):
        check_same_section({"env": {"cpu_class": "amx", "cpu_flags": []}}, zen1)
