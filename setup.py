"""The compiled Hamming searches (``loopclosure/_hamming.c``), the one part of the build that
pyproject.toml declares only through setuptools' experimental ``ext-modules`` table; everything
else is in pyproject.toml. The extension is optional: where no C compiler is found the package
installs without it, and faiss and numpy do the same work (``loopclosure.hamming``)."""

from setuptools import Extension, setup

setup(ext_modules=[Extension("loopclosure._hamming", ["loopclosure/_hamming.c"], extra_compile_args=["-O3"],
                             optional=True)])
