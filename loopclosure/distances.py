"""Descriptor distances, vectorised over the rows of a matrix, and min-max normalisation."""

from __future__ import annotations

import numpy as np

from .types import Metric


def chi2(query: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Chi-squared distance sum((a-b)^2 / (a+b)) from ``query`` to each row; a bin empty in both adds 0."""
    rows = np.atleast_2d(rows).astype(np.float64, copy=False)
    q = np.asarray(query, dtype=np.float64)
    num = (rows - q) ** 2
    den = rows + q
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(den > 0, num / np.where(den > 0, den, 1.0), 0.0)
    return terms.sum(axis=1)


def euclidean(query: np.ndarray, rows: np.ndarray) -> np.ndarray:
    rows = np.atleast_2d(rows).astype(np.float64, copy=False)
    return np.sqrt(((rows - np.asarray(query, dtype=np.float64)) ** 2).sum(axis=1))


def cosine(query: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """1 - cosine similarity; a zero vector is at distance 1 from everything."""
    rows = np.atleast_2d(rows).astype(np.float64, copy=False)
    q = np.asarray(query, dtype=np.float64)
    norms = np.linalg.norm(rows, axis=1) * np.linalg.norm(q)
    with np.errstate(divide="ignore", invalid="ignore"):
        sim = np.where(norms > 0, rows @ q / np.where(norms > 0, norms, 1.0), 0.0)
    return 1.0 - sim


METRICS = {"chi2": chi2, "euclidean": euclidean, "cosine": cosine}


def distance(metric: Metric, query: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Distance from ``query`` to each row of ``rows`` under the descriptor's declared metric."""
    return METRICS[metric](query, rows)


def minmax(d: np.ndarray) -> np.ndarray:
    """Scale to [0, 1]; all-equal distances (one location, say) all become 0, i.e. all alike."""
    d = np.asarray(d, dtype=np.float64)
    if d.size == 0:
        return d
    lo, hi = d.min(), d.max()
    if hi - lo <= 0:
        return np.zeros_like(d)
    return (d - lo) / (hi - lo)
