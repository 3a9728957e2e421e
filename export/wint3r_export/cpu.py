"""What multiplies int8 on this CPU, by its /proc/cpuinfo flags: the fastest int8 recipe depends
on it (AMX tiles and VNNI sum 8-bit products in 32 bits; AVX2 alone pairs them in 16 bits, which
can saturate). The runtime reads the same names (`src/cpu.rs`, `int8_kernels`)."""

from __future__ import annotations

from pathlib import Path

INT8_KERNELS = ("amx", "vnni", "avx2", "other")


def flags(cpuinfo: Path = Path("/proc/cpuinfo")) -> set[str]:
    """This CPU's flags (`flags` on x86, `Features` on ARM); empty where the file is missing."""
    try:
        text = cpuinfo.read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith(("flags", "Features")) and ":" in line:
            return set(line.split(":", 1)[1].split())
    return set()


def int8_kernels(cpu_flags: set[str] | None = None) -> str:
    """`amx`, `vnni`, `avx2` or `other`: what runs int8 products on a CPU with these flags."""
    f = flags() if cpu_flags is None else cpu_flags
    if "amx_int8" in f:
        return "amx"
    if "avx512_vnni" in f or "avx_vnni" in f:
        return "vnni"
    if "avx2" in f:
        return "avx2"
    return "other"
