"""What multiplies int8, read from /proc/cpuinfo's flags as the runtime reads them (src/cpu.rs)."""

from wint3r_export.cpu import INT8_KERNELS, flags, int8_kernels


def test_int8_kernels_follow_the_flags():
    assert int8_kernels({"avx2", "avx512f", "avx512_vnni", "amx_tile", "amx_int8"}) == "amx"
    assert int8_kernels({"avx2", "avx512f", "avx512_vnni"}) == "vnni"
    assert int8_kernels({"avx2", "avx_vnni"}) == "vnni"
    assert int8_kernels({"avx2", "avx512f"}) == "avx2"
    assert int8_kernels({"sse4_2"}) == "other"
    assert int8_kernels() in INT8_KERNELS


def test_flags_come_from_the_flags_line(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: X\nflags\t\t: fpu avx2 fma\n\nprocessor\t: 1\n")
    assert flags(info) == {"fpu", "avx2", "fma"}
    assert flags(tmp_path / "missing") == set()
