"""What a benchmark ran on: the CPU's model and the vector instructions that move its timings.

The machine these benchmarks run on is not always the same host; an AVX-512 one ran them two to
three times faster than AVX2 ones, so every result names its CPU.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

# the instruction sets that decide the speed of the matrix products, ORB and the networks
VECTOR_FLAGS = ("avx2", "avx512f", "avx512_vnni", "avx_vnni")


def cpu(cpuinfo: Path = Path("/proc/cpuinfo")) -> dict:
    """{"model", "cpus", "vector"}: the CPU's model name (the platform's processor where the kernel
    does not say), its core count, and which of ``VECTOR_FLAGS`` it has."""
    model, flags = "", set()
    try:
        for line in cpuinfo.read_text().splitlines():
            key, _, value = line.partition(":")
            if key.strip() == "model name" and not model:
                model = value.strip()
            elif key.strip() == "flags" and not flags:
                flags = set(value.split())
    except OSError:
        pass
    return {"model": model or platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "vector": [flag for flag in VECTOR_FLAGS if flag in flags]}
