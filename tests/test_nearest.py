"""The compiled nearest-image distances per location are the floats numpy's passes compute."""

import numpy as np
import pytest

from loopclosure import locations
from loopclosure.locations import ImageDescriptors

needs_compiled = pytest.mark.skipif(locations._nearest is None, reason="loopclosure._nearest is not built here "
                                    "(no C compiler when the package was installed)")
needs_halves = pytest.mark.skipif(locations.compiled_nearest() != "half-precision bounds",
                                  reason="this CPU has no half-precision conversions (F16C), or the extension is not built")


def drive(rng, images: int, d: int, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Descriptors of a drive (a random walk, so that consecutive images are alike) and their
    locations: runs of consecutive images, revisited, with exact repeats for ties."""
    rows = np.cumsum(rng.standard_normal((images, d)) * 0.15, axis=0).astype(np.float32) * scale
    rows[images // 2: images // 2 + 5] = rows[images // 3]  # the same view again: equal distances
    rows[7] = 0.0  # a zero row: a cosine distance of 1
    runs = np.sort(rng.choice(np.arange(1, images), size=images // 6, replace=False))
    location = np.zeros(images, np.int64)
    for i, start in enumerate(runs):
        location[start:] = rng.integers(0, 12) if i % 3 else i % 12  # revisits: a location's runs apart
    return rows, location


def filled(rows: np.ndarray, location: np.ndarray, metric: str) -> ImageDescriptors:
    images = ImageDescriptors(metric)
    for g, loc in zip(rows, location):
        images.append(g, int(loc))
    return images


def einsum_order_dots(rows: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Each row's dot product with q summed in the order the kernel sums it (numpy's einsum on
    x86-64): four lanes, sixteen floats a step with the last four first, the lanes added pairwise."""
    d = rows.shape[1]
    acc = np.zeros((len(rows), 4), np.float32)
    padded = np.zeros((len(rows), -(-d // 4) * 4), np.float32)
    padded[:, :d] = rows
    qp = np.zeros(padded.shape[1], np.float32)
    qp[:d] = q
    k = 0
    while k + 16 <= d:
        for step in (12, 8, 4, 0):
            acc = padded[:, k + step:k + step + 4] * qp[k + step:k + step + 4] + acc
        k += 16
    while k < d:
        acc = padded[:, k:k + 4] * qp[k:k + 4] + acc
        k += 4
    return (acc[:, 0] + acc[:, 1]) + (acc[:, 2] + acc[:, 3])


@needs_compiled
@pytest.mark.parametrize("metric", ["euclidean", "cosine"])
@pytest.mark.parametrize("d", [3, 17, 64, 128])
@pytest.mark.parametrize("halves", [True, False])
def test_the_compiled_distances_are_numpy_s(monkeypatch, metric, d, halves):
    if halves and locations.compiled_nearest() != "half-precision bounds":
        pytest.skip("no half-precision bounds on this CPU")
    rng = np.random.default_rng(d)
    rows, location = drive(rng, 600, d)
    compiled = filled(rows, location, metric)
    compiled._halves = compiled._halves and halves  # with halves=False: the one-pass loop
    queries = np.vstack([rows[[0, 7, 250, 599]], rows[300] + 0.01, rng.standard_normal((3, d))]).astype(np.float32)
    asked = [(q, n) for q in queries for n in (600, 431, 1)]  # every image, a map cut inside a run, one image
    with monkeypatch.context() as patch:
        patch.setattr(locations, "_nearest", None)
        numpy_path = filled(rows, location, metric)
        wanted = [numpy_path.nearest_per_location(q, n, 12) for q, n in asked]
    # where numpy's einsum sums as the kernel does (x86-64 builds), the floats are the same to the bit
    same_order = np.array_equal(einsum_order_dots(rows, queries[5]), np.einsum("ij,j->i", rows, queries[5]))
    for (q, n), want in zip(asked, wanted):
        got = compiled.nearest_per_location(q, n, 12)
        np.testing.assert_array_equal(np.isfinite(got), np.isfinite(want))
        if same_order:
            np.testing.assert_array_equal(got, want)
        else:
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


@needs_compiled
def test_the_dot_products_are_summed_in_einsum_s_order():
    """On any machine, whatever numpy's own einsum does there: the kernel's one-pass Euclidean
    distances are those of the dot products in the documented order."""
    rng = np.random.default_rng(5)
    for d in (5, 16, 37, 128):
        rows, location = drive(rng, 200, d)
        images = filled(rows, location, "euclidean")
        images._halves = False
        q = rng.standard_normal(d).astype(np.float32)
        dist = np.sqrt(np.maximum(images._sq[:200] - 2.0 * einsum_order_dots(rows, q) + float(q @ q), 0.0))
        want = np.full(12, np.inf)
        np.minimum.at(want, location, dist.astype(np.float64))
        np.testing.assert_array_equal(images.nearest_per_location(q, 200, 12), want)


@needs_halves
def test_rows_beyond_half_precision_are_computed_exactly():
    """A row too large for half precision (its copy is inf) or too small (zero) bounds nothing:
    the two-stage search computes it exactly, and finds what the one-pass loop finds."""
    rng = np.random.default_rng(9)
    rows, location = drive(rng, 300, 32)
    rows[40:45] *= 1e5  # past float16's 65504
    rows[90:95] *= 1e-9  # below its smallest subnormal
    two_stage = filled(rows, location, "euclidean")
    one_pass = filled(rows, location, "euclidean")
    one_pass._halves = False
    for q in (rows[42], rows[92], rows[200], np.zeros(32, np.float32)):
        np.testing.assert_array_equal(two_stage.nearest_per_location(q, 300, 12),
                                      one_pass.nearest_per_location(q, 300, 12))


@needs_halves
def test_images_alike_in_half_precision_are_told_apart_exactly():
    """Images whose half-precision copies are the same (they differ below its resolution) tie in the
    first stage: each is computed exactly, so the run's nearest is the nearer in float32."""
    rng = np.random.default_rng(11)
    base = (4.5 + rng.random(64)).astype(np.float16).astype(np.float32)  # on float16's grid, 2^-8 apart here
    step = np.zeros(64, np.float32)
    step[:8] = 2e-4  # five steps stay within half of that spacing
    rows = np.vstack([base + i * step for i in range(6)] + [rng.standard_normal((4, 64)).astype(np.float32)])
    location = np.array([0] * 6 + [1] * 4)
    images = filled(rows, location, "euclidean")
    images.nearest_per_location(rows[0], 10, 2)  # the copy is made before the first search
    assert len({images._half[i].tobytes() for i in range(6)}) == 1 and images._half[0].any()
    for nearest in (0, 3, 5):
        q = rows[nearest] + (nearest - 2.5) * 4 * step  # beyond one end of the run, or inside it
        dist = np.sqrt(np.maximum(images._sq[:10] - 2.0 * np.einsum("ij,j->i", rows, q) + float(q @ q), 0.0))
        assert images.nearest_per_location(q, 10, 2)[0] == np.float64(dist[:6].min())


@needs_compiled
def test_inconsistent_arrays_are_refused_with_what_is_wrong():
    rows = np.zeros((8, 4), np.float32)
    sq, q = np.zeros(8, np.float32), np.zeros(4, np.float32)
    out = np.full(2, np.inf)
    starts, where = np.array([0, 4], np.int64), np.array([0, 1], np.int64)
    kernel = locations._nearest.nearest_per_run
    with pytest.raises(ValueError, match="squared norms holds 28 bytes, expected 32"):
        kernel(rows, None, None, 8, 4, sq[:7], q, 0.0, 0.0, 0, starts, where, 2, 8, out, 2)
    with pytest.raises(ValueError, match="runs must start at 0, ascend"):
        kernel(rows, None, None, 8, 4, sq, q, 0.0, 0.0, 0, starts[::-1].copy(), where, 2, 8, out, 2)
    with pytest.raises(ValueError, match="name locations in range"):
        kernel(rows, None, None, 8, 4, sq, q, 0.0, 0.0, 0, starts, np.array([0, 2], np.int64), 2, 8, out, 2)
    with pytest.raises(ValueError, match="half-precision rows need their slack"):
        kernel(rows, np.zeros((8, 4), np.float16), None, 8, 4, sq, q, 0.0, 0.0, 0, starts, where, 2, 8, out, 2)
    with pytest.raises(ValueError, match="rows, their dimension and the metric"):
        kernel(rows, None, None, 8, 4, sq, q, 0.0, 0.0, 2, starts, where, 2, 8, out, 2)
