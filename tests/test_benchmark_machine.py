"""Every benchmark result names the CPU it ran on (benchmarks/machine.py)."""

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))

import machine  # noqa: E402


def test_the_cpu_model_and_its_vector_instructions_are_read_from_cpuinfo(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse2 avx2 avx512f avx512_vnni\n\n"
                    "processor\t: 1\nmodel name\t: AMD EPYC\nflags\t\t: fpu sse2 avx2 avx512f avx512_vnni\n")
    found = machine.cpu(info)
    assert found["model"] == "AMD EPYC"
    assert found["vector"] == ["avx2", "avx512f", "avx512_vnni"]
    assert found["cpus"] >= 1


def test_without_cpuinfo_the_platform_names_the_processor(tmp_path):
    found = machine.cpu(tmp_path / "absent")
    assert found["model"] and found["vector"] == []
