"""A large clique of an undirected graph, fast: the greedy heuristic of Pattabiraman et al.

Finding the maximum clique is NP-hard; PCM (and Kimera-RPGO) use the heuristic of
B. Pattabiraman, M. Patwary, A. Gebremedhin, W. Liao, A. Choudhary, "Fast algorithms for the
maximum clique problem on massive graphs with applications to overlapping community detection",
Internet Mathematics 11 (2015): from a start vertex, keep adding the candidate of highest degree
and keep as candidates only its neighbours; vertices whose degree cannot beat the best clique so
far are never started from nor added. Here each step is one numpy filter over the candidates.
"""

from __future__ import annotations

import numpy as np

# Starting vertices tried, highest degree first: every start costs one greedy pass (a filter per
# clique member), and in a consistency graph the true loops' cluster is reached from any of them.
DEFAULT_MAX_STARTS = 32


def max_clique(adjacency: np.ndarray, max_starts: int = DEFAULT_MAX_STARTS) -> np.ndarray:
    """Vertex indices (ascending) of a large clique of the symmetric boolean ``adjacency`` (its
    diagonal is ignored); a maximum one on small or well-separated graphs, not guaranteed."""
    adjacency = np.asarray(adjacency, dtype=bool)
    if adjacency.ndim != 2 or adjacency.shape[0] != adjacency.shape[1]:
        raise ValueError(f"adjacency must be a square matrix, not {adjacency.shape}")
    if max_starts < 1:
        raise ValueError(f"max_starts must be at least 1, not {max_starts}")
    n = adjacency.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    adjacency = adjacency.copy()
    np.fill_diagonal(adjacency, False)
    degree = adjacency.sum(axis=1)
    by_degree = np.argsort(-degree, kind="stable")  # highest degree first
    best = by_degree[:1]
    for start in by_degree[:max_starts]:
        if degree[start] + 1 <= len(best):  # cannot beat the best clique: neither can later starts
            break
        clique = _greedy_from(adjacency, degree, by_degree, int(start), len(best))
        if len(clique) > len(best):
            best = clique
    return np.sort(best)


def _greedy_from(adjacency: np.ndarray, degree: np.ndarray, by_degree: np.ndarray, start: int,
                 best_size: int) -> np.ndarray:
    """Pattabiraman's greedy pass: candidates are kept in descending degree, so the next member is
    always the first; a candidate of degree < best_size could not be in a clique beating best."""
    clique = [start]
    candidates = by_degree[adjacency[start, by_degree] & (degree[by_degree] >= best_size)]
    while candidates.size:
        v = candidates[0]
        clique.append(int(v))
        candidates = candidates[1:][adjacency[v, candidates[1:]]]
    return np.array(clique, dtype=np.int64)


def is_clique(adjacency: np.ndarray, vertices: np.ndarray) -> bool:
    """Whether every two of ``vertices`` are adjacent."""
    sub = np.asarray(adjacency, dtype=bool)[np.ix_(vertices, vertices)]
    return bool(np.all(sub | np.eye(len(vertices), dtype=bool)))
