"""Per-location indexes of local descriptors: inverted indexes of merged words with TF-IDF votes, for
binary descriptors (exact, or IVF lists over shipped centroids) and for float ones (the same two)."""

from __future__ import annotations

from loopclosure import hookimpl

from .binary import InvertedBinaryIndex
from .binary_ivf import IVFBinaryIndex
from .float import FloatIVFIndex, FloatWordIndex


@hookimpl
def register_indexes(register):
    register("obindex", InvertedBinaryIndex, "incremental inverted index of merged binary words, TF-IDF votes (faiss)")
    register("obindex-ivf", IVFBinaryIndex,
             "obindex with words in faiss IVF lists over shared fixed centroids: sub-linear search (nprobe of 1024 lists)")
    register("float-index", FloatIVFIndex,
             "inverted index of merged float words in faiss IVF lists over shared centroids (inner product), "
             "TF-IDF votes")
    register("float-index-flat", FloatWordIndex,
             "inverted index of merged float words, exact faiss inner product (linear in the location's size)")
