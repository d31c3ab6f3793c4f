"""Ground-truth loop closures of a generated drive, in HTMap's sparse loop file and the 2023 study's CSV.

Two images show the same place when their cameras look the same way and either stand close
together or see the same facades. What a camera sees comes from the world itself: rays cast
across its field of view (``raycast.cast``) name the facade cells, metre-long pieces of a wall,
that it shows within a useful range.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..io import format_loops
from .raycast import cast
from .world import Walls


@dataclass(frozen=True)
class LoopCriterion:
    """Image j closes a loop with a later image i when both see the same place the same way.

    The viewing directions must be within ``max_angle`` and j at least ``exclude_s`` older
    than i; then either rule makes the pair a loop:

    * position: the cameras are within ``radius``. A forward camera with an 81 degree field
      of view shares most of a street's facades with a view 10 m behind it or turned 45
      degrees into a corner.
    * view overlap: at least ``overlap`` of the query's facade view shows facade cells that j
      sees too. The query's view is sampled by ``rays`` rays at the centres of equal groups of
      image columns, so each counts one share of its image; only hits within ``view_range``
      count. What j sees is every ``cell``-metre piece of facade within the same range that
      its rays' walls show across each ray's group of columns.

    ``view_range`` is where facades stop carrying detail: at 40 m a metre of facade spans
    fx / 40 = 9 pixels of a 640-pixel image (fx = 371), less than one ray's ten columns and
    under a third of the 31-pixel patch of ORB's finest scale. ``overlap`` of one half means
    the facades both views share are the larger part of what the query shows, whatever the
    rest shows. On a straight street, driving in the right lane, this reaches 20 to 25 m for
    a query that has driven on past where j stood (it sees the stretch j saw ahead) and about
    5 m for a query behind j (its near facades are behind j's camera), so the 10 m radius
    still decides the pairs close together. Views along different streets see different
    faces of the blocks, sharing at most what shows across a crossing.
    ``overlap=None`` keeps the position rule alone.
    """

    radius: float = 10.0  # metres between the camera positions
    max_angle: float = 45.0  # degrees between the viewing directions
    exclude_s: float = 20.0  # images this recent are never loops (the detector's default window)
    overlap: float | None = 0.5  # fraction of the query's in-range facade rays that j also sees
    view_range: float = 40.0  # metres; farther facades do not count as seen
    rays: int = 64  # rays across the field of view
    cell: float = 1.0  # metres of facade per cell

    def as_dict(self) -> dict:
        return asdict(self)

    def describe(self) -> str:
        text = f"viewing directions within {self.max_angle:g} degrees, at least {self.exclude_s:g} s apart, "
        pose = f"cameras within {self.radius:g} m"
        if self.overlap is None:
            return text + pose
        return (text + f"and either {pose} or at least {self.overlap:g} of the query's facade view "
                f"({self.rays} rays, {self.cell:g} m cells within {self.view_range:g} m) also seen by the match")


@dataclass
class FacadeViews:
    """What each image sees, as sparse rows over the world's facade cells.

    ``samples[i, c]`` counts the rays of image i that hit cell c within range; ``visible[i, c]``
    is 1 where image i sees any part of cell c within range; ``seen[i]`` is the number of
    image i's rays that hit a facade within range.
    """

    samples: "object"  # scipy.sparse.csr_matrix, N x cells
    visible: "object"  # scipy.sparse.csr_matrix, N x cells
    seen: np.ndarray


def criterion_record(criterion: LoopCriterion) -> dict:
    """The criterion as written into ``world.json`` and a run's ``summary.json``."""
    return {**criterion.as_dict(), "rule": criterion.describe()}


def ray_angles(focal_ratio: float, rays: int) -> np.ndarray:
    """Bearings (radians, counter-clockwise from the heading) of rays through equal column groups."""
    xn = ((np.arange(rays) + 0.5) / rays - 0.5) / focal_ratio
    return -np.arctan(xn)  # image x grows to the right, i.e. clockwise


def facade_views(walls: Walls, positions: np.ndarray, yaw: np.ndarray, focal_ratio: float,
                 criterion: LoopCriterion = LoopCriterion()) -> FacadeViews:
    """Cast ``criterion.rays`` rays across every image's field of view and collect the cells it sees."""
    from scipy.sparse import csr_matrix

    c = criterion
    n, m = len(positions), c.rays
    bearings = ray_angles(focal_ratio, m)
    edges = -np.arctan((np.arange(m + 1) / m - 0.5) / focal_ratio)  # bearings between the column groups
    # rays reach past the range: a wall hit beyond it may still show cells within it across the group
    reach = 1.5 * c.view_range
    wall = np.empty((n, m), np.int64)
    u = np.empty((n, m))
    dist = np.empty((n, m))
    for i in range(n):
        hits = cast(walls, positions[i], yaw[i] + bearings, reach, np.array([np.cos(yaw[i]), np.sin(yaw[i])]))
        wall[i], u[i], dist[i] = hits.wall, hits.u, hits.distance
    cells_per_wall = np.maximum(1, np.ceil(walls.length / c.cell).astype(np.int64))
    first = np.concatenate([[0], np.cumsum(cells_per_wall)])
    n_cells = int(first[-1])
    hit = wall >= 0
    cell_of_hit = np.minimum((u / c.cell).astype(np.int64), cells_per_wall[np.maximum(wall, 0)] - 1)
    key = first[np.maximum(wall, 0)] + cell_of_hit

    # the query side: one sample per ray that hits a facade within range
    inside = hit & (dist <= c.view_range)
    rows = np.nonzero(inside)[0]
    samples = csr_matrix((np.ones(rows.size, np.float32), (rows, key[inside])), shape=(n, n_cells))
    samples.sum_duplicates()
    seen = inside.sum(axis=1)

    # the seen side: each ray stands for its group of columns, so the wall it hits is seen
    # between the group's edge bearings (up to the wall's ends; u grows left to right)
    f, k = np.nonzero(hit)
    w = wall[f, k]
    length = walls.length[w]
    u_left = _edge_u(walls, w, positions[f], yaw[f] + edges[k], np.zeros_like(length))
    u_right = _edge_u(walls, w, positions[f], yaw[f] + edges[k + 1], length)
    lo = np.clip(np.minimum(u_left, u[f, k]) / c.cell, 0, cells_per_wall[w] - 1).astype(np.int64)
    hi = np.clip(np.maximum(u_right, u[f, k]) / c.cell, 0, cells_per_wall[w] - 1).astype(np.int64)
    span = hi - lo + 1
    start = np.repeat(np.cumsum(span) - span, span)
    cl = np.repeat(lo, span) + np.arange(int(span.sum())) - start
    f = np.repeat(f, span)
    w = np.repeat(w, span)
    along = (walls.p1[w] - walls.p0[w]) / walls.length[w][:, None]
    centre = walls.p0[w] + along * np.minimum((cl + 0.5) * c.cell, walls.length[w])[:, None]
    near = np.hypot(*(centre - positions[f]).T) <= c.view_range
    frame = np.concatenate([f[near], rows])
    cells = np.concatenate([first[w[near]] + cl[near], key[inside]])
    visible = csr_matrix((np.ones(frame.size, np.float32), (frame, cells)), shape=(n, n_cells))
    visible.sum_duplicates()
    visible.data[:] = 1.0
    return FacadeViews(samples, visible, seen)


def _edge_u(walls: Walls, w: np.ndarray, origin: np.ndarray, bearing: np.ndarray, beyond: np.ndarray) -> np.ndarray:
    """Metres along wall ``w`` where a ray from ``origin`` at ``bearing`` meets its line (``beyond`` if it never does)."""
    r = np.stack([np.cos(bearing), np.sin(bearing)], axis=1)
    d = walls.p1[w] - walls.p0[w]
    q = walls.p0[w] - origin
    denom = r[:, 0] * d[:, 1] - r[:, 1] * d[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (q[:, 0] * d[:, 1] - q[:, 1] * d[:, 0]) / denom
        s = (q[:, 0] * r[:, 1] - q[:, 1] * r[:, 0]) / denom
    return np.where((denom < 0) & (t > 0), s * walls.length[w], beyond)


def view_overlap(views: FacadeViews, i: int, j: int) -> float:
    """The fraction of image i's facade rays (within range) that land on cells image j sees."""
    if views.seen[i] == 0:
        return 0.0
    return float(views.samples[i].multiply(views.visible[j]).sum()) / float(views.seen[i])


def _admissible(i: np.ndarray, j: np.ndarray, yaw: np.ndarray, t: np.ndarray, criterion: LoopCriterion) -> np.ndarray:
    """Pairs (later i, earlier j) that look the same way and are not recent."""
    return (t[j] <= t[i] - criterion.exclude_s) & (np.cos(yaw[i] - yaw[j]) >= np.cos(np.radians(criterion.max_angle)))


def _pose_pairs(positions: np.ndarray, yaw: np.ndarray, t: np.ndarray, criterion: LoopCriterion) -> np.ndarray:
    """Admissible pairs (later, earlier) whose cameras are within the radius (a kd-tree query)."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(positions).query_pairs(criterion.radius, output_type="ndarray").astype(np.int64)
    i, j = pairs.max(axis=1), pairs.min(axis=1)
    keep = _admissible(i, j, yaw, t, criterion)
    return np.stack([i[keep], j[keep]], axis=1)


def _overlap_pairs(views: FacadeViews, yaw: np.ndarray, t: np.ndarray, criterion: LoopCriterion,
                   chunk: int = 1024) -> np.ndarray:
    """Admissible pairs (i, j) where at least ``criterion.overlap`` of i's facade rays land on cells j sees.

    The product of the sparse rows visits only images that share a facade cell, which lie
    within twice the view range of each other, so the work follows the number of such pairs
    and not the square of the sequence's length."""
    seen_by = views.visible.T.tocsr()  # cells x images: who sees each cell
    out = [np.zeros((0, 2), np.int64)]
    for s in range(0, views.samples.shape[0], chunk):
        shared = (views.samples[s:s + chunk] @ seen_by).tocoo()
        i = shared.row.astype(np.int64) + s
        j = shared.col.astype(np.int64)
        keep = (j < i) & (shared.data >= criterion.overlap * views.seen[i] - 1e-6)
        i, j = i[keep], j[keep]
        keep = _admissible(i, j, yaw, t, criterion)
        out.append(np.stack([i[keep], j[keep]], axis=1))
    return np.concatenate(out)


def _rows(pairs: np.ndarray, n: int) -> list[list[int]]:
    """Per-image ascending lists of the earlier images paired with it (duplicates dropped)."""
    code = np.sort(pairs[:, 0] * n + pairs[:, 1])
    if code.size:
        code = code[np.concatenate([[True], code[1:] != code[:-1]])]
    i, j = code // n, code % n
    bounds = np.searchsorted(i, np.arange(n + 1))
    flat = j.tolist()
    return [flat[bounds[k]:bounds[k + 1]] for k in range(n)]


def loops_from_poses(positions: np.ndarray, yaw: np.ndarray, t: np.ndarray,
                     criterion: LoopCriterion = LoopCriterion()) -> list[list[int]]:
    """The position rule alone: for each image i, the earlier images j (ascending) within the radius."""
    return _rows(_pose_pairs(positions, yaw, t, criterion), len(positions))


def loops_from_views(views: FacadeViews | None, positions: np.ndarray, yaw: np.ndarray, t: np.ndarray,
                     criterion: LoopCriterion = LoopCriterion()) -> list[list[int]]:
    """The whole criterion: for each image i, the earlier images j (ascending) that are true loops."""
    pairs = _pose_pairs(positions, yaw, t, criterion)
    if criterion.overlap is not None:
        pairs = np.concatenate([pairs, _overlap_pairs(views, yaw, t, criterion)])
    return _rows(pairs, len(positions))


def format_ranges(indices: list[int]) -> str:
    """``3,4,5,9`` as ``3:5;9`` (inclusive ranges, ``;`` between them)."""
    parts = []
    k = 0
    while k < len(indices):
        end = k
        while end + 1 < len(indices) and indices[end + 1] == indices[end] + 1:
            end += 1
        parts.append(str(indices[k]) if end == k else f"{indices[k]}:{indices[end]}")
        k = end + 1
    return ";".join(parts)


def format_csv(loops: list[list[int]], names: list[str], criterion: LoopCriterion) -> str:
    """The ``img,index,loops`` CSV of the 2023 study (anchor not included, ranges inclusive)."""
    lines = [
        "# CSV Comma Separated; Lists Semicolon Separated; Ranges Colon Separated Both Inclusive",
        "# Ground Truth Loop Closure File. Does not include anchor as positive",
        f"# Generated from the simulated world: {criterion.describe()}",
        "img,index,loops",
    ]
    lines += [f"{name},{i},{format_ranges(row)}" for i, (name, row) in enumerate(zip(names, loops))]
    return "\n".join(lines) + "\n"


def format_htmap(loops: list[list[int]]) -> str:
    """HTMap's sparse loop file: line i holds every image that image i truly closes a loop with."""
    return format_loops(loops)
