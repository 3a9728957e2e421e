"""What the benchmarks say of the machine they ran on (run as scripts: this folder is on
sys.path)."""

import os
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def cpu() -> str:
    """The CPU's name, family/model and vector class, from /proc/cpuinfo."""
    info: dict[str, str] = {}
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        key, _, value = line.partition(":")
        info.setdefault(key.strip(), value.strip())
        if not line.strip():
            break
    flags = set(info.get("flags", "").split())
    vector = (
        "AVX-512 with AMX"
        if "amx_tile" in flags
        else "AVX-512 without AMX"
        if "avx512f" in flags
        else "AVX2"
    )
    return (
        f"{info.get('model name', '?')} (family {info.get('cpu family', '?')} model "
        f"{info.get('model', '?')}, {vector}), {os.cpu_count()} cores"
    )
