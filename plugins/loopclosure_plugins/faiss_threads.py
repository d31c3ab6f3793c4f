"""faiss's thread count, set by the index and matcher plugins that use faiss."""

from __future__ import annotations


def set_faiss_threads(threads: int | None) -> None:
    """Set faiss's OpenMP thread count for the process (None: leave it as it is).

    One thread is the default: a frame's searches are small (a thousand descriptors), results do
    not depend on the count, and on a machine whose cores are busy with other work, OpenMP's
    waiting threads cost far more than they save.
    """
    if threads is None:
        return
    if threads < 1:
        raise ValueError("threads must be >= 1 (or None to leave faiss's setting)")
    import faiss

    faiss.omp_set_num_threads(int(threads))
