"""The compiled kernels (``loopclosure/_hamming.c``, ``loopclosure/_nearest.c``), the one part of
the build that pyproject.toml declares only through setuptools' experimental ``ext-modules`` table;
everything else is in pyproject.toml. The extensions are optional: where no C compiler is found the
package installs without them, and faiss and numpy do the same work (``loopclosure.hamming``,
``loopclosure.locations``)."""

from setuptools import Extension, setup

HEADERS = ["loopclosure/_buffers.h"]

setup(ext_modules=[
    Extension("loopclosure._hamming", ["loopclosure/_hamming.c"], depends=HEADERS, extra_compile_args=["-O3"],
              optional=True),
    # no fused multiply-adds: the sums are made in numpy's order, to the same floats
    Extension("loopclosure._nearest", ["loopclosure/_nearest.c"], depends=HEADERS,
              extra_compile_args=["-O3", "-ffp-contract=off"], optional=True),
])
